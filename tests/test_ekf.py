"""The paper's leg-odometry ESKF end to end: simulated targets, slips, sensor faults, the real Go1 lap."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

from fgquad import pipeline
from fgquad.config import load_config
from fgquad.eval.metrics import evaluate
from fgquad.sim import simulate
from fgquad.sim.faults import frozen_encoders, stuck_foot_sensor

from conftest import CONFIGS

# A 30 s lap of the default square with a realistic gyro (2e-4 rad/s/sqrt(Hz)), so that
# position errors come from the legs rather than from yaw drift.
SHORT = {"sim": {"duration_s": 30.0, "path": {"laps": 1.0}, "imu": {"gyro_noise": 2.0e-4}}}


def _slips(n: int, distance_m: float) -> list[dict]:
    feet = ["FL", "FR", "RL", "RR"]
    return [
        {"start_s": 5.0 + 1.5 * k, "foot": feet[k % 4], "distance_m": distance_m, "duration_s": 0.1,
         "direction_xy": [float(np.cos(0.7 * k)), float(np.sin(0.7 * k))]}
        for k in range(n)
    ]


def _score(log: Path, overrides: dict, names: list[str]) -> tuple[dict, dict]:
    cfg = load_config(CONFIGS / "scenarios" / "default.yaml", overrides=overrides)
    out = pipeline.run(log, cfg, names)
    metrics = evaluate(out.truth.trajectory(), {n: r.trajectory() for n, r in out.results.items()}, None, cfg.eval)
    return metrics["estimators"], {n: r for n, r in out.results.items()}


@pytest.fixture(scope="module")
def short_logs(tmp_path_factory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("ekf")
    logs = {"clean": out / "clean.mcap", "slip": out / "slip.mcap"}
    simulate(load_config(CONFIGS / "scenarios" / "default.yaml", overrides=SHORT), logs["clean"])
    slipping = copy.deepcopy(SHORT)
    slipping["sim"]["slips"] = _slips(13, 0.08)
    simulate(load_config(CONFIGS / "scenarios" / "default.yaml", overrides=slipping), logs["slip"])
    return logs


def test_ekf_on_the_simulated_lap(short_logs):
    metrics, results = _score(short_logs["clean"], SHORT, ["ekf"])
    m = metrics["ekf"]
    assert m["rmse_rpy_deg"]["roll"] < 0.5 and m["rmse_rpy_deg"]["pitch"] < 0.5
    assert m["ddt_pct"]["x"] < 1.0 and m["ddt_pct"]["y"] < 1.0
    assert m["ate_rmse_m"] < 0.08
    res = results["ekf"]
    # output at IMU rate, with a positive definite pose covariance that grows in yaw
    stamps = np.array([e.stamp_s for e in res.estimates])
    assert np.median(np.diff(stamps)) == pytest.approx(1 / 400, rel=1e-3)
    cov = np.array([e.pose_covariance for e in res.estimates])
    assert np.all(np.isfinite(cov)) and np.all(np.linalg.eigvalsh(cov[-1]) > 0)
    assert cov[-1, 5, 5] > cov[len(cov) // 10, 5, 5]  # yaw is unobservable: its variance grows
    s = res.summary
    assert s["leg_updates"] > 0.9 * (s["leg_updates"] + s.get("leg_updates_rejected", 0))
    assert s.get("standstill_updates", 0) > 50


def test_slip_handling_bounds_the_damage(short_logs):
    clean, _ = _score(short_logs["clean"], SHORT, ["ekf"])
    on, res_on = _score(short_logs["slip"], SHORT, ["ekf"])
    # "off": neither the slip test nor the χ² gate (both are the outlier handling)
    off, _ = _score(short_logs["slip"], {**SHORT, "estimators": {"ekf": {"slip_handling": False, "gate_probability": None}}}, ["ekf"])
    base = clean["ekf"]["ate_rmse_m"]
    rise_on = on["ekf"]["ate_rmse_m"] / base - 1.0
    rise_off = off["ekf"]["ate_rmse_m"] / base - 1.0
    assert res_on["ekf"].summary["slip_detected"] > 10
    assert rise_on <= 0.25, (base, rise_on, rise_off)
    assert rise_off > 2.0 * max(rise_on, 0.05), (base, rise_on, rise_off)


@pytest.mark.parametrize("fault", ["stuck_on", "stuck_off", "frozen_encoders"])
def test_sensor_faults_do_not_break_the_filter(short_logs, tmp_path, fault):
    bad = tmp_path / f"{fault}.mcap"
    if fault == "frozen_encoders":
        frozen_encoders(short_logs["clean"], bad, start_s=12.0, duration_s=0.5)
    else:
        stuck_foot_sensor(short_logs["clean"], bad, foot="FL", start_s=8.0, duration_s=5.0, value=800.0 if fault == "stuck_on" else 0.0)
    clean, _ = _score(short_logs["clean"], SHORT, ["ekf"])
    metrics, results = _score(bad, SHORT, ["ekf"])
    traj = results["ekf"].trajectory()
    assert np.all(np.isfinite(traj.positions_xyz)) and np.all(np.isfinite(traj.orientations_quat_xyzw))
    assert metrics["ekf"]["ate_rmse_m"] < 2.0 * clean["ekf"]["ate_rmse_m"] + 0.02
    s = results["ekf"].summary
    if fault == "frozen_encoders":
        assert s["leg_odometry"].get("frozen_episodes", 0) >= 1, s["leg_odometry"]
    else:
        assert s["contact"]["fallbacks_total"] >= 1


@pytest.mark.slow
def test_ekf_beats_the_gtsam_peer_on_the_real_lap(go1_log):
    cfg = load_config(CONFIGS / "go1_square.yaml")
    out = pipeline.run(go1_log, cfg, ["ekf", "gtsam_inekf"])
    m = evaluate(out.truth.trajectory(), {n: r.trajectory() for n, r in out.results.items()}, None, cfg.eval)["estimators"]
    ekf, peer = m["ekf"], m["gtsam_inekf"]
    assert ekf["ate_rmse_m"] < peer["ate_rmse_m"] and ekf["end_xy_m"] < peer["end_xy_m"]
    assert ekf["ate_rmse_m"] <= 0.15  # the issue's aim
    assert ekf["end_xy_pct"] <= 1.0
    # the standing start after the static window (~0.9 s): 179 zero-rate updates; 0 while jittered joint
    # stamps kept the joints from ever reading still
    assert out.results["ekf"].summary.get("standstill_updates", 0) >= 100, out.results["ekf"].summary


def test_a_static_start_sets_the_gyro_bias_covariance_from_its_window(tmp_path):
    """After a static initialisation the gyro bias is known to σ_g / √T (T the window, σ_g the
    gyro's noise density), as in the graph's prior, not to the configured non-static sigma."""
    from fgquad.estimators.context import SharedFrontEnd
    from fgquad.estimators.ekf import make_ekf_filter
    from fgquad.frontend.frontend import make_frontend
    from fgquad.io.reader import LogReader
    from fgquad.robot import load_robot

    over = {"sim": {"duration_s": 3.0, "standing_s": 10.0}, "estimators": {"ekf": {"standstill_update": False}}}
    config = load_config(CONFIGS / "scenarios" / "default.yaml", overrides=over)
    log = tmp_path / "standing.mcap"
    simulate(config, log)
    robot = load_robot(config.robot)
    ekf = make_ekf_filter(config, robot)
    shared = SharedFrontEnd(make_frontend(config, robot), ekf)
    for m in LogReader(log, config.topics, robot.foot_names, ground_truth=False):
        shared.step(m)
        if ekf.filter is not None:
            break
    assert ekf.summary()["init_static"]
    t0, t1 = ekf.summary()["init_window_s"]
    expected = config.imu_noise.gyro_noise / np.sqrt(t1 - t0)
    assert expected < 0.7 * config.estimators.ekf.initial_sigma_gyro_bias_radps  # the test tells them apart
    np.testing.assert_allclose(np.sqrt(np.diag(ekf.filter.P)[12:15]), expected, rtol=0.02)
