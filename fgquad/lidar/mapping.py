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
    5. denoise  voxel downsampled, then each point projected onto the plane of its
                neighbourhood where that is planar: the range noise makes a wall a shell
                ±9 cm thick, and the projection makes it a surface again (lidar_mapping:
                p90 7.5 -> 3.8 cm; ``project_to_local_planes``)
    6. write    as PLY or PCD (open3d)

Why the graph and not KISS-ICP's own poses: over the 30 m loop of the simulated mapping log,
KISS-ICP alone tilts the map by ~0.5° (roll, pitch); the graph's keyframes keep roll and
pitch to ~0.07° with gravity from the IMU, but their yaw wanders by ±0.6°, which step 4
takes out (docs/lidar.md).

The map's frame is this log's world frame: a localisation run states where it starts in
it (``lidar.init_map_T_base``) or finds it by global registration.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fgquad.errors import LidarError

log = logging.getLogger(__name__)

# step 5 (project_to_local_planes; chosen on lidar_mapping's map, docs/lidar.md)
DENOISE_RADIUS_M = 0.2  # the neighbourhood [m]
DENOISE_BANDWIDTH_M = 0.1  # its Gaussian weight's σ in the distance: as wide as the range noise's ±3σ shell [m]
DENOISE_MAX_NN = 200  # at most this many neighbours (a 5 cm voxel map has ~150 within 0.2 m of a wall point)
DENOISE_INLIER_M = 0.09  # Tukey's bound on the distance to the plane: 3σ of the VLP-16's range noise [m]
DENOISE_ITERATIONS = 3  # reweighted fits after the first
DENOISE_PLANARITY = 0.3  # planar: the smallest covariance eigenvalue below this times the middle one
DENOISE_MIN_NEIGHBOURS = 6  # fewer neighbours fit no plane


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
    denoise: bool = True,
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
        denoise: step 5.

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
    placed: list[tuple[np.ndarray, np.ndarray]] = []  # (world_T_lidar, points)
    for end_s, points in stage.kept:
        k = int(np.searchsorted(traj.timestamps_s, end_s - 1e-9))
        if k >= len(traj.timestamps_s) or traj.timestamps_s[k] - end_s > 0.01:
            continue
        world_T_base = pose_matrix(matrix_from_quat_xyzw(traj.orientations_quat_xyzw[k]), traj.positions_xyz[k])
        placed.append((world_T_base @ base_T_lidar, voxel_downsample(points, voxel_m)))
    if not placed:
        raise LidarError(f"{Path(log_path).name}: no scan had a keyframe")
    # 4. anchored: each scan registered to the map of the scans before it, from the smoothed motion
    # the estimators are done, so the anchoring has the machine: small_gicp on up to 4 threads (1.4x on
    # 2 cores, same poses to 1e-13; one thread is the per-scan default because OpenMP spin-waits when
    # another job holds the other core)
    registration = config.lidar.registration.model_copy(deep=True)
    registration.gicp.num_threads = max(registration.gicp.num_threads, min(4, len(os.sched_getaffinity(0))))
    poses, kept_smoothed = _anchor(placed, registration, voxel_m) if anchor else (
        [T for T, _ in placed], len(placed))
    clouds = [pts @ T[:3, :3].T + T[:3, 3] for (_, pts), T in zip(placed, poses)]
    points = voxel_downsample(np.concatenate(clouds), voxel_m)
    # 5. denoised: each point onto the plane of its neighbourhood, where that is planar
    if denoise:
        points = project_to_local_planes(points)
    wall = time.perf_counter() - t0
    o3d = import_open3d()
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    out_path.parent.mkdir(parents=True, exist_ok=True)
    if not o3d.io.write_point_cloud(str(out_path), cloud):
        raise LidarError(f"{out_path}: could not be written")
    return MapSummary(out_path, len(points), points.min(axis=0), points.max(axis=0), stage.counters["scans"], len(clouds),
                      len(clouds) - kept_smoothed, len(clouds) / max(wall, 1e-9))


def _anchor(placed: list[tuple[np.ndarray, np.ndarray]], registration: Any,
            voxel_m: float) -> tuple[list[np.ndarray], int]:
    """Step 4: scan k is registered (GICP) against the map of scans 0..k-1, from the previous
    scan's registered pose moved by the smoothed motion between the two; the map is rebuilt
    every ``rebuild_every`` scans. In a space the first scans already see (a room), the map
    stays anchored to them instead of accumulating the odometry's drift. A scan whose
    registration fails keeps the smoothed motion. Returns the scans' world_T_lidar and how
    many scans (the first included) kept their smoothed pose."""
    from fgquad.geometry import invert_pose
    from fgquad.lidar.preprocess import voxel_downsample
    from fgquad.lidar.registration import PointMap

    poses: list[np.ndarray] = []
    kept_smoothed = 0
    target: PointMap | None = None
    previous: tuple[np.ndarray, np.ndarray] | None = None  # (smoothed pose, registered pose) of the previous scan
    pending: list[np.ndarray] = []
    for k, (smoothed, points) in enumerate(placed):
        pose = smoothed if previous is None else previous[1] @ invert_pose(previous[0]) @ smoothed
        if target is not None:
            registered = _register_to(points, target, pose, registration, ANCHOR_MAX_M, ANCHOR_MAX_RAD)
            kept_smoothed += registered is None
            pose = pose if registered is None else registered
        previous = (smoothed, pose)
        poses.append(pose)
        pending.append(points @ pose[:3, :3].T + pose[:3, 3])
        if target is None or k < 5 or len(pending) >= (25 if k < 200 else 100):
            base = [target.points] if target is not None else []
            target = PointMap(voxel_downsample(np.concatenate([*base, *pending]), max(voxel_m, registration.map_voxel_m)),
                              None, registration.normal_radius_m, registration.normal_max_nn)
            pending = []
    if kept_smoothed:
        log.info("map: %d of %d scans kept their smoothed pose (degenerate or too large a correction)",
                 kept_smoothed, len(placed))
    return poses, kept_smoothed + 1


def project_to_local_planes(points_xyz: np.ndarray, radius_m: float = DENOISE_RADIUS_M,
                            bandwidth_m: float = DENOISE_BANDWIDTH_M, max_nn: int = DENOISE_MAX_NN,
                            inlier_m: float = DENOISE_INLIER_M, iterations: int = DENOISE_ITERATIONS,
                            planarity: float = DENOISE_PLANARITY, chunk: int = 20_000) -> np.ndarray:
    """Each point moved onto the plane of its neighbourhood, where that is planar; other points
    stay where they are.

    The plane is a weighted least-squares fit over the neighbours within ``radius_m`` (at most
    ``max_nn``): Gaussian weights in the distance (``bandwidth_m``), and ``iterations`` rounds of
    Tukey weights in the distance to the plane so far (zero beyond ``inlier_m``), so that near a
    corner the other surface drops out of the fit. Planar: the smallest eigenvalue of the
    weighted covariance below ``planarity`` times the middle one. Structure lower than the
    noise band (a step under ~0.2 m) is flattened with it (docs/lidar.md).

    Why: a voxel map of noisy scans is a shell, not a surface. The range noise lies along the
    ray, so a wall seen face-on is spread ±3σ across itself, and the voxel centroids keep one
    point per occupied voxel of that spread. The numbers (lidar_mapping's map, corners, pillars,
    steps) are in docs/lidar.md; ``tests/test_lidar_map.py`` holds the shapes. The work is
    ``kernels.plane_projection``, ``chunk`` points' neighbourhoods at a time (memory).
    """
    from fgquad.lidar.kernels import plane_projection

    points = np.ascontiguousarray(points_xyz, dtype=np.float64)
    out = points.copy()
    for start, dist, idx in _neighbourhoods(points, radius_m, max_nn, chunk):
        # the kernel reads the neighbours of the chunk's points from the whole cloud
        out[start:start + len(idx)] = plane_projection(points, start, idx, dist, bandwidth_m, inlier_m, iterations,
                                                       planarity, DENOISE_MIN_NEIGHBOURS)
    return out


def project_to_local_planes_numpy(points_xyz: np.ndarray, radius_m: float = DENOISE_RADIUS_M,
                                  bandwidth_m: float = DENOISE_BANDWIDTH_M, max_nn: int = DENOISE_MAX_NN,
                                  inlier_m: float = DENOISE_INLIER_M, iterations: int = DENOISE_ITERATIONS,
                                  planarity: float = DENOISE_PLANARITY, chunk: int = 20_000) -> np.ndarray:
    """The numpy twin of ``project_to_local_planes`` (``kernels.plane_projection``): every
    neighbourhood's weighted moments at once, one (n, k) product each."""
    points = np.asarray(points_xyz, dtype=np.float64)
    out = points.copy()
    for start, dist, idx in _neighbourhoods(points, radius_m, max_nn, chunk):
        p = points[start:start + len(idx)]
        found = np.isfinite(dist)
        w_distance = np.where(found, np.exp(-0.5 * (np.where(found, dist, 0.0) / bandwidth_m) ** 2), 0.0)
        nbrs = points[np.where(found, idx, 0)]
        local = [np.ascontiguousarray(nbrs[:, :, i] - p[:, i, None]) for i in range(3)]  # the neighbours about the point
        w = w_distance
        for k in range(iterations + 1):
            total = w.sum(axis=1)
            wl = [w * c for c in local]
            centroid = np.stack([x.sum(axis=1) for x in wl], axis=1) / total[:, None]  # about the point
            cov = np.empty((len(p), 3, 3))
            for i in range(3):
                for j in range(i, 3):
                    cov[:, i, j] = cov[:, j, i] = (wl[i] * local[j]).sum(axis=1) / total - centroid[:, i] * centroid[:, j]
            eigenvalues, eigenvectors = np.linalg.eigh(cov)
            normal = eigenvectors[:, :, 0]
            offset = -np.einsum("nd,nd->n", centroid, normal)  # the point's distance to the plane
            if k < iterations:  # Tukey's biweight in the distance to this plane
                r = local[0] * normal[:, 0, None] + local[1] * normal[:, 1, None] + local[2] * normal[:, 2, None] + offset[:, None]
                u = np.clip(1.0 - (r / inlier_m) ** 2, 0.0, None)
                w = w_distance * u * u + 1e-12 * w_distance  # a neighbourhood never loses every weight
        planar = (found.sum(axis=1) >= DENOISE_MIN_NEIGHBOURS) & (eigenvalues[:, 0] < planarity * eigenvalues[:, 1])
        out[start:start + len(idx)][planar] -= offset[planar, None] * normal[planar]
    return out


def _neighbourhoods(points: np.ndarray, radius_m: float, max_nn: int, chunk: int) -> Iterator[tuple[int, np.ndarray, np.ndarray]]:
    """(first index, (n, k) distances, (n, k) indices) of the points' neighbours within ``radius_m``
    (at most ``max_nn``; scipy's inf and len(points) where there are fewer), ``chunk`` points at a time."""
    from scipy.spatial import cKDTree

    if len(points) < DENOISE_MIN_NEIGHBOURS:
        return
    tree = cKDTree(points)
    k = min(max_nn, len(points))
    for start in range(0, len(points), chunk):
        dist, idx = tree.query(points[start:start + chunk], k=k, distance_upper_bound=radius_m, workers=-1)
        yield start, dist.reshape(-1, k), idx.reshape(-1, k).astype(np.int64)


def _register_to(points: np.ndarray, target: Any, pose: np.ndarray, registration: Any, max_m: float,
                 max_rad: float) -> np.ndarray | None:
    """The scan's pose registered (GICP) to ``target`` from ``pose``, or None when the registration
    did not converge, matched too little, is degenerate or moves the scan too far."""
    from fgquad.geometry import invert_pose, pose_within
    from fgquad.lidar.preprocess import voxel_downsample
    from fgquad.lidar.registration import register

    result = register(voxel_downsample(points, registration.map_voxel_m), target, pose, "gicp", registration)
    degenerate = len(result.info.get("degenerate_directions", ())) > 0
    if (result.converged and result.fitness > 0.5 and not degenerate
            and pose_within(invert_pose(pose) @ result.target_T_source, max_m, max_rad)):
        return result.target_T_source
    return None


ANCHOR_MAX_M, ANCHOR_MAX_RAD = 0.1, np.deg2rad(1.0)  # nor one that moves a scan further from its smoothed motion
