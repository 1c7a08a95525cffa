# The default scenario (two laps of a 3 m square) with six foot slips of 3-8 cm.
# A slip requested while the foot is in the air happens at its next touchdown.
robot_file: ../robots/go1.yaml
sim:
  duration_s: 55.0
  standing_s: 2.0
  path:
    kind: square
    size_m: 3.0
    speed_mps: 0.5
    laps: 2.0
    corner_radius_m: 0.3
  slips:
    - {start_s: 8.0, foot: FL, distance_m: 0.05, duration_s: 0.1, direction_xy: [1.0, 0.0]}
    - {start_s: 14.5, foot: RR, distance_m: 0.03, duration_s: 0.08, direction_xy: [0.0, 1.0]}
    - {start_s: 21.0, foot: FR, distance_m: 0.08, duration_s: 0.15, direction_xy: [-1.0, 0.0]}
    - {start_s: 29.2, foot: RL, distance_m: 0.04, duration_s: 0.1, direction_xy: [1.0, 1.0]}
    - {start_s: 36.0, foot: FL, distance_m: 0.06, duration_s: 0.12, direction_xy: [0.0, -1.0]}
    - {start_s: 43.3, foot: RR, distance_m: 0.05, duration_s: 0.1, direction_xy: [-1.0, 1.0]}
# The simulator's robot is its URDF and its IMU is mounted and scaled exactly as the robot YAML says:
# no calibration error to carry (sim.imu.mount_error_rpy_deg and gyro_scale_error give it one).
calibration_uncertainty: {imu_tilt_sigma_deg: 0.0, gyro_scale_sigma: 0.0}
