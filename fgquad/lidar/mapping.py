"""``fgquad map``: a prior LiDAR map from a log, for scan-to-map localisation in other runs.

    1. smooth   the log through the ``graph`` with LiDAR odometry (no map): IMU preintegration,
                legs, and KISS-ICP scan-to-local-map increments between keyframes at the
                sweep ends, each deskewed with the ekf's IMU-rate poses and registered from
                the ekf's motion since the previous scan
    2. scans    every scan kept as the LiDAR stage preprocessed it (deskewed to its sweep
                end, range-cropped, small clusters removed, downsampled), with its ground
                points: the floor belongs in the map
    3. place    each scan at its keyframe's smoothed pose (the fixed-lag smoother's final
                estimate), in the log's world frame
    4. anchor   each scan registered (GICP) to the map of the scans before it, from the
                previous scan's pose moved by the smoothed motion: the map stays anchored to
                the first scans instead of taking on the odometry's drift (lidar_mapping:
                the 90th percentile of map points' distance to the true surfaces 9.0 -> 7.5 cm,
                the 99th 15.7 -> 11.0 cm; docs/lidar.md)
    5. write    voxel downsampled, as PLY or PCD (open3d)

Why the graph and not KISS-ICP's own poses: over the 30 m loop of the simulated mapping log,
KISS-ICP alone tilts the map by ~0.5° (roll, pitch); the graph's keyframes keep roll and
pitch to ~0.07° with gravity from the IMU, but their yaw wanders by ±0.6°, which step 4
takes out (docs/lidar.md).

The map's frame is this log's world frame: a localisation run states where it starts in
it (``lidar.init_map_T_base``) or finds it by global registration.
"""

from __future__ import annotations

import logging
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fgquad.errors import LidarError

log = logging.getLogger(__name__)


@dataclass
class MapSummary:
    """What ``build_map`` wrote.

    Attributes:
        path: the map file.
        n_points: points in the map.
        extent_min, extent_max: the map's bounding box [m].
        n_scans: scans in the log; n_registered: scans placed in the map.
        n_anchored: placed scans registered to the map of the scans before them (step 4; the
            others, degenerate or too far off, kept their smoothed pose).
        scans_per_s: scans placed per second of wall time (the whole run included).
    """

    path: Path
    n_points: int
    extent_min: np.ndarray
    extent_max: np.ndarray
    n_scans: int
    n_registered: int
    n_anchored: int
    scans_per_s: float


def build_map(
    log_path: str | Path,
    config: Any,
    out_path: str | Path,
    voxel_m: float = 0.05,
    max_range_m: float = 30.0,
    progress: Callable[[float, str], Any] | None = None,
    anchor: bool = True,
) -> MapSummary:
    """Build a prior map from the log's ``/points`` (see the module docstring).

    Args:
        log_path: the MCAP log.
        config: the resolved configuration (robot, topics, the LiDAR's preprocessing).
        out_path: ``.ply`` or ``.pcd``.
        voxel_m: the map's voxel size [m].
        max_range_m: points further from the sensor are left out [m].
        progress: context-manager factory ``(total_s, label) -> callback(stamp_s)``.
        anchor: step 4 (else every scan stays at its keyframe's pose).

    Raises:
        LidarError: the log has no point clouds, or none could be placed.
    """
    from fgquad.estimators.base import make_estimators
    from fgquad.estimators.runner import run_estimators
    from fgquad.geometry import matrix_from_quat_xyzw, pose_matrix
    from fgquad.io.reader import LogReader
    from fgquad.lidar.open3d_loader import import_open3d
    from fgquad.lidar.preprocess import voxel_downsample
    from fgquad.pipeline import null_progress
    from fgquad.robot import load_robot

    out_path = Path(out_path)
    if out_path.suffix.lower() not in (".ply", ".pcd"):
        raise LidarError(f"--out {out_path}: the map must be a .ply or .pcd file")
    robot = load_robot(config.robot)
    reader = LogReader(log_path, config.topics, robot.foot_names, required=("imu", "joint_states"))
    if not reader.has("points"):
        raise LidarError(f"{Path(log_path).name}: no point clouds on {config.topics.points}")
    # 1.-2. LiDAR odometry in the graph; the LiDAR stage keeps its scans
    lidar = config.lidar.model_copy(deep=True)
    lidar.enabled, lidar.map, lidar.odometry = True, None, True
    # offline (stage.offline below): each result arrives one sweep period after its sweep end, however
    # long it took, so the same log gives the same map; the scans are processed in a worker meanwhile
    lidar.latency_s = lidar.worker_latency_s
    lidar.preprocess.range_crop.max_range_m = max(max_range_m, lidar.preprocess.range_crop.min_range_m + 1e-3)
    cfg = config.model_copy(update={"lidar": lidar})
    estimators, context = make_estimators(["graph"], cfg, robot)
    stage = context.shared.lidar
    stage.keep_scans = True
    stage.offline = True
    summary = reader.summary
    bar = progress or null_progress
    t0 = time.perf_counter()
    with bar(summary.duration_s, f"mapping {Path(log_path).name}") as tick:
        results, _ = run_estimators(reader, estimators, on_measurement=lambda t: tick(t - summary.start_s),
                                    front_ends=context.front_ends())
    keyframes = results.get("graph_keyframes")
    if keyframes is None or not keyframes.estimates or not stage.kept:
        raise LidarError(f"{Path(log_path).name}: no scan could be placed ({dict(stage.counters)})")
    # 3. each scan at its keyframe (the first IMU sample at or after its sweep end)
    base_T_lidar = np.asarray(robot.base_T_lidar, float)
    traj = keyframes.trajectory()
    placed: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # (world_T_lidar, points, registration points)
    for end_s, points, registration_points in stage.kept:
        k = int(np.searchsorted(traj.timestamps_s, end_s - 1e-9))
        if k >= len(traj.timestamps_s) or traj.timestamps_s[k] - end_s > 0.01:
            continue
        world_T_base = pose_matrix(matrix_from_quat_xyzw(traj.orientations_quat_xyzw[k]), traj.positions_xyz[k])
        placed.append((world_T_base @ base_T_lidar, voxel_downsample(points, voxel_m), registration_points))
    wall = time.perf_counter() - t0
    if not placed:
        raise LidarError(f"{Path(log_path).name}: no scan had a keyframe")
    # 4. anchored: each scan registered to the map of the scans before it, from the smoothed motion
    clouds, kept_smoothed = _anchor(placed, config.lidar.registration, voxel_m) if anchor else (
        [pts @ T[:3, :3].T + T[:3, 3] for T, pts, _ in placed], len(placed))
    wall = time.perf_counter() - t0
    points = voxel_downsample(np.concatenate(clouds), voxel_m)
    o3d = import_open3d()
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    out_path.parent.mkdir(parents=True, exist_ok=True)
    if not o3d.io.write_point_cloud(str(out_path), cloud):
        raise LidarError(f"{out_path}: could not be written")
    return MapSummary(out_path, len(points), points.min(axis=0), points.max(axis=0), stage.counters["scans"], len(clouds),
                      len(clouds) - kept_smoothed, len(clouds) / max(wall, 1e-9))


def _anchor(placed: list[tuple[np.ndarray, np.ndarray, np.ndarray]], registration: Any,
            voxel_m: float) -> tuple[list[np.ndarray], int]:
    """Step 4: scan k is registered (GICP) against the map of scans 0..k-1, from the previous
    scan's registered pose moved by the smoothed motion between the two; the map is rebuilt
    every ``rebuild_every`` scans. In a space the first scans already see (a room), the map
    stays anchored to them instead of accumulating the odometry's drift. A scan whose
    registration fails keeps the smoothed motion. Returns the clouds and how many scans (the
    first included) kept their smoothed pose."""
    from fgquad.geometry import invert_pose, pose_within
    from fgquad.lidar.preprocess import voxel_downsample
    from fgquad.lidar.registration import PointMap, register

    clouds: list[np.ndarray] = []
    counters: Counter[str] = Counter()
    target: PointMap | None = None
    previous: tuple[np.ndarray, np.ndarray] | None = None  # (smoothed pose, registered pose) of the previous scan
    pending: list[np.ndarray] = []
    for k, (smoothed, points, source) in enumerate(placed):
        pose = smoothed if previous is None else previous[1] @ invert_pose(previous[0]) @ smoothed
        if target is not None:
            result = register(voxel_downsample(points, registration.map_voxel_m), target, pose, "gicp", registration)
            degenerate = len(result.info.get("degenerate_directions", ())) > 0
            if (result.converged and result.fitness > 0.5 and not degenerate
                    and pose_within(invert_pose(pose) @ result.target_T_source, ANCHOR_MAX_M, ANCHOR_MAX_RAD)):
                pose = result.target_T_source
            else:
                counters["anchor_kept_smoothed"] += 1
        previous = (smoothed, pose)
        world = points @ pose[:3, :3].T + pose[:3, 3]
        clouds.append(world)
        pending.append(world)
        if target is None or k < 5 or len(pending) >= (25 if k < 200 else 100):
            base = [target.points] if target is not None else []
            target = PointMap(voxel_downsample(np.concatenate([*base, *pending]), max(voxel_m, registration.map_voxel_m)),
                              None, registration.normal_radius_m, registration.normal_max_nn)
            pending = []
    if counters:
        log.info("map: %d of %d scans kept their smoothed pose (degenerate or too large a correction)",
                 counters["anchor_kept_smoothed"], len(placed))
    return clouds, counters["anchor_kept_smoothed"] + 1


ANCHOR_MAX_M, ANCHOR_MAX_RAD = 0.1, np.deg2rad(1.0)  # nor one that moves a scan further from its smoothed motion
