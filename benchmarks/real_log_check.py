"""End drift, ATE and real-time factor of the first estimators on the real Go1 log.

    python benchmarks/real_log_check.py [LOG.mcap] [--config FILE] [--estimators a,b]
        [--set estimators.gtsam_inekf.contact_rate_hz=400 ...]

Metrics (the ground truth is a mocap marker, not the base, and its stamps are
estimated; see ../shared/data/README.md):

* end_xy / end_yaw: the estimate's first pose is aligned to the ground-truth pose
  nearest in time after the estimator's first output, by translation and yaw only;
  end_xy is the horizontal error at the last ground-truth stamp, end_yaw the wrapped
  difference of the yaw changes (estimate minus truth) between those two stamps;
* ATE RMSE after SE(3) Umeyama alignment, nearest-stamp association within 10 ms;
* real-time factor = log duration / time spent in the estimator's process calls.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import yaml

from fgquad.datasets import go1_square_log  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_LOG = go1_square_log()
DEFAULT_CONFIG = ROOT / "configs" / "go1_square.yaml"


def _yaw_of_quat(q_xyzw: np.ndarray) -> np.ndarray:
    x, y, z, w = np.asarray(q_xyzw).T
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _wrap(a: float) -> float:
    return float((a + np.pi) % (2.0 * np.pi) - np.pi)


def _nearest(stamps: np.ndarray, t: float) -> int:
    i = int(np.searchsorted(stamps, t))
    if i == 0:
        return 0
    if i >= len(stamps):
        return len(stamps) - 1
    return i if abs(stamps[i] - t) < abs(stamps[i - 1] - t) else i - 1


def end_drift(est_t, est_p, est_q, gt_t, gt_p, gt_q) -> tuple[float, float]:
    """(end_xy [m], end_yaw [rad]) after aligning the first pose by translation + yaw."""
    g0 = int(np.searchsorted(gt_t, est_t[0]))
    e0 = _nearest(est_t, gt_t[g0])
    g1 = len(gt_t) - 1
    e1 = _nearest(est_t, gt_t[g1])
    yaw_est, yaw_gt = _yaw_of_quat(est_q[[e0, e1]]), _yaw_of_quat(gt_q[[g0, g1]])
    dyaw = yaw_gt[0] - yaw_est[0]
    c, s = np.cos(dyaw), np.sin(dyaw)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    p_end = gt_p[g0] + Rz @ (est_p[e1] - est_p[e0])
    end_xy = float(np.linalg.norm((p_end - gt_p[g1])[:2]))
    end_yaw = _wrap((yaw_est[1] - yaw_est[0]) - (yaw_gt[1] - yaw_gt[0]))
    return end_xy, end_yaw


def ate_rmse(est_t, est_p, gt_t, gt_p, max_dt: float = 0.01) -> float:
    """Position RMSE after SE(3) Umeyama alignment (no scale), nearest-stamp association."""
    idx = np.clip(np.searchsorted(est_t, gt_t), 1, len(est_t) - 1)
    idx = np.where(np.abs(est_t[idx - 1] - gt_t) < np.abs(est_t[idx] - gt_t), idx - 1, idx)
    ok = np.abs(est_t[idx] - gt_t) <= max_dt
    A, B = est_p[idx[ok]], gt_p[ok]
    mu_a, mu_b = A.mean(axis=0), B.mean(axis=0)
    U, _, Vt = np.linalg.svd((B - mu_b).T @ (A - mu_a))
    S = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ S @ Vt
    t = mu_b - R @ mu_a
    err = B - (A @ R.T + t)
    return float(np.sqrt(np.mean(np.sum(err**2, axis=1))))


def _overrides(items: list[str]) -> dict:
    out: dict = {}
    for item in items:
        key, _, value = item.partition("=")
        node = out
        parts = key.split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = yaml.safe_load(value)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", nargs="?", type=Path, default=DEFAULT_LOG)
    ap.add_argument("--config", type=Path, default=DEFAULT_CONFIG)
    ap.add_argument("--estimators", default="dead_reckoning,gtsam_inekf")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override (dotted key)")
    args = ap.parse_args(argv)

    from fgquad.config import load_config
    from fgquad.estimators.base import make_estimator
    from fgquad.estimators.runner import run_estimators
    from fgquad.io.reader import LogReader
    from fgquad.robot import load_robot

    config = load_config(args.config, _overrides(args.set))
    robot = load_robot(config.robot)
    names = [n.strip() for n in args.estimators.split(",") if n.strip()]
    estimators = {n: make_estimator(n, config, robot) for n in names}
    reader = LogReader(args.log, config.topics, robot.foot_names, required=("imu", "joint_states", "ground_truth_pose"))
    wall0 = time.perf_counter()
    results, truth = run_estimators(reader, estimators)
    wall = time.perf_counter() - wall0
    gt = truth.trajectory()
    if gt is None:
        print("no ground truth in the log", file=sys.stderr)
        return 1
    gt_t, gt_p, gt_q = gt.timestamps_s, gt.positions_xyz, gt.orientations_quat_xyzw
    path_m = gt.path_length_m
    print(f"{args.log.name}: {reader.summary.duration_s:.1f} s, ground-truth path {path_m:.2f} m, pass {wall:.1f} s")
    print(f"{'estimator':16s} {'end_xy_m':>9s} {'end_%':>6s} {'end_yaw_deg':>11s} {'ate_rmse_m':>10s} {'rate_hz':>8s} {'rtf':>7s}  summary")
    for name, res in results.items():
        traj = res.trajectory()
        if len(traj) < 2:
            print(f"{name:16s} no output")
            continue
        t, p, q = traj.timestamps_s, traj.positions_xyz, traj.orientations_quat_xyzw
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
            print(f"{name:16s} non-finite output")
            continue
        end_xy, end_yaw = end_drift(t, p, q, gt_t, gt_p, gt_q)
        ate = ate_rmse(t, p, gt_t, gt_p)
        timing = res.timing()
        print(
            f"{name:16s} {end_xy:9.3f} {100 * end_xy / path_m:6.2f} {np.degrees(end_yaw):11.2f} {ate:10.3f}"
            f" {timing['output_rate_hz']:8.1f} {timing['realtime_factor']:7.1f}  {res.summary}"
        )
        _cross_check(name, gt, traj)
    return 0


def _cross_check(name: str, gt, traj) -> None:
    """The same numbers from fgquad.eval.metrics, when that module is available."""
    try:
        from fgquad.eval import metrics
    except ImportError:
        return
    try:
        drift = metrics.end_drift(gt, traj)
        ate = metrics.ate(gt, traj).rmse
    except Exception as exc:  # noqa: BLE001 - a cross-check only
        print(f"{'':16s} (eval.metrics: {exc.__class__.__name__}: {exc})")
        return
    print(f"{'':16s} eval.metrics: end_xy {drift.xy_m:.3f} m, end_yaw {drift.yaw_error_deg:.2f} deg, ATE {ate:.3f} m")


if __name__ == "__main__":
    raise SystemExit(main())
