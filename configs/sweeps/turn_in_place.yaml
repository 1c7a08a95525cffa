# Turning in place: 4 robots x trot/walk/pace/bound x 2 yaw rates (32 cells, seed 0), one full
# turn each, with ekf, graph, batch and gtsam_inekf. The standard sweep's paths are laps of a
# square; this grid covers the gaits' turning on the spot.
#   fgquad sweep configs/sweeps/turn_in_place.yaml --out out/sweep_turn
base: ../scenarios/turn_in_place.yaml   # relative to this file
estimators: [ekf, graph, batch, gtsam_inekf]
overrides:
  sim:
    path: {kind: turn_in_place, laps: 1.0}
duration: {tail_s: 2.0}                 # sim.duration_s = standing + turn angle / yaw rate + ramp + two gait cycles + tail
axes:
  robot:                                # each robot's default scenario (foot sensors scaled by weight), turning
    go1: {scenario: ../scenarios/default.yaml, sim: {path: {kind: turn_in_place}}}
    a1: {scenario: ../scenarios/default_a1.yaml, sim: {path: {kind: turn_in_place}}}
    anymal_c: {scenario: ../scenarios/default_anymal_c.yaml, sim: {path: {kind: turn_in_place}}}
    solo12: {scenario: ../scenarios/default_solo12.yaml, sim: {path: {kind: turn_in_place}}}
  gait:
    trot: {sim: {gait: {pattern: trot, swing_s: 0.3, stance_s: 0.3}}}
    walk: {sim: {gait: {pattern: walk, swing_s: 0.15, stance_s: 0.45, step_height_m: 0.06}}}
    pace: {sim: {gait: {pattern: pace, swing_s: 0.3, stance_s: 0.3}}}
    bound: {sim: {gait: {pattern: bound, swing_s: 0.3, stance_s: 0.3}}}
  yaw_rate:
    slow: {sim: {path: {yaw_rate_radps: 0.3}}}
    fast: {sim: {path: {yaw_rate_radps: 0.8}}}
seed: [0]
