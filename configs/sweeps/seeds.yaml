# Twenty seeds of four standard-sweep cells (Go1 and A1, trot and pace, 0.35 m/s): the standard sweep has one run
# per cell, so its per-cell ATE, NEES and "graph <= ekf" are single draws (a run's ATE scatters by ~35 % over the
# seeds, docs/covariance.md, "Twenty seeds of one cell"). Averaged over the seeds, and compared seed by seed, a
# setting's effect of a few per cent shows where the single draws cannot (docs/sweep.md, "Every leg velocity as
# the ekf takes it"). 80 simulated cells, ~6 min here with ekf and graph.
#   fgquad sweep configs/sweeps/seeds.yaml --out out/seeds --estimators ekf,graph
base: ../scenarios/default.yaml                 # paths are relative to this file
estimators: [ekf, graph]
overrides:                                      # the standard sweep's lap
  sim:
    path: {kind: square, size_m: 2.0, laps: 1.0, corner_radius_m: 0.3}
duration: {tail_s: 2.0}
axes:
  robot:
    go1: {scenario: ../scenarios/default.yaml}
    a1: {scenario: ../scenarios/default_a1.yaml}
  gait:
    trot: {sim: {gait: {pattern: trot, swing_s: 0.3, stance_s: 0.3}}}
    pace: {sim: {gait: {pattern: pace, swing_s: 0.3, stance_s: 0.3}}}
  speed:
    medium: {sim: {path: {speed_mps: 0.35}}}
seed: [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19]
