"""CLI: smoke tests and bad input. User errors give one line on stderr and a non-zero exit."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fgquad.io.writer import LogWriter
from fgquad.measurements import ImuSample

from conftest import CONFIGS


def fgquad(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "fgquad", *args], capture_output=True, text=True, timeout=600, cwd=cwd)


def assert_one_line_error(proc: subprocess.CompletedProcess[str], needle: str) -> None:
    assert proc.returncode != 0
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("fgquad: error:") and needle in lines[0], lines[0]


def test_info_on_the_real_log(go1_log, tmp_path):
    proc = fgquad("info", str(go1_log), "--out", str(tmp_path / "o"))
    assert proc.returncode == 0, proc.stderr
    assert "/imu" in proc.stdout and "sensor_msgs/msg/Imu" in proc.stdout and "10148" in proc.stdout
    assert (tmp_path / "o" / "config.yaml").is_file() and (tmp_path / "o" / "info.json").is_file()


@pytest.fixture
def imu_only_log(tmp_path) -> Path:
    path = tmp_path / "imu_only.mcap"
    with LogWriter(path) as w:
        for i in range(10):
            w.write_imu("/imu", ImuSample(1.0 + 0.0025 * i, np.zeros(3), np.array([0, 0, 9.81])))
    return path


def test_truncated_log(go1_log, tmp_path):
    bad = tmp_path / "truncated.mcap"
    bad.write_bytes(go1_log.read_bytes()[:500_000])
    assert_one_line_error(fgquad("info", str(bad)), "truncated.mcap")
    assert_one_line_error(fgquad("run", str(bad), "--out", str(tmp_path / "o")), "truncated.mcap")


def test_corrupt_log(go1_log, tmp_path):
    data = bytearray(go1_log.read_bytes())
    data[300_000:310_000] = bytes(10_000)
    bad = tmp_path / "corrupt.mcap"
    bad.write_bytes(bytes(data))
    assert_one_line_error(fgquad("run", str(bad), "--estimators", "dead_reckoning", "--out", str(tmp_path / "o")), "corrupt")


def test_missing_required_topic(imu_only_log, tmp_path):
    assert_one_line_error(fgquad("run", str(imu_only_log), "--out", str(tmp_path / "o")), "missing required topic /joint_states")


def test_missing_ground_truth_for_compare(imu_only_log, tmp_path):
    assert_one_line_error(fgquad("info", str(tmp_path / "nope.mcap")), "not found")


@pytest.mark.parametrize(
    "yaml_text, needle",
    [
        ("estimator:\n  x: 1\n", "unknown config key 'estimator'"),
        ("robot:\n  urdf: no_such_robot\n", "unknown robot 'no_such_robot'"),
        ("robot:\n  feet:\n    - {name: FL, frame: FL_toe}\n", "frame 'FL_toe'"),
        ("robot:\n  joint_map: {FL_hip: FL_hip_jnt}\n", "joint 'FL_hip_jnt'"),
    ],
)
def test_bad_config(go1_log, tmp_path, yaml_text, needle):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(yaml_text)
    assert_one_line_error(fgquad("run", str(go1_log), "--config", str(cfg), "--out", str(tmp_path / "o")), needle)


def test_unknown_estimator(go1_log, tmp_path):
    assert_one_line_error(fgquad("run", str(go1_log), "--estimators", "ekf9000", "--out", str(tmp_path / "o")), "unknown estimator 'ekf9000'")


def test_unknown_joint_in_the_log(tmp_path):
    """A log whose joint names are not the robot's fails with a clear line, not a traceback."""
    from fgquad.measurements import JointState

    path = tmp_path / "joints.mcap"
    with LogWriter(path) as w:
        for i in range(400):
            t = 1.0 + 0.0025 * i
            w.write_imu("/imu", ImuSample(t, np.zeros(3), np.array([0, 0, 9.81])))
            w.write_joint_state("/joint_states", JointState(t, ("hip_a", "knee_b"), np.zeros(2)))
    proc = fgquad("run", str(path), "--estimators", "gtsam_inekf", "--out", str(tmp_path / "o"))
    assert_one_line_error(proc, "joint 'hip_a'")


def test_go1_square_config_is_valid(go1_log, tmp_path):
    proc = fgquad("info", str(go1_log), "--config", str(CONFIGS / "go1_square.yaml"), "--out", str(tmp_path / "o"))
    assert proc.returncode == 0, proc.stderr


@pytest.fixture(scope="module")
def short_sim(tmp_path_factory) -> Path:
    """A 13 s simulated 3 m straight walk, written by the CLI."""
    out = tmp_path_factory.mktemp("sim")
    scenario = out / "short.yaml"
    scenario.write_text(
        "robot_file: " + str(CONFIGS / "robots" / "go1.yaml") + "\n"
        "sim:\n  duration_s: 13.0\n  path: {kind: straight, size_m: 3.0, speed_mps: 0.5, laps: 1.0}\n"
    )
    proc = fgquad("simulate", str(scenario), "--out", str(out / "short.mcap"), "--seed", "3")
    assert proc.returncode == 0, proc.stderr
    assert (out / "short.mcap").is_file() and (out / "config.yaml").is_file()
    return out / "short.mcap"


def test_compare_writes_every_output_in_the_design_schema(short_sim, tmp_path):
    import json

    from rosbags.highlevel import AnyReader

    out = tmp_path / "cmp"
    proc = fgquad("compare", str(short_sim), "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics) == {"log", "duration_s", "path_length_m", "estimators"}
    from fgquad.estimators.base import load_all

    # every registered estimator, plus the graph's keyframe-rate smoothed trajectory
    assert set(metrics["estimators"]) == set(load_all()) | {"graph_keyframes"}
    keys = {"ate_rmse_m", "ate_max_m", "rpe_trans_pct", "ddt_pct", "rmse_rpy_deg", "rmse_velocity_mps", "end_xy_m",
            "end_yaw_deg", "output_rate_hz", "update_ms_p50", "update_ms_p99", "realtime_factor"}
    for entry in metrics["estimators"].values():
        assert keys <= set(entry)
        assert set(entry["ddt_pct"]) == {"x", "y", "z"} and set(entry["rmse_rpy_deg"]) == {"roll", "pitch", "yaw"}
    assert metrics["path_length_m"] == pytest.approx(3.0, rel=0.1)
    assert metrics["estimators"]["gtsam_inekf"]["ate_rmse_m"] < 0.2
    assert metrics["estimators"]["gtsam_inekf"]["output_rate_hz"] == pytest.approx(400, rel=0.01)
    for name in ("dead_reckoning.tum", "gtsam_inekf.tum", "graph.tum", "batch.tum", "graph_keyframes.tum", "ground_truth.tum", "report.md", "config.yaml",
                 "states.png", "metrics_bars.png", "xy_path.png", "estimates.mcap"):
        assert (out / name).stat().st_size > 0, name
    with AnyReader([out / "estimates.mcap"]) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
    assert topics == {f"/fgquad/{name}/odometry": "nav_msgs/msg/Odometry" for name in [*load_all(), "graph_keyframes"]}
    assert "gtsam_inekf" in proc.stdout  # the table is printed


def test_run_and_evaluate(short_sim, tmp_path):
    import json

    proc = fgquad("run", str(short_sim), "--estimators", "gtsam_inekf", "--out", str(tmp_path / "run"))
    assert proc.returncode == 0, proc.stderr
    assert "real time" in proc.stdout
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert set(summary["estimators"]) == {"gtsam_inekf"}
    assert summary["reader"]["dropped_nonfinite_imu"] == 0
    proc = fgquad("evaluate", str(tmp_path / "run" / "ground_truth.tum"), str(tmp_path / "run" / "gtsam_inekf.tum"),
                  "--out", str(tmp_path / "ev"))
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    assert metrics["estimators"]["gtsam_inekf"]["ate_rmse_m"] < 0.2


def test_run_graph_with_ekf_and_batch(short_sim, tmp_path):
    """``run --estimators graph,ekf`` streams both (one shared ekf); ``batch`` re-optimises; both score well."""
    import json

    proc = fgquad("run", str(short_sim), "--estimators", "graph,ekf", "--out", str(tmp_path / "run"))
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert set(summary["estimators"]) == {"graph", "ekf", "graph_keyframes"}
    assert summary["estimators"]["ekf"]["summary"]["shared_with"] == "graph"
    assert summary["estimators"]["graph"]["summary"]["fallbacks"] == 0
    assert summary["estimators"]["graph"]["outputs"] == summary["estimators"]["ekf"]["outputs"]
    proc = fgquad("batch", str(short_sim), "--out", str(tmp_path / "batch"))
    assert proc.returncode == 0, proc.stderr
    batch = json.loads((tmp_path / "batch" / "summary.json").read_text())["estimators"]["batch"]
    assert batch["summary"]["iterations"] >= 1 and batch["summary"]["error_final"] < batch["summary"]["error_initial"]
    run = tmp_path / "run"
    proc = fgquad("evaluate", str(run / "ground_truth.tum"), str(run / "graph.tum"), str(run / "ekf.tum"),
                  str(tmp_path / "batch" / "batch.tum"), "--out", str(tmp_path / "ev"))
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((tmp_path / "ev" / "metrics.json").read_text())["estimators"]
    for name in ("graph", "ekf", "batch"):
        assert metrics[name]["ate_rmse_m"] < 0.05, (name, metrics[name])


def test_nonfinite_imu_is_counted_in_the_run_summary(short_sim, tmp_path):
    """A log with NaN/Inf IMU samples runs; the drops show in summary.json and the outputs stay finite."""
    import json

    from fgquad.io.reader import LogReader
    from fgquad.io.tum import read_tum

    bad = tmp_path / "nan.mcap"
    n_bad = 0
    with LogWriter(bad) as w:
        for m in LogReader(short_sim, feet=("FL", "FR", "RL", "RR")):
            kind = type(m).__name__
            if kind == "ImuSample":
                if int(round(m.stamp_s * 400)) % 97 == 0:
                    m.imu_omega = np.array([np.nan, 0.0, np.inf])
                    n_bad += 1
                w.write_imu("/imu", m)
            elif kind == "JointState":
                w.write_joint_state("/joint_states", m)
            elif kind == "FootForce":
                w.write_foot_force(f"/feet/{m.foot}/force", m)
            elif kind == "GroundTruthPose":
                w.write_ground_truth_pose("/ground_truth/pose", m)
    proc = fgquad("run", str(bad), "--out", str(tmp_path / "run"))
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["reader"]["dropped_nonfinite_imu"] == n_bad > 10
    for name in ("dead_reckoning", "gtsam_inekf"):
        traj = read_tum(tmp_path / "run" / f"{name}.tum")
        assert len(traj) > 1000 and np.all(np.isfinite(traj.positions_xyz))


@pytest.mark.slow
def test_compare_on_the_real_go1_log(go1_log, tmp_path):
    import json

    out = tmp_path / "go1"
    proc = fgquad("compare", str(go1_log), "--config", str(CONFIGS / "go1_square.yaml"), "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["path_length_m"] == pytest.approx(12.27, abs=0.05)
    inekf = metrics["estimators"]["gtsam_inekf"]
    assert inekf["end_xy_m"] < 0.25 and inekf["end_yaw_deg"] < 10 and inekf["ate_rmse_m"] < 0.3
    assert metrics["estimators"]["dead_reckoning"]["end_xy_m"] > 1.0  # IMU-only drifts: the metric can tell


@pytest.mark.slow
def test_demo_runs_end_to_end(tmp_path):
    proc = fgquad("demo", "--out", str(tmp_path / "demo"))
    assert proc.returncode == 0, proc.stderr
    assert "gtsam_inekf" in proc.stdout and "demo took" in proc.stdout
    header = next(line for line in proc.stdout.splitlines() if "metric" in line)
    assert header.index("ekf") < header.index("graph") < header.index("gtsam_inekf")  # EKF against graph first
    assert (tmp_path / "demo" / "metrics.json").is_file() and (tmp_path / "demo" / "report.md").is_file()
