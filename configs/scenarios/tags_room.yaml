# The Go1 trotting two laps of the default 3 m square (x in [-1.5, 1.5], y in [0, 3], turning
# left) in a room with eight AprilTags (tag36h11, 0.24 m) on its four walls, 2 m beyond each
# side of the square (x = +-3.5, y = -2, y = 5), near the camera's height; the forward camera
# (robot.camera: 640 x 480, 30 Hz) faces one wall along each side, a tag 0.6 m to the right
# of its line and one 1.5 m to the left (none straight ahead, where a small tag's rotation is
# ambiguous). Tags 0-5 are in the map (mapped: true), 6 and 7 are not. No LiDAR.
robot_file: ../robots/go1.yaml
sim:
  duration_s: 55.0
  standing_s: 2.0
  seed: 0
  path:
    kind: square
    size_m: 3.0
    speed_mps: 0.5
    laps: 2.0
    corner_radius_m: 0.3
  camera:
    rate_hz: 30.0
    noise_grey: 2.0         # [grey levels]
    blur_px: 0.6            # [px]
    exposure: 1.0           # scales the scene's brightness
    gain: 1.0               # amplifies signal and noise
    format: jpeg
    jpeg_quality: 85
  tags:                     # world_T_tag: [x, y, z (m), roll, pitch, yaw (rad)]; z out of the tag face
    # east wall (x = 3.5), facing -x: seen along y = 0 heading +x
    - {id: 0, size_m: 0.24, world_T_tag: [3.5, -0.6, 0.40, 1.5707963267948966, 0.0, -1.5707963267948966], mapped: true}
    - {id: 1, size_m: 0.24, world_T_tag: [3.5, 1.5, 0.55, 1.5707963267948966, 0.0, -1.5707963267948966], mapped: true}
    # north wall (y = 5), facing -y: seen along x = 1.5 heading +y
    - {id: 2, size_m: 0.24, world_T_tag: [2.1, 5.0, 0.40, 1.5707963267948966, 0.0, 0.0], mapped: true}
    - {id: 6, size_m: 0.24, world_T_tag: [0.0, 5.0, 0.55, 1.5707963267948966, 0.0, 0.0], mapped: false}
    # west wall (x = -3.5), facing +x: seen along y = 3 heading -x
    - {id: 3, size_m: 0.24, world_T_tag: [-3.5, 3.6, 0.40, 1.5707963267948966, 0.0, 1.5707963267948966], mapped: true}
    - {id: 4, size_m: 0.24, world_T_tag: [-3.5, 1.5, 0.55, 1.5707963267948966, 0.0, 1.5707963267948966], mapped: true}
    # south wall (y = -2), facing +y: seen along x = -1.5 heading -y
    - {id: 5, size_m: 0.24, world_T_tag: [-2.1, -2.0, 0.40, 1.5707963267948966, 0.0, 3.141592653589793], mapped: true}
    - {id: 7, size_m: 0.24, world_T_tag: [0.0, -2.0, 0.55, 1.5707963267948966, 0.0, 3.141592653589793], mapped: false}
# The estimators' tag map: the mapped tags above (the sim world is the map frame), surveyed exactly.
camera:
  family: tag36h11
  default_size_m: 0.24    # the unmapped tags are printed at the same size
  landmarks: true         # tags 6 and 7 as landmarks of graph and batch
  tag_map:
    - {id: 0, size_m: 0.24, world_T_tag: [3.5, -0.6, 0.40, 1.5707963267948966, 0.0, -1.5707963267948966]}
    - {id: 1, size_m: 0.24, world_T_tag: [3.5, 1.5, 0.55, 1.5707963267948966, 0.0, -1.5707963267948966]}
    - {id: 2, size_m: 0.24, world_T_tag: [2.1, 5.0, 0.40, 1.5707963267948966, 0.0, 0.0]}
    - {id: 3, size_m: 0.24, world_T_tag: [-3.5, 3.6, 0.40, 1.5707963267948966, 0.0, 1.5707963267948966]}
    - {id: 4, size_m: 0.24, world_T_tag: [-3.5, 1.5, 0.55, 1.5707963267948966, 0.0, 1.5707963267948966]}
    - {id: 5, size_m: 0.24, world_T_tag: [-2.1, -2.0, 0.40, 1.5707963267948966, 0.0, 3.141592653589793]}
variants:
  ekf_notags: {base: ekf, camera: false}
  graph_notags: {base: graph, camera: false}
  batch_notags: {base: batch, camera: false}
# The simulator's robot is its URDF and its IMU is mounted and scaled exactly as the robot YAML says:
# no calibration error to carry (sim.imu.mount_error_rpy_deg and gyro_scale_error give it one).
calibration_uncertainty: {imu_tilt_sigma_deg: 0.0, gyro_scale_sigma: 0.0}
