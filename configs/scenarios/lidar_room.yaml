# The Go1 with a VLP-16 on its back trotting in a lab (configs/worlds/lab.yaml): two laps of
# a 3 m square at 0.5 m/s (as default.yaml), then one figure eight of ~2.5 m, one path
# placed in the middle of the room. It stands 3 s before and ~3 s after.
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
# Localisation in a prior map built from lidar_mapping.yaml (fgquad map M.mcap --out map.ply): that
# run's world frame starts at its start pose, (0, -3) heading +x, so this run's start, (0, -0.9)
# heading +x, is at (0, 2.1) in the map; base height 0.30 m above the floor (refined by the
# first scan's registration). Remove
# init_map_T_base to find the start by global registration instead.
lidar:
  init_map_T_base: [0.0, 2.1, 0.30, 0.0, 0.0, 0.0]
# the same estimators without the LiDAR, side by side in one compare
variants:
  ekf_proprio: {base: ekf, lidar: false}
  graph_proprio: {base: graph, lidar: false}
# The simulator's robot is its URDF and its IMU is mounted and scaled exactly as the robot YAML says:
# no calibration error to carry (sim.imu.mount_error_rpy_deg and gyro_scale_error give it one).
calibration_uncertainty: {imu_tilt_sigma_deg: 0.0, gyro_scale_sigma: 0.0}
