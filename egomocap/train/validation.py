"""The estimator's validation figures on held-out renders: 2D error and PCK in fisheye pixels,
MPJPE and PA-MPJPE of the local pose, per joint group, and how well its confidence ranks its
errors."""

import numpy as np

from ego_msgs_py.crop import MO2CAP2_CROP
from ego_msgs_py.skeleton import JOINT_NAMES
from ego_msgs_py.transforms import align

PCK_FRACTION = 0.05  # of the crop side (1024 fisheye pixels): 51.2 px


def predict(estimator, cache, indices, batch=32):
    """An estimator (:class:`~ego_pose_estimator.estimator.PoseEstimator`) on cached frames:
    local (N, 15, 3), its pixels (N, 15, 2): each joint's heatmap peak, which its ray was built on
    (the image centre for a joint not found), and the per-joint confidence (N, 15)."""
    outputs = [estimator.estimate_crops(np.ascontiguousarray(cache.images[indices[start:start + batch]]))
               for start in range(0, len(indices), batch)]
    local = np.concatenate([o.local_pose for o in outputs])
    confidence = np.concatenate([o.confidence for o in outputs])
    return local, estimator.camera.project(local.reshape(-1, 3)).reshape(local.shape[:-1] + (2,)), confidence


# Joint groups of the confidence figures (the optimiser's reprojection term weighs each heatmap
# by its confidence, so confidence must fall as the error grows).
JOINT_GROUPS = {"neck_shoulders": ("Neck", "R_shoulder", "L_shoulder"),
                "elbows_wrists": ("R_elbow", "R_wrist", "L_elbow", "L_wrist"), "hips": ("R_hip", "L_hip"),
                "knees": ("R_knee", "L_knee"), "ankles_feet": ("R_ankle", "R_foot", "L_ankle", "L_foot")}


def rank_correlation(a, b):
    """Spearman's rank correlation of two equally long 1-D arrays (None for fewer than 3 values)."""
    if len(a) < 3:
        return None
    ranks = [np.argsort(np.argsort(x, kind="stable"), kind="stable").astype(np.float64) for x in (a, b)]
    ra, rb = (r - r.mean() for r in ranks)
    scale = np.sqrt((ra * ra).sum() * (rb * rb).sum())
    return float((ra * rb).sum() / scale) if scale > 0 else None


def confidence_figures(confidence, error_px, joint_mm, inside):
    """Rank correlation of per-joint confidence with the 2D error (joints inside the image circle)
    and with the 3D error, per joint group and over all joints: negative when confidence means
    something."""
    figures = {}
    for group, names in {**JOINT_GROUPS, "all": JOINT_NAMES}.items():
        columns = [JOINT_NAMES.index(n) for n in names]
        c, e2, e3, keep = (x[:, columns].ravel() for x in (confidence, error_px, joint_mm, inside))
        figures[group] = {"error_2d": rank_correlation(c[keep], e2[keep]), "error_3d": rank_correlation(c, e3)}
    return figures


def _mean_or_none(values):
    return float(values.mean()) if values.size else None


def validation_figures(local_pred, uv_pred, labels, indices, crop=MO2CAP2_CROP, confidence=None):
    """The README's validation figures: 2D error (fisheye = 1024-crop pixels) and PCK@5 % over joints
    inside the image circle, split by visibility; 3D local MPJPE and PA-MPJPE (mm) over all joints;
    with ``confidence`` (N, 15), its rank correlation with the errors (:func:`confidence_figures`)."""
    gt_uv, gt_local = labels["joints_2d"][indices], labels["local"][indices]
    inside, visible = labels["in_circle"][indices], labels["visible"][indices]
    error_px = np.linalg.norm(uv_pred - gt_uv, axis=-1)
    threshold = PCK_FRACTION * crop.crop_size
    joint_mm = 1000.0 * np.linalg.norm(local_pred - gt_local, axis=-1)
    aligned = np.stack([align(p, g) for p, g in zip(local_pred, gt_local)])
    figures = {
        "frames": int(len(indices)),
        "error_2d_px": float(error_px[inside].mean()),
        "error_2d_px_median": float(np.median(error_px[inside])),
        "error_2d_px_visible": _mean_or_none(error_px[inside & visible]),
        "error_2d_px_hidden": _mean_or_none(error_px[inside & ~visible]),
        "pck_5_percent": float((error_px[inside] < threshold).mean()),
        "mpjpe_mm": float(joint_mm.mean()),
        "pa_mpjpe_mm": float(1000.0 * np.linalg.norm(aligned - gt_local, axis=-1).mean()),
        "mpjpe_mm_per_joint": {name: round(float(v), 1) for name, v in zip(JOINT_NAMES, joint_mm.mean(0))},
        "visible_fraction": float(visible[inside].mean()),
    }
    if confidence is not None:
        figures["confidence_rank_correlation"] = confidence_figures(confidence, error_px, joint_mm, inside)
    return figures
