"""``fgquad map``: a prior LiDAR map from a log, for scan-to-map localisation in other runs.

    1. stream   the log through the proprioceptive front end and ekf (no LiDAR in them):
                their IMU-rate poses deskew every scan and give KISS-ICP its motion prior
    2. scans    each scan deskewed to its sweep end and range-cropped (no ground removal:
                the floor belongs in the map), then KISS-ICP scan-to-local-map registration
                from the ekf's motion since the previous scan
    3. map      every registered scan in the log's world frame (the ekf's, in which the
                first scan's KISS-ICP frame sits at the ekf's first LiDAR pose), voxel
                downsampled; written as PLY or PCD (open3d)

The map's frame is this log's world frame: a localisation run states where it starts in
it (``lidar.init_map_T_base``) or finds it by global registration.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fgquad.errors import LidarError
from fgquad.lidar.localiser import KissOdometry

log = logging.getLogger(__name__)


@dataclass
class MapSummary:
    """What ``build_map`` wrote.

    Attributes:
        path: the map file.
        n_points: points in the map.
        extent_min, extent_max: the map's bounding box [m].
        n_scans: scans in the log; n_registered: scans that made it into the map.
        scans_per_s: registered scans per second of wall time.
    """

    path: Path
    n_points: int
    extent_min: np.ndarray
    extent_max: np.ndarray
    n_scans: int
    n_registered: int
    scans_per_s: float


class MapRecorder(KissOdometry):
    """KISS-ICP odometry that also keeps every registered scan, in the world frame of the first scan's estimate."""

    def __init__(self, voxel_size_m: float, map_voxel_m: float, **kwargs: Any) -> None:
        super().__init__(voxel_size_m, **kwargs)
        self.map_voxel_m = map_voxel_m
        self.world_T_odom: np.ndarray | None = None
        self.clouds: list[np.ndarray] = []

    def register(self, points: np.ndarray, prior_delta: np.ndarray | None, world_T_lidar: np.ndarray | None = None) -> Any:
        from fgquad.lidar.preprocess import voxel_downsample

        out = super().register(points, prior_delta, world_T_lidar)
        if self.world_T_odom is None:
            self.world_T_odom = np.eye(4) if world_T_lidar is None else np.asarray(world_T_lidar, float)
        T = self.world_T_odom @ self.kiss.last_pose
        local = voxel_downsample(np.asarray(points, float), self.map_voxel_m)
        self.clouds.append(local @ T[:3, :3].T + T[:3, 3])
        return out


def build_map(
    log_path: str | Path,
    config: Any,
    out_path: str | Path,
    voxel_m: float = 0.05,
    max_range_m: float = 30.0,
    progress: Callable[[float, str], Any] | None = None,
) -> MapSummary:
    """Build a prior map from the log's ``/points`` (see the module docstring).

    Args:
        log_path: the MCAP log.
        config: the resolved configuration (robot, topics, the LiDAR's preprocessing).
        out_path: ``.ply`` or ``.pcd``.
        voxel_m: the map's voxel size [m].
        max_range_m: points further from the sensor are left out [m].
        progress: context-manager factory ``(total_s, label) -> callback(stamp_s)``.

    Raises:
        LidarError: the log has no point clouds, or none could be registered.
    """
    import time

    from fgquad.estimators.context import SharedFrontEnd
    from fgquad.estimators.ekf import make_ekf_filter
    from fgquad.frontend.frontend import make_frontend
    from fgquad.frontend.lidar_stage import LidarStage
    from fgquad.io.reader import LogReader
    from fgquad.lidar.open3d_loader import import_open3d
    from fgquad.lidar.preprocess import Preprocessor, voxel_downsample
    from fgquad.robot import load_robot

    out_path = Path(out_path)
    if out_path.suffix.lower() not in (".ply", ".pcd"):
        raise LidarError(f"--out {out_path}: the map must be a .ply or .pcd file")
    robot = load_robot(config.robot)
    reader = LogReader(log_path, config.topics, robot.foot_names, required=("imu", "joint_states"))
    if not reader.has("points"):
        raise LidarError(f"{Path(log_path).name}: no point clouds on {config.topics.points}")
    # 1.-2. the proprioceptive ekf's poses deskew; KISS-ICP registers; the recorder keeps the scans
    pre = config.lidar.preprocess.model_copy(deep=True)
    pre.range_crop.max_range_m = max(max_range_m, pre.range_crop.min_range_m + 1e-3)
    pre.ground.enabled = pre.clusters.enabled = pre.downsample.enabled = False
    recorder = MapRecorder(config.lidar.odometry_voxel_m, voxel_m, max_range_m=max_range_m, registration=config.lidar.registration,
                           covariance=False)
    stage = LidarStage(np.asarray(robot.base_T_lidar, float), Preprocessor(pre), odometry=recorder, latency_s=0.0)
    shared = SharedFrontEnd(make_frontend(config, robot), make_ekf_filter(config, robot), stage)
    summary = reader.summary
    t0 = time.perf_counter()
    bar = progress or _null_progress
    with bar(summary.duration_s, f"mapping {Path(log_path).name}") as tick:
        for m in reader:
            shared.step(m)
            tick(m.stamp_s - summary.start_s)
    wall = time.perf_counter() - t0
    if not recorder.clouds:
        raise LidarError(f"{Path(log_path).name}: no scan could be registered ({dict(stage.counters)})")
    # 3.
    points = voxel_downsample(np.concatenate(recorder.clouds), voxel_m)
    o3d = import_open3d()
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    out_path.parent.mkdir(parents=True, exist_ok=True)
    if not o3d.io.write_point_cloud(str(out_path), cloud):
        raise LidarError(f"{out_path}: could not be written")
    return MapSummary(out_path, len(points), points.min(axis=0), points.max(axis=0), stage.counters["scans"], len(recorder.clouds),
                      len(recorder.clouds) / max(wall, 1e-9))


class _null_progress:
    def __init__(self, total_s: float, label: str) -> None:
        pass

    def __enter__(self) -> Callable[[float], None]:
        return lambda _t: None

    def __exit__(self, *exc: object) -> None:
        return None
