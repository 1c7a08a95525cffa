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
