"""The 15-joint egocentric skeleton of the Mo2Cap2 line of work.

Neck is the root; the hips hang off the shoulders (as in the released data), so every joint's
parent has a smaller index and forward passes over joints in index order are valid.
"""

import numpy as np

JOINT_NAMES = (
    "Neck",
    "R_shoulder", "R_elbow", "R_wrist",
    "L_shoulder", "L_elbow", "L_wrist",
    "R_hip", "R_knee", "R_ankle", "R_foot",
    "L_hip", "L_knee", "L_ankle", "L_foot",
)
NUM_JOINTS = len(JOINT_NAMES)
JOINT_INDEX = {name: i for i, name in enumerate(JOINT_NAMES)}

PARENTS = (0, 0, 1, 2, 0, 4, 5, 1, 7, 8, 9, 4, 11, 12, 13)

# (child, parent) for every joint but the root: the kinematic bones.
BONES = tuple((j, PARENTS[j]) for j in range(1, NUM_JOINTS))

# Bones plus the pelvis edge, which is not a kinematic bone but makes a drawn skeleton readable.
DRAW_EDGES = BONES + ((JOINT_INDEX["R_hip"], JOINT_INDEX["L_hip"]),)

# Standard bone lengths in metres (mean egocentric pose of the release), indexed by child joint;
# entry 0 (the root) is 0. Used to rebuild skeletons for BA-MPJPE.
STANDARD_BONE_LENGTHS = np.array([
    0.0,
    0.14676, 0.22004, 0.14449,
    0.14774, 0.22473, 0.14708,
    0.45498, 0.36210, 0.31605, 0.15718,
    0.45843, 0.36616, 0.31778, 0.15277,
])

# Index permutation that swaps left and right (for mirroring augmentation and symmetry checks).
MIRROR = tuple(
    JOINT_INDEX[n.replace("R_", "#").replace("L_", "R_").replace("#", "L_")] for n in JOINT_NAMES
)

LEFT_RIGHT_BONE_PAIRS = tuple(
    (j, MIRROR[j]) for j in range(1, NUM_JOINTS) if JOINT_NAMES[j].startswith("R_")
)


def bone_lengths(joints):
    """Length of each bone, indexed by child joint (root entry 0): (..., 15, 3) -> (..., 15)."""
    joints = np.asarray(joints, dtype=float)
    if joints.shape[-2:] != (NUM_JOINTS, 3):
        raise ValueError(f"joints must have shape (..., {NUM_JOINTS}, 3), got {joints.shape}")
    return np.linalg.norm(joints - joints[..., PARENTS, :], axis=-1)
