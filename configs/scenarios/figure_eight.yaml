# A Go1 trotting two figure eights of ~3 m overall width (two 270-degree lobes) at 0.5 m/s.
robot_file: ../robots/go1.yaml
sim:
  duration_s: 40.0
  standing_s: 2.0
  path:
    kind: figure_eight
    size_m: 3.0
    speed_mps: 0.5
    laps: 2.0
# The simulator's robot is its URDF and its IMU is mounted and scaled exactly as the robot YAML says:
# no calibration error to carry (sim.imu.mount_error_rpy_deg and gyro_scale_error give it one).
calibration_uncertainty: {imu_tilt_sigma_deg: 0.0, gyro_scale_sigma: 0.0}
