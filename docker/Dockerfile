# The egomocap node graph on the official ROS 2 Jazzy image (README: "Docker").
#
#   docker build -f docker/Dockerfile -t egomocap:jazzy .            # from the repository root
#   docker build -f docker/Dockerfile -t egomocap:jazzy-cuda \
#       --build-arg TORCH_INDEX_URL=https://download.pytorch.org/whl/cu128 .
#
# ROS 2 itself (rclpy, common_interfaces, launch, ros2cli, rosbag2) comes from the image's apt
# packages; the project's other Python dependencies from pyproject.toml, pinned by the same
# constraints.txt as the Makefile's install (docker/python_requirements.py; the few pins the
# image must take instead are in docker/constraints-overrides.txt, with the reason), into a venv
# that also sees the system packages. The workspace is built with colcon from that venv, so the
# node executables run with its Python.
ARG ROS_IMAGE=ros:jazzy

FROM ${ROS_IMAGE} AS build
# CPU torch by default; a CUDA build of the same version from another index (its wheels bring
# the CUDA runtime; the host needs the NVIDIA driver and `--gpus all`).
ARG TORCH_INDEX_URL=https://download.pytorch.org/whl/cpu
SHELL ["/bin/bash", "-o", "pipefail", "-c"]
# The ROS apt repository keeps only the newest build of each package, so exact apt pins would
# break every rebuild after a sync; the ROS version is fixed by the image tag instead.
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends \
        python3-venv python3-numpy ros-jazzy-rclpy ros-jazzy-common-interfaces \
    && rm -rf /var/lib/apt/lists/*
WORKDIR /opt/egomocap
COPY pyproject.toml constraints.txt docker/constraints-overrides.txt docker/python_requirements.py pins/
RUN python3 pins/python_requirements.py pins/pyproject.toml pins/constraints.txt pins/constraints-overrides.txt pins \
    && python3 -m venv --system-site-packages venv \
    && venv/bin/pip install --no-cache-dir -c pins/constraints.txt \
        --index-url "${TORCH_INDEX_URL}" --extra-index-url https://pypi.org/simple -r pins/requirements.txt
COPY ros_ws/src src
RUN source /opt/ros/jazzy/setup.bash \
    && venv/bin/colcon build --base-paths src --build-base build --install-base install \
        --event-handlers console_direct+

FROM ${ROS_IMAGE}
SHELL ["/bin/bash", "-o", "pipefail", "-c"]
# hadolint ignore=DL3008
RUN apt-get update \
    && apt-get install -y --no-install-recommends \
        python3-numpy ros-jazzy-rclpy ros-jazzy-common-interfaces \
        ros-jazzy-rosbag2 ros-jazzy-rosbag2-storage-mcap ros-jazzy-foxglove-bridge \
    && rm -rf /var/lib/apt/lists/*
COPY --from=build /opt/egomocap/venv /opt/egomocap/venv
COPY --from=build /opt/egomocap/install /opt/egomocap/install
COPY docker/entrypoint.sh /opt/egomocap/entrypoint.sh
# The base image's own unprivileged user (ubuntu); nodes in other containers with `ipc: host`
# share Fast DDS's shared-memory segments only with the same user.
USER 1000:1000
WORKDIR /home/ubuntu
ENTRYPOINT ["/opt/egomocap/entrypoint.sh"]
CMD ["bash"]
