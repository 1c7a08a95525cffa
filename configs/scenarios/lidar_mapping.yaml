# The Go1 with a VLP-16 walking one slow lap (0.3 m/s) of a 9.2 m x 6 m loop around the lab
# (configs/worlds/lab.yaml), 1 m from the walls, the pillars and furniture inside the loop:
# a log to build a reference map from. Starts and ends at (0, -3) heading +x.
robot_file: ../robots/go1.yaml
world_file: ../worlds/lab.yaml
sim:
  duration_s: 104.5
  standing_s: 3.0
  seed: 1
  path:
    kind: sequence
    speed_mps: 0.3
    origin_xy: [0.0, -3.0]
    heading0_rad: 0.0
    # a 90-degree turn at corner_radius_m 0.8 moves 1.1207 m along and across: the sides are
    # 9.2 - 2 x 1.1207 and 6.0 - 2 x 1.1207 m of straight
    segments:
      - {kind: straight, size_m: 3.4793, laps: 1.0}
      - {kind: turn, angle_rad: 1.5707963267948966, corner_radius_m: 0.8}
      - {kind: straight, size_m: 3.7586, laps: 1.0}
      - {kind: turn, angle_rad: 1.5707963267948966, corner_radius_m: 0.8}
      - {kind: straight, size_m: 6.9586, laps: 1.0}
      - {kind: turn, angle_rad: 1.5707963267948966, corner_radius_m: 0.8}
      - {kind: straight, size_m: 3.7586, laps: 1.0}
      - {kind: turn, angle_rad: 1.5707963267948966, corner_radius_m: 0.8}
      - {kind: straight, size_m: 3.4793, laps: 1.0}
  lidar: {}                    # VLP-16 defaults
# The simulator's robot is its URDF and its IMU is mounted and scaled exactly as the robot YAML says:
# no calibration error to carry (sim.imu.mount_error_rpy_deg and gyro_scale_error give it one).
calibration_uncertainty: {imu_tilt_sigma_deg: 0.0, gyro_scale_sigma: 0.0}
