"""ROS 2 node of the pose estimator: declares its parameters, logs them and spins.

The estimator it will run is :mod:`ego_pose_estimator.estimator` (``load_estimator(model,
camera)``, then ``estimate(images)``); the image subscription and the publishers arrive with the
node graph (issue 7). Until then this node only shows its configuration.
"""

import sys

from rclpy.node import Node

from ego_msgs_py import topics
from ego_msgs_py.node_support import declare_parameters, log_parameters, run_node

# Mirrored in config/pose_estimator.yaml (a test keeps the two equal).
DEFAULT_PARAMETERS = {
    "model": "shipped",
    "calibration": "",
    "input_topic": topics.IMAGE_RAW,
    "input_type": "raw",
    "reliable_input": True,
    "device": "cpu",
    "threads": 2,
    "qos_depth": topics.IMAGE_DEPTH,
}


class PoseEstimatorNode(Node):
    def __init__(self):
        super().__init__("ego_pose_estimator")
        self.parameters = declare_parameters(self, DEFAULT_PARAMETERS)
        log_parameters(self, self.parameters)


def main(args=None):
    return run_node(PoseEstimatorNode, args)


if __name__ == "__main__":
    sys.exit(main())
