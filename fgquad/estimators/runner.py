"""Feed estimators the same causal measurement stream and record what they output.

Every estimator sees every non-ground-truth measurement, one at a time, in stamp
order. The runner times each ``process`` call; the time attributed to an output is the
sum of the calls since the previous output (the cost of producing that output). When
the estimators share a front end (and the ekf beside it), the runner steps it first on
every measurement and charges its time to each estimator that reads it: what each one
would cost on the robot alone.

The stream is read ``CHUNK_MESSAGES`` measurements ahead (the reader decodes them
together, not between the estimators' calls). The shared front ends step through the
chunk and keep their steps, the ekf's state after each measurement going with its step by
reference (``ekf.EkfView``); then each estimator is fed the chunk's measurements in a row,
reading the steps of its own measurements. A front end with a LiDAR worker keeps its
estimators in lockstep instead: its registration overlaps their work only then.
Interleaved one message at a time, every estimator (and the decoding) evicted the others'
working sets from the cache: on the real lap beside kin, gtsam_inekf, gtsam_fls and
dead_reckoning the ekf ran at 15.9-17.8x real time interleaved, 18.9-22.5x in chunks of
64-512 messages, and the others gained as much.
Each estimator still sees every measurement in order, and its outputs and update times do
not change; only the order in which different estimators' outputs reach the sink does, by
at most a chunk (~0.1 s of the real log). Without the front ends named (``front_ends``
None) every estimator runs in lockstep, one measurement at a time.
"""

from __future__ import annotations

import gc
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from itertools import islice
from typing import Any, Protocol

import numpy as np

from fgquad.estimators.base import Estimator, FinishingEstimator, StateEstimate
from fgquad.measurements import (
    GROUND_TRUTH_TYPES,
    GroundTruthContact,
    GroundTruthPose,
    GroundTruthTwist,
    Measurement,
)
from fgquad.trajectory import Trajectory

CHUNK_MESSAGES = 256  # measurements read ahead and fed in a row to each estimator (module docstring)


@contextmanager
def startup_heap_frozen() -> Iterator[None]:
    """Leave the objects alive now out of the cyclic collector's passes until the block ends.

    Before a run, ~190 000 objects are alive (numba's dispatchers and types, pinocchio's model,
    gtsam, the config) and stay so: every full collection during the run traversed them all. On
    the real lap (``fgquad run --estimators ekf``, ~1.5 s of estimator time and as much of log
    decoding) its two full collections took 0.29 s, each a pause of ~0.15 s in the middle of the
    stream; frozen, 0.016 s. Unfrozen at the end, so that a process running many logs (the sweep's
    workers, the tests) collects them again; nothing is collected that would not be (objects
    that die are freed by their reference counts, frozen or not). A process that has frozen its
    heap itself is left as it is.
    """
    if gc.get_freeze_count():
        yield
        return
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


class LatencyHistogram:
    """Constant-memory record of update times: log-spaced bins from 0.1 µs to 100 s (~5 % wide).

    A 30-minute run at 400 Hz would otherwise keep 720 000 floats per estimator.
    """

    EDGES_S = np.geomspace(1e-7, 1e2, 401)

    def __init__(self) -> None:
        self.counts = np.zeros(len(self.EDGES_S) + 1, dtype=np.int64)
        self.n = 0

    def add(self, seconds: float) -> None:
        self.counts[int(np.searchsorted(self.EDGES_S, seconds))] += 1
        self.n += 1

    def percentile_s(self, q: float) -> float:
        """The q-th percentile [s], to within a bin (geometric bin centre)."""
        if self.n == 0:
            return 0.0
        k = int(np.searchsorted(np.cumsum(self.counts), q / 100.0 * self.n, side="left"))
        if k == 0:
            return float(self.EDGES_S[0])
        if k >= len(self.EDGES_S):
            return float(self.EDGES_S[-1])
        return float(np.sqrt(self.EDGES_S[k - 1] * self.EDGES_S[k]))


@dataclass
class RunResult:
    """An estimator's outputs over one log, with its timing.

    With ``keep_estimates`` false (streaming runs) the outputs go to a sink and only their
    count, first and last stamp are kept here, so memory stays flat over long logs.
    """

    name: str
    estimates: list[StateEstimate] = field(default_factory=list)
    latency: LatencyHistogram = field(default_factory=LatencyHistogram)
    total_time_s: float = 0.0
    log_duration_s: float = 0.0
    summary: dict[str, Any] = field(default_factory=dict)
    n_outputs: int = 0
    first_stamp_s: float | None = None
    last_stamp_s: float | None = None
    keep_estimates: bool = True

    def add(self, estimate: StateEstimate, update_time_s: float | None) -> None:
        if self.keep_estimates:
            self.estimates.append(estimate)
        if self.first_stamp_s is None:
            self.first_stamp_s = estimate.stamp_s
        self.last_stamp_s = estimate.stamp_s
        self.n_outputs += 1
        if update_time_s is not None:
            self.latency.add(update_time_s)

    def trajectory(self) -> Trajectory:
        est = self.estimates
        if not est:
            return Trajectory(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 4)))
        covs = [e.pose_covariance for e in est]
        return Trajectory(
            np.array([e.stamp_s for e in est]),
            np.array([e.world_p_base for e in est]),
            np.array([e.world_q_base_xyzw for e in est]),
            np.array([e.world_v_base for e in est]),
            np.array(covs) if all(c is not None for c in covs) else None,
        )

    def timing(self) -> dict[str, float]:
        """Output rate [Hz], time per update p50/p99 [ms], real-time factor."""
        n = self.n_outputs
        span = self.last_stamp_s - self.first_stamp_s if n > 1 else 0.0
        return {
            "output_rate_hz": (n - 1) / span if span > 0 else 0.0,
            "update_ms_p50": self.latency.percentile_s(50) * 1e3,
            "update_ms_p99": self.latency.percentile_s(99) * 1e3,
            "realtime_factor": self.log_duration_s / self.total_time_s if self.total_time_s > 0 else 0.0,
        }


class OutputSink(Protocol):
    """Where a streaming run writes outputs and ground truth as they are produced."""

    def write(self, name: str, estimate: StateEstimate) -> None: ...

    def write_truth(self, m: Measurement) -> None: ...


@dataclass
class GroundTruth:
    """Ground truth collected from the stream while the estimators ran."""

    poses: list[GroundTruthPose] = field(default_factory=list)
    twists: list[GroundTruthTwist] = field(default_factory=list)
    contacts: list[GroundTruthContact] = field(default_factory=list)

    def add(self, m: Measurement) -> None:
        if isinstance(m, GroundTruthPose):
            self.poses.append(m)
        elif isinstance(m, GroundTruthTwist):
            self.twists.append(m)
        elif isinstance(m, GroundTruthContact):
            self.contacts.append(m)

    def trajectory(self) -> Trajectory | None:
        if not self.poses:
            return None
        stamps = np.array([p.stamp_s for p in self.poses])
        vel = None
        if self.twists and len(self.twists) == len(self.poses):
            vel = np.array([t.linear for t in self.twists])  # simulator writes world-frame twists
        return Trajectory(stamps, np.array([p.world_p_body for p in self.poses]), np.array([p.world_q_body_xyzw for p in self.poses]), vel)


def run_estimators(
    stream: Iterable[Measurement],
    estimators: dict[str, Estimator],
    on_measurement: Callable[[float], None] | None = None,
    sink: OutputSink | None = None,
    front_ends: Iterable[tuple[Any, Iterable[str]]] | None = None,
) -> tuple[dict[str, RunResult], GroundTruth]:
    """Run every estimator over one pass of the stream.

    Args:
        stream: time-ordered measurements (e.g. a LogReader).
        estimators: name -> estimator instance.
        on_measurement: called with each measurement's stamp (progress reporting).
        sink: stream outputs and ground truth there instead of keeping them (flat memory).
        front_ends: the estimators' shared front ends (``process(m)``), each with the
            estimators that read it: stepped first on every measurement, its time counted
            for each of them (variants with and without the LiDAR read different ones).
            ``BuildContext.front_ends()``, empty when no estimator shares one. None: not
            known, so every estimator is fed one measurement at a time, in lockstep (estimators
            built in one context may share a front end that only a listed stage can step
            a chunk ahead of them).

    Returns:
        name -> RunResult, and the ground truth met in the stream (empty with a sink).
    """
    keep = sink is None
    results = {name: RunResult(name, keep_estimates=keep) for name in estimators}
    pending = dict.fromkeys(estimators, 0.0)
    truth = GroundTruth()
    first = last = None
    clock = time.perf_counter
    items = list(estimators.items())
    known = front_ends is not None
    stages = [(fe, [n for n in estimators if n in set(deps)]) for fe, deps in (front_ends or ())]
    stages = [(fe, names) for fe, names in stages if names]
    front_time = dict.fromkeys(estimators, 0.0)
    # a shared front end that keeps its steps for a chunk lets its estimators run after it, a chunk at a time;
    # one with a LiDAR worker does not (its registration would then wait with nothing else running beside it)
    retaining = known and all(getattr(stage, "chunkable", False) for stage, _ in stages)
    if not known:
        in_lockstep = set(estimators)
    elif retaining:
        in_lockstep = set()
        for stage, _ in stages:
            stage.retain()
    else:
        in_lockstep = {name for _, names in stages for name in names}
    lockstep = [(name, est) for name, est in items if name in in_lockstep]
    in_chunks = [(name, est, [k for k, (_, names) in enumerate(stages) if name in names]) for name, est in items if name not in in_lockstep]

    def feed(name: str, est: Estimator, m: Measurement) -> None:
        t0 = clock()
        out = est.process(m)
        dt = clock() - t0
        res = results[name]
        res.total_time_s += dt
        pending[name] += dt
        if out is not None:
            res.add(out, pending[name])
            pending[name] = 0.0
            if sink is not None:
                sink.write(name, out)

    messages = iter(stream)
    while chunk := list(islice(messages, CHUNK_MESSAGES)):  # read (decoded) a chunk ahead of the estimators
        first = chunk[0].stamp_s if first is None else first
        last = chunk[-1].stamp_s
        measurements = []
        stage_time: list[list[float]] = [[] for _ in stages]  # per stage, per measurement of the chunk [s]
        for m in chunk:
            if on_measurement is not None:
                on_measurement(m.stamp_s)
            if isinstance(m, GROUND_TRUTH_TYPES):
                if keep:
                    truth.add(m)
                else:
                    sink.write_truth(m)
                continue
            measurements.append(m)
            for k, (stage, charged) in enumerate(stages):
                t0 = clock()
                stage.process(m)
                dt = clock() - t0
                stage_time[k].append(dt)
                for name in charged:
                    front_time[name] += dt
                    results[name].total_time_s += dt
                    if name in in_lockstep:
                        pending[name] += dt
            for name, est in lockstep:
                feed(name, est, m)
        for name, est, charged_by in in_chunks:
            for i, m in enumerate(measurements):
                for k in charged_by:  # the front end's time for this measurement is part of this output's cost
                    pending[name] += stage_time[k][i]
                feed(name, est, m)
        if retaining:
            for stage, _ in stages:
                stage.release()
    duration = (last - first) if first is not None else 0.0
    for name, est in items:
        if isinstance(est, FinishingEstimator):
            _finish(name, est, results, sink)
    for name, est in items:
        results[name].summary = dict(est.summary())
        for k, (_, charged) in enumerate(stages):
            if name in charged:  # the shared front end's time, charged to each estimator that reads it
                results[name].summary["front_end_time_s"] = front_time[name]
                results[name].summary["front_end"] = k
    for res in results.values():
        res.log_duration_s = duration
    return results, truth


def _finish(name: str, est: FinishingEstimator, results: dict[str, RunResult], sink: OutputSink | None) -> None:
    """End-of-stream outputs: the estimator's own extend its results (timed); others become results of their own."""
    t0 = time.perf_counter()
    extra = est.finish()
    dt = time.perf_counter() - t0
    results[name].total_time_s += dt
    for traj_name, estimates in extra.items():
        if traj_name == name:
            res = results[name]
        else:
            res = results.setdefault(traj_name, RunResult(traj_name, keep_estimates=sink is None))
            res.summary = {"derived_from": name}
        for i, e in enumerate(estimates):
            res.add(e, (dt if i == 0 else 0.0) if traj_name == name else None)
            if sink is not None:
                sink.write(traj_name, e)
