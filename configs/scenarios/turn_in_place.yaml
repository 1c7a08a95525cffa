# A Go1 trotting in place while turning two full turns counter-clockwise at 0.5 rad/s.
robot_file: ../robots/go1.yaml
sim:
  duration_s: 32.0
  standing_s: 2.0
  path:
    kind: turn_in_place
    yaw_rate_radps: 0.5
    laps: 2.0               # full turns
# The simulator's robot is its URDF and its IMU is mounted and scaled exactly as the robot YAML says:
# no calibration error to carry (sim.imu.mount_error_rpy_deg and gyro_scale_error give it one).
calibration_uncertainty: {imu_tilt_sigma_deg: 0.0, gyro_scale_sigma: 0.0}
