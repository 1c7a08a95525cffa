"""How far off a 2 s IMU gap must leave the end of a lap, whatever the estimator does with the legs.

While the IMU is silent the legs are the only sensor of the base's rotation, and after it
nothing a proprioceptive estimator has observes the absolute heading again. So the yaw the
legs miss over the gap, δψ, stays in the heading to the end of the run and turns everything
the robot does afterwards about the point where the gap ended: the end moves by

    floor = 2 |sin(δψ / 2)| · |p_end − p_gap_end|     (x-y, from the reference trajectory)

on top of whatever error the clean run has. This runs the front end over the clean log,
takes the stance feet's yaw (:class:`fgquad.frontend.bridge.StanceYaw`, what the bridge
integrates) and the bias-corrected gyro's yaw over every gap window, and prints δψ and the
floor per gap position, three ways (and how long of the gap no two feet were in stance, so that
the legs saw no yaw at all):

- ``raw``: the legs' yaw as they read it;
- ``hindsight``: minus the legs' yaw-rate offset fitted over the whole log's stepping
  samples (known only after the run: better than any online estimate of it; the bridge's
  learnt offset, ``LegYawBias``, converges towards it);
- ``hindsight+gain``: the same with a gain fitted too (legs = (1 + g) gyro + offset).

Beside them the target of issue 10 (2× the clean run's end error, here the ``ekf``'s) and the
gap positions of ``benchmarks/imu_gap_positions.py``. When the floor of the hindsight legs is
above the target, no use of the legs meets it at that position: only another heading sensor
(LiDAR, camera, a magnetometer) would. Run from the repository root (about a minute)::

    python benchmarks/imu_gap_floor.py [--duration 2.0]
"""

from __future__ import annotations

import argparse
import copy
import math
import tempfile
from pathlib import Path

import numpy as np
from imu_gap_positions import (  # this script's folder is on sys.path; the same logs, gaps and scoring
    REAL,
    REAL_CONFIG,
    REAL_STARTS_S,
    SHORT,
    SIM_CONFIG,
    SIM_STARTS_S,
    _score,
)

from fgquad import pipeline
from fgquad.config import load_config
from fgquad.estimators.base import load_all, make_estimator
from fgquad.frontend.bridge import LegYawBias, StanceYaw
from fgquad.frontend.samples import LegSample
from fgquad.io.reader import LogReader, read_summary
from fgquad.measurements import GroundTruthPose
from fgquad.robot import load_robot
from fgquad.sim import simulate


def record(log: Path, config_path: Path, overrides: dict | None) -> tuple[np.ndarray, ...]:
    """Per joint sample after the start: stamp [s], legs' yaw [rad], gyro's yaw [rad], stepping, fewer than two
    feet in stance (no pair to measure yaw by); and the reference trajectory: stamps [s] and x-y positions [m]."""
    cfg = load_config(config_path, overrides=copy.deepcopy(overrides) if overrides else None)
    robot = load_robot(cfg.robot)
    reader = LogReader(log, cfg.topics, robot.foot_names, required=("imu", "joint_states"))
    load_all()
    config = pipeline.for_log(cfg, reader)
    est = make_estimator("ekf", config, robot)
    rows, truth = [], []
    for m in reader:
        if isinstance(m, GroundTruthPose):
            truth.append((m.stamp_s, *m.world_p_body[:2]))
            continue
        sample = est.shared.step(m).sample
        if isinstance(sample, LegSample):
            stance = [sample.contacts[f].in_contact for f in robot.foot_names]
            rows.append((sample.stamp_s, sample.base_p_feet.copy(), stance, float(sample.base_omega[2])))
    t = np.array([r[0] for r in rows])
    rate = np.array([r[3] for r in rows])
    legs = StanceYaw(rate[0])
    yaw = []
    for stamp, feet, stance, _ in rows:
        legs.update(stamp, feet, stance)
        yaw.append(legs.yaw)
    gyro = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(t))])
    tracker = LegYawBias()  # its rule for "the robot steps" (a foot out of stance within its walk window)
    stepping = np.array([tracker.stepping(stamp, stance) for stamp, _, stance, _ in rows])
    no_pair = np.array([sum(stance) < 2 for _, _, stance, _ in rows])
    truth_a = np.array(truth)
    return t, np.array(yaw), gyro, stepping, no_pair, truth_a[:, 0], truth_a[:, 1:]


def floors(label: str, log: Path, config: Path, overrides: dict | None, t0: float, starts: tuple[float, ...],
           duration: float) -> None:
    t, legs, gyro, stepping, no_pair, tt, txy = record(log, config, overrides)
    target = 2.0 * _score(log, config, overrides, ["ekf"])["ekf"]["end_xy_m"]
    dt = np.diff(t, prepend=t[0])
    dlegs, dgyro = np.diff(legs, prepend=legs[0]), np.diff(gyro, prepend=gyro[0])
    step_dt = np.where(stepping, dt, 0.0)
    offset = float(np.sum(np.where(stepping, dlegs - dgyro, 0.0)) / step_dt.sum())
    # legs − gyro = g · gyro + offset · (stepping time), least squares over 0.5 s chunks of the log
    edges = np.searchsorted(t, np.arange(t[0], t[-1], 0.5))
    X = np.column_stack([np.add.reduceat(np.where(stepping, dgyro, 0.0), edges), np.add.reduceat(step_dt, edges)])
    y = np.add.reduceat(np.where(stepping, dlegs - dgyro, 0.0), edges)
    gain, offset_g = np.linalg.lstsq(X, y, rcond=None)[0]
    print(f"{label}: legs' yaw-rate offset over the whole log {math.degrees(offset):+.2f}°/s "
          f"(with a gain: {math.degrees(offset_g):+.2f}°/s, gain {100 * gain:+.1f} %); "
          f"target 2 × clean end = {100 * target:.1f} cm")
    print(f"{'gap at':>7}  {'lever':>6}  {'δψ raw':>7} {'floor':>6}  {'δψ hindsight':>12} {'floor':>6}  {'δψ +gain':>8} {'floor':>6}  {'no pair':>7}")
    means = np.zeros(3)
    end_xy = txy[-1]
    for s in starts:
        a, b = np.searchsorted(t, [t0 + s, t0 + s + duration])
        raw = (legs[b] - legs[a]) - (gyro[b] - gyro[a])
        hind = raw - offset * step_dt[a + 1 : b + 1].sum()
        with_gain = raw - gain * (gyro[b] - gyro[a]) - offset_g * step_dt[a + 1 : b + 1].sum()
        k = min(np.searchsorted(tt, t[b]), len(tt) - 1)
        lever = float(np.linalg.norm(end_xy - txy[k]))
        fl = [2.0 * abs(math.sin(d / 2.0)) * lever for d in (raw, hind, with_gain)]
        means += fl
        print(f"{s:6.0f}s  {lever:5.2f}m  {math.degrees(raw):6.2f}° {100 * fl[0]:5.1f}  {math.degrees(hind):11.2f}° "
              f"{100 * fl[1]:5.1f}  {math.degrees(with_gain):7.2f}° {100 * fl[2]:5.1f}  {1e3 * dt[a + 1 : b + 1][no_pair[a + 1 : b + 1]].sum():5.0f}ms")
    means /= len(starts)
    print(f"mean floor [cm]: raw {100 * means[0]:.1f}, hindsight {100 * means[1]:.1f}, hindsight+gain {100 * means[2]:.1f}"
          f" (target {100 * target:.1f})\n")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--duration", type=float, default=2.0, help="gap length [s]")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        clean = Path(tmp) / "sim_clean.mcap"
        sim_cfg = load_config(SIM_CONFIG, overrides=copy.deepcopy(SHORT))
        simulate(sim_cfg, clean)
        floors("simulated square", clean, SIM_CONFIG, SHORT, read_summary(clean).start_s, SIM_STARTS_S, args.duration)
    if REAL.exists():
        floors("real lap", REAL, REAL_CONFIG, None, read_summary(REAL).start_s, REAL_STARTS_S, args.duration)


if __name__ == "__main__":
    main()
