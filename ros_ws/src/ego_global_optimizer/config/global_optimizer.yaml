# Parameters of `ros2 run ego_global_optimizer node` (pass with --ros-args --params-file).
# The defaults are the offline benchmark's (`egomocap eval`), so live and offline runs agree.
ego_global_optimizer:
  ros__parameters:
    local_prior: shipped      # "shipped" or a prior file of `egomocap train-prior`
    global_prior: shipped
    calibration: ""           # not needed: /ego/heatmaps is over the heatmap camera (a given file is only checked)
    segment_length: 10        # frames per optimised segment (the motion priors' window)
    segment_overlap: 2        # frames shared by consecutive segments
    iterations: 1             # descent steps per stage and segment
    line_search: secant       # secant (a step that does not branch on float noise) or strong_wolfe (LBFGS, the release's)
    output_sigma_frames: 1.0  # Gaussian over the segments' stitched result, within the overlap (0: off)
    latency_mode: sliding     # sliding (each frame at once, refined later) or segment (when its segment is done)
    sliding_iterations: 1     # LBFGS iterations per stage and window in the sliding mode (warm-started)
    sliding_pad_frames: 1     # copies of the newest frame ending each sliding window (it is given out one in)
    sliding_measurement_gain: 0.35            # the newest pose moved this far toward the estimates...
    sliding_measurement_lowpass_frames: 0.7958  # ...low-passed over this many frames (5 Hz at 25 fps)
    scale_mode: metric        # metric (odometry in metres) or body (estimate a monocular SLAM's scale)
    pose_source: odometry     # odometry (nav_msgs/Odometry) or pose (geometry_msgs/PoseStamped)
    odometry_topic: /ego/camera/odom
    pose_topic: /ego/camera/pose
    pose_tolerance_s: 0.05    # how far from a camera pose sample a frame may be interpolated
    pose_wait_s: 0.2          # how long a frame waits for odometry at its stamp before going on without
    idle_flush_s: 1.0         # no frame for this long: the stream ended, its last frames are given out
    odometry_keep_s: 10.0     # odometry kept behind the newest sample: the most the frames may lag it
    world_frame: world
    threads: 1                # torch threads of the optimisation
    qos_depth: 50
    diagnostics_period_s: 1.0
    rigid_skeleton: true      # after the freeze, publish poses fitted to the wearer's rigid skeleton
    skeleton_freeze_after_s: 5.0  # the skeleton is measured over each stream's first seconds
    wearer_height_m: 0.0      # > 0: the wearer's height (m), the limb lengths scaled from it
    skeleton_min_confidence: 0.5  # heatmap peak a joint needs to count in the measurement
    local_weights:            # the local stage's energy terms (tuned on val by `egomocap tune`)
      reprojection: 0.16
      pose: 1.0
      smooth: 8.0
      bone: 8.0
      continuity: 0.0625
    global_weights:           # the global stage's
      pose: 1.0
      smooth: 16.0
      bone: 4.0
      continuity: 0.015625
