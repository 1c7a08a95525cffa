# A Go1 walking (one foot at a time: left hind, left front, right hind, right front) one
# lap of the 3 m square at 0.3 m/s: 2 s standing, ~39 s walking incl. the smooth start and
# stop, its last steps, and ~4 s standing at the end, back where it started.
# A walk needs stance_s >= 3 swing_s; at 0.5 m/s this one leaves the Go1's reach (its
# knees stretch to their limit): shorten the cycle to swing 0.15 / stance 0.45 there.
robot_file: ../robots/go1.yaml
sim:
  duration_s: 46.0
  standing_s: 2.0
  path:
    kind: square
    size_m: 3.0
    speed_mps: 0.3
    laps: 1.0
    corner_radius_m: 0.3
  gait:
    pattern: walk
    swing_s: 0.25
    stance_s: 0.75
    step_height_m: 0.06
# The simulator's robot is its URDF and its IMU is mounted and scaled exactly as the robot YAML says:
# no calibration error to carry (sim.imu.mount_error_rpy_deg and gyro_scale_error give it one).
calibration_uncertainty: {imu_tilt_sigma_deg: 0.0, gyro_scale_sigma: 0.0}
