"""Both nodes of the graph with their packaged parameter files (full ROS 2 installs); the pip
install's `egomocap launch` starts the same nodes with the same files.

    ros2 launch ego_global_optimizer ego_mocap.launch.py calibration:=/path/to/fisheye.json
    ros2 launch ego_global_optimizer ego_mocap.launch.py   # the camera from /ego/fisheye/camera_info
    ros2 launch ego_global_optimizer ego_mocap.launch.py calibration:=... input_type:=compressed \
        input_topic:=/ego/fisheye/image_raw/compressed
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description():
    calibration = LaunchConfiguration("calibration")
    estimator_params = os.path.join(
        get_package_share_directory("ego_pose_estimator"), "config", "pose_estimator.yaml")
    optimizer_params = os.path.join(
        get_package_share_directory("ego_global_optimizer"), "config", "global_optimizer.yaml")
    return LaunchDescription([
        DeclareLaunchArgument("calibration", default_value="",
                              description="the fisheye camera's calibration (any form the estimator reads); "
                                          "empty: from CameraInfo on /ego/fisheye/camera_info"),
        DeclareLaunchArgument("input_type", default_value="raw",
                              description="raw (sensor_msgs/Image) or compressed (sensor_msgs/CompressedImage)"),
        DeclareLaunchArgument("input_topic", default_value="/ego/fisheye/image_raw",
                              description="the fisheye images"),
        Node(package="ego_pose_estimator", executable="node", name="ego_pose_estimator",
             parameters=[estimator_params, {"calibration": calibration,
                                            "input_type": LaunchConfiguration("input_type"),
                                            "input_topic": LaunchConfiguration("input_topic")}],
             output="screen"),
        Node(package="ego_global_optimizer", executable="node", name="ego_global_optimizer",
             parameters=[optimizer_params], output="screen"),  # it works in the heatmap camera
    ])
