"""The node executable's entry point: Ctrl-C is held from before the node's imports (torch and
rclpy, seconds on a busy machine) until it is built, so that an early Ctrl-C is a clean stop."""

from ego_msgs_py.lifetime import start_node


def main(args=None):
    start_node("ego_pose_estimator.node", args)
