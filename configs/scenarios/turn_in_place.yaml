# A Go1 trotting in place while turning two full turns counter-clockwise at 0.5 rad/s.
robot_file: ../robots/go1.yaml
sim:
  duration_s: 32.0
  standing_s: 2.0
  path:
    kind: turn_in_place
    yaw_rate_radps: 0.5
    laps: 2.0               # full turns
