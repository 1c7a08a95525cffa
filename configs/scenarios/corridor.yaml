# The Go1 with a VLP-16 trotting 30 m straight down the middle of a 2 m wide corridor
# (configs/worlds/corridor.yaml) at 0.5 m/s, 1 m from each wall; 3 s standing at each end.
robot_file: ../robots/go1.yaml
world_file: ../worlds/corridor.yaml
sim:
  duration_s: 68.0
  standing_s: 3.0
  seed: 2
  path:
    kind: straight
    size_m: 30.0
    laps: 1.0
    speed_mps: 0.5
  lidar: {}                    # VLP-16 defaults
# The simulator's robot is its URDF and its IMU is mounted and scaled exactly as the robot YAML says:
# no calibration error to carry (sim.imu.mount_error_rpy_deg and gyro_scale_error give it one).
calibration_uncertainty: {imu_tilt_sigma_deg: 0.0, gyro_scale_sigma: 0.0}
