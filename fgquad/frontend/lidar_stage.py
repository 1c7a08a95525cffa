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
                  steps 3-6, or a configured latency if that is longer. ``poll(now)`` hands
                  out what is available by ``now``; an output at t never uses a scan not
                  finished by t. Steps 3-5 may run in a worker process
                  (``fgquad.lidar.worker``); ``poll`` then waits for a result when it is due.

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
from fgquad.frontend.late import available_at, pose_from_estimate, pose_mahalanobis2
from fgquad.frontend.samples import LidarDelta, LidarPose, LidarResult, LidarScan
from fgquad.geometry import (
    invert_pose,
    pose_adjoint,
    pose_matrix,
    rpy_matrix,
)
from fgquad.lidar.preprocess import SweepMotion
from fgquad.lidar.worker import ScanJob, ScanOutcome, ScanProcessor, ScanWorker

if TYPE_CHECKING:
    from fgquad.config import FgquadConfig, LidarConfig
    from fgquad.estimators.base import StateEstimate
    from fgquad.measurements import PointCloud
    from fgquad.robot import RobotModel

log = logging.getLogger(__name__)

CHI2_6_9999 = 27.856  # χ²(6) at probability 0.9999: the Mahalanobis gate of a pose against its prediction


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
        processor: deskew, preprocessing and registration or odometry (``fgquad.lidar.worker.ScanProcessor``)
            run in this process; None when ``worker`` runs them.
        latency_s: the processing latency in log time [s], a floor under the measured wall time
            (needed with a worker); None: the measured wall time.
        min_fitness: results with a lower fitness (inlier fraction) are rejected.
        gate_chi2: Mahalanobis gate of a result against the prediction (6 dof).
        map_sigmas: (rotation [rad], translation [m]) standard deviations of the map's own
            error, added to each registration's covariance.
        history_s: how long the state history for deskewing is [s].
        sweep_s: the sweep duration assumed when a cloud has no per-point time [s].
        worker: a ``ScanWorker`` process running the processor: the estimators go on meanwhile,
            and wait for a result only when it is due (``latency_s`` after its sweep end).
    """

    WARN_REJECTED = 50  # 5 s of scans at 10 Hz

    def __init__(
        self,
        base_T_lidar: np.ndarray,
        processor: ScanProcessor | None,
        latency_s: float | None = None,
        min_fitness: float = 0.3,
        gate_chi2: float = CHI2_6_9999,
        history_s: float = 1.0,
        sweep_s: float = 0.1,
        map_sigmas: tuple[float, float] = (0.0, 0.0),
        worker: ScanWorker | None = None,
    ) -> None:
        self.base_T_lidar = np.asarray(base_T_lidar, float)
        self.lidar_T_base = invert_pose(self.base_T_lidar)
        self._Ad_lidar_base = pose_adjoint(self.lidar_T_base)  # a right perturbation moved from the LiDAR to the base frame
        self.processor = processor
        self.worker = worker
        if worker is not None and latency_s is None:
            raise LidarError("a LiDAR worker process needs a fixed latency (lidar.latency_s): the estimators "
                             "must know when a result is due without waiting for it")
        self.latency_s = latency_s
        self.min_fitness = min_fitness
        self.gate_chi2 = gate_chi2
        self.history_s = history_s
        self.sweep_s = sweep_s
        self._map_cov = np.diag([map_sigmas[0] ** 2] * 3 + [map_sigmas[1] ** 2] * 3)
        self._states: deque[tuple[float, StateEstimate]] = deque()  # (t, estimate): poses built only for the scans' sweeps
        self._pending: deque[_Pending] = deque()
        self._in_flight: deque[tuple[ScanJob, np.ndarray | None]] = deque()  # jobs at the worker, with their pose covariance
        self._ready: deque[LidarResult] = deque()
        self._last_available_s = -np.inf
        self.latencies_s: list[float] = []
        self.counters: Counter[str] = Counter()
        self._rejected_in_a_row = 0
        self.keep_scans = False  # keep every preprocessed scan (points and ground), for map building
        self.offline = False  # results at latency_s exactly, however long they took (map building: deterministic)
        self.kept: list[tuple[float, np.ndarray]] = []  # (sweep end, all points), LiDAR frame then

    @property
    def registrar(self) -> Any | None:
        """The scan-to-map localiser when it runs in this process (None without a map or with a worker)."""
        return self.processor.registrar if self.processor is not None else None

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
        self._states.append((t, estimate))
        while t - self._states[0][0] > self.history_s:
            self._states.popleft()
        while self._pending and self._pending[0].end_s <= t + 1e-9:
            self._process(self._pending.popleft())

    def poll(self, now_s: float) -> list[LidarResult]:
        """7. The results available by ``now_s``, in order."""
        while self._in_flight and self._in_flight[0][0].end_s + self.latency_s <= now_s + 1e-9:
            job, pose_cov = self._in_flight.popleft()  # due: wait for it (the worker is behind the estimators)
            self._finish(job, pose_cov, self.worker.receive())
        out = []
        while self._ready and self._ready[0].available_s <= now_s + 1e-9:
            out.append(self._ready.popleft())
        return out

    def summary(self) -> dict[str, Any]:
        extra = self._drain_summary()
        out: dict[str, Any] = dict(self.counters)
        if self.latencies_s:
            ms = np.asarray(self.latencies_s) * 1e3
            out["lidar_latency_ms_p50"] = float(np.percentile(ms, 50))
            out["lidar_latency_ms_p99"] = float(np.percentile(ms, 99))
        out.update(extra)
        return out

    def _drain_summary(self) -> dict[str, Any]:
        if self.worker is None:
            return self.processor.summary()
        while self._in_flight:  # finished after the log's end: counted, never delivered
            job, pose_cov = self._in_flight.popleft()
            self._finish(job, pose_cov, self.worker.receive())
        return self.worker.summary()

    def close(self) -> None:
        """Stop the worker process, if any."""
        if self.worker is not None:
            self.worker.close()

    # ------------------------------------------------------------------ 3.-6.

    def _process(self, scan: _Pending) -> None:
        """3.-6. for a scan whose sweep the state has reached: here, or at the worker."""
        t0 = time.perf_counter()
        job, pose_cov = self._job(scan)
        if job is None:
            return
        if self.worker is not None:
            self.worker.submit(job)
            self._in_flight.append((job, pose_cov))
            return
        outcome = self.processor(job)
        outcome.elapsed_s = time.perf_counter() - t0  # the job's building too
        self._finish(job, pose_cov, outcome)

    def _job(self, scan: _Pending) -> tuple[ScanJob | None, np.ndarray | None]:
        """The scan with the estimate's motion over its sweep and its predicted pose; None without a state there."""
        states = [(t, pose_from_estimate(e), e.pose_covariance) for t, e in self._states if t >= scan.cloud.stamp_s - 0.05]
        if not states or states[0][0] > scan.cloud.stamp_s + self.sweep_s:
            self.counters["scans_without_state"] += 1
            return None, None
        stamps = np.array([s[0] for s in states])
        world_T_lidar = np.array([s[1] @ self.base_T_lidar for s in states])
        k_end = int(np.argmin(np.abs(stamps - scan.end_s)))
        world_T_base_end, cov_end = states[k_end][1], states[k_end][2]
        keep = np.r_[True, np.diff(stamps) > 1e-9]  # strictly increasing pose times
        stamps, world_T_lidar = stamps[keep], world_T_lidar[keep]
        motion = SweepMotion(stamps - scan.cloud.stamp_s, world_T_lidar, scan.end_s - scan.cloud.stamp_s) if len(stamps) >= 2 else None
        return ScanJob(scan.cloud, motion, scan.end_s, world_T_base_end @ self.base_T_lidar, self.keep_scans), cov_end

    def _finish(self, job: ScanJob, pose_cov: np.ndarray | None, outcome: ScanOutcome) -> None:
        """6.-7. count, gate and schedule one processed scan."""
        if outcome.status == "bad":
            self.counters["scans_bad"] += 1
            if self.counters["scans_bad"] == 1:
                log.warning("lidar: scan at t=%.3f s skipped (%s); further bad scans are counted", job.cloud.stamp_s, outcome.message)
            return
        if outcome.status == "too_few_points":
            self.counters["scans_too_few_points"] += 1
            return
        if outcome.kept is not None:
            self.kept.append((job.end_s, outcome.kept))
        world_T_base = job.world_T_lidar @ self.lidar_T_base
        result: LidarResult | None = None
        if outcome.status == "not_registered":
            self.counters["scans_not_registered"] += 1
        elif outcome.registration is not None:
            result = self._localised(outcome.registration, job.end_s, world_T_base, pose_cov)
        elif outcome.odometry is not None:
            result = self._odometry(outcome.odometry, job.end_s)
        self.latencies_s.append(outcome.elapsed_s)
        if result is None:
            return
        if self.offline:  # exactly the configured latency, however long it took
            result.available_s = available_at(job.end_s, 0.0, self.latency_s or 0.0, self._last_available_s)
        else:
            result.available_s = available_at(job.end_s, outcome.elapsed_s, self.latency_s, self._last_available_s)
        self._last_available_s = result.available_s
        self._ready.append(result)

    def _localised(self, reg: tuple, stamp_s: float, world_T_base: np.ndarray, pose_cov: np.ndarray | None) -> LidarPose | None:
        """6. a scan-to-map result; None when the gate rejected it."""
        world_T_lidar, lidar_cov, fitness, rmse, eig = reg
        lidar_cov = lidar_cov + self._map_cov
        if fitness < self.min_fitness:
            self.counters["scans_rejected_fitness"] += 1
            return None
        measured = world_T_lidar @ self.lidar_T_base
        Ad = self._Ad_lidar_base
        cov = Ad @ lidar_cov @ Ad.T
        if pose_cov is not None and pose_mahalanobis2(world_T_base, pose_cov, measured, cov) > self.gate_chi2:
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

    def _odometry(self, out: tuple, stamp_s: float) -> LidarDelta:
        """An odometry increment since the previous scan (KISS-ICP with the estimate's motion as its prior)."""
        delta_lidar, cov_lidar, previous_s = out
        delta = self.base_T_lidar @ delta_lidar @ self.lidar_T_base
        Ad = self._Ad_lidar_base
        self.counters["lidar_deltas"] += 1
        return LidarDelta(stamp_s, previous_s, stamp_s, delta, Ad @ cov_lidar @ Ad.T)


def make_scan_processor(config: LidarConfig, base_T_lidar: np.ndarray, map_points: np.ndarray | None) -> ScanProcessor:
    """The scan processor of ``config``: map localisation if ``map_points`` are given, else KISS-ICP odometry
    (or nothing with ``odometry: false``). Module-level, so that a worker process can call it."""
    from fgquad.lidar.localiser import KissOdometry, MapLocaliser
    from fgquad.lidar.preprocess import Preprocessor
    from fgquad.lidar.registration import PointMap

    c = config
    registrar = odometry = None
    if map_points is not None:
        init = None
        if c.init_map_T_base is not None:
            x, y, z, roll, pitch, yaw = c.init_map_T_base
            init = pose_matrix(rpy_matrix(np.array([roll, pitch, yaw])), np.array([x, y, z])) @ base_T_lidar
        r = c.registration
        registrar = MapLocaliser(PointMap(map_points, r.map_voxel_m, r.normal_radius_m, r.normal_max_nn), r.method, r,
                                 c.map_crop_radius_m, init, global_config=c.global_registration)
    elif c.odometry:
        odometry = KissOdometry(c.odometry_voxel_m, registration=c.registration)
    return ScanProcessor(Preprocessor(c.preprocess), registrar, odometry, c.min_points)


def make_lidar_stage(config: FgquadConfig, robot: RobotModel, worker: bool | None = None) -> LidarStage:
    """Unpack ``config.lidar`` into a :class:`LidarStage`: map localisation if a map is given, else KISS-ICP odometry.

    With ``lidar.worker`` (or ``worker``), the scans are processed in a worker process, and
    a result is due ``lidar.latency_s`` after its sweep end (``lidar.worker_latency_s`` when
    unset).

    Raises:
        LidarError: a map that does not exist, is empty or is not a point cloud.
    """
    from fgquad.lidar.registration import load_points

    c = config.lidar
    base_T_lidar = np.asarray(robot.base_T_lidar, float)
    map_points = load_points(c.map) if c.map is not None else None
    use_worker = c.worker if worker is None else worker
    latency_s = c.latency_s
    processor: ScanProcessor | None = None
    scan_worker: ScanWorker | None = None
    if use_worker:
        latency_s = c.latency_s if c.latency_s is not None else c.worker_latency_s
        scan_worker = ScanWorker(make_scan_processor, c, base_T_lidar, map_points)
    else:
        processor = make_scan_processor(c, base_T_lidar, map_points)
    return LidarStage(
        base_T_lidar, processor, latency_s=latency_s, min_fitness=c.gate.min_fitness,
        gate_chi2=c.gate.max_mahalanobis2, history_s=max(1.0, c.replay_history_s),
        map_sigmas=(np.deg2rad(c.map_sigma_deg), c.map_sigma_m), worker=scan_worker,
    )
