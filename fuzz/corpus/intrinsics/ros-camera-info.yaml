image_width: 1920
image_height: 1080
camera_name: cab
camera_matrix:
  rows: 3
  cols: 3
  data: [1402.25, 0, 959.5, 0, 1401.5, 539.5, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.125, 0.0625, 0.0005, -0.00025, 0]
