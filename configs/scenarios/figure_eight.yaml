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
