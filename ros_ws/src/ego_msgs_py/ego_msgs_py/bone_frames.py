"""Per-joint orientation frames of the 15-joint skeleton, from joint positions alone.

A frame is a rotation matrix whose columns are the joint's x, y and z axes in the world (ROS: z up,
metres); quaternions are (x, y, z, w) as geometry_msgs uses. Conventions:

- the body frame: up = hip centre -> Neck; left = (L_shoulder - R_shoulder) + (L_hip - R_hip)
  made orthogonal to up; forward = left x up. It is well defined whenever the wearer's shoulders
  and hips are not both lined up with the spine, i.e. always for a body.
- Neck: x = up (along the spine), y = forward, z = left.
- each limb joint's x axis points along its bone to its child (shoulder -> elbow, elbow -> wrist,
  hip -> knee, knee -> ankle, ankle -> foot); its z axis is the limb's hinge axis made orthogonal
  to x, so y = z x x lies in the plane of the upper and lower limb. Wrists and feet take their
  parent bone's frame; the ankle's z is the knee's hinge made orthogonal to the foot.
- the hinge of an arm or a leg is ``upper x lower + FALLBACK_WEIGHT * h0``: the bend normal, whose
  length is the sine of the bend, plus a body-fixed fallback h0 that takes over smoothly as the limb
  straightens, so a limb passing through straight turns its frame by no more than the bend
  normal's direction does. h0 is the hinge of natural flexion in a rest pose (arms out sideways,
  forearm flexing forward: up for the right arm, down for the left; legs down, shank flexing back:
  left), carried along by the shortest rotation from the rest direction of the upper bone (arm:
  out sideways; leg: down) to its current direction. Both terms point the same way for a natural
  bend, so the sum never cancels there; it vanishes only for a limb bent the wrong way by
  asin(FALLBACK_WEIGHT) = 17 degrees in the fallback's plane (a hyperextension no knee or elbow
  reaches), and the carried fallback is undefined only for an upper bone pointing opposite its rest
  direction (a right upper arm pointing straight left through the chest, a thigh pointing straight up).

Every rule is a continuous function of the positions away from those configurations, so no sign
flips between frames; quaternions are made continuous in time (q and -q are the same rotation) by
:func:`continuous_quaternions`, also across the batches of a stream.
Frames of non-finite poses are NaN.
"""

import numpy as np

from ego_msgs_py.skeleton import JOINT_INDEX, NUM_JOINTS
from ego_msgs_py.transforms import matrix_to_quaternion

FALLBACK_WEIGHT = 0.3

# (upper joint, middle joint, end joint, rest direction of the upper bone, rest hinge), the rest
# vectors as (up, forward, left) weights of the body frame.
LIMBS = (
    ("R_shoulder", "R_elbow", "R_wrist", (0.0, 0.0, -1.0), (1.0, 0.0, 0.0)),
    ("L_shoulder", "L_elbow", "L_wrist", (0.0, 0.0, 1.0), (-1.0, 0.0, 0.0)),
    ("R_hip", "R_knee", "R_ankle", (-1.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
    ("L_hip", "L_knee", "L_ankle", (-1.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
)


def _unit(v):
    with np.errstate(invalid="ignore", divide="ignore"):
        return v / np.sqrt(np.sum(v * v, axis=-1, keepdims=True))


def _dot(a, b):
    return np.sum(a * b, axis=-1, keepdims=True)


def _cross(a, b):
    """np.cross over the last axis, without its axis bookkeeping (which dominates on a few poses)."""
    a, b = np.broadcast_arrays(a, b)
    out = np.empty(a.shape)
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def aligned_frames(x, z_hint):
    """Frames (..., 3, 3) whose x axis points along ``x`` (..., 3) and whose z axis is ``z_hint``
    (..., 3) made orthogonal to x; y = z x x. NaN where z_hint is parallel to x."""
    x = _unit(np.asarray(x, dtype=np.float64))
    z_hint = np.asarray(z_hint, dtype=np.float64)
    z = _unit(z_hint - _dot(z_hint, x) * x)
    return np.stack([x, _cross(z, x), z], axis=-1)


def body_frames(joints):
    """Body frames (..., 3, 3), columns up, forward, left (see the module docstring)."""
    j = np.asarray(joints, dtype=np.float64)
    i = JOINT_INDEX
    hip_centre = (j[..., i["R_hip"], :] + j[..., i["L_hip"], :]) / 2.0
    up = j[..., i["Neck"], :] - hip_centre
    left = (j[..., i["L_shoulder"], :] - j[..., i["R_shoulder"], :]) + (j[..., i["L_hip"], :] - j[..., i["R_hip"], :])
    return aligned_frames(up, left)  # x up, y = left x up = forward, z left


def _carried(rest, current, vector):
    """``vector`` turned by the shortest rotation taking unit ``rest`` to unit ``current``."""
    axis = _cross(rest, current)
    cosine = _dot(rest, current)
    with np.errstate(invalid="ignore", divide="ignore"):
        return cosine * vector + _cross(axis, vector) + axis * _dot(axis, vector) / (1.0 + cosine)


def bone_frames(joints):
    """Joint positions (..., 15, 3) -> joint frames (..., 15, 3, 3) (see the module docstring)."""
    j = np.asarray(joints, dtype=np.float64)
    if j.shape[-2:] != (NUM_JOINTS, 3):
        raise ValueError(f"joints must have shape (..., {NUM_JOINTS}, 3), got {j.shape}")
    body = body_frames(j)
    frames = np.full(j.shape + (3,), np.nan)
    frames[..., 0, :, :] = body
    i = JOINT_INDEX
    for upper, middle, end, rest_direction, rest_hinge in LIMBS:
        a = _unit(j[..., i[middle], :] - j[..., i[upper], :])
        b = _unit(j[..., i[end], :] - j[..., i[middle], :])
        fallback = _carried(body @ np.array(rest_direction), a, body @ np.array(rest_hinge))
        hinge = _cross(a, b) + FALLBACK_WEIGHT * fallback
        frames[..., i[upper], :, :] = aligned_frames(a, hinge)
        frames[..., i[middle], :, :] = aligned_frames(b, hinge)
        frames[..., i[end], :, :] = frames[..., i[middle], :, :]
    for side in ("R_", "L_"):
        knee_hinge = frames[..., i[side + "knee"], :, 2]
        foot = j[..., i[side + "foot"], :] - j[..., i[side + "ankle"], :]
        frames[..., i[side + "ankle"], :, :] = aligned_frames(foot, knee_hinge)
        frames[..., i[side + "foot"], :, :] = frames[..., i[side + "ankle"], :, :]
    return frames


def continuous_quaternions(rotations, previous=None):
    """Rotation matrices (T, ..., 3, 3) -> quaternions (T, ..., 4) (x, y, z, w), each one's sign
    chosen so that it is within 90 degrees (4D) of the last finite one before it in time: for a
    stream, ``previous`` (..., 4) holds the last ones before the first (NaN where none)."""
    rotations = np.asarray(rotations, dtype=np.float64)
    finite = np.isfinite(rotations).all(axis=(-2, -1))
    q = np.full(rotations.shape[:-2] + (4,), np.nan)
    q[finite] = matrix_to_quaternion(rotations[finite])
    last = np.full(q.shape[1:], np.nan) if previous is None else np.asarray(previous, dtype=np.float64)
    for t in range(len(q)):
        q[t][np.sum(q[t] * last, axis=-1) < 0] *= -1.0  # NaN compares False: no flip
        last = np.where(np.isfinite(q[t]), q[t], last)
    return q


def bone_quaternions(joints):
    """Joint positions (T, 15, 3) -> joint frames as quaternions (T, 15, 4), continuous in time."""
    return continuous_quaternions(bone_frames(joints))
