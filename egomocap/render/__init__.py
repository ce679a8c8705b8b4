"""Synthetic head-mounted fisheye frames of the wearer's body, with ground-truth labels.

    from egomocap.render import FisheyeRenderer, MEAN_LOCAL_POSE, MEAN_POSE_CAMERA
    renderer = FisheyeRenderer.from_file("mo2cap2_rig_fisheye.json")
    frame = renderer.render(local_joints, camera_from_head, world_from_camera, rng=seed, size=256)
"""

from .body import (FIRST_BODY_PART, MEAN_LOCAL_POSE, PART_ID, PART_NAMES, BodyShape, build_body,
                   MEAN_POSE_CAMERA)
from .renderer import (HEATMAP_SIGMA_CELLS, FisheyeRenderer, RenderedFrame, benchmark_renderer, contact_sheet,
                       heatmap_sheet, mean_pose_pictures)
from .scene import Appearance, standing_world_from_camera

__all__ = [
    "FIRST_BODY_PART", "MEAN_LOCAL_POSE", "PART_ID", "PART_NAMES", "BodyShape", "build_body",
    "MEAN_POSE_CAMERA", "HEATMAP_SIGMA_CELLS", "FisheyeRenderer", "RenderedFrame",
    "benchmark_renderer", "contact_sheet", "heatmap_sheet", "mean_pose_pictures", "Appearance",
    "standing_world_from_camera",
]
