image_width: 1280
image_height: 1024
camera_name: mo2cap2_lens_shrunk_1_3x
camera_matrix:
  rows: 3
  cols: 3
  data: [225.05283130391157, 0.0, 659.7087109684564, 0.0, 225.05283130391157, 530.0556618148025,
    0.0, 0.0, 1.0]
distortion_model: equidistant
distortion_coefficients:
  rows: 1
  cols: 4
  data: [0.00989356507216994, -0.0024986667003413033, 0.002988511358424448, -0.00034173541566992233]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [225.05283130391157, 0.0, 659.7087109684564, 0.0, 0.0, 225.05283130391157,
    530.0556618148025, 0.0, 0.0, 0.0, 1.0, 0.0]
