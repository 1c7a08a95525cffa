"""LiDAR speed per scan, as the front end runs it: preprocessing steps, then NDT and GICP scan-to-map.

For every k-th scan of a simulated log: ``Preprocessor(config.lidar.preprocess)(cloud, SweepMotion)``
(deskewed with the true motion, which costs what the estimator's poses cost), then
``MapLocaliser.localise`` per method against a map sampled from the world's surfaces, from the
true pose perturbed by 5 cm / 1 deg: the same cached crop (re-cropped after the prediction moves
a third of ``map_crop_radius_m``) and the same ``register`` call as ``fgquad/frontend/lidar_stage.py``.
Prints p50 / p99 per preprocessing step, per method, and preprocessing + method per scan; the
first registration of each method (it builds the map's KD-tree, GICP covariances or NDT Gaussians) is
reported apart. Target on this 2-core machine (the issue's): p50 <= 15 ms, p99 <= 40 ms.

``--baseline DIR`` compares with older code on the same scans in the same process: DIR is a source
tree of fgquad (``git archive <commit> | tar -x -C DIR``) whose ``fgquad/lidar`` preprocess,
registration and localiser modules are loaded under other names (the rest of fgquad is the
current one); each scan goes through both, in alternating order, so the machine's load falls on
both alike. The ratio column is current / baseline p50.

    python benchmarks/lidar_speed.py /tmp/M/M.mcap --scenario configs/scenarios/lidar_mapping.yaml [--every 1] [--baseline DIR]

``--map map.ply`` localises against a map built by ``fgquad map`` (in the mapping run's frame, whose
origin is ``--map-start`` in the sim world) instead of the world's sampled surfaces: what a user's
run registers against, with the visible faces only.
"""

from __future__ import annotations

import argparse
import importlib.util
import sys
import time
from pathlib import Path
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


def measure(scans: list, variants: dict[str, tuple[Any, dict[str, Any]]], seed: int = 1) -> dict[str, dict[str, list[float]]]:
    """Per-scan times [s] per variant (label -> (preprocessor, localisers by method)): each preprocessing
    step, "preprocess", each method, and "preprocess+<method>". Variants take turns going first."""
    import gtsam

    rng = np.random.default_rng(seed)
    times: dict[str, dict[str, list[float]]] = {label: {} for label in variants}
    for k, (cloud, motion, world_T_lidar) in enumerate(scans):
        d = np.r_[rng.normal(size=3) * np.deg2rad(1.0) / np.sqrt(3), rng.normal(size=3) * 0.05 / np.sqrt(3)]
        guess = world_T_lidar @ gtsam.Pose3.Expmap(d).matrix()
        labels = list(variants)
        for label in labels[k % len(labels):] + labels[: k % len(labels)]:
            preprocessor, localisers = variants[label]
            out = times[label]
            t0 = time.perf_counter()
            scan = preprocessor(cloud, motion)
            pre = time.perf_counter() - t0
            for step, t in scan.times_s.items():
                out.setdefault(step, []).append(t)
            out.setdefault("preprocess", []).append(pre)
            for method, localiser in localisers.items():
                t0 = time.perf_counter()
                localiser.localise(scan.points, guess, float(cloud.stamp_s))
                dt = time.perf_counter() - t0
                out.setdefault(method if k else f"{method} first scan", []).append(dt)
                if k:
                    out.setdefault(f"preprocess+{method}", []).append(pre + dt)
    return times


def report(times: dict[str, dict[str, list[float]]]) -> str:
    """p50 / p99 [ms] per timed item, a column pair per variant, and current / baseline p50 with two."""
    labels = list(times)
    head = f"{'[ms]':<22}" + "".join(f"{label + ' p50':>16}{'p99':>9}" for label in labels)
    lines = [head + ("   ratio p50" if len(labels) == 2 else "")]
    for name in times[labels[-1]]:
        row, p50s = f"{name:<22}", []
        for label in labels:
            ms = np.asarray(times[label].get(name, [np.nan])) * 1e3
            p50s.append(np.percentile(ms, 50))
            row += f"{p50s[-1]:16.2f}{np.percentile(ms, 99):9.2f}"
        if len(labels) == 2:
            row += f"{p50s[1] / p50s[0]:12.2f}"
        lines.append(row)
    return "\n".join(lines)


def load_baseline(tree: str) -> tuple[Any, Any, Any]:
    """(Preprocessor, PointMap, MapLocaliser) of the ``fgquad/lidar`` modules of an older source tree."""
    modules = {}
    for name in ("preprocess", "registration", "localiser"):
        spec = importlib.util.spec_from_file_location(f"baseline_lidar_{name}", Path(tree) / "fgquad" / "lidar" / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module  # dataclasses look their module up
        spec.loader.exec_module(module)
        modules[name] = module
    modules["localiser"].reg = modules["registration"]
    return modules["preprocess"].Preprocessor, modules["registration"].PointMap, modules["localiser"].MapLocaliser


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log")
    ap.add_argument("--scenario", required=True)
    ap.add_argument("--every", type=int, default=1)
    ap.add_argument("--methods", default="ndt,gicp")
    ap.add_argument("--baseline", help="an older fgquad source tree to compare with (module docstring)")
    ap.add_argument("--map", help="a map file (fgquad map) instead of the world's surfaces (both faces of every wall)")
    ap.add_argument("--map-start", type=float, nargs=2, default=[0.0, -3.0],
                    help="where the map's frame origin is in the sim world (lidar_mapping's start: 0 -3)")
    args = ap.parse_args()

    from fgquad.config import load_config
    from fgquad.lidar.localiser import MapLocaliser
    from fgquad.lidar.preprocess import Preprocessor
    from fgquad.lidar.registration import PointMap
    from fgquad.robot import load_robot
    from fgquad.sim.world import build_world

    cfg = load_config(args.scenario)
    robot = load_robot(cfg.robot)
    if args.map:
        from fgquad.lidar.registration import load_points

        points = load_points(args.map) + np.array([*args.map_start, 0.0])
    else:
        points, _ = build_world(cfg.sim.world).sample_surface(2_000_000, np.random.default_rng(0))
    scans = load_scans(args.log, cfg, robot, args.every)
    classes = {"current": (Preprocessor, PointMap, MapLocaliser)}
    if args.baseline:
        classes = {"baseline": load_baseline(args.baseline), **classes}
    variants, n_map, crops = {}, 0, {}
    for label, (preprocessor_cls, map_cls, localiser_cls) in classes.items():
        point_map = map_cls(points, cfg.lidar.registration.map_voxel_m)
        localisers = {m: localiser_cls(point_map, m, cfg.lidar.registration, cfg.lidar.map_crop_radius_m)
                      for m in args.methods.split(",")}
        for localiser in localisers.values():
            localiser.map_T_world = np.eye(4)  # the log's world is the map's frame
        variants[label] = (preprocessor_cls(cfg.lidar.preprocess), localisers)
        n_map, crops[label] = len(point_map), localisers
    times = measure(scans, variants)
    n_crops = sum(loc.counters["map_crops"] for loc in crops["current"].values())
    print(f"{len(scans)} scans of {args.log}, map {n_map} points, crop radius {cfg.lidar.map_crop_radius_m} m, {n_crops} crops")
    print(report(times))


if __name__ == "__main__":
    main()
