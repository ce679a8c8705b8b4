"""Rotation helpers, resampling and forward kinematics shared by the mocap readers.

Conventions:
- Rotation matrices act on column vectors: ``v_parent = R @ v_local``.
- Quaternions are (x, y, z, w), as in :mod:`ego_msgs_py.transforms` and ROS.
- ``euler_matrix(angles, "ZXY")`` is ``Rz(a0) @ Rx(a1) @ Ry(a2)``: the product in the order the axes
  are listed (intrinsic rotations in that order; the last one listed acts first on a vector).
  BVH channel lines use exactly this; Acclaim files list the axes in the order they act, so their
  reader reverses the list.
- A :class:`Motion` keeps the file's own length unit and axes; the loader scales and turns it into
  the world convention (z up, metres) after forward kinematics.

Everything is vectorised over frames; forward kinematics loops over joints only.
"""

from dataclasses import dataclass, replace

import numpy as np

from ego_msgs_py.transforms import axis_rotation, quaternion_to_matrix, slerp

from .clip import MocapError

TYPICAL_HEAD_TO_ANKLE_M = 1.5   # measured chains: CMU subjects 01, 02 1.51 m; cgspeed 1.57; CC 1.71
# Metres per file unit that unit detection chooses from; "acclaim" is CMU's ASF length unit
# (1/0.45 inch), which BVH conversions keeping the ASF lengths carry.
UNITS_M = {"m": 1.0, "cm": 0.01, "inch": 0.0254, "mm": 0.001, "acclaim": 0.0254 / 0.45}


def euler_matrix(angles, axes):
    """Angles (..., n) in radians about ``axes`` (n letters of xyz) -> R_axes[0] @ ... @ R_axes[n-1]."""
    angles = np.asarray(angles, dtype=np.float64)
    rotation = np.broadcast_to(np.eye(3), angles.shape[:-1] + (3, 3))
    for i, axis in enumerate(axes):
        rotation = rotation @ axis_rotation(axis, angles[..., i])
    return rotation


def resample_times(frames, source_fps, fps):
    """Times k / fps for k = 0, 1, ... while inside the source clip [0, (frames - 1) / source_fps]."""
    last_time = (frames - 1) / source_fps
    # the small tolerance keeps the last frame when last_time is a multiple of 1/fps up to rounding
    return np.arange(int(np.floor(last_time * fps + 1e-9)) + 1) / fps


def _bracket(frames, source_fps, times):
    position = np.clip(np.asarray(times) * source_fps, 0, frames - 1)
    before = np.minimum(np.floor(position).astype(int), frames - 1)
    after = np.minimum(before + 1, frames - 1)
    return before, after, position - before


@dataclass
class Motion:
    """A skeleton and its animation as read from a file, in the file's own units and axes.

    Joints are in an order where every parent comes before its children (``parents[j] < j``,
    root -1). A joint's position is its parent's position plus the parent's global rotation
    applied to the joint's local translation (its OFFSET, or its position channels where the file
    animates them).
    """

    joint_names: list            # (J,) names; a leaf added for an end point is "<joint>_end"
    parents: np.ndarray          # (J,) parent index, -1 for the root
    offsets: np.ndarray          # (J, 3) rest translation in the parent's frame, file units
    rotations: np.ndarray        # (T, J, 4) local rotations, quaternions (x, y, z, w)
    translations: np.ndarray     # (T, J, 3) local translations per frame, file units
    fps: float                   # source frame rate
    unit_m: float | None = None  # metres per file unit when the format says (None: detect)
    up_axis: str | None = None   # "y" or "z" when the format says (None: detect)
    position_channels: np.ndarray | None = None  # (J, 3) bool: components the file animates (BVH)

    @property
    def frames(self):
        return len(self.rotations)

    def from_frame(self, start):
        """This motion from frame ``start`` on (the frames before it dropped)."""
        return replace(self, rotations=self.rotations[start:], translations=self.translations[start:])

    def resample(self, fps):
        """This motion at ``fps``: local rotations by slerp, translations linearly (see resample_times)."""
        times = resample_times(self.frames, self.fps, fps)
        before, after, weight = _bracket(self.frames, self.fps, times)
        rotations = slerp(self.rotations[before], self.rotations[after],
                          np.broadcast_to(weight[:, None], (len(times), len(self.joint_names))))
        w = weight[:, None, None]
        translations = (1 - w) * self.translations[before] + w * self.translations[after]
        return Motion(self.joint_names, self.parents, self.offsets, rotations, translations,
                      fps, self.unit_m, self.up_axis, self.position_channels)

    def rest_pose(self):
        """Global rotations (J, 3, 3) and positions (J, 3) with every rotation zero and the OFFSETs."""
        rotations = np.broadcast_to(np.eye(3), (1, len(self.joint_names), 3, 3))
        global_rotations, positions = forward_kinematics(self.parents, rotations, self.offsets[None])
        return global_rotations[0], positions[0]

    def forward_kinematics(self):
        """Global rotations (T, J, 3, 3) and positions (T, J, 3), file units and axes."""
        return forward_kinematics(self.parents, quaternion_to_matrix(self.rotations), self.translations)


def forward_kinematics(parents, local_rotations, local_translations):
    """Local rotations (T, J, 3, 3) and translations (T, J, 3) -> global rotations and positions."""
    frames, joints = local_rotations.shape[:2]
    global_rotations = np.empty((frames, joints, 3, 3))
    positions = np.empty((frames, joints, 3))
    local_translations = np.broadcast_to(local_translations, (frames, joints, 3))
    for j, parent in enumerate(parents):
        if parent < 0:
            global_rotations[:, j] = local_rotations[:, j]
            positions[:, j] = local_translations[:, j]
        else:
            global_rotations[:, j] = global_rotations[:, parent] @ local_rotations[:, j]
            positions[:, j] = positions[:, parent] + np.einsum(
                "tab,tb->ta", global_rotations[:, parent], local_translations[:, j])
    return global_rotations, positions



def ancestors(parents, j):
    """Joint j's ancestors, its parent first, up to the root."""
    chain = []
    while parents[j] >= 0:
        j = parents[j]
        chain.append(j)
    return chain


def chain_length(motion, a, b):
    """Sum of OFFSET lengths on the tree path between joints a and b (file units)."""
    up_a, up_b = [a] + ancestors(motion.parents, a), [b] + ancestors(motion.parents, b)
    common = set(up_a) & set(up_b)
    path = [j for j in up_a if j not in common] + [j for j in up_b if j not in common]
    return float(np.linalg.norm(motion.offsets[path], axis=1).sum())


def unit_for_chain(chain, path):
    """Metres per file unit: the candidate making a head-ankle chain of ``chain`` file units
    closest to a person's (log scale)."""
    if chain <= 0:
        raise MocapError(f"{path}: cannot tell the unit: head and ankles coincide; set unit_m in a map file")
    return min(UNITS_M.values(), key=lambda unit: abs(np.log(chain * unit / TYPICAL_HEAD_TO_ANKLE_M)))
