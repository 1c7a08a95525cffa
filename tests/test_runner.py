"""The runner: constant-memory timing, streaming outputs, end-of-stream outputs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fgquad.estimators.base import StateEstimate
from fgquad.estimators.runner import LatencyHistogram, run_estimators
from fgquad.measurements import GROUND_TRUTH_TYPES, GroundTruthPose, ImuSample


def test_latency_histogram_percentiles_match_numpy_within_a_bin(rng):
    times = rng.lognormal(np.log(2e-4), 1.0, 50000)  # a long tail, like update times
    h = LatencyHistogram()
    for t in times:
        h.add(float(t))
    for q in (50, 90, 99):
        assert h.percentile_s(q) == pytest.approx(np.percentile(times, q), rel=0.06)
    assert LatencyHistogram().percentile_s(50) == 0.0


class _Echo:
    """Outputs one estimate per IMU sample and two trajectories at the end."""

    name = "echo"

    def process(self, m):
        if isinstance(m, ImuSample):
            return StateEstimate(m.stamp_s, np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3))
        return None

    def summary(self):
        return {"ok": True}

    def finish(self):
        e = StateEstimate(99.0, np.ones(3), np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3))
        return {"echo": [e], "echo_smoothed": [e, e]}


class _Sink:
    def __init__(self):
        self.out: list[tuple[str, float]] = []
        self.truth = 0

    def write(self, name, e):
        self.out.append((name, e.stamp_s))

    def write_truth(self, m):
        self.truth += 1


def _stream(n: int):
    for k in range(n):
        yield ImuSample(0.01 * k, np.zeros(3), np.array([0.0, 0.0, 9.81]))
        yield GroundTruthPose(0.01 * k, np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]))


def test_streaming_run_keeps_nothing_and_sends_everything_to_the_sink():
    sink = _Sink()
    results, truth = run_estimators(_stream(100), {"echo": _Echo()}, sink=sink)
    assert results["echo"].estimates == [] and results["echo"].n_outputs == 101
    assert results["echo_smoothed"].n_outputs == 2 and results["echo_smoothed"].summary == {"derived_from": "echo"}
    assert len(sink.out) == 103 and sink.truth == 100 and truth.poses == []
    assert results["echo"].timing()["output_rate_hz"] > 0


def test_in_memory_run_keeps_outputs_and_end_of_stream_trajectories():
    results, truth = run_estimators(_stream(10), {"echo": _Echo()})
    assert len(results["echo"].estimates) == 11 and results["echo"].estimates[-1].stamp_s == 99.0
    assert len(results["echo_smoothed"].estimates) == 2
    assert len(truth.poses) == 10


def test_the_startup_heap_is_frozen_while_streaming_and_only_then(go1_log, monkeypatch):
    """pipeline.run streams with the objects alive before it out of the collector's passes (on the real
    lap its full collections took 0.29 s of the run, 0.016 s frozen), and unfreezes them after."""
    import gc

    from fgquad import pipeline
    from fgquad.config import load_config

    seen = []
    real = pipeline.run_estimators

    def spy(*args, **kwargs):
        seen.append(gc.get_freeze_count())
        return real(*args, **kwargs)

    monkeypatch.setattr(pipeline, "run_estimators", spy)
    before = gc.get_freeze_count()
    pipeline.run(go1_log, load_config(Path(__file__).parents[1] / "configs" / "go1_square.yaml"), ["dead_reckoning"])
    assert seen and seen[0] > 10_000, seen  # numba, pinocchio, gtsam, the config
    assert gc.get_freeze_count() == before
    gc.freeze()  # a process that froze its heap itself keeps it frozen
    try:
        frozen = gc.get_freeze_count()
        pipeline.run(go1_log, load_config(Path(__file__).parents[1] / "configs" / "go1_square.yaml"), ["dead_reckoning"])
        assert gc.get_freeze_count() > 0.9 * frozen > 0  # (frozen objects that die leave the count)
    finally:
        gc.unfreeze()


@pytest.mark.parametrize(("chunk", "named"), [(7, True), (256, True), (256, False)])
def test_estimators_fed_in_chunks_give_what_they_give_in_lockstep(tmp_path, monkeypatch, chunk, named):
    """The runner steps the shared front end through a chunk, then feeds each estimator the chunk in a row;
    the graph and the batch read the ekf's state of their own measurement through the steps' views. Their
    outputs must be those of the estimators fed one measurement at a time, each right after the front end,
    across IMU gaps (the ekf's heading consider term, which the graph reads) and chunk boundaries. Without
    the front ends named, the runner cannot step them ahead and must feed everything in lockstep (chunked,
    the graph found no step for its measurements and output nothing)."""
    from fgquad.config import load_config
    from fgquad.estimators import runner
    from fgquad.estimators.base import make_estimators
    from fgquad.io.reader import LogReader
    from fgquad.robot import load_robot
    from fgquad.sim import simulate
    from fgquad.sim.faults import imu_gap

    root = Path(__file__).resolve().parents[1]
    config = load_config(root / "configs" / "scenarios" / "default.yaml",
                         overrides={"sim": {"duration_s": 9.0, "path": {"kind": "straight", "size_m": 2.0, "laps": 1.0}}})
    clean, one, log = tmp_path / "clean.mcap", tmp_path / "one_gap.mcap", tmp_path / "gaps.mcap"
    simulate(config, clean)
    imu_gap(clean, one, start_s=4.0, duration_s=0.5)
    imu_gap(one, log, start_s=6.5, duration_s=0.05)  # a second gap, shorter than a chunk: the consider term grows within one
    robot = load_robot(config.robot)
    names = ["ekf", "graph", "batch", "kin"]

    def reader():
        return LogReader(log, config.topics, robot.foot_names, required=("imu", "joint_states"))

    estimators, context = make_estimators(names, config, robot)
    monkeypatch.setattr(runner, "CHUNK_MESSAGES", chunk)
    results, _ = runner.run_estimators(reader(), estimators, front_ends=context.front_ends() if named else None)

    estimators, context = make_estimators(names, config, robot)
    (stage, _), = context.front_ends()
    lockstep: dict[str, list] = {n: [] for n in names}
    for m in reader():
        if isinstance(m, GROUND_TRUTH_TYPES):
            continue
        stage.process(m)
        for n, est in estimators.items():
            out = est.process(m)
            if out is not None:
                lockstep[n].append(out)
    for n, est in estimators.items():
        if hasattr(est, "finish"):
            lockstep[n].extend(est.finish().get(n, []))
    assert context.shared.ekf.view().heading.variance > 0.0  # the gap reached the consider term
    for n in names:
        got, want = results[n].trajectory(), lockstep[n]
        assert len(want) > 100 and len(got.timestamps_s) == len(want)
        np.testing.assert_array_equal(got.positions_xyz, np.array([e.world_p_base for e in want]))
        np.testing.assert_array_equal(got.orientations_quat_xyzw, np.array([e.world_q_base_xyzw for e in want]))
        for a, b in zip(results[n].estimates, want):  # the covariances too (the consider term enters them only)
            assert (a.pose_covariance is None) == (b.pose_covariance is None)
            if a.pose_covariance is not None:
                np.testing.assert_array_equal(a.pose_covariance, b.pose_covariance)
