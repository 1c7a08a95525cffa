"""LiDAR speed per scan, as the front end runs it: preprocessing steps, then NDT and GICP scan-to-map.

For every k-th scan of a simulated log: ``Preprocessor(config.lidar.preprocess)(cloud, SweepMotion)``
(deskewed with the true motion, which costs what the estimator's poses cost), then
``MapLocaliser.localise`` per method against a map sampled from the world's surfaces, from the
true pose perturbed by 5 cm / 1 deg: the same cached crop (re-cropped after the prediction moves
a third of ``map_crop_radius_m``) and the same ``register`` call as ``fgquad/frontend/lidar_stage.py``.
Prints p50 / p99 per preprocessing step, per method, and preprocessing + method per scan; the
first registration of each method (it builds the map's KD-tree and GICP covariances) is
reported apart. Target on this 2-core machine (the issue's): p50 <= 15 ms, p99 <= 40 ms.

    python benchmarks/lidar_speed.py /tmp/M/M.mcap --scenario configs/scenarios/lidar_mapping.yaml [--every 1]
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np


def true_lidar_motion(log: str, cfg: Any, robot: Any) -> tuple[list[Any], Any]:
    """The log's point clouds, and world_T_lidar(t) -> (N, 4, 4) from its ground truth (slerp, linear)."""
    from scipy.spatial.transform import Rotation, Slerp

    from fgquad.geometry import pose_matrix
    from fgquad.io.reader import LogReader
    from fgquad.measurements import GroundTruthPose, PointCloud

    truth_t, truth_T, clouds = [], [], []
    for m in LogReader(log, cfg.topics, robot.foot_names):
        if isinstance(m, GroundTruthPose):
            truth_t.append(m.stamp_s)
            truth_T.append(pose_matrix(Rotation.from_quat(m.world_q_body_xyzw).as_matrix(), m.world_p_body))
        elif isinstance(m, PointCloud):
            clouds.append(m)
    truth_t, truth_T = np.array(truth_t), np.array(truth_T)
    slerp = Slerp(truth_t, Rotation.from_matrix(truth_T[:, :3, :3]))
    base_T_lidar = np.asarray(robot.base_T_lidar, float)

    def world_T_lidar(t: np.ndarray) -> np.ndarray:
        out = np.tile(np.eye(4), (len(t), 1, 1))
        out[:, :3, :3] = slerp(t).as_matrix()
        out[:, :3, 3] = np.stack([np.interp(t, truth_t, truth_T[:, i, 3]) for i in range(3)], axis=1)
        return out @ base_T_lidar

    return clouds, world_T_lidar


def sweep_motion(cloud: Any, world_T_lidar: Any) -> Any:
    """The true SweepMotion of one cloud: 21 poses over its sweep, on its per-point clock."""
    from fgquad.lidar.preprocess import SweepMotion

    end = float(cloud.fields["time"].max())
    ts = np.linspace(0.0, end, 21)
    return SweepMotion(ts, world_T_lidar(cloud.stamp_s + ts), end)


def load_scans(log: str, cfg: Any, robot: Any, every: int) -> list[tuple[Any, Any, np.ndarray]]:
    """(cloud, true SweepMotion, true world_T_lidar at the sweep end) of every ``every``-th scan."""
    clouds, world_T_lidar = true_lidar_motion(log, cfg, robot)
    out = []
    for cloud in clouds[5::every]:
        motion = sweep_motion(cloud, world_T_lidar)
        out.append((cloud, motion, motion.world_T_lidar[-1]))
    return out


def measure(scans: list, preprocessor: Any, localisers: dict[str, Any], seed: int = 1) -> dict[str, list[float]]:
    """Per-scan times [s]: each preprocessing step, "preprocess", each method, and "preprocess+<method>"."""
    import gtsam

    rng = np.random.default_rng(seed)
    times: dict[str, list[float]] = {}
    for k, (cloud, motion, world_T_lidar) in enumerate(scans):
        t0 = time.perf_counter()
        scan = preprocessor(cloud, motion)
        pre = time.perf_counter() - t0
        for step, t in scan.times_s.items():
            times.setdefault(step, []).append(t)
        times.setdefault("preprocess", []).append(pre)
        d = np.r_[rng.normal(size=3) * np.deg2rad(1.0) / np.sqrt(3), rng.normal(size=3) * 0.05 / np.sqrt(3)]
        guess = world_T_lidar @ gtsam.Pose3.Expmap(d).matrix()
        for method, localiser in localisers.items():
            t0 = time.perf_counter()
            localiser.localise(scan.points, guess, float(cloud.stamp_s))
            dt = time.perf_counter() - t0
            key = method if k else f"{method} first scan"
            times.setdefault(key, []).append(dt)
            if k:
                times.setdefault(f"preprocess+{method}", []).append(pre + dt)
    return times


def report(times: dict[str, list[float]]) -> str:
    lines = []
    for name, values in times.items():
        ms = np.asarray(values) * 1e3
        lines.append(f"{name:<20} n={len(ms):<5} p50 {np.percentile(ms, 50):7.2f} ms   p99 {np.percentile(ms, 99):7.2f} ms")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log")
    ap.add_argument("--scenario", required=True)
    ap.add_argument("--every", type=int, default=1)
    ap.add_argument("--methods", default="ndt,gicp")
    args = ap.parse_args()

    from fgquad.config import load_config
    from fgquad.lidar.localiser import MapLocaliser
    from fgquad.lidar.preprocess import Preprocessor
    from fgquad.lidar.registration import PointMap
    from fgquad.robot import load_robot
    from fgquad.sim.world import build_world

    cfg = load_config(args.scenario)
    robot = load_robot(cfg.robot)
    points, _ = build_world(cfg.sim.world).sample_surface(2_000_000, np.random.default_rng(0))
    point_map = PointMap(points, cfg.lidar.registration.map_voxel_m)
    scans = load_scans(args.log, cfg, robot, args.every)
    localisers = {m: MapLocaliser(point_map, m, cfg.lidar.registration, cfg.lidar.map_crop_radius_m)
                  for m in args.methods.split(",")}
    for localiser in localisers.values():
        localiser.map_T_world = np.eye(4)  # the log's world is the map's frame
    times = measure(scans, Preprocessor(cfg.lidar.preprocess), localisers)
    print(f"{len(scans)} scans of {args.log}, map {len(point_map)} points, crop radius {cfg.lidar.map_crop_radius_m} m, "
          f"{sum(loc.counters['map_crops'] for loc in localisers.values())} crops")
    print(report(times))


if __name__ == "__main__":
    main()
