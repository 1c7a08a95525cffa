"""Feed estimators the same causal measurement stream and record what they output.

Every estimator sees every non-ground-truth measurement, one at a time, in stamp
order. The runner times each ``process`` call; the time attributed to an output is the
sum of the calls since the previous output (the cost of producing that output).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from fgquad.estimators.base import Estimator, StateEstimate
from fgquad.measurements import GROUND_TRUTH_TYPES, GroundTruthContact, GroundTruthPose, GroundTruthTwist, Measurement
from fgquad.trajectory import Trajectory


@dataclass
class RunResult:
    """An estimator's outputs over one log, with its timing."""

    name: str
    estimates: list[StateEstimate] = field(default_factory=list)
    update_times_s: list[float] = field(default_factory=list)
    total_time_s: float = 0.0
    log_duration_s: float = 0.0
    summary: dict[str, Any] = field(default_factory=dict)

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
        n = len(self.estimates)
        span = self.estimates[-1].stamp_s - self.estimates[0].stamp_s if n > 1 else 0.0
        times = np.asarray(self.update_times_s) * 1e3
        return {
            "output_rate_hz": (n - 1) / span if span > 0 else 0.0,
            "update_ms_p50": float(np.percentile(times, 50)) if len(times) else 0.0,
            "update_ms_p99": float(np.percentile(times, 99)) if len(times) else 0.0,
            "realtime_factor": self.log_duration_s / self.total_time_s if self.total_time_s > 0 else 0.0,
        }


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
) -> tuple[dict[str, RunResult], GroundTruth]:
    """Run every estimator over one pass of the stream.

    Args:
        stream: time-ordered measurements (e.g. a LogReader).
        estimators: name -> estimator instance.
        on_measurement: called with each measurement's stamp (progress reporting).

    Returns:
        name -> RunResult, and the ground truth met in the stream.
    """
    results = {name: RunResult(name) for name in estimators}
    pending = dict.fromkeys(estimators, 0.0)
    truth = GroundTruth()
    first = last = None
    clock = time.perf_counter
    items = list(estimators.items())
    for m in stream:
        if first is None:
            first = m.stamp_s
        last = m.stamp_s
        if on_measurement is not None:
            on_measurement(m.stamp_s)
        if isinstance(m, GROUND_TRUTH_TYPES):
            truth.add(m)
            continue
        for name, est in items:
            t0 = clock()
            out = est.process(m)
            dt = clock() - t0
            res = results[name]
            res.total_time_s += dt
            pending[name] += dt
            if out is not None:
                res.estimates.append(out)
                res.update_times_s.append(pending[name])
                pending[name] = 0.0
    duration = (last - first) if first is not None else 0.0
    for name, est in items:
        results[name].log_duration_s = duration
        results[name].summary = dict(est.summary())
    return results, truth
