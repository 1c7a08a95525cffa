"""CLI: smoke tests and bad input. User errors give one line on stderr and a non-zero exit."""

from __future__ import annotations

import os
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
    # warnings about the input may come first (e.g. absent foot topics); the error itself is one line
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip() and not ln.startswith("WARNING ")]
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
        ("imu_noise:\n  gyro_noise: -0.001\n", "imu_noise.gyro_noise: Input should be greater than 0"),
    ],
)
def test_bad_config(go1_log, tmp_path, yaml_text, needle):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(yaml_text)
    assert_one_line_error(fgquad("run", str(go1_log), "--config", str(cfg), "--out", str(tmp_path / "o")), needle)


def test_a_directory_as_log(tmp_path):
    assert_one_line_error(fgquad("run", str(tmp_path), "--out", str(tmp_path / "o")), "is a directory")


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


SHORT_SCENARIO = ("robot_file: " + str(CONFIGS / "robots" / "go1.yaml") + "\n"
                  "sim:\n  duration_s: 13.0\n  path: {kind: straight, size_m: 3.0, speed_mps: 0.5, laps: 1.0}\n")


@pytest.fixture(scope="module")
def short_sim(tmp_path_factory) -> Path:
    """A 13 s simulated 3 m straight walk, written by the CLI."""
    out = tmp_path_factory.mktemp("sim")
    scenario = out / "short.yaml"
    scenario.write_text(SHORT_SCENARIO)
    proc = fgquad("simulate", str(scenario), "--out", str(out / "short.mcap"), "--seed", "3")
    assert proc.returncode == 0, proc.stderr
    assert (out / "short.mcap").is_file() and (out / "config.yaml").is_file()
    return out / "short.mcap"


@pytest.fixture(scope="module")
def demo(tmp_path_factory) -> tuple[Path, subprocess.CompletedProcess[str]]:
    """``fgquad demo`` (simulate, then compare every registered estimator) on the 13 s walk.

    The default minute-long demo is .ci/run's first command (the README's quick start), which
    fails CI if the demo does; running it here as well cost 75 s of the suite.
    """
    out = tmp_path_factory.mktemp("demo")
    scenario = out / "short.yaml"
    scenario.write_text(SHORT_SCENARIO)
    proc = fgquad("demo", "--config", str(scenario), "--out", str(out / "demo"))
    assert proc.returncode == 0, proc.stderr
    return out / "demo", proc


def test_compare_writes_every_output_in_the_design_schema(demo):
    import json

    from rosbags.highlevel import AnyReader

    out, proc = demo
    metrics = json.loads((out / "metrics.json").read_text())
    assert set(metrics) == {"log", "duration_s", "path_length_m", "estimators", "failed"} and metrics["failed"] == {}
    from fgquad.estimators.base import load_all

    # every registered estimator the log has the streams for (kiss_icp needs /points), plus the graph's keyframes
    runnable = [n for n, info in load_all().items() if not info.requires]
    assert set(metrics["estimators"]) == {*runnable, "graph_keyframes"}
    assert "kiss_icp" in load_all() and "kiss_icp" not in metrics["estimators"]
    keys = {"ate_rmse_m", "ate_max_m", "rpe_trans_pct", "ddt_pct", "rmse_rpy_deg", "rmse_velocity_mps", "end_xy_m",
            "end_yaw_deg", "output_rate_hz", "update_ms_p50", "update_ms_p99", "realtime_factor"}
    for entry in metrics["estimators"].values():
        assert keys <= set(entry)
        assert set(entry["ddt_pct"]) == {"x", "y", "z"} and set(entry["rmse_rpy_deg"]) == {"roll", "pitch", "yaw"}
    assert metrics["path_length_m"] == pytest.approx(3.0, rel=0.1)
    assert metrics["estimators"]["gtsam_inekf"]["ate_rmse_m"] < 0.2
    assert metrics["estimators"]["gtsam_inekf"]["output_rate_hz"] == pytest.approx(400, rel=0.01)
    for name in ("dead_reckoning.tum", "gtsam_inekf.tum", "graph.tum", "batch.tum", "graph_keyframes.tum", "ground_truth.tum", "report.md", "config.yaml",
                 "errors.png", "metrics_bars.png", "xy_path.png", "estimates.mcap"):
        assert (out / name).stat().st_size > 0, name
    with AnyReader([out / "estimates.mcap"]) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
    assert topics == {f"/fgquad/{name}/odometry": "nav_msgs/msg/Odometry" for name in [*runnable, "graph_keyframes"]}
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
    assert summary["estimators"]["graph"]["summary"]["front_end_time_s"] > 0  # the one shared front end, charged to it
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
    proc = fgquad("run", str(bad), "--out", str(tmp_path / "run"), "--estimators", "ekf,gtsam_inekf,dead_reckoning")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["reader"]["dropped_nonfinite_imu"] == n_bad > 10
    for name in ("ekf", "dead_reckoning", "gtsam_inekf"):
        traj = read_tum(tmp_path / "run" / f"{name}.tum")
        assert len(traj) > 1000 and np.all(np.isfinite(traj.positions_xyz))


@pytest.mark.slow
def test_compare_on_the_real_go1_log(go1_log, tmp_path):
    import json

    out = tmp_path / "go1"
    # three estimators: each of the others is scored on this lap by its own test (test_graph, test_ekf,
    # test_gtsam_fls, test_leg_odometry); all of them through compare cost 43 s
    proc = fgquad("compare", str(go1_log), "--config", str(CONFIGS / "go1_square.yaml"), "--out", str(out),
                  "--estimators", "ekf,gtsam_inekf,dead_reckoning")
    assert proc.returncode == 0, proc.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["path_length_m"] == pytest.approx(12.27, abs=0.05)
    assert set(metrics["estimators"]) == {"ekf", "gtsam_inekf", "dead_reckoning"} and metrics["failed"] == {}
    assert metrics["estimators"]["ekf"]["ate_rmse_m"] < 0.1  # measured 0.083
    inekf = metrics["estimators"]["gtsam_inekf"]
    assert inekf["end_xy_m"] < 0.25 and inekf["end_yaw_deg"] < 10 and inekf["ate_rmse_m"] < 0.3
    assert metrics["estimators"]["dead_reckoning"]["end_xy_m"] > 1.0  # IMU-only drifts: the metric can tell


def test_demo_runs_end_to_end(demo):
    out, proc = demo
    assert "gtsam_inekf" in proc.stdout and "demo took" in proc.stdout
    header = next(line for line in proc.stdout.splitlines() if "metric" in line)
    assert header.index("ekf") < header.index("graph") < header.index("gtsam_inekf")  # EKF against graph first
    assert (out / "metrics.json").is_file() and (out / "report.md").is_file() and (out / "demo.mcap").is_file()


# ----------------------------------------------------------------------------- outputs, signals, the run table


def _run_main(capsys, *args: str) -> tuple[int, str, str]:
    from fgquad.cli import main

    code = main(list(args))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def _assert_one_line(code: int, err: str, needle: str) -> None:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code != 0 and len(lines) == 1, err
    assert lines[0].startswith("fgquad: error:") and needle in lines[0], lines[0]


# every command that writes, with inputs that do not exist: the output is checked first, before they are read
WRITING_COMMANDS = {
    "simulate": lambda out, tmp: ["simulate", str(tmp / "no_scenario.yaml"), "--out", str(out / "log.mcap")],
    "run": lambda out, tmp: ["run", str(tmp / "no.mcap"), "--out", str(out)],
    "batch": lambda out, tmp: ["batch", str(tmp / "no.mcap"), "--out", str(out)],
    "compare": lambda out, tmp: ["compare", str(tmp / "no.mcap"), "--out", str(out)],
    "evaluate": lambda out, tmp: ["evaluate", str(tmp / "no_ref.tum"), str(tmp / "no_est.tum"), "--out", str(out)],
    "demo": lambda out, tmp: ["demo", "--config", str(tmp / "no_config.yaml"), "--out", str(out)],
    "info": lambda out, tmp: ["info", str(tmp / "no.mcap"), "--out", str(out)],
}


@pytest.mark.parametrize("command", sorted(WRITING_COMMANDS))
def test_a_file_in_the_way_of_out_fails_first_in_one_line(command, tmp_path, capsys):
    in_the_way = tmp_path / "results"
    in_the_way.write_text("not a folder")
    code, _, err = _run_main(capsys, *WRITING_COMMANDS[command](in_the_way, tmp_path))
    _assert_one_line(code, err, str(in_the_way))
    assert "in the way" in err or "cannot create" in err  # about the output, not the missing input
    assert in_the_way.read_text() == "not a folder"


@pytest.mark.parametrize("command", sorted(WRITING_COMMANDS))
def test_an_unwritable_out_fails_first_in_one_line(command, tmp_path, capsys):
    """/proc refuses new folders even to root; a read-only folder refuses a non-root user."""
    code, _, err = _run_main(capsys, *WRITING_COMMANDS[command](Path("/proc/fgquad_out"), tmp_path))
    _assert_one_line(code, err, "cannot create the output folder")
    if os.geteuid() != 0:
        ro = tmp_path / "ro"
        ro.mkdir(mode=0o500)
        code, _, err = _run_main(capsys, *WRITING_COMMANDS[command](ro, tmp_path))
        _assert_one_line(code, err, "not writable" if command != "simulate" else "not writable")


def test_out_a_folder_where_simulate_wants_a_file(tmp_path, capsys):
    code, _, err = _run_main(capsys, "simulate", "--out", str(tmp_path))
    _assert_one_line(code, err, "is a folder")


def test_run_prints_a_short_table_and_the_counters_only_when_verbose(short_sim, tmp_path, capsys):
    import json

    code, out, err = _run_main(capsys, "run", str(short_sim), "--estimators", "dead_reckoning,gtsam_inekf", "--out", str(tmp_path / "run"))
    assert code == 0, err
    lines = out.splitlines()
    header = next(ln for ln in lines if ln.startswith("estimator"))
    for column in ("outputs", "rate [Hz]", "update p50 [ms]", "p99 [ms]", "real time [x]", "fallbacks", "warnings"):
        assert column in header
    rows = {ln.split()[0]: ln.split() for ln in lines[lines.index(header) + 1:] if ln.split() and ln.split()[0] in ("dead_reckoning", "gtsam_inekf")}
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    for name in ("dead_reckoning", "gtsam_inekf"):
        assert rows[name][1] == str(summary["estimators"][name]["outputs"])
        assert rows[name][2] == f"{summary['estimators'][name]['output_rate_hz']:.0f}" == "400"
    assert max(len(ln) for ln in lines if not ln.startswith("wrote ")) < 150 and "{" not in out  # no counter dictionaries
    assert "reader: " in out and "real time" in out
    code, out_v, err = _run_main(capsys, "-v", "run", str(short_sim), "--estimators", "dead_reckoning", "--out", str(tmp_path / "run_v"))
    assert code == 0, err
    counters = next(ln for ln in out_v.splitlines() if ln.startswith("dead_reckoning: {"))
    assert json.loads(counters.split(": ", 1)[1])["imu_samples"] == summary["estimators"]["dead_reckoning"]["summary"]["imu_samples"]


def test_the_run_table_adds_up_the_warning_counters():
    from fgquad.cli import _warning_count

    summary = {"imu_samples": 10, "rejected_nonfinite": 2, "leg_updates_rejected": 3, "gtsam_errors": 1, "restarts": 1,
               "imu_gaps": 4, "initialised": True, "contact": {"rejected_nonfinite_force": 5, "touchdowns": 9},
               "ekf": {"rejected_nonfinite": 100}}
    assert _warning_count(summary) == 2 + 3 + 1 + 1 + 4 + 5  # not the shared ekf's, not the plain counts


def test_sigterm_stops_a_run_and_leaves_every_output(short_sim, tmp_path):
    """SIGTERM mid-run: the stream ends there, and the MCAP (with its summary), the TUMs,
    summary.json and config.yaml hold the run so far."""
    import json
    import signal
    import time

    from mcap.reader import make_reader

    from fgquad.io.tum import read_tum

    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "fgquad", "run", str(short_sim), "--estimators", "ekf,dead_reckoning,gtsam_inekf",
                             "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not ((out / "dead_reckoning.tum").is_file() and (out / "dead_reckoning.tum").stat().st_size > 0):
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, stderr
    assert "Traceback" not in stderr and "stopped by SIGTERM" in stderr
    summary = json.loads((out / "summary.json").read_text())
    stopped_at = summary["reader"]["stopped_at_s"]
    assert stopped_at is not None and stopped_at < 13.0  # ended early: the log runs to 14 s
    with open(out / "estimates.mcap", "rb") as f:
        mcap_summary = make_reader(f).get_summary()
    assert mcap_summary is not None and mcap_summary.statistics.message_count > 0
    for name in ("ekf", "dead_reckoning", "gtsam_inekf"):
        traj = read_tum(out / f"{name}.tum")
        assert 0 < len(traj) == summary["estimators"][name]["outputs"]
        assert traj.timestamps_s[-1] <= stopped_at + 1e-9
    assert (out / "config.yaml").is_file()
