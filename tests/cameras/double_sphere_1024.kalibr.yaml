cam0:
  camera_model: ds
  intrinsics: [-0.18, 0.59, 250.0, 250.0, 511.5, 511.5]
  distortion_model: none
  distortion_coeffs: []
  resolution: [1024, 1024]
