"""Scan-to-map localisation and map-free LiDAR odometry, as the front end's LiDAR stage uses them.

:class:`MapLocaliser` registers a preprocessed scan against the prior map from the
predicted pose (NDT or GICP, ``fgquad.lidar.registration``), after finding once where the
estimators' world sits in the map (``map_T_world``). :class:`KissOdometry` runs KISS-ICP's
scan-to-local-map registration, with the estimate's motion as its initial guess, and
gives each increment a covariance from the point-to-plane Hessian against KISS-ICP's
local map.
"""

from __future__ import annotations

import logging
from collections import Counter
from typing import Any

import numpy as np

from fgquad.geometry import invert_pose, pose_within
from fgquad.lidar import registration as reg

log = logging.getLogger(__name__)


class MapLocaliser:
    """NDT/GICP of each scan against the prior map, around the predicted pose.

    A given start (``init_map_T_lidar``) is refined by registering the first scan from it,
    and kept as given if that moves it by more than ``REFINE_MAX_M`` / ``REFINE_MAX_RAD``.

    Args:
        point_map: the prior map (``registration.PointMap``), in the map frame.
        method: ``ndt`` or ``gicp``.
        config: the registration settings (``fgquad.lidar.config.RegistrationConfig``).
        crop_radius_m: the map is cropped to this radius around the prediction [m].
        init_map_T_lidar: the first scan's LiDAR pose in the map if known (a start on a
            marked spot), else None: global registration of the first scans.
        max_global_attempts: scans tried for the global registration before giving up.
        global_config: ``fgquad.lidar.config.GlobalRegistrationConfig``.
    """

    REFINE_MAX_M = 0.3
    REFINE_MAX_RAD = 0.1

    def __init__(
        self,
        point_map: Any,
        method: str = "ndt",
        config: Any = None,
        crop_radius_m: float = 15.0,
        init_map_T_lidar: np.ndarray | None = None,
        max_global_attempts: int = 20,
        global_config: Any = None,
    ) -> None:
        self.map = point_map
        self.method = method
        self.config = config
        self.crop_radius = crop_radius_m
        self.init_map_T_lidar = init_map_T_lidar
        self.max_global_attempts = max_global_attempts
        self.global_config = global_config
        self.map_T_world: np.ndarray | None = None
        self._crop: tuple[np.ndarray, Any] | None = None  # (centre, the map around it)
        self.counters: Counter[str] = Counter()

    def prepare(self) -> None:
        """Build the map's matching structures (KD-tree, GICP covariances or NDT Gaussians) and load the
        registration kernels now, not in the first scan (0.5 s on lidar_room's map, and the kernels'
        compilation on a first run after install): one registration of a piece of the map against
        itself. Nothing the localisation keeps changes (its crop, counters, map frame)."""
        points = self.map.points
        if len(points) < 10:
            return
        local = self.map.crop(points[len(points) // 2], self.crop_radius)
        source = np.ascontiguousarray(local.points[:: max(1, len(local) // 2000)])  # laid out as a scan's points
        reg.register(source, local, np.eye(4), method=self.method, config=self.config)

    def localise(
        self, points: np.ndarray, world_T_lidar: np.ndarray, stamp_s: float
    ) -> tuple[np.ndarray, np.ndarray, float, float, np.ndarray] | None:
        """(world_T_lidar measured, its 6x6 covariance [δθ, δt] right, fitness, inlier RMSE, Hessian eigenvalues), or None."""
        if self.map_T_world is None and not self._initialise(points, world_T_lidar, stamp_s):
            return None
        guess = self.map_T_world @ world_T_lidar
        result = reg.register(points, self._local_map(guess[:3, 3]), guess, method=self.method, config=self.config)
        if not result.converged:
            self.counters["registration_not_converged"] += 1
            return None
        world_T_lidar_measured = invert_pose(self.map_T_world) @ result.target_T_source
        # a right perturbation of map_T_lidar is one of world_T_lidar too (map_T_world is fixed)
        return world_T_lidar_measured, result.covariance, result.fitness, result.inlier_rmse, np.asarray(result.hessian_eigenvalues)

    def _local_map(self, center: np.ndarray) -> Any:
        """The map within ``crop_radius_m`` of a point near ``center``: cropped again only once the
        prediction has moved a third of the radius from the last crop's centre, so the target's
        structures (KD-tree, normals, GICP covariances) are built once per crop, not per scan."""
        crop = self._crop
        if crop is None or np.linalg.norm(center - crop[0]) > self.crop_radius / 3.0:
            crop = self._crop = (np.array(center, float), self.map.crop(center, self.crop_radius))
            self.counters["map_crops"] += 1
        return crop[1]

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = dict(self.counters)
        if self.map_T_world is not None:
            out["map_T_world"] = self.map_T_world.tolist()
        return out

    def _initialise(self, points: np.ndarray, world_T_lidar: np.ndarray, stamp_s: float) -> bool:
        """map_T_world from the given start pose, or from a confident global registration."""
        if self.init_map_T_lidar is not None:  # refined by a registration from it: a marked spot is good to a few cm
            guess = self.init_map_T_lidar
            result = reg.register(points, self._local_map(guess[:3, 3]), guess, method=self.method, config=self.config)
            refined = result.converged and pose_within(invert_pose(result.target_T_source) @ guess, self.REFINE_MAX_M, self.REFINE_MAX_RAD)
            self.map_T_world = (result.target_T_source if refined else guess) @ invert_pose(world_T_lidar)
            self.counters["map_init_given"] += 1
            self.counters["map_init_refined"] += int(refined)
            return True
        if self.counters["global_attempts"] >= self.max_global_attempts:
            return False
        self.counters["global_attempts"] += 1
        source_up = world_T_lidar[:3, :3].T @ np.array([0.0, 0.0, 1.0])  # the world's z is up (gravity-aligned)
        found = reg.global_register(points, self.map, config=self.global_config, registration_config=self.config,
                                    source_up=source_up)
        result = found.registration
        if not found.confident:
            self.counters["global_rejected"] += 1
            log.debug("lidar: global registration at t=%.2f s not confident: %s", stamp_s, found.reason)
            if self.counters["global_attempts"] == self.max_global_attempts:
                log.warning("lidar: no confident global registration against the map in %d scans (the last: %s); LiDAR unused",
                            self.max_global_attempts, found.reason)
            return False
        self.map_T_world = result.target_T_source @ invert_pose(world_T_lidar)
        self.counters["map_init_global"] += 1
        log.info("lidar: located in the map by global registration at t=%.2f s (fitness %.2f)", stamp_s, result.fitness)
        return True


class KissOdometry:
    """KISS-ICP scan-to-local-map odometry of the LiDAR; each increment with a Hessian covariance.

    Args:
        voxel_size_m: KISS-ICP's voxel size [m].
        max_range_m, min_range_m: KISS-ICP's range limits [m].
        registration: settings of the Hessian covariance (``RegistrationConfig``).
    """

    def __init__(self, voxel_size_m: float = 0.25, max_range_m: float = 30.0, min_range_m: float = 0.3, registration: Any = None) -> None:
        from kiss_icp.config import KISSConfig
        from kiss_icp.kiss_icp import KissICP

        config = KISSConfig()
        config.data.deskew = False  # the front end deskews with the estimate's motion
        config.data.max_range = max_range_m
        config.data.min_range = min_range_m
        config.mapping.voxel_size = voxel_size_m
        self.kiss = KissICP(config)
        self.voxel_m = voxel_size_m
        self.registration = registration
        self._started = False

    def register(self, points: np.ndarray, prior_delta: np.ndarray | None) -> tuple[np.ndarray, np.ndarray] | None:
        """Register one deskewed scan; (lidar(previous)_T_lidar(this), 6x6 covariance) from the second scan on."""
        kiss = self.kiss
        if prior_delta is not None:
            kiss.last_delta = prior_delta  # the estimate's motion since the previous scan is the initial guess
        before = kiss.last_pose.copy()
        kiss.register_frame(np.ascontiguousarray(points, dtype=np.float64), np.zeros(len(points)))
        if not self._started:
            self._started = True
            return None
        delta = invert_pose(before) @ kiss.last_pose
        local = reg.PointMap(np.asarray(kiss.local_map.point_cloud()), self.voxel_m)
        evaluated = reg.evaluate(points, local, kiss.last_pose, self.registration)
        if not evaluated.converged:
            return None
        return delta, evaluated.covariance
