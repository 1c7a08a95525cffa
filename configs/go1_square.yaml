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
