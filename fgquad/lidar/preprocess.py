"""LiDAR preprocessing, the paper's order: deskew, range crop, ground removal, small-cluster removal, downsample.

Every step is a vectorised function on an (N, 3) array in the LiDAR frame (z up); ``Preprocessor``
runs the configured ones and records each step's point count and time (``PreprocessedScan``).

Ground removal uses Patchwork++ (``pypatchworkpp``): it installs as a wheel on Python 3.11, runs
in a few milliseconds on a VLP-16-sized scan and, unlike one RANSAC plane, follows a floor that
bends or steps (it fits a plane per polar patch). Its seeds are the lowest points of each patch,
so where the floor near the sensor is not seen it takes patches of a ceiling for ground; a point
above ``max_ground_z_m`` in the LiDAR frame is therefore never ground. ``method="ransac"`` is the
fallback: one open3d ``segment_plane`` on the points below the sensor, kept only when the plane
is near horizontal. The ground points are returned, for a height/tilt constraint.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from fgquad.errors import LidarError
from fgquad.lidar.config import GroundConfig, LidarPreprocessConfig
from fgquad.lidar.kernels import (
    apply_binned_poses,
    interpolated_poses,
    range_crop,
    voxel_centroids,
    voxel_cluster_sizes,
)
from fgquad.lidar.open3d_loader import import_open3d

log = logging.getLogger(__name__)

STEPS = ("deskew", "range_crop", "ground", "clusters", "downsample")


def as_points(points_xyz: Any, what: str = "cloud") -> np.ndarray:
    """(N, 3) float64 copy-free view of ``points_xyz``; raises LidarError on a bad shape or non-finite values."""
    points = np.asarray(points_xyz, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] < 3:
        raise LidarError(f"{what}: expected an (N, 3) point array, got shape {points.shape}")
    points = points[:, :3]
    if not np.all(np.isfinite(points)):
        raise LidarError(f"{what}: {int(np.sum(~np.isfinite(points).all(axis=1)))} points are NaN or infinite")
    return points


# ----------------------------------------------------------------------------- deskew


def deskew(points_xyz: np.ndarray, point_time_s: np.ndarray, poses_t: np.ndarray, world_T_lidar: np.ndarray,
           t_ref: float, bin_s: float = 0.0) -> np.ndarray:
    """Move every point into the LiDAR frame at ``t_ref``.

    Each point's sensor pose is interpolated at its time (slerp for the rotation, linear for the
    translation): ``lidar(t_ref)_p = world_T_lidar(t_ref)^-1 world_T_lidar(t_i) lidar(t_i)_p``.
    The poses must come from the estimator (IMU-propagated state), never from the truth.

    Args:
        points_xyz: (N, 3) points [m], each in the LiDAR frame at its own time.
        point_time_s: (N,) point times [s], on the clock of ``poses_t`` (e.g. since the sweep start).
        poses_t: (K,) strictly increasing pose times [s], K >= 2, spanning every point time.
        world_T_lidar: (K, 4, 4) LiDAR poses at ``poses_t``.
        t_ref: the time [s] whose LiDAR frame the output is in (within ``poses_t``).
        bin_s: 0: a pose per point (exact); else the points are grouped in bins of this length by
            their time and each bin moved by the pose at its centre (a VLP-16 sweep in 0.5 ms bins:
            200 poses instead of 28 800; the error is at most the motion over half a bin, 5 mm at
            2 rad/s and 10 m range).

    Raises:
        LidarError: mismatched shapes, unordered pose times, or times outside the poses.
    """
    points = as_points(points_xyz, "deskew points")
    times = np.asarray(point_time_s, dtype=np.float64).reshape(-1)
    poses_t = np.asarray(poses_t, dtype=np.float64).reshape(-1)
    world_T_lidar = np.asarray(world_T_lidar, dtype=np.float64)
    if len(times) != len(points):
        raise LidarError(f"deskew: {len(points)} points but {len(times)} point times")
    if len(poses_t) < 2 or world_T_lidar.shape != (len(poses_t), 4, 4):
        raise LidarError(f"deskew: need K >= 2 pose times and (K, 4, 4) poses, got {poses_t.shape} and {world_T_lidar.shape}")
    if np.any(np.diff(poses_t) <= 0):
        raise LidarError("deskew: pose times must be strictly increasing")
    tol = 1e-6
    if len(times) and (times.min() < poses_t[0] - tol or times.max() > poses_t[-1] + tol):
        raise LidarError(f"deskew: point times [{times.min():.4f}, {times.max():.4f}] s are outside the poses "
                         f"[{poses_t[0]:.4f}, {poses_t[-1]:.4f}] s")
    if not poses_t[0] - tol <= t_ref <= poses_t[-1] + tol:
        raise LidarError(f"deskew: t_ref {t_ref:.4f} s is outside the poses [{poses_t[0]:.4f}, {poses_t[-1]:.4f}] s")
    if bin_s > 0.0 and len(times):
        first = float(times.min())
        which = np.floor((times - first) / bin_s).astype(np.int64)
        n_bins = int(which.max()) + 1
        centres = np.clip(first + (np.arange(n_bins) + 0.5) * bin_s, poses_t[0], poses_t[-1])
        R_bins, t_bins = _ref_T_at(centres, poses_t, world_T_lidar, t_ref)
        return apply_binned_poses(points, which, R_bins, t_bins)
    rotations = Rotation.from_matrix(world_T_lidar[:, :3, :3])
    ref_R = Slerp(poses_t, rotations)([np.clip(t_ref, poses_t[0], poses_t[-1])]).as_matrix()[0]
    ref_t = np.array([np.interp(t_ref, poses_t, world_T_lidar[:, i, 3]) for i in range(3)])
    # slerp written out, one segment per point: R_i = R_k Exp(a_i log(R_k^T R_k+1)); scipy's Slerp
    # object costs ~1 us per query, this ~0.1 us (benchmarks/lidar_speed.py)
    k = np.clip(np.searchsorted(poses_t, times, side="right") - 1, 0, len(poses_t) - 2)
    alpha = np.clip((times - poses_t[k]) / (poses_t[k + 1] - poses_t[k]), 0.0, 1.0)
    steps = (rotations[:-1].inv() * rotations[1:]).as_rotvec()
    seg_R = np.einsum("ji,njk->nik", ref_R, world_T_lidar[:-1, :3, :3])  # ref_R^T R_k per segment
    moved = Rotation.from_rotvec(alpha[:, None] * steps[k]).apply(points)
    trans = world_T_lidar[k, :3, 3] + alpha[:, None] * (world_T_lidar[k + 1, :3, 3] - world_T_lidar[k, :3, 3])
    return np.einsum("nij,nj->ni", seg_R[k], moved) + (trans - ref_t) @ ref_R


def _ref_T_at(times: np.ndarray, poses_t: np.ndarray, world_T_lidar: np.ndarray,
              t_ref: float) -> tuple[np.ndarray, np.ndarray]:
    """lidar(t_ref)_T_lidar(t) at ``times`` as (N, 3, 3) rotations and (N, 3) translations (slerp, linear;
    ``kernels.interpolated_poses``, scipy's ``Slerp`` its twin)."""
    R, p = interpolated_poses(np.r_[np.clip(t_ref, poses_t[0], poses_t[-1]), times], poses_t,
                              np.ascontiguousarray(world_T_lidar[:, :3, :3]), np.ascontiguousarray(world_T_lidar[:, :3, 3]))
    ref_R_world = R[0].T
    return np.einsum("ij,njk->nik", ref_R_world, R[1:]), (p[1:] - p[0]) @ ref_R_world.T


def deskew_constant_velocity(points_xyz: np.ndarray, point_time_s: np.ndarray, start_T_end: np.ndarray,
                             sweep_duration_s: float, t_ref: float | None = None) -> np.ndarray:
    """Deskew under constant velocity over the sweep, from one relative motion.

    Args:
        points_xyz: (N, 3) points [m].
        point_time_s: (N,) seconds since the sweep start, in [0, sweep_duration_s].
        start_T_end: (4, 4) the LiDAR pose at the sweep end in the frame at its start.
        sweep_duration_s: sweep length [s] (0.1 s at 10 Hz).
        t_ref: output frame time [s] since the sweep start (default: the end of the sweep).
    """
    if sweep_duration_s <= 0:
        raise LidarError(f"deskew: sweep duration must be positive, got {sweep_duration_s}")
    poses = np.stack([np.eye(4), np.asarray(start_T_end, dtype=np.float64)])
    return deskew(points_xyz, point_time_s, np.array([0.0, sweep_duration_s]), poses,
                  sweep_duration_s if t_ref is None else t_ref)


# ----------------------------------------------------------------------------- crop, ground, clusters, voxels


def range_mask(points_xyz: np.ndarray, min_range_m: float, max_range_m: float) -> np.ndarray:
    """(N,) bool: points whose distance from the sensor is in [min_range_m, max_range_m]."""
    r2 = np.einsum("ij,ij->i", points_xyz, points_xyz)
    return (r2 >= min_range_m**2) & (r2 <= max_range_m**2)


class GroundSegmenter:
    """Ground points of a scan (Patchwork++ or one RANSAC plane); see the module docstring."""

    def __init__(self, config: GroundConfig, min_range_m: float = 0.5, max_range_m: float = 10.0) -> None:
        self.config = config
        self._patchwork = None
        if config.method == "patchworkpp":
            import pypatchworkpp

            params = pypatchworkpp.Parameters()
            params.verbose = False
            params.sensor_height = config.sensor_height_m
            params.min_range = min_range_m
            params.max_range = max_range_m
            with _quiet_stdout():  # its constructor prints a banner whatever params.verbose says
                self._patchwork = pypatchworkpp.patchworkpp(params)

    def __call__(self, points_xyz: np.ndarray) -> np.ndarray:
        """(N,) bool mask of the ground points."""
        ground = np.zeros(len(points_xyz), dtype=bool)
        if len(points_xyz) < 10:
            return ground
        if self._patchwork is None:
            return self._ransac(points_xyz)
        # only the points that may be ground go in: the rest never are (module docstring), and
        # Patchwork++'s time grows with its input (half a VLP-16 sweep is above the sensor)
        below = np.flatnonzero(points_xyz[:, 2] <= self.config.max_ground_z_m)
        if len(below) < 10:
            return ground
        self._patchwork.estimateGround(np.hstack([points_xyz[below], np.zeros((len(below), 1))]))
        ground[below[np.asarray(self._patchwork.getGroundIndices(), dtype=np.int64)]] = True
        return ground

    def _ransac(self, points_xyz: np.ndarray) -> np.ndarray:
        o3d = import_open3d()
        c = self.config
        ground = np.zeros(len(points_xyz), dtype=bool)
        below = np.flatnonzero(points_xyz[:, 2] <= c.max_ground_z_m)
        if len(below) < 10:
            return ground
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points_xyz[below]))
        o3d.utility.random.seed(c.seed)
        plane, inliers = cloud.segment_plane(c.ransac_distance_m, 3, c.ransac_iterations)
        normal = np.asarray(plane[:3]) / np.linalg.norm(plane[:3])
        if abs(normal[2]) < np.cos(np.radians(c.max_tilt_deg)):
            log.debug("RANSAC ground plane rejected: normal %s is %.0f deg from vertical", normal,
                      np.degrees(np.arccos(abs(normal[2]))))
            return ground
        ground[below[np.asarray(inliers, dtype=np.int64)]] = True
        return ground


@contextlib.contextmanager
def _quiet_stdout() -> Iterator[None]:
    """Silence C++ output to the process's stdout (file descriptor 1)."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def small_cluster_mask(points_xyz: np.ndarray, min_points: int, voxel_m: float) -> np.ndarray:
    """(N,) bool: points in clusters of at least ``min_points`` points.

    Clusters are the connected components of the occupied voxels (edge ``voxel_m``) under the
    26-neighbourhood (``kernels.voxel_cluster_sizes``: a hash table and union-find, no sort).
    """
    if len(points_xyz) == 0:
        return np.zeros(0, dtype=bool)
    return voxel_cluster_sizes(np.floor(points_xyz / voxel_m).astype(np.int64)) >= min_points


def voxel_downsample(points_xyz: np.ndarray, voxel_m: float) -> np.ndarray:
    """The centroid of the points in each occupied voxel (open3d ``voxel_down_sample``)."""
    if len(points_xyz) == 0:
        return points_xyz.reshape(0, 3)
    o3d = import_open3d()
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points_xyz))
    return np.asarray(cloud.voxel_down_sample(voxel_m).points)


# ----------------------------------------------------------------------------- the pipeline


@dataclass(frozen=True, slots=True)
class SweepMotion:
    """The LiDAR's motion over a sweep, from the estimator: poses at times on the per-point clock."""

    poses_t: np.ndarray
    world_T_lidar: np.ndarray
    t_ref: float


@dataclass(slots=True)
class PreprocessedScan:
    """A preprocessed scan in the LiDAR frame (at ``t_ref`` when deskewed).

    ``counts`` holds the number of points after each step (``"input"`` first, then ``STEPS``;
    a disabled or skipped step keeps the count), ``times_s`` each step's time [s].
    """

    points: np.ndarray
    ground_points: np.ndarray
    counts: dict[str, int] = field(default_factory=dict)
    times_s: dict[str, float] = field(default_factory=dict)


class Preprocessor:
    """Runs the configured preprocessing steps on one scan at a time."""

    def __init__(self, config: LidarPreprocessConfig | None = None) -> None:
        self.config = config or LidarPreprocessConfig()
        c = self.config
        self._ground = GroundSegmenter(c.ground, c.range_crop.min_range_m, c.range_crop.max_range_m) if c.ground.enabled else None

    def __call__(self, scan: Any, motion: SweepMotion | None = None) -> PreprocessedScan:
        """Preprocess ``scan``: a ``fgquad.measurements.PointCloud`` or an (N, 3) array.

        Deskewing needs both ``motion`` and the scan's per-point times (``deskew.time_field``).

        Raises:
            LidarError: a malformed or non-finite cloud, or point times outside ``motion``.
        """
        points = as_points(getattr(scan, "points_xyz", scan), "scan")
        times = (getattr(scan, "fields", None) or {}).get(self.config.deskew.time_field)
        out = PreprocessedScan(points=points, ground_points=np.zeros((0, 3)), counts={"input": len(points)})
        self._timed(out, "deskew", lambda p: self._deskew(p, times, motion))
        self._timed(out, "range_crop", self._crop)
        self._timed(out, "ground", lambda p: self._remove_ground(p, out))
        self._timed(out, "clusters", self._remove_small_clusters)
        self._timed(out, "downsample", self._downsample)
        return out

    @staticmethod
    def _timed(out: PreprocessedScan, name: str, fn: Any) -> None:
        t0 = time.perf_counter()
        out.points = fn(out.points)
        out.times_s[name] = time.perf_counter() - t0
        out.counts[name] = len(out.points)

    def _deskew(self, points: np.ndarray, times: Any, motion: SweepMotion | None) -> np.ndarray:
        if not self.config.deskew.enabled or motion is None or times is None:
            return points
        return deskew(points, times, motion.poses_t, motion.world_T_lidar, motion.t_ref, self.config.deskew.bin_s)

    def _crop(self, points: np.ndarray) -> np.ndarray:
        c = self.config.range_crop
        return range_crop(np.ascontiguousarray(points, dtype=np.float64), c.min_range_m, c.max_range_m) if c.enabled else points

    def _remove_ground(self, points: np.ndarray, out: PreprocessedScan) -> np.ndarray:
        if self._ground is None:
            return points
        ground = self._ground(points)
        out.ground_points = points[ground]
        return points[~ground]

    def _remove_small_clusters(self, points: np.ndarray) -> np.ndarray:
        c = self.config.clusters
        return points[small_cluster_mask(points, c.min_points, c.voxel_m)] if c.enabled else points

    def _downsample(self, points: np.ndarray) -> np.ndarray:
        c = self.config.downsample  # open3d's centroids (voxel_downsample) in first-met order (docs/lidar_speed.md)
        return voxel_centroids(np.ascontiguousarray(points, dtype=np.float64), c.voxel_m) if c.enabled else points
