"""Distance travelled by leg odometry on the real Go1 lap, against the mocap path.

    python benchmarks/leg_odometry_distance.py [LOG.mcap] [--config FILE]

The issue reports that leg kinematics under-reads the mocap path length on this log by
roughly 14 %. Every variant below is the ``kin`` estimator (static start, gyro attitude
with a gentle tilt correction, leg odometry) with a few settings changed, all run in one
pass over the log:

* position path: horizontal length of the Algorithm 1 (or 2) position, smoothed over
  0.1 s exactly as the mocap path (``fgquad.eval.metrics.path_length``);
* velocity path: the same for the integral of the output world velocity (the fused leg
  velocity rotated by the attitude), which carries the Jacobian velocity's own errors;
* end drift (first-pose aligned) and ATE after SE(3) alignment, from fgquad.eval.metrics.

Then two looks at the causes:

* foot speed against the foot sensor reading: per foot, the median forward velocity of
  the base implied by that foot minus the one implied by the well-loaded other feet
  (reading > 350), binned by the foot's own reading. A foot that still moves makes the
  base look slower; this tells which readings a stance foot must exceed to be still;
* the mocap marker's lever arm: fit mocap = s R p_kin + t + R_mocap d (scale s, lever d
  in the marker frame) and the path length of the lever-corrected mocap point.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

import numpy as np

from fgquad.datasets import go1_square_log

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CONFIG = ROOT / "configs" / "go1_square.yaml"

def _variant(rolling: bool, guard: int, loaded: bool, **extra: Any) -> dict[str, Any]:
    """Overrides of the log's config: rolling feet, lift-off guard, kin's own (loaded) stance thresholds."""
    leg = {"rolling_feet": rolling, "liftoff_guard_samples": guard, **extra.pop("leg", {})}
    kin = {**({} if loaded else {"stance_thresholds": None}), **extra.pop("kin", {})}
    return {"leg_odometry": leg, "estimators": {"kin": kin}}


VARIANTS: dict[str, dict[str, Any]] = {
    "contact thresholds, point feet": _variant(False, 0, False),
    "contact thresholds, rolling feet": _variant(True, 0, False),
    "contact thresholds, point, guard 8": _variant(False, 8, False),
    "contact thresholds, rolling, guard 8": _variant(True, 8, False),
    "loaded stance, point feet": _variant(False, 0, True),
    "loaded stance, rolling feet": _variant(True, 0, True),
    "loaded stance, rolling, guard 8": _variant(True, 8, True),
    "loaded stance, rolling, guard 12": _variant(True, 12, True),
    "loaded, rolling, guard 8, eq. 3 window": _variant(True, 8, True, leg={"method": "window"}),
    "loaded, rolling, guard 8, Algorithm 2": _variant(True, 8, True, kin={"algorithm": 2}),
}
REFERENCE_VARIANT = "loaded stance, rolling, guard 8"


def _velocity_trajectory(traj):
    from fgquad.trajectory import Trajectory

    t, v = traj.timestamps_s, traj.velocities_xyz
    p = np.vstack([traj.positions_xyz[:1], traj.positions_xyz[0] + np.cumsum(v[:-1] * np.diff(t)[:, None], axis=0)])
    return Trajectory(t, p, traj.orientations_quat_xyzw)


def distance_table(log_path: Path, config_path: Path) -> tuple[list, Any]:
    from fgquad.config import load_config
    from fgquad.estimators.base import make_estimator
    from fgquad.estimators.runner import run_estimators
    from fgquad.eval.metrics import ate, end_drift, path_length
    from fgquad.io.reader import LogReader
    from fgquad.robot import load_robot

    base = load_config(config_path)
    robot = load_robot(base.robot)
    estimators = {}
    for name, override in VARIANTS.items():
        config = load_config(config_path, override)
        estimators[name] = make_estimator("kin", config, robot)
    reader = LogReader(log_path, base.topics, robot.foot_names, required=("imu", "joint_states", "ground_truth_pose"))
    results, truth = run_estimators(reader, estimators)
    gt = truth.trajectory()
    mocap = path_length(gt)
    rows = []
    for name, res in results.items():
        traj = res.trajectory()
        drift = end_drift(gt, traj)
        rows.append(
            (
                name,
                path_length(traj) / mocap,
                path_length(_velocity_trajectory(traj)) / mocap,
                drift.xy_m,
                drift.yaw_error_deg,
                ate(gt, traj).rmse,
                path_length(traj),
            )
        )
    return rows, (gt, mocap, results)


def _foot_motion_samples(log_path: Path, config_path: Path) -> dict[str, Any]:
    """One pass: per joint sample, each foot's reading and forward velocity relative to the loaded feet.

    Every foot is treated as in stance (``LegOdometry`` with all feet flagged), so each
    gives the base velocity it implies; a foot's motion is minus its difference to the
    mean over the other feet reading above 350.
    """
    from fgquad.config import load_config
    from fgquad.frontend.contact_threshold import ThresholdContactDetector
    from fgquad.frontend.leg_velocity import LegOdometry
    from fgquad.io.reader import LogReader
    from fgquad.measurements import FootForce, ImuSample, JointState
    from fgquad.robot import load_robot

    config = load_config(config_path)
    robot = load_robot(config.robot)
    feet = robot.foot_names
    kin_thresholds = config.estimators.kin.stance_thresholds or {}
    detectors = {
        "contact": ThresholdContactDetector(
            feet, [f.force.threshold_on for f in config.robot.feet], [f.force.threshold_off for f in config.robot.feet]
        ),
        "loaded": ThresholdContactDetector(
            feet,
            [kin_thresholds.get(f.name, [f.force.threshold_on])[0] for f in config.robot.feet],
            [kin_thresholds.get(f.name, [0.0, f.force.threshold_off])[1] for f in config.robot.feet],
        ),
    }
    lo = LegOdometry(robot, rolling_feet=True, velocity_floor_mps=0.0, differentiator=None)
    lag = lo.diff.lag_samples
    force = dict.fromkeys(feet, 0.0)
    omega = np.zeros(3)
    F, V, S = [], [], {k: [] for k in detectors}
    for m in LogReader(log_path, config.topics, feet):
        if isinstance(m, FootForce):
            force[m.foot] = m.value
            for det in detectors.values():
                det.update(m.foot, m.value)
        elif isinstance(m, ImuSample):
            omega = robot.base_R_imu @ m.imu_omega
        elif isinstance(m, JointState):
            out = lo.update(m, omega, dict.fromkeys(feet, True))
            F.append([force[f] for f in feet])
            V.append([out.per_foot_v[f][0] for f in feet] if out is not None else [np.nan] * len(feet))
            for k, det in detectors.items():
                S[k].append(det.in_contact.copy())
    F, V = np.array(F), np.roll(np.array(V), -lag, axis=0)  # the velocity of sample k arrives at k + lag
    motion = np.full_like(V, np.nan)
    for k in range(len(feet)):
        others = [j for j in range(len(feet)) if j != k]
        loaded = F[:, others] > 350.0
        ref = (np.nan_to_num(V[:, others]) * loaded).sum(axis=1) / np.maximum(loaded.sum(axis=1), 1)
        motion[:, k] = np.where(loaded.any(axis=1), ref - V[:, k], np.nan)
    return {"force": F, "motion": motion, "stance": {k: np.array(v) for k, v in S.items()}}


def foot_speed_by_reading(data: dict[str, Any], bins: tuple[float, ...] = (-1e9, 20, 40, 80, 150, 250, 400, 1e9)) -> dict:
    """Per reading bin, over all feet: (samples, median forward foot velocity [m/s])."""
    F, M = data["force"].ravel(), data["motion"].ravel()
    ok = np.isfinite(M)
    out = {}
    for lo_b, hi_b in zip(bins[:-1], bins[1:]):
        sel = ok & (F >= lo_b) & (F < hi_b)
        if sel.sum() > 10:
            out[(lo_b, hi_b)] = (int(sel.sum()), float(np.median(M[sel])))
    return out


def foot_speed_around_switches(data: dict[str, Any], detector: str, n: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Median forward foot velocity [m/s] j = 0..n-1 samples after a touchdown and j = 1..n before a lift-off."""
    M, S = data["motion"], data["stance"][detector]
    after, before = [[] for _ in range(n)], [[] for _ in range(n)]
    for k in range(S.shape[1]):
        edges = np.diff(S[:, k].astype(int))
        for u in np.flatnonzero(edges == 1) + 1:
            for j in range(n):
                if u + j < len(M) and S[u + j, k] and np.isfinite(M[u + j, k]):
                    after[j].append(M[u + j, k])
        for d in np.flatnonzero(edges == -1) + 1:
            for j in range(1, n + 1):
                if d - j >= 0 and S[d - j, k] and np.isfinite(M[d - j, k]):
                    before[j - 1].append(M[d - j, k])
    med = lambda xs: float(np.median(xs)) if xs else np.nan  # noqa: E731
    return np.array([med(x) for x in after]), np.array([med(x) for x in before])


def marker_lever_fit(gt, traj, iterations: int = 30) -> tuple[float, np.ndarray, float]:
    """Fit mocap ≈ s R p_est + t + R_mocap d; returns (s, d [m], RMSE [m])."""
    from scipy.spatial.transform import Rotation

    from fgquad.eval.association import associate

    a = associate(gt, traj, 0.01)
    P, G = a.estimate.positions_xyz, a.reference.positions_xyz
    RG = Rotation.from_quat(a.reference.orientations_quat_xyzw).as_matrix()
    d = np.zeros(3)
    for _ in range(iterations):
        Gc = G - np.einsum("nij,j->ni", RG, d)
        mp, mg = P.mean(axis=0), Gc.mean(axis=0)
        U, S, Vt = np.linalg.svd((Gc - mg).T @ (P - mp))
        D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
        R = U @ D @ Vt
        s = float(np.trace(np.diag(S) @ D) / np.sum((P - mp) ** 2))
        t = mg - s * R @ mp
        r = G - (s * P @ R.T + t)
        d = np.linalg.lstsq(RG.reshape(-1, 3), r.reshape(-1), rcond=None)[0]
    err = G - (s * P @ R.T + t) - np.einsum("nij,j->ni", RG, d)
    return s, d, float(np.sqrt(np.mean(np.sum(err**2, axis=1))))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", nargs="?", type=Path, default=go1_square_log())
    ap.add_argument("--config", type=Path, default=DEFAULT_CONFIG)
    args = ap.parse_args(argv)

    from scipy.spatial.transform import Rotation

    from fgquad.eval.metrics import path_length
    from fgquad.trajectory import Trajectory

    wall = time.perf_counter()
    rows, (gt, mocap, results) = distance_table(args.log, args.config)
    print(f"{args.log.name}: mocap path {mocap:.2f} m (horizontal, 0.1 s smoothing); pass {time.perf_counter() - wall:.1f} s")
    print(f"{'variant':40s} {'pos_m':>6s} {'pos/mocap':>9s} {'vel/mocap':>9s} {'end_xy_m':>8s} {'end_yaw':>7s} {'ate_m':>6s}")
    for name, pos, vel, end_xy, end_yaw, ate, length in rows:
        print(f"{name:40s} {length:6.2f} {pos:9.3f} {vel:9.3f} {end_xy:8.3f} {end_yaw:7.2f} {ate:6.3f}")

    data = _foot_motion_samples(args.log, args.config)
    print("\nforward velocity of a foot relative to the loaded feet (reading > 350), by its own reading:")
    for (lo_b, hi_b), (n, v) in foot_speed_by_reading(data).items():
        label = f"[{lo_b:g}, {hi_b:g})".replace("-1e+09", "-inf").replace("1e+09", "inf")
        print(f"  reading {label:12s} n={n:5d}  foot moves {v:+.3f} m/s")
    print("\nthe same around the detected switches (400 Hz samples; median over all steps) [m/s]:")
    for det in ("contact", "loaded"):
        after, before = foot_speed_around_switches(data, det)
        print(f"  {det + ' thresholds':18s} after touchdown j=0,2,..: " + " ".join(f"{x:+.2f}" for x in after[::2]))
        print(f"  {'':18s} before lift-off j=1,3,..: " + " ".join(f"{x:+.2f}" for x in before[::2]))

    best = results[REFERENCE_VARIANT].trajectory()
    s, d, rmse = marker_lever_fit(gt, best)
    R_gt = Rotation.from_quat(gt.orientations_quat_xyzw).as_matrix()
    lever_free = Trajectory(gt.timestamps_s, gt.positions_xyz - np.einsum("nij,j->ni", R_gt, d), gt.orientations_quat_xyzw)
    print(
        f"\nmarker lever fit ({REFERENCE_VARIANT}): scale {s:.3f}, lever d = ({d[0]:+.3f}, {d[1]:+.3f}, {d[2]:+.3f}) m, "
        f"RMSE {rmse:.3f} m; path of the lever-corrected mocap point {path_length(lever_free):.2f} m "
        f"(kin {path_length(best):.2f} m, ratio {path_length(best) / path_length(lever_free):.3f})"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
