# The standard sweep: 4 robots x 3 gaits x 3 speeds x 2 seeds (72 simulated cells) and the
# real Go1 lap, each scored with ekf, graph, batch and gtsam_inekf.
#   fgquad sweep configs/sweeps/standard.yaml --out out/sweep
# Every cell is one lap of a 2 m square (~7.5 m, corners of 0.3 m radius): 2 s standing, the
# lap at the cell's speed, the last steps and 2 s standing (19-45 s of log). See docs/sweep.md.
base: ../scenarios/default.yaml                 # paths are relative to this file
estimators: [ekf, graph, batch, gtsam_inekf]
overrides:                                      # under every cell, before the axes
  sim:
    path: {kind: square, size_m: 2.0, laps: 1.0, corner_radius_m: 0.3}
duration: {tail_s: 2.0}                         # sim.duration_s = 2 + lap / speed + 1 + two gait cycles + 2
axes:
  robot:                                        # each robot's default scenario: its foot sensors scaled by weight
    go1: {scenario: ../scenarios/default.yaml}
    a1: {scenario: ../scenarios/default_a1.yaml}
    anymal_c: {scenario: ../scenarios/default_anymal_c.yaml}
    solo12: {scenario: ../scenarios/default_solo12.yaml}
  gait:
    trot: {sim: {gait: {pattern: trot, swing_s: 0.3, stance_s: 0.3}}}
    walk: {sim: {gait: {pattern: walk, swing_s: 0.15, stance_s: 0.45, step_height_m: 0.06}}}   # stance >= 3 swing
    pace: {sim: {gait: {pattern: pace, swing_s: 0.3, stance_s: 0.3}}}
  speed:
    slow: {sim: {path: {speed_mps: 0.2}}}
    medium: {sim: {path: {speed_mps: 0.35}}}
    fast: {sim: {path: {speed_mps: 0.5}}}       # the walk's limit (0.55: a knee or hip at its limit)
seed: [0, 1]
rules:                                          # "fast" near each robot's limit for its gait (probed on this lap)
  - when: {speed: fast, gait: [trot, pace], robot: [go1, a1, solo12]}
    set: {sim: {path: {speed_mps: 0.6}}}        # 0.65 fails now and then (A1, Solo12), 0.7 always
  - when: {speed: fast, gait: trot, robot: anymal_c}
    set: {sim: {path: {speed_mps: 0.55}}}       # 0.6 passes, 0.65 fails (RF_HAA); its pace fails at 0.6
  - when: {speed: fast, gait: walk, robot: a1}
    set: {sim: {path: {speed_mps: 0.45}}}       # 0.5 fails with seed 1 (a rear knee at its limit)
logs:                                           # real recordings, scored as cells of their own
  - name: go1_square_real
    log: "{data}/go1_square/go1_square.mcap"    # {data}: $FGQUAD_DATA_DIR, else ../shared/data
    config: ../go1_square.yaml
    labels: {robot: go1, gait: trot}
