# The real Go1 log in ../shared/data/go1_square/ (Cerberus 2.0 indoor, one 3 m square lap).
robot_file: robots/go1.yaml
robot:
  # Raw Go1 foot-sensor counts (0..~1100). In swing every foot reads ~0; standing, FR
  # reads ~90 and the others ~230-320. Per-foot thresholds sit between swing and FR's
  # lowest loaded readings.
  feet:
    - {name: FL, frame: FL_foot, force: {threshold_on: 80.0, threshold_off: 40.0}}
    - {name: FR, frame: FR_foot, force: {threshold_on: 45.0, threshold_off: 20.0}}
    - {name: RL, frame: RL_foot, force: {threshold_on: 80.0, threshold_off: 40.0}}
    - {name: RR, frame: RR_foot, force: {threshold_on: 80.0, threshold_off: 40.0}}
topics:
  imu: /imu
  joint_states: /joint_states
  foot_force: /feet/{foot}/force
  ground_truth_pose: /ground_truth/pose
init:
  static_window_s: 1.0    # the robot stands still from ~0.5 s to ~2 s
estimators:
  gtsam_inekf:
    contact_rate_hz: 10.0   # plus an update on every contact change
    # The accelerometer's white noise at rest is ~0.01 m/s^2/sqrt(Hz), but trotting
    # (impacts, vibration, a fixed bias: |f| reads 9.73 at rest) makes the IMU worth much
    # less between 10 Hz contact updates. With 0.01 the vertical velocity runs off between
    # updates (end 0.35 m, ATE 0.45 m); 0.1-1.0 give end ~0.14 m, ATE ~0.22 m.
    accel_noise: 0.1
