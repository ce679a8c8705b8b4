#!/bin/bash
# Every command of the image runs with ROS 2 Jazzy and the egomocap workspace sourced.
set -e
# shellcheck disable=SC1091
source /opt/ros/jazzy/setup.bash
# shellcheck disable=SC1091
source /opt/egomocap/install/setup.bash
exec "$@"
