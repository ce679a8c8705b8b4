# The egomocap graph on ROS 2 Jazzy (README: "Docker"), from the repository root:
#
#   EGOMOCAP_CALIBRATION=$PWD/fisheye.json docker compose -f docker/compose.yaml up estimator optimizer
#   EGOMOCAP_BAGS=$PWD/bags EGOMOCAP_BAG=demo docker compose -f docker/compose.yaml --profile replay up
#   docker compose -f docker/compose.yaml --profile view up foxglove      # Foxglove on ws://HOST:8765
#
# Across machines: run `estimator` on one host and `optimizer` on another, with the same
# ROS_DOMAIN_ID on both. DDS finds its peers by multicast on the local subnet (the default
# ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET); where multicast does not pass, also set
# ROS_STATIC_PEERS to the other host's address on each side. Host networking lets DDS use the
# hosts' interfaces, and the shared IPC namespace its shared-memory transport between
# containers on one host.

x-ros-node: &ros-node
  image: egomocap:jazzy
  build:
    context: ..
    dockerfile: docker/Dockerfile
  network_mode: host
  ipc: host
  restart: unless-stopped
  environment:
    ROS_DOMAIN_ID: ${ROS_DOMAIN_ID:-0}
    ROS_AUTOMATIC_DISCOVERY_RANGE: ${ROS_AUTOMATIC_DISCOVERY_RANGE:-SUBNET}
    ROS_STATIC_PEERS: ${ROS_STATIC_PEERS:-}
  volumes:
    - ${EGOMOCAP_CALIBRATION:-./calibration.json}:/config/calibration.json:ro

services:
  estimator:
    <<: *ros-node
    command:
      - ros2
      - run
      - ego_pose_estimator
      - node
      - --ros-args
      - --params-file
      - /opt/egomocap/install/ego_pose_estimator/share/ego_pose_estimator/config/pose_estimator.yaml
      - -p
      - calibration:=/config/calibration.json
      - -p
      - input_type:=${EGOMOCAP_INPUT_TYPE:-raw}
      - -p
      - input_topic:=${EGOMOCAP_INPUT_TOPIC:-/ego/fisheye/image_raw}

  optimizer:
    <<: *ros-node
    command:
      - ros2
      - run
      - ego_global_optimizer
      - node
      - --ros-args
      - --params-file
      - /opt/egomocap/install/ego_global_optimizer/share/ego_global_optimizer/config/global_optimizer.yaml
      - -p
      - calibration:=/config/calibration.json

  player:
    <<: *ros-node
    profiles: [replay]
    restart: "no"
    volumes:
      - ${EGOMOCAP_BAGS:-./bags}:/bags:ro
    # A bag of `egomocap bag make`: its images and odometry, at the recorded timing.
    command:
      - ros2
      - bag
      - play
      - /bags/${EGOMOCAP_BAG:-demo}
      - --topics
      - /ego/fisheye/image_raw/compressed
      - /ego/camera/odom

  foxglove:
    <<: *ros-node
    profiles: [view]
    volumes: []
    command: [ros2, launch, foxglove_bridge, foxglove_bridge_launch.xml, port:=8765]
