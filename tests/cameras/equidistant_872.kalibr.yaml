cam0:
  camera_model: pinhole
  intrinsics: [259.0, 259.0, 435.5, 435.5]
  distortion_model: equidistant
  distortion_coeffs: [0.0, 0.0, 0.0, 0.0]
  resolution: [872, 872]
