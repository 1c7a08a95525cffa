"""A scan's heavy work (preprocess, register) as a job, run in the caller's thread or in a worker process.

The LiDAR stage cuts each scan into three parts: building the job (the state history's
sweep motion and prediction, cheap), :class:`ScanProcessor` (deskew, preprocessing,
registration: tens of milliseconds in compiled code that holds the GIL, so a thread does
not overlap it with the estimators: docs/lidar.md), and the gate and delivery (cheap).
:class:`ScanWorker` runs the processor in a child process, so the estimators go on while
a scan is registered; results come back in submission order. The child builds its own
processor from a picklable factory (the map is loaded there, once).
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from fgquad.errors import LidarError
from fgquad.geometry import invert_pose
from fgquad.spawn import main_module_hidden

log = logging.getLogger(__name__)


@dataclass(slots=True)
class ScanJob:
    """One scan to process: its cloud, the estimator's motion over its sweep, and the prediction.

    ``world_T_lidar``: the predicted LiDAR pose at the sweep end (the registration's initial
    guess; for odometry, with the previous scan's, the motion prior).
    """

    cloud: Any
    motion: Any
    end_s: float
    world_T_lidar: np.ndarray
    keep: bool = False  # return the preprocessed points (map building)


@dataclass(slots=True)
class ScanOutcome:
    """What processing a job gave: ``status`` "ok", "bad" (``message`` says why), "too_few_points"
    or "not_registered"; ``registration`` is ``MapLocaliser.localise``'s tuple, ``odometry``
    (delta, covariance, the previous scan's sweep end) from ``KissOdometry.register`` in the
    LiDAR frame; ``elapsed_s`` the wall time the processing took."""

    status: str
    elapsed_s: float
    registration: tuple | None = None
    odometry: tuple | None = None
    message: str = ""
    kept: np.ndarray | None = None  # all the preprocessed points (ground included), with ``ScanJob.keep``


class ScanProcessor:
    """Deskew, preprocess and register (or odometry) one job.

    Odometry is sequential: each increment is from the previous scan that reached KISS-ICP,
    with the estimate's motion since that scan as the prior (kept here, so that the
    processor runs the same in a worker process).

    Args:
        preprocessor: ``fgquad.lidar.preprocess.Preprocessor``.
        registrar: :class:`fgquad.lidar.localiser.MapLocaliser`, or None.
        odometry: :class:`fgquad.lidar.localiser.KissOdometry`, used when there is no registrar.
        min_points: a scan with fewer points after preprocessing is not registered.
    """

    def __init__(self, preprocessor: Any, registrar: Any | None = None, odometry: Any | None = None,
                 min_points: int = 100) -> None:
        self.preprocessor = preprocessor
        self.registrar = registrar
        self.odometry = odometry
        self.min_points = min_points
        self._previous: tuple[float, np.ndarray] | None = None  # (sweep end, predicted world_T_lidar) of the previous scan
        self._warm_up()

    def __call__(self, job: ScanJob) -> ScanOutcome:
        t0 = time.perf_counter()
        try:
            processed = self.preprocessor(job.cloud, job.motion)
        except LidarError as exc:
            return ScanOutcome("bad", time.perf_counter() - t0, message=str(exc))
        if len(processed.points) < self.min_points:
            return ScanOutcome("too_few_points", time.perf_counter() - t0)
        kept = np.concatenate([processed.points, processed.ground_points]) if job.keep else None
        registration = odometry = None
        if self.registrar is not None:
            registration = self.registrar.localise(processed.points, job.world_T_lidar, job.end_s)
        elif self.odometry is not None:
            previous, self._previous = self._previous, (job.end_s, job.world_T_lidar)
            prior = None if previous is None else invert_pose(previous[1]) @ job.world_T_lidar
            out = self.odometry.register(processed.points, prior)
            if out is not None and previous is not None:
                odometry = (*out, previous[0])
        status = "not_registered" if self.registrar is not None and registration is None else "ok"
        return ScanOutcome(status, time.perf_counter() - t0, registration, odometry, kept=kept)

    def summary(self) -> dict[str, Any]:
        return self.registrar.summary() if self.registrar is not None else {}

    def _warm_up(self) -> None:
        """Do now (in the worker's child: before its first job) what the first scan would otherwise pay for:
        the map's matching structures, and the numba kernels of preprocessing and registration loaded
        (compiled on a first run after install). On a synthetic scan and a piece of the map; no state of
        the processor changes."""
        self.preprocessor(*_synthetic_scan())
        if self.registrar is not None:
            self.registrar.prepare()


def _synthetic_scan() -> tuple[Any, Any]:
    """A 0.1 s sweep of a 8 m x 6 m room (floor and walls, 2 cm noise) from a LiDAR standing 0.3 m up:
    a ``PointCloud`` with per-point times and its (still) ``SweepMotion``."""
    from fgquad.lidar.preprocess import SweepMotion
    from fgquad.measurements import PointCloud

    rng = np.random.default_rng(0)
    n = 4000
    azimuth = np.linspace(-np.pi, np.pi, n, endpoint=False)
    elevation = rng.uniform(np.radians(-15.0), np.radians(15.0), n)
    d = np.column_stack([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)])
    with np.errstate(divide="ignore"):
        to_wall = np.minimum(np.abs(4.0 / d[:, 0]), np.abs(3.0 / d[:, 1]))
        to_floor = np.where(d[:, 2] < 0.0, 0.3 / -d[:, 2], np.inf)
    points = d * (np.minimum(to_wall, to_floor) + rng.normal(0.0, 0.02, n))[:, None]
    times = np.linspace(0.0, 0.1, n, dtype=np.float32)
    cloud = PointCloud(0.0, points.astype(np.float32), fields={"time": times})
    return cloud, SweepMotion(np.array([0.0, 0.1]), np.stack([np.eye(4), np.eye(4)]), 0.1)


class ScanWorker:
    """A :class:`ScanProcessor` in a child process ("spawn": no inherited OpenMP or open3d state).

    Args:
        factory: a picklable callable returning the processor; it is called in the child.
        args: its arguments (picklable).
    """

    def __init__(self, factory: Callable[..., ScanProcessor], *args: Any) -> None:
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe()
        self._process = ctx.Process(target=_serve, args=(child, factory, args), daemon=True, name="fgquad-lidar")
        with main_module_hidden():
            self._process.start()
        child.close()
        self.in_flight = 0

    def submit(self, job: ScanJob) -> None:
        self._conn.send(("job", job))
        self.in_flight += 1

    def receive(self) -> ScanOutcome:
        """The next job's outcome, in submission order (blocks until it is done).

        Raises:
            LidarError: the worker failed or died.
        """
        reply = self._recv()
        self.in_flight -= 1
        return reply

    def summary(self) -> dict[str, Any]:
        """The processor's summary, after every job in flight (their outcomes are returned first: drain them)."""
        self._conn.send(("summary", None))
        return self._recv()

    def close(self) -> None:
        if self._process.is_alive():
            try:
                self._conn.send(("stop", None))
            except (BrokenPipeError, OSError):
                pass
            self._process.join(timeout=5.0)
            if self._process.is_alive():
                self._process.terminate()
        self._conn.close()

    def _recv(self) -> Any:
        try:
            kind, payload = self._conn.recv()
        except (EOFError, OSError) as exc:
            raise LidarError(f"the LiDAR worker process stopped (exit code {self._process.exitcode})") from exc
        if kind == "error":
            raise LidarError(f"the LiDAR worker failed: {payload}")
        return payload


def _serve(conn: Any, factory: Callable[..., ScanProcessor], args: tuple) -> None:
    """The child's loop: build the processor, then answer jobs and summary requests in order."""
    try:
        processor = factory(*args)
    except Exception as exc:  # noqa: BLE001 — reported to the parent as one line
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    while True:
        try:
            kind, payload = conn.recv()
        except EOFError:
            return
        if kind == "stop":
            return
        try:
            reply = ("ok", processor(payload) if kind == "job" else processor.summary())
        except Exception as exc:  # noqa: BLE001
            reply = ("error", f"{type(exc).__name__}: {exc}")
        try:
            conn.send(reply)
        except (BrokenPipeError, OSError):  # the parent has gone
            return
