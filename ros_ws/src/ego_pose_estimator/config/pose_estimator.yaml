# Parameters of `ros2 run ego_pose_estimator node` (pass with --ros-args --params-file).
ego_pose_estimator:
  ros__parameters:
    model: shipped            # "shipped" or a TorchScript/ONNX model file with its YAML
    calibration: ""           # the camera's calibration, any form of docs/cameras.md; empty: from /ego/fisheye/camera_info
    input_topic: /ego/fisheye/image_raw
    input_type: raw           # raw (sensor_msgs/Image) or compressed (sensor_msgs/CompressedImage)
    reliable_input: true      # false to match a best-effort camera driver
    device: cpu
    threads: 1                # torch threads; 1 because 2 spin on a busy machine (docs/usage.md)
    flip_test: false          # also run each frame mirrored and average: lower error, twice the estimator's work
    decoding: peak            # each joint's ray: its heatmap's peak, or "mean" (better per frame, no better for the optimiser)
    qos_depth: 25              # the input's reader history: a second at 25 fps, so that a stalled executor loses nothing uncounted
    backlog_frames: 8         # frames waiting for the estimator at most (0.32 s at 25 fps); beyond, the oldest are skipped
    max_frame_age_ms: 80.0    # a frame that waited longer is skipped (counted stale) when a newer one waits: load is shed, not queued; 0: no bound
    diagnostics_period_s: 1.0 # /diagnostics: frames received, estimated, skipped, unusable and queued
