"""Both nodes of the graph with their packaged parameter files (full ROS 2 installs).

    ros2 launch ego_global_optimizer ego_mocap.launch.py calibration:=/path/to/fisheye.json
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
        DeclareLaunchArgument("calibration", description="OCamCalib JSON of the fisheye camera"),
        Node(package="ego_pose_estimator", executable="node", name="ego_pose_estimator",
             parameters=[estimator_params, {"calibration": calibration}], output="screen"),
        Node(package="ego_global_optimizer", executable="node", name="ego_global_optimizer",
             parameters=[optimizer_params, {"calibration": calibration}], output="screen"),
    ])
