# A Go1 trotting 10 m straight ahead at 0.5 m/s.
robot_file: ../robots/go1.yaml
sim:
  duration_s: 28.0
  standing_s: 2.0
  path:
    kind: straight
    size_m: 10.0            # length of the straight
    speed_mps: 0.5
    laps: 1.0
