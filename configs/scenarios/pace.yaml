# A Go1 pacing (left pair, then right pair, half a cycle apart, the body rocking from side
# to side) one lap of the 3 m square at 0.5 m/s: 2 s standing, ~24 s pacing incl. the
# smooth start and stop, its last steps, and ~3 s standing at the end.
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
    pattern: pace
    swing_s: 0.3
    stance_s: 0.3
    step_height_m: 0.08
