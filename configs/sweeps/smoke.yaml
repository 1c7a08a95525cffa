# Two tiny cells for the tests and a first try of `fgquad sweep` (a few seconds each):
# a Go1 and a Solo12 trotting 1 m straight ahead at 0.4 m/s, ekf and graph.
#   fgquad sweep configs/sweeps/smoke.yaml --out out/sweep_smoke --workers 2
base: ../scenarios/default.yaml        # relative to this file
estimators: [ekf, graph]
overrides:                             # under every cell, before the axes
  sim:
    standing_s: 1.0
    path: {kind: straight, size_m: 1.0, laps: 1.0}
duration: {tail_s: 1.0}                # sim.duration_s = standing + path / speed + ramp + two gait cycles + tail
axes:
  robot:
    go1: {scenario: ../scenarios/default.yaml}
    solo12: {scenario: ../scenarios/default_solo12.yaml}
  speed:
    "0.4": {sim: {path: {speed_mps: 0.4}}}
