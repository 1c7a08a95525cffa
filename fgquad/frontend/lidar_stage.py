"""The front end's LiDAR stage: scans in, scan-to-map poses (or scan-to-scan odometry) out, late.

Per ``/points`` message (DESIGN, "Data flow"; the paper's LiDAR pipeline):

    1. announce   a :class:`LidarScan` at once (the graph puts a keyframe at the sweep end)
    2. wait       until the state estimate has reached the sweep's end: deskewing needs the
                  motion over the whole sweep, from the estimator's IMU-propagated poses
    3. deskew     every point to the sweep end (``fgquad.lidar.preprocess.deskew``)
    4. preprocess range crop, ground removal, small clusters, downsample
    5. register   scan to map: NDT or GICP from the predicted pose, against the map cropped
                  around it; without a map, KISS-ICP scan-to-local-map odometry
    6. gate       fitness and the Mahalanobis distance from the prediction; rejected results
                  are counted and go nowhere
    7. deliver    the result (:class:`LidarPose` / :class:`LidarDelta`) becomes available
                  ``latency`` after the sweep end in log time: the measured wall time of
                  steps 3-6, or a configured latency. ``poll(now)`` hands out what is
                  available by ``now``; an output at t never uses a scan not finished by t.

Frames: the estimators' world ``w`` is the frame the ekf starts in; the map's frame ``m``
is the mapping run's world. ``map_T_world`` is found once, from the first scan: from a
given start pose in the map (``init_map_T_base``, the robot starts on a marked spot) or by
global registration of the scan against the map (FPFH + RANSAC refined by NDT; an
ambiguous match is rejected and the next scan tried).
"""

from __future__ import annotations

import logging
import time
from collections import Counter, deque
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from fgquad.errors import LidarError
from fgquad.frontend.samples import LidarDelta, LidarPose, LidarResult, LidarScan
from fgquad.geometry import (
    invert_pose,
    matrix_from_quat_xyzw,
    pose_adjoint,
    pose_matrix,
    rpy_matrix,
    so3_log,
)
from fgquad.lidar.preprocess import SweepMotion

if TYPE_CHECKING:
    from fgquad.config import FgquadConfig
    from fgquad.estimators.base import StateEstimate
    from fgquad.measurements import PointCloud
    from fgquad.robot import RobotModel

log = logging.getLogger(__name__)

CHI2_6_9999 = 27.856  # χ²(6) at probability 0.9999: the Mahalanobis gate of a pose against its prediction


def pose_from_estimate(est: StateEstimate) -> np.ndarray:
    return pose_matrix(matrix_from_quat_xyzw(est.world_q_base_xyzw), est.world_p_base)


@dataclass
class _Pending:
    cloud: PointCloud
    end_s: float
    times_s: np.ndarray | None  # per point, since the message stamp


class LidarStage:
    """Deskew, preprocess, register and gate each scan, and deliver the results late.

    Many scans in a row rejected by the gate (``WARN_REJECTED``) are warned about once: a
    wrong start in the map is never accepted, but it should not be silent either.

    Args:
        base_T_lidar: (4, 4) the LiDAR mount.
        preprocessor: ``fgquad.lidar.preprocess.Preprocessor`` (range crop ... downsample).
        registrar: scan-to-map registration (:class:`MapLocaliser`), or None for odometry.
        odometry: scan-to-scan odometry (:class:`KissOdometry`) used when there is no map.
        latency_s: fixed processing latency in log time [s]; None: the measured wall time.
        min_fitness: results with a lower fitness (inlier fraction) are rejected.
        gate_chi2: Mahalanobis gate of a result against the prediction (6 dof).
        map_sigmas: (rotation [rad], translation [m]) standard deviations of the map's own
            error, added to each registration's covariance.
        history_s: how long the state history for deskewing is [s].
        sweep_s: the sweep duration assumed when a cloud has no per-point time [s].
        min_points: a scan with fewer points after preprocessing is not registered.
    """

    WARN_REJECTED = 50  # 5 s of scans at 10 Hz

    def __init__(
        self,
        base_T_lidar: np.ndarray,
        preprocessor: Any,
        registrar: Any | None = None,
        odometry: Any | None = None,
        latency_s: float | None = None,
        min_fitness: float = 0.3,
        gate_chi2: float = CHI2_6_9999,
        history_s: float = 1.0,
        sweep_s: float = 0.1,
        min_points: int = 100,
        map_sigmas: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        self.base_T_lidar = np.asarray(base_T_lidar, float)
        self.lidar_T_base = invert_pose(self.base_T_lidar)
        self._Ad_lidar_base = pose_adjoint(self.lidar_T_base)  # a right perturbation moved from the LiDAR to the base frame
        self.preprocessor = preprocessor
        self.registrar = registrar
        self.odometry = odometry
        self.latency_s = latency_s
        self.min_fitness = min_fitness
        self.gate_chi2 = gate_chi2
        self.history_s = history_s
        self.sweep_s = sweep_s
        self.min_points = min_points
        self._map_cov = np.diag([map_sigmas[0] ** 2] * 3 + [map_sigmas[1] ** 2] * 3)
        self._states: deque[tuple[float, np.ndarray, np.ndarray | None]] = deque()  # (t, world_T_base, pose cov (δp, δθ))
        self._pending: deque[_Pending] = deque()
        self._ready: deque[LidarResult] = deque()
        self._previous: tuple[float, np.ndarray] | None = None  # odometry: (stamp, world_T_lidar estimate of the previous scan)
        self.latencies_s: list[float] = []
        self.counters: Counter[str] = Counter()
        self._rejected_in_a_row = 0
        self.keep_scans = False  # keep every preprocessed scan (points and ground), for map building
        self.kept: list[tuple[float, np.ndarray, np.ndarray]] = []  # (sweep end, all points, registration points), LiDAR frame then

    # ------------------------------------------------------------------ 1. and 2.

    def on_cloud(self, cloud: PointCloud) -> LidarScan | None:
        """A ``/points`` message: queued until the state reaches its sweep end; announced now."""
        self.counters["scans"] += 1
        if len(cloud.points_xyz) == 0:
            self.counters["scans_empty"] += 1
            return None
        times = cloud.fields.get("time")
        if times is not None:
            times = np.asarray(times, float)
            if len(times) != len(cloud.points_xyz) or not np.all(np.isfinite(times)):
                times = None
        if times is None:
            self.counters["scans_without_point_time"] += 1
        end_s = cloud.stamp_s + (float(times.max()) if times is not None else 0.0)
        self._pending.append(_Pending(cloud, end_s, times))
        return LidarScan(cloud.stamp_s, end_s)

    def on_state(self, estimate: StateEstimate) -> None:
        """The state estimate at IMU rate (the ekf's output): history for deskewing, and the trigger of 3.-6."""
        t = estimate.stamp_s
        self._states.append((t, pose_from_estimate(estimate), estimate.pose_covariance))
        while t - self._states[0][0] > self.history_s:
            self._states.popleft()
        while self._pending and self._pending[0].end_s <= t + 1e-9:
            self._process(self._pending.popleft())

    def poll(self, now_s: float) -> list[LidarResult]:
        """7. The results available by ``now_s``, in order."""
        out = []
        while self._ready and self._ready[0].available_s <= now_s + 1e-9:
            out.append(self._ready.popleft())
        return out

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = dict(self.counters)
        if self.latencies_s:
            ms = np.asarray(self.latencies_s) * 1e3
            out["lidar_latency_ms_p50"] = float(np.percentile(ms, 50))
            out["lidar_latency_ms_p99"] = float(np.percentile(ms, 99))
        if self.registrar is not None:
            out.update(self.registrar.summary())
        return out

    # ------------------------------------------------------------------ 3.-6.

    def _process(self, scan: _Pending) -> None:
        t0 = time.perf_counter()
        states = [s for s in self._states if s[0] >= scan.cloud.stamp_s - 0.05]
        if not states or states[0][0] > scan.cloud.stamp_s + self.sweep_s:
            self.counters["scans_without_state"] += 1
            return
        stamps = np.array([s[0] for s in states])
        world_T_lidar = np.array([s[1] @ self.base_T_lidar for s in states])
        k_end = int(np.argmin(np.abs(stamps - scan.end_s)))
        world_T_base_end, cov_end = states[k_end][1], states[k_end][2]
        keep = np.r_[True, np.diff(stamps) > 1e-9]  # strictly increasing pose times
        stamps, world_T_lidar = stamps[keep], world_T_lidar[keep]
        motion = SweepMotion(stamps - scan.cloud.stamp_s, world_T_lidar, scan.end_s - scan.cloud.stamp_s) if len(stamps) >= 2 else None
        try:
            processed = self.preprocessor(scan.cloud, motion)  # 3.-4.
        except LidarError as exc:
            self.counters["scans_bad"] += 1
            if self.counters["scans_bad"] == 1:
                log.warning("lidar: scan at t=%.3f s skipped (%s); further bad scans are counted", scan.cloud.stamp_s, exc)
            return
        if len(processed.points) < self.min_points:
            self.counters["scans_too_few_points"] += 1
            return
        if self.keep_scans:
            self.kept.append((scan.end_s, np.concatenate([processed.points, processed.ground_points]), processed.points))
        if self.registrar is not None:
            result = self._localise(processed.points, scan.end_s, world_T_base_end, cov_end)
        elif self.odometry is not None:
            result = self._odometry(processed.points, scan.end_s, world_T_base_end)
        else:
            result = None
        elapsed = time.perf_counter() - t0
        self.latencies_s.append(elapsed)
        if result is None:
            return
        result.available_s = scan.end_s + (elapsed if self.latency_s is None else self.latency_s)
        self._ready.append(result)

    def _localise(self, points: np.ndarray, stamp_s: float, world_T_base: np.ndarray, pose_cov: np.ndarray | None) -> LidarPose | None:
        """5.-6. against the map; None when it failed or the gate rejected it."""
        reg = self.registrar.localise(points, world_T_base @ self.base_T_lidar, stamp_s)
        if reg is None:
            self.counters["scans_not_registered"] += 1
            return None
        world_T_lidar, lidar_cov, fitness, rmse, eig = reg
        lidar_cov = lidar_cov + self._map_cov
        if fitness < self.min_fitness:
            self.counters["scans_rejected_fitness"] += 1
            return None
        measured = world_T_lidar @ self.lidar_T_base
        Ad = self._Ad_lidar_base
        cov = Ad @ lidar_cov @ Ad.T
        if pose_cov is not None and not self._within_gate(world_T_base, pose_cov, measured, cov):
            self.counters["scans_rejected_gate"] += 1
            self._rejected_in_a_row += 1
            if self._rejected_in_a_row == self.WARN_REJECTED:
                log.warning("lidar: %d scans in a row rejected by the gate up to t=%.2f s: the start in the map "
                            "(lidar.init_map_T_base) or the map may be wrong; the estimators run on proprioception",
                            self.WARN_REJECTED, stamp_s)
            return None
        self._rejected_in_a_row = 0
        self.counters["lidar_poses"] += 1
        return LidarPose(stamp_s, stamp_s, measured, cov, world_T_base, fitness, rmse, eig)

    def _within_gate(self, predicted: np.ndarray, pred_cov: np.ndarray, measured: np.ndarray, cov: np.ndarray) -> bool:
        rel = invert_pose(predicted) @ measured
        xi = np.r_[so3_log(rel[:3, :3]), rel[:3, 3]]  # [δθ, δt] in the base frame
        P = np.zeros((6, 6))  # the estimate's covariance is (δp world, δθ base): reorder and move δp to the base frame
        R = predicted[:3, :3]
        P[0:3, 0:3] = pred_cov[3:6, 3:6]
        P[3:6, 3:6] = R.T @ pred_cov[0:3, 0:3] @ R
        P[0:3, 3:6] = pred_cov[3:6, 0:3] @ R
        P[3:6, 0:3] = P[0:3, 3:6].T
        try:
            d2 = float(xi @ np.linalg.solve(P + cov, xi))
        except np.linalg.LinAlgError:
            return False
        return d2 <= self.gate_chi2

    def _odometry(self, points: np.ndarray, stamp_s: float, world_T_base: np.ndarray) -> LidarDelta | None:
        """5. without a map: KISS-ICP scan to local map, with the estimate's motion as its prior."""
        world_T_lidar = world_T_base @ self.base_T_lidar
        prior = None if self._previous is None else invert_pose(self._previous[1]) @ world_T_lidar
        out = self.odometry.register(points, prior)
        previous, self._previous = self._previous, (stamp_s, world_T_lidar)
        if out is None or previous is None:
            return None
        delta_lidar, cov_lidar = out
        delta = self.base_T_lidar @ delta_lidar @ self.lidar_T_base
        Ad = self._Ad_lidar_base
        self.counters["lidar_deltas"] += 1
        return LidarDelta(stamp_s, previous[0], stamp_s, delta, Ad @ cov_lidar @ Ad.T)


def make_lidar_stage(config: FgquadConfig, robot: RobotModel) -> LidarStage:
    """Unpack ``config.lidar`` into a :class:`LidarStage`: map localisation if a map is given, else KISS-ICP odometry.

    Raises:
        LidarError: a map that does not exist, is empty or is not a point cloud.
    """
    from fgquad.lidar.localiser import KissOdometry, MapLocaliser
    from fgquad.lidar.preprocess import Preprocessor
    from fgquad.lidar.registration import load_map

    c = config.lidar
    base_T_lidar = np.asarray(robot.base_T_lidar, float)
    registrar = odometry = None
    if c.map is not None:
        init = None
        if c.init_map_T_base is not None:
            x, y, z, roll, pitch, yaw = c.init_map_T_base
            init = pose_matrix(rpy_matrix(np.array([roll, pitch, yaw])), np.array([x, y, z])) @ base_T_lidar
        registrar = MapLocaliser(
            load_map(c.map, c.registration), c.registration.method, c.registration, c.map_crop_radius_m, init,
            global_config=c.global_registration,
        )
    elif c.odometry:
        odometry = KissOdometry(c.odometry_voxel_m, registration=c.registration)
    return LidarStage(
        base_T_lidar, Preprocessor(c.preprocess), registrar, odometry, latency_s=c.latency_s, min_fitness=c.gate.min_fitness,
        gate_chi2=c.gate.max_mahalanobis2, history_s=max(1.0, c.replay_history_s), min_points=c.min_points,
        map_sigmas=(np.deg2rad(c.map_sigma_deg), c.map_sigma_m),
    )
