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
