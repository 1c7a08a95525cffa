# A Go1 bounding (front pair, then rear pair, half a cycle apart, the body pitching) one
# lap of the 3 m square at 0.5 m/s: 2 s standing, ~24 s bounding incl. the smooth start
# and stop, its last steps, and ~3 s standing at the end.
robot_file: ../robots/go1.yaml
sim:
  duration_s: 30.0
  standing_s: 2.0
  path:
    kind: square
    size_m: 3.0
    speed_mps: 0.5
    laps: 1.0
    corner_radius_m: 0.3
  gait:
    pattern: bound
    swing_s: 0.3
    stance_s: 0.3
    step_height_m: 0.08
# The simulator's robot is its URDF and its IMU is mounted and scaled exactly as the robot YAML says:
# no calibration error to carry (sim.imu.mount_error_rpy_deg and gyro_scale_error give it one).
calibration_uncertainty: {imu_tilt_sigma_deg: 0.0, gyro_scale_sigma: 0.0}
