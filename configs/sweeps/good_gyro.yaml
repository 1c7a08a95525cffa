# The standard sweep's 72 simulated cells with a 10x better gyro (1e-4 rad/s/sqrt(Hz), the estimators
# told so), no real log: the heading drift from the standing start's gyro-bias estimate, which sets most
# of every estimator's error on the standard sweep, shrinks tenfold, and what is left compares the
# fusion of the legs and the IMU (docs/sweep.md, "What decides graph against ekf").
#   fgquad sweep configs/sweeps/good_gyro.yaml --out out/good_gyro --estimators ekf,graph,batch
base: ../scenarios/default.yaml                 # paths are relative to this file
estimators: [ekf, graph, batch]
overrides:                                      # under every cell, before the axes
  sim:
    path: {kind: square, size_m: 2.0, laps: 1.0, corner_radius_m: 0.3}
    imu: {gyro_noise: 1.0e-4}
  imu_noise: {gyro_noise: 1.0e-4}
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
