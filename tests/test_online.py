"""The online API (fgquad.online): the real log pushed one message at a time gives ``fgquad run``'s
outputs exactly (typed objects and raw CDR bytes); fallbacks are reported; the wall-clock replay
counts latencies and late outputs consistently."""

from __future__ import annotations

import time
from pathlib import Path

import gtsam
import numpy as np
import pytest

from fgquad import pipeline
from fgquad.config import load_config
from fgquad.errors import EstimatorError
from fgquad.estimators.base import StateEstimate
from fgquad.io.reader import LogReader
from fgquad.io.writer import LogWriter
from fgquad.measurements import FootForce, GaitPlan, ImuSample, JointState
from fgquad.online import CdrDecoder, FallbackEvent, OnlineEstimator, make_online, replay

from conftest import CONFIGS

GO1_CONFIG = CONFIGS / "go1_square.yaml"


@pytest.fixture(scope="module")
def go1_config():
    return load_config(GO1_CONFIG)


@pytest.fixture(scope="module")
def go1_run(go1_log, go1_config):
    """``fgquad run``'s outputs on the real lap, both estimators in one run (one shared front end)."""
    return pipeline.run(go1_log, go1_config, ["ekf", "graph"]).results


def _typed(log: Path, config) -> LogReader:
    return LogReader(log, config.topics, ("FL", "FR", "RL", "RR"), required=("imu", "joint_states"))


def _raw_messages(log: Path):
    """(topic, ROS type, CDR bytes, log time [s]) straight from the MCAP, in log-time order."""
    from mcap.reader import make_reader

    with open(log, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            yield channel.topic, schema.name, message.data, message.log_time * 1e-9


def _assert_identical(reference: list[StateEstimate], got: list[StateEstimate]) -> None:
    assert len(got) == len(reference) > 1000
    np.testing.assert_array_equal([e.stamp_s for e in got], [e.stamp_s for e in reference])
    for field in ("world_p_base", "world_q_base_xyzw", "world_v_base", "pose_covariance", "velocity_covariance"):
        a = np.array([getattr(e, field) for e in got])
        b = np.array([getattr(e, field) for e in reference])
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12, err_msg=field)


@pytest.mark.slow
@pytest.mark.parametrize("name", ["ekf", "graph"])
def test_typed_measurements_one_at_a_time_give_the_run_outputs(go1_log, go1_config, go1_run, name):
    online = make_online(GO1_CONFIG, name)
    got = []
    for m in _typed(go1_log, go1_config):
        out = online.push(m)
        if out is not None:
            got.append(out)
            assert online.latest() is out
    _assert_identical(go1_run[name].estimates, got)
    assert online.fallbacks == [] and go1_run["graph"].summary["fallbacks"] == 0


@pytest.mark.slow
@pytest.mark.parametrize("name", ["ekf", "graph"])
def test_cdr_bytes_one_at_a_time_give_the_run_outputs(go1_log, go1_config, go1_run, name):
    online = make_online(go1_config, name)
    got = [out for topic, ros_type, data, t in _raw_messages(go1_log)
           if (out := online.push_cdr(topic, ros_type, data, t)) is not None]
    _assert_identical(go1_run[name].estimates, got)


def test_cdr_decoder_decodes_as_the_reader(tmp_path):
    """Every path of the decoder (fast types, a generic one, a foot wrench, an unmapped topic) against LogReader."""
    log = tmp_path / "small.mcap"
    with LogWriter(log) as w:
        for k in range(3):
            t = 1.0 + 0.01 * k
            w.write_imu("/imu", ImuSample(t, np.array([0.1, -0.2, 0.3 + k]), np.array([0.0, 0.5, 9.8])))
            w.write_imu("/other_imu", ImuSample(t, np.zeros(3), np.zeros(3)))
            w.write_joint_state("/joint_states", JointState(t + 0.001, ("a", "b"), np.array([0.5, -1.0 * k]), np.array([1.0, 2.0]), None))
            w.write_foot_force("/feet/FL/force", FootForce(t + 0.002, "FL", 250.0 + k))
            w.write_gait_plan("/gait/plan", GaitPlan(t + 0.003, ("FL", "FR"), np.array([True, k % 2 == 0]), np.array([0.25, 0.75])))
    config = load_config()
    decoder = CdrDecoder(config.topics, ("FL", "FR"))
    decoded = [m for topic, ros_type, data, t in _raw_messages(log) if (m := decoder.decode(topic, ros_type, data, t)) is not None]
    expected = list(LogReader(log, config.topics, ("FL", "FR"), required=("imu",)))
    assert len(decoded) == len(expected) == 12  # /other_imu is not a configured topic
    assert {type(m) for m in decoded} == {ImuSample, JointState, FootForce, GaitPlan}
    for a, b in zip(sorted(decoded, key=lambda m: m.stamp_s), expected):
        assert type(a) is type(b) and a.stamp_s == b.stamp_s
        for key in a.__slots__:
            va, vb = getattr(a, key), getattr(b, key)
            assert np.array_equal(va, vb) if isinstance(va, np.ndarray) else va == vb, key


class _FlakySmoother(gtsam.IncrementalFixedLagSmoother):
    """Throws on one chosen update, noting the stamp of the measurement being processed."""

    fail_on = 30
    calls = 0
    now_s = 0.0
    failed_at_s: float | None = None

    def update(self, *args):
        _FlakySmoother.calls += 1
        if _FlakySmoother.calls == self.fail_on:
            _FlakySmoother.failed_at_s = _FlakySmoother.now_s
            raise RuntimeError("Indeterminant linear system detected (injected)")
        return super().update(*args)


def test_a_graph_fallback_is_reported_once_at_its_stamp(go1_log, go1_config, monkeypatch):
    monkeypatch.setattr(gtsam, "IncrementalFixedLagSmoother", _FlakySmoother)
    _FlakySmoother.calls, _FlakySmoother.failed_at_s = 0, None
    heard: list[tuple[str, float]] = []
    online = make_online(go1_config, "graph", on_fallback=lambda reason, stamp_s: heard.append((reason, stamp_s)))
    start = None
    for m in _typed(go1_log, go1_config):
        start = m.stamp_s if start is None else start
        if m.stamp_s > start + 8.0:
            break
        _FlakySmoother.now_s = m.stamp_s
        online.push(m)
    assert _FlakySmoother.failed_at_s is not None
    assert online.summary()["fallbacks_by_reason"] == {"exception": 1}
    assert len(online.fallbacks) == 1 and heard == [("exception", online.fallbacks[0].stamp_s)]
    lag = online.fallbacks[0].stamp_s - _FlakySmoother.failed_at_s
    assert 0.0 <= lag < 1.5 / 390.0  # seen at the graph's next IMU output (the Go1's IMU runs at ~390 Hz)


def test_an_offline_estimator_is_refused():
    with pytest.raises(EstimatorError, match="offline"):
        make_online(load_config(), "batch")


# ----------------------------------------------------------------------------- fakes for the replay


class _Echo:
    """Outputs on every IMU sample; sleeps on chosen stamps; counts fallbacks at chosen stamps."""

    name = "echo"

    def __init__(self, slow_stamps: set[float] = frozenset(), slow_s: float = 0.0, silent_before_s: float = -1.0,
                 fallbacks_at: dict[float, str] | None = None) -> None:
        self.slow_stamps, self.slow_s, self.silent_before_s = slow_stamps, slow_s, silent_before_s
        self.fallbacks_at = fallbacks_at or {}
        self.counts: dict[str, int] = {}

    def process(self, m):
        if not isinstance(m, ImuSample) or m.stamp_s < self.silent_before_s:
            return None
        if m.stamp_s in self.slow_stamps:
            time.sleep(self.slow_s)
        if m.stamp_s in self.fallbacks_at:
            reason = self.fallbacks_at[m.stamp_s]
            self.counts[reason] = self.counts.get(reason, 0) + 1
        return StateEstimate(m.stamp_s, np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3))

    def summary(self):
        return {"fallbacks_by_reason": dict(self.counts)}


def _stream(n_imu: int = 50, rate_hz: float = 50.0):
    """IMU samples at ``rate_hz`` with a foot force between each two."""
    out = []
    for k in range(n_imu):
        t = 10.0 + k / rate_hz
        out.append(ImuSample(t, np.zeros(3), np.array([0.0, 0.0, 9.81])))
        out.append(FootForce(t + 0.5 / rate_hz, "FL", 100.0))
    return out


def test_replay_counts_and_finds_the_late_outputs_of_a_slow_update():
    """At 10x, IMU due every 2 ms; one update takes 10 ms: it and the three queued behind it are late."""
    stream = _stream()
    imu = [m.stamp_s for m in stream if isinstance(m, ImuSample)]
    slow = imu[20]
    report = replay(stream, OnlineEstimator(_Echo({slow}, 0.010)), "echo", speed=10.0)
    assert report.measurements == 100 and report.imu_samples == report.imu_outputs == 50
    assert set(imu[20:24]) <= set(report.late_stamps_s) and report.late_outputs == len(report.late_stamps_s)
    assert slow in report.late_stamps_s and imu[-1] not in report.late_stamps_s  # the last has no next sample
    assert report.latency_ms_max >= 10.0
    assert report.latency_ms_p50 <= report.latency_ms_p99 <= report.latency_ms_max * 1.06  # a histogram bin wide
    assert report.log_s == pytest.approx(stream[-1].stamp_s - stream[0].stamp_s)
    assert report.wall_s >= report.log_s / 10.0  # paced, not as fast as possible


def test_replay_without_outputs_and_with_fallbacks():
    stream = _stream(20)
    imu = [m.stamp_s for m in stream if isinstance(m, ImuSample)]
    heard = []
    echo = _Echo(silent_before_s=imu[5], fallbacks_at={imu[8]: "behind", imu[12]: "diverged"})
    online = OnlineEstimator(echo, on_fallback=lambda reason, stamp_s: heard.append((reason, stamp_s)))
    report = replay(stream, online, "echo", speed=20.0)
    assert report.imu_samples == 20 and report.imu_outputs == 15
    assert report.fallbacks == [FallbackEvent("behind", imu[8]), FallbackEvent("diverged", imu[12])]
    assert heard == [("behind", imu[8]), ("diverged", imu[12])]
    assert online.latest().stamp_s == imu[-1]


def test_replay_rejects_a_bad_speed():
    with pytest.raises(EstimatorError):
        replay([], OnlineEstimator(_Echo()), "echo", speed=0.0)



def test_cli_run_realtime(go1_log, tmp_path, capsys):
    """``fgquad run --realtime`` at 50x: the table, and realtime.json with every IMU sample of the lap counted."""
    import json

    from fgquad.cli import main

    out = tmp_path / "rt"
    argv = ["run", str(go1_log), "--config", str(GO1_CONFIG), "--estimators", "ekf", "--realtime", "--speed", "50", "--out", str(out)]
    assert main(argv) == 0
    report = json.loads((out / "realtime.json").read_text())["estimators"]["ekf"]
    assert report["speed"] == 50.0 and report["imu_samples"] == 10148  # every IMU message of the lap
    assert 9000 < report["imu_outputs"] < report["imu_samples"]  # none during the static start
    assert len(report["late_stamps_s"]) == min(report["late_outputs"], 100)  # the first 100 listed
    assert (out / "config.yaml").is_file()
    printed = capsys.readouterr().out
    assert "latency p50 [ms]" in printed and "\nekf " in printed
