# Parameters of `ros2 run ego_global_optimizer node` (pass with --ros-args --params-file).
ego_global_optimizer:
  ros__parameters:
    local_prior: shipped      # "shipped" or a prior checkpoint file
    global_prior: shipped
    calibration: ""           # OCamCalib JSON of the fisheye camera (required)
    segment_length: 10        # frames per optimised segment
    segment_overlap: 2        # frames shared by consecutive segments
    pose_source: odometry     # odometry (nav_msgs/Odometry) or pose (geometry_msgs/PoseStamped)
    odometry_topic: /ego/camera/odom
    pose_topic: /ego/camera/pose
    pose_tolerance_s: 0.05    # how far from a camera pose sample a frame may be interpolated
    scale_mode: metric        # metric (odometry in metres) or estimate (unknown monocular scale)
    world_frame: world
    qos_depth: 50
