# lidar_room.yaml with the forward camera and AprilTags on the lab's walls (configs/worlds/lab.yaml,
# inner faces at x = +-5.9 m, y = +-3.9 m): the LiDAR and the tags fused together, and each alone
# (the variants below). Along each side of the square the camera faces one wall, a tag 0.6 m to
# the right of its line and one 1.5 m to the left, as in tags_room.yaml; 0.40 m tags on the far
# east and west walls (4.4-7.4 m away), 0.24 m on the nearer north and south ones. Tags 0-5 are in
# the tag map, 6 and 7 are landmarks. The simulated camera draws the tags only: walls and pillars
# hide no tag (fgquad/sim/camera.py).
robot_file: ../robots/go1.yaml
world_file: ../worlds/lab.yaml
sim:
  duration_s: 70.0
  standing_s: 3.0
  seed: 0
  path:
    kind: sequence
    speed_mps: 0.5
    origin_xy: [0.0, -0.9]     # the square spans y in [-0.9, 2.1], the figure eight [-2.15, 0.35]
    heading0_rad: 0.0
    segments:
      - {kind: square, size_m: 3.0, laps: 2.0, corner_radius_m: 0.3}
      - {kind: figure_eight, size_m: 3.0, laps: 1.0}
  lidar:                       # Velodyne VLP-16 at 10 Hz (the SimLidarConfig defaults)
    rate_hz: 10.0
    rings: 16
    elevation_min_deg: -15.0
    elevation_max_deg: 15.0
    azimuth_step_deg: 0.2
    range_noise_m: 0.03
    min_range_m: 0.3
    max_range_m: 100.0
    dropout_probability: 0.01
  camera:
    rate_hz: 30.0
    noise_grey: 2.0
    blur_px: 0.6
    format: jpeg
    jpeg_quality: 85
  tags:                        # world_T_tag: [x, y, z (m), roll, pitch, yaw (rad)]; z out of the tag face
    # east wall, facing -x: seen along y = -0.9 heading +x
    - {id: 0, size_m: 0.40, world_T_tag: [5.9, -1.5, 0.45, 1.5707963267948966, 0.0, -1.5707963267948966], mapped: true}
    - {id: 1, size_m: 0.40, world_T_tag: [5.9, 0.6, 0.60, 1.5707963267948966, 0.0, -1.5707963267948966], mapped: true}
    # north wall, facing -y: seen along x = 1.5 heading +y
    - {id: 2, size_m: 0.24, world_T_tag: [2.1, 3.9, 0.40, 1.5707963267948966, 0.0, 0.0], mapped: true}
    - {id: 6, size_m: 0.24, world_T_tag: [0.0, 3.9, 0.55, 1.5707963267948966, 0.0, 0.0], mapped: false}
    # west wall, facing +x: seen along y = 2.1 heading -x
    - {id: 3, size_m: 0.40, world_T_tag: [-5.9, 2.7, 0.45, 1.5707963267948966, 0.0, 1.5707963267948966], mapped: true}
    - {id: 4, size_m: 0.40, world_T_tag: [-5.9, 0.6, 0.60, 1.5707963267948966, 0.0, 1.5707963267948966], mapped: true}
    # south wall, facing +y: seen along x = -1.5 heading -y
    - {id: 5, size_m: 0.24, world_T_tag: [-2.1, -3.9, 0.40, 1.5707963267948966, 0.0, 3.141592653589793], mapped: true}
    - {id: 7, size_m: 0.24, world_T_tag: [0.0, -3.9, 0.55, 1.5707963267948966, 0.0, 3.141592653589793], mapped: false}
# Localisation in a prior map built from lidar_mapping.yaml (fgquad map M.mcap --out map.ply): that
# run's world frame starts at its start pose, (0, -3) heading +x, so this run's start, (0, -0.9)
# heading +x, is at (0, 2.1) in the map; base height 0.30 m above the floor (refined by the
# first scan's registration). Remove
# init_map_T_base to find the start by global registration instead.
lidar:
  init_map_T_base: [0.0, 2.1, 0.30, 0.0, 0.0, 0.0]
# The estimators' tag map: the mapped tags above (the sim world is the tag map's frame).
camera:
  family: tag36h11
  default_size_m: 0.24
  landmarks: true
  tag_map:
    - {id: 0, size_m: 0.40, world_T_tag: [5.9, -1.5, 0.45, 1.5707963267948966, 0.0, -1.5707963267948966]}
    - {id: 1, size_m: 0.40, world_T_tag: [5.9, 0.6, 0.60, 1.5707963267948966, 0.0, -1.5707963267948966]}
    - {id: 2, size_m: 0.24, world_T_tag: [2.1, 3.9, 0.40, 1.5707963267948966, 0.0, 0.0]}
    - {id: 3, size_m: 0.40, world_T_tag: [-5.9, 2.7, 0.45, 1.5707963267948966, 0.0, 1.5707963267948966]}
    - {id: 4, size_m: 0.40, world_T_tag: [-5.9, 0.6, 0.60, 1.5707963267948966, 0.0, 1.5707963267948966]}
    - {id: 5, size_m: 0.24, world_T_tag: [-2.1, -3.9, 0.40, 1.5707963267948966, 0.0, 3.141592653589793]}
# the same estimators with the LiDAR only, the tags only, and neither, side by side in one compare
variants:
  graph_lidar: {base: graph, camera: false}
  graph_tags: {base: graph, lidar: false}
  graph_proprio: {base: graph, lidar: false, camera: false}
  ekf_lidar: {base: ekf, camera: false}
  ekf_tags: {base: ekf, lidar: false}
# The simulator's robot is its URDF and its IMU is mounted and scaled exactly as the robot YAML says:
# no calibration error to carry (sim.imu.mount_error_rpy_deg and gyro_scale_error give it one).
calibration_uncertainty: {imu_tilt_sigma_deg: 0.0, gyro_scale_sigma: 0.0}
