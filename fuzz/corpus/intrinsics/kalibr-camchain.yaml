cam0:
  cam_overlaps: [1]
  camera_model: pinhole
  distortion_coeffs: [-0.125, 0.0625, 0.0005, -0.00025]
  distortion_model: radtan
  intrinsics: [1402.25, 1401.5, 959.5, 539.5]
  resolution: [1920, 1080]
  rostopic: /cab/image_raw
cam1:
  T_cn_cnm1:
  - [1.0, 0.0, 0.0, -0.1]
  - [0.0, 1.0, 0.0, 0.0]
  - [0.0, 0.0, 1.0, 0.0]
  - [0.0, 0.0, 0.0, 1.0]
  cam_overlaps: [0]
  camera_model: pinhole
  distortion_coeffs: [-0.1, 0.05, 0.0, 0.0]
  distortion_model: radtan
  intrinsics: [1400.0, 1400.0, 960.0, 540.0]
  resolution: [1920, 1080]
  rostopic: /bench/image_raw
