"""ROS 2 node of the global optimiser: declares its parameters, logs them and spins.

The optimisation it will run is the ROS-free library ``optimizer.py`` (``SequenceOptimizer``:
frames in, per-frame results out); wiring it to the topics lands with the node-graph issue, and
until then this node only shows its configuration.
"""

import sys

from rclpy.node import Node

from ego_msgs_py import topics
from ego_msgs_py.node_support import declare_parameters, log_parameters, run_node

# Mirrored in config/global_optimizer.yaml (a test keeps the two equal).
DEFAULT_PARAMETERS = {
    "local_prior": "shipped",
    "global_prior": "shipped",
    "calibration": "",
    "segment_length": 10,
    "segment_overlap": 2,
    "pose_source": "odometry",
    "odometry_topic": topics.CAMERA_ODOM,
    "pose_topic": topics.CAMERA_POSE,
    "pose_tolerance_s": 0.05,
    "scale_mode": "metric",
    "world_frame": topics.WORLD_FRAME,
    "qos_depth": topics.POSE_DEPTH,
}


class GlobalOptimizerNode(Node):
    def __init__(self):
        super().__init__("ego_global_optimizer")
        self.parameters = declare_parameters(self, DEFAULT_PARAMETERS)
        log_parameters(self, self.parameters)


def main(args=None):
    return run_node(GlobalOptimizerNode, args)


if __name__ == "__main__":
    sys.exit(main())
