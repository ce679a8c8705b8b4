"""What the pose estimator returns for a batch of T frames (ROS-free: the node turns it into
messages, the benchmark consumes it directly).

Conventions: heatmaps on the 64x64 grid of the Mo2Cap2 crop (:mod:`ego_msgs_py.crop`); local pose
in the fisheye camera frame (x right, y down, z forward), metres, 15 joints in Mo2Cap2 order.
"""

from dataclasses import dataclass

import numpy as np

from ego_msgs_py.crop import MO2CAP2_CROP
from ego_msgs_py.skeleton import NUM_JOINTS


@dataclass
class EstimatorOutput:
    heatmaps: np.ndarray    # (T, 15, 64, 64) float32; all zeros for a joint the estimator did not find
    local_pose: np.ndarray  # (T, 15, 3) float64 metres, camera frame: Mo2Cap2-style initial 3D pose
    confidence: np.ndarray  # (T, 15) float: each heatmap's peak value, 0 for an all-zero heatmap

    def __post_init__(self):
        frames, size = len(self.local_pose), MO2CAP2_CROP.heatmap_size
        for name, tail in (("heatmaps", (NUM_JOINTS, size, size)), ("local_pose", (NUM_JOINTS, 3)),
                           ("confidence", (NUM_JOINTS,))):
            shape = np.shape(getattr(self, name))
            if shape != (frames,) + tail:
                raise ValueError(f"{name} must have shape ({frames}, {', '.join(map(str, tail))}), got {shape}")
