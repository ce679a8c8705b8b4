"""Alignment and error measures shared by the dataset report and the benchmark."""

import numpy as np

from ego_msgs_py.skeleton import BONES, JOINT_INDEX, NUM_JOINTS, STANDARD_BONE_LENGTHS
from ego_msgs_py.transforms import align

FOOT_JOINTS = (JOINT_INDEX["R_foot"], JOINT_INDEX["L_foot"])
CONTACT_HEIGHT_M = 0.10   # a toe joint this close to the floor (z = 0; the joint sits ~3 cm above the sole) ...
CONTACT_SPEED_M_S = 0.25  # ... when it also moves slower than this in the ground truth
GLOBAL_WINDOW = 100       # frames per similarity alignment of Global MPJPE (4 s at 25 fps)


def _check(pred, gt):
    pred, gt = np.asarray(pred, dtype=np.float64), np.asarray(gt, dtype=np.float64)
    if pred.shape != gt.shape or pred.ndim != 3 or pred.shape[1:] != (NUM_JOINTS, 3):
        raise ValueError(f"predictions {pred.shape} and ground truth {gt.shape} must both be (T, {NUM_JOINTS}, 3)")
    return pred, gt


def globally_aligned(pred, gt, window=GLOBAL_WINDOW):
    """Predictions moved by one similarity per ``window`` frames, fitted on all their joints."""
    pred, gt = _check(pred, gt)
    out = np.empty_like(pred)
    for start in range(0, len(pred), window):
        out[start:start + window] = align(pred[start:start + window], gt[start:start + window])
    return out


def global_mpjpe(pred, gt, window=GLOBAL_WINDOW):
    pred, gt = _check(pred, gt)
    return 1000.0 * float(np.linalg.norm(globally_aligned(pred, gt, window) - gt, axis=-1).mean())


def pa_mpjpe(pred, gt):
    """Mean joint error after a per-frame similarity (Procrustes with scale) alignment."""
    pred, gt = _check(pred, gt)
    aligned = np.stack([align(p, g) for p, g in zip(pred, gt)])
    return 1000.0 * float(np.linalg.norm(aligned - gt, axis=-1).mean())


def with_standard_bones(joints):
    """Skeletons rebuilt with the standard bone lengths: bone directions kept, Neck fixed, joints
    placed in index order (every parent precedes its child)."""
    joints = np.asarray(joints, dtype=np.float64)
    rebuilt = joints.copy()
    for child, parent in BONES:
        direction = joints[..., child, :] - joints[..., parent, :]
        length = np.linalg.norm(direction, axis=-1, keepdims=True)
        unit = np.divide(direction, length, out=np.zeros_like(direction), where=length > 0)
        rebuilt[..., child, :] = rebuilt[..., parent, :] + STANDARD_BONE_LENGTHS[child] * unit
    return rebuilt


def ba_mpjpe(pred, gt):
    """PA-MPJPE of prediction and ground truth both rebuilt with the standard bone lengths."""
    pred, gt = _check(pred, gt)
    return pa_mpjpe(with_standard_bones(pred), with_standard_bones(gt))


def acceleration_error(pred, gt, fps, window=GLOBAL_WINDOW, aligned=True):
    """Mean norm of the acceleration difference (mm/s^2), on the Global-MPJPE-aligned prediction
    (``aligned=False``: on the prediction as it is)."""
    pred, gt = _check(pred, gt)
    if len(pred) < 3:
        raise ValueError("acceleration error needs at least 3 frames")
    if aligned:
        pred = globally_aligned(pred, gt, window)
    accel = lambda x: (x[2:] - 2.0 * x[1:-1] + x[:-2]) * fps * fps  # noqa: E731
    return 1000.0 * float(np.linalg.norm(accel(pred) - accel(gt), axis=-1).mean())


def foot_contacts(gt, fps):
    """(T - 1, 2) bool: the toe is on the floor in the ground truth over frames t -> t + 1."""
    _, gt = _check(gt, gt)
    feet = gt[:, FOOT_JOINTS]
    speed = np.linalg.norm(np.diff(feet, axis=0), axis=-1) * fps
    low = np.maximum(feet[1:, :, 2], feet[:-1, :, 2]) < CONTACT_HEIGHT_M
    return low & (speed < CONTACT_SPEED_M_S)


def foot_skate(pred, gt, fps, window=GLOBAL_WINDOW):
    """Mean horizontal toe displacement per frame (mm) of the Global-MPJPE-aligned prediction while
    the ground-truth toe is in floor contact (world z up, floor z = 0); 0 if no contact. Absolute,
    not relative to the ground truth, whose toes roll a little during contact too (2.3 mm per frame
    for the CMU 02_01 walk), so methods compare against each other and against the ground truth."""
    pred, gt = _check(pred, gt)
    contact = foot_contacts(gt, fps)
    if not contact.any():
        return 0.0
    feet = globally_aligned(pred, gt, window)[:, FOOT_JOINTS, :2]
    step = np.linalg.norm(np.diff(feet, axis=0), axis=-1)
    return 1000.0 * float(step[contact].mean())


def error_persistence(pred, gt, segment):
    """(summed squared error, the part of it in each ``segment``-frame block's mean error) of pred
    against gt (T, 15, 3), in m², over the whole blocks (the rest of the frames left out). The
    block mean is the error that persists over an optimiser segment: a temporal prior or a
    smoothing within the segment cannot tell it from the pose, only the rest from it."""
    pred, gt = _check(pred, gt)
    blocks = len(pred) // segment
    error = (pred - gt)[:blocks * segment].reshape(blocks, segment, NUM_JOINTS, 3)
    return float((error ** 2).sum()), float(segment * (error.mean(1) ** 2).sum())


def pose_metrics(pred, gt, fps):
    """The benchmark's five figures (REPORT.json keys) for one method on one clip."""
    return {
        "global_mpjpe_mm": global_mpjpe(pred, gt),
        "pa_mpjpe_mm": pa_mpjpe(pred, gt),
        "ba_mpjpe_mm": ba_mpjpe(pred, gt),
        "accel_error_mm_s2": acceleration_error(pred, gt, fps),
        "foot_skate_mm": foot_skate(pred, gt, fps),
    }
