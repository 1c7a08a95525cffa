# Held-out robots: the standard sweep's grid on two robots added after the library defaults were set and
# never tuned for (Unitree Go2, 16 kg; IIT HyQ, 87 kg, knees in X, IMU mounted upside down and facing back).
#   fgquad sweep configs/sweeps/held_out.yaml --out out/held_out
# 2 robots x 3 gaits x 3 speeds x 2 seeds (36 simulated cells), as configs/sweeps/standard.yaml. See docs/sweep.md,
# "Held-out robots".
base: ../scenarios/default.yaml                 # paths are relative to this file
estimators: [ekf, graph, batch, gtsam_inekf]
overrides:                                      # under every cell, before the axes
  sim:
    path: {kind: square, size_m: 2.0, laps: 1.0, corner_radius_m: 0.3}
duration: {tail_s: 2.0}                         # sim.duration_s = 2 + lap / speed + 1 + two gait cycles + 2
axes:
  robot:                                        # each robot's default scenario: its foot sensors scaled by weight
    go2: {scenario: ../scenarios/default_go2.yaml}
    hyq: {scenario: ../scenarios/default_hyq.yaml}
  gait:
    trot: {sim: {gait: {pattern: trot, swing_s: 0.3, stance_s: 0.3}}}
    walk: {sim: {gait: {pattern: walk, swing_s: 0.15, stance_s: 0.45, step_height_m: 0.06}}}   # stance >= 3 swing
    pace: {sim: {gait: {pattern: pace, swing_s: 0.3, stance_s: 0.3}}}
  speed:
    slow: {sim: {path: {speed_mps: 0.2}}}
    medium: {sim: {path: {speed_mps: 0.35}}}
    fast: {sim: {path: {speed_mps: 0.5}}}
seed: [0, 1]
rules:
  - when: {robot: hyq}
    set: {sim: {path: {corner_radius_m: 0.6}}}  # at 0.3 m a hind HFE reaches its limit in the corners
  - when: {speed: fast, gait: [trot, pace], robot: go2}
    set: {sim: {path: {speed_mps: 0.6}}}        # as the Go1's
