"""Composed training poses: limbs from other mocap and the head turned against the torso.

Why: a head-mounted camera sees the body in its own frame, so a training pose is the whole
combination of both arms, the legs and the head's turn against the torso. Measured on the v2
estimator's data (docs/estimator.md): the nearest train pose to a val pose, in the camera
frame, is 148 mm MPJPE away (the network's val error, 141 mm, tracks that distance: r = 0.76),
while each limb alone has a train pose within 40-54 mm in the torso's frame. The val poses are
new combinations of known limbs; so are a user's. Composing poses from limbs of different
clips, with the head turned, fills that space without new mocap.

:func:`compose_chunk` keeps a base chunk's torso (hips, neck, shoulders), its feet on the floor
and its bone lengths, and replaces, each with probability ``limb_probability``, the right arm,
the left arm and the legs (both together: a stance is one thing) by a donor chunk's: each bone's
direction in the donor's torso frame (the chest for arms, the pelvis for legs) set in the base's
torso frame. The head frame turns about the neck joint by a rotation drawn per chunk and eased
to a second draw across it (yaw about the spine, pitch about the shoulder line, roll), so the
camera on it moves smoothly. Then the body is moved vertically, per frame, so that its lowest
ankle or foot is where the base's was.
"""

import numpy as np

from ego_msgs_py.skeleton import JOINT_INDEX
from ego_msgs_py.transforms import axis_angle_to_matrix

_J = JOINT_INDEX
# Limb groups: each bone (parent joint, child joint), parents first; the group's root joint stays the base's.
LIMBS = {
    "right_arm": ((_J["R_shoulder"], _J["R_elbow"]), (_J["R_elbow"], _J["R_wrist"])),
    "left_arm": ((_J["L_shoulder"], _J["L_elbow"]), (_J["L_elbow"], _J["L_wrist"])),
    "legs": ((_J["R_hip"], _J["R_knee"]), (_J["R_knee"], _J["R_ankle"]), (_J["R_ankle"], _J["R_foot"]),
             (_J["L_hip"], _J["L_knee"]), (_J["L_knee"], _J["L_ankle"]), (_J["L_ankle"], _J["L_foot"])),
}
FEET = [_J[n] for n in ("R_ankle", "R_foot", "L_ankle", "L_foot")]
# Head turn against the torso, degrees (uniform in +-): about the spine, the shoulder line, forward.
HEAD_TURN_DEG = {"yaw": 35.0, "pitch": 20.0, "roll": 10.0}


def _unit(v):
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def torso_frames(joints):
    """(chest, pelvis) frames (T, 3, 3) of joints (T, 15, 3), columns forward, left, up (the spine)."""
    hips = 0.5 * (joints[:, _J["L_hip"]] + joints[:, _J["R_hip"]])
    spine = _unit(joints[:, _J["Neck"]] - hips)

    def frame(left):
        left = _unit(left - np.sum(left * spine, -1, keepdims=True) * spine)
        return np.stack([np.cross(left, spine), left, spine], axis=-1)

    return (frame(joints[:, _J["L_shoulder"]] - joints[:, _J["R_shoulder"]]),
            frame(joints[:, _J["L_hip"]] - joints[:, _J["R_hip"]]))


def graft_limb(base, donor, limb):
    """``base`` joints (T, 15, 3) with ``limb``'s bones pointing as ``donor``'s (T, 15, 3) do in
    their torso frame, keeping the base's bone lengths and the limb's root joint."""
    out = base.copy()
    frames = 0 if "arm" in limb else 1
    base_frame, donor_frame = torso_frames(base)[frames], torso_frames(donor)[frames]
    to_base = base_frame @ np.swapaxes(donor_frame, -1, -2)  # donor world -> donor torso -> base world
    for parent, child in LIMBS[limb]:
        length = np.linalg.norm(base[:, child] - base[:, parent], axis=-1, keepdims=True)
        direction = _unit(donor[:, child] - donor[:, parent])
        out[:, child] = out[:, parent] + length * np.einsum("tij,tj->ti", to_base, direction)
    return out


def _head_turns(rng, count, axes):
    """(count, 3, 3) world rotations easing from one random head turn to another over the chunk;
    ``axes`` (count, 3, 3): the torso frames whose columns give forward, left and up."""
    draws = [np.radians([rng.uniform(-HEAD_TURN_DEG[k], HEAD_TURN_DEG[k]) for k in ("roll", "pitch", "yaw")])
             for _ in range(2)]
    ease = 0.5 - 0.5 * np.cos(np.pi * np.linspace(0.0, 1.0, count))
    angles = (1.0 - ease)[:, None] * draws[0] + ease[:, None] * draws[1]  # (T, 3): roll, pitch, yaw
    turn = np.tile(np.eye(3), (count, 1, 1))
    for column in (2, 1, 0):  # yaw about up, then pitch about left, then roll about forward
        turn = turn @ axis_angle_to_matrix(axes[:, :, column], angles[:, column])
    return turn


def compose_chunk(rng, joints, world_from_head, donors, limb_probability=0.5):
    """A composed chunk: (joints (T, 15, 3), world_from_head (T, 4, 4)) from a base chunk's world
    joints and head frames, and ``donors``: a callable that, given T and a generator, returns
    the world joints (T, 15, 3) of another chunk of mocap. Returns also the limbs replaced."""
    count = len(joints)
    out = np.array(joints, dtype=np.float64)
    replaced = [limb for limb in LIMBS if rng.random() < limb_probability]
    for limb in replaced:
        out = graft_limb(out, donors(count, rng), limb)
    head = np.array(world_from_head, dtype=np.float64)
    neck = out[:, _J["Neck"]]
    turn = _head_turns(rng, count, torso_frames(out)[0])
    head[:, :3, :3] = turn @ head[:, :3, :3]
    head[:, :3, 3] = neck + np.einsum("tij,tj->ti", turn, head[:, :3, 3] - neck)
    drop = joints[:, FEET, 2].min(axis=1) - out[:, FEET, 2].min(axis=1)
    out[..., 2] += drop[:, None]
    head[:, 2, 3] += drop
    return out, head, replaced
