"""The GTSAM fixed-lag-smoother peer (gtsam_fls): frames, a simulated walk, the real lap.

The adapter logic is shared with gtsam_inekf (fgquad/estimators/peers/gtsam_legged.py);
these tests run it against ``gtsam.LeggedFixedLagSmoother``, whose state, bias and
covariance handling differ from the EKF's.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fgquad.config import load_config
from fgquad.errors import ConfigError
from fgquad.estimators.peers.gtsam_fls import GtsamFls
from fgquad.frontend.contact_threshold import ThresholdContactDetector
from fgquad.geometry import matrix_from_quat_xyzw, so3_log
from fgquad.measurements import ImuSample

from conftest import CONFIGS
from test_estimators import DT, G, _end_drift, _inject_nans, _run, _standing_stream, initializer, swaying_on_fixed_feet

# one lap of the default square, quiet gyro: the errors come from the legs, not from yaw drift
# point feet: GTSAM's legged estimators take the foot frame as the contact point (on rolling feet, the
# simulator's default, the same lap gives ATE 0.106 m instead of 0.069 m)
WALK = {"sim": {"duration_s": 30.0, "path": {"laps": 1.0}, "imu": {"gyro_noise": 2.0e-4}, "rolling_feet": False}}


def _fls(robot, **kwargs) -> GtsamFls:
    n = len(robot.foot_names)
    detector = ThresholdContactDetector(robot.foot_names, [50.0] * n, [25.0] * n)
    return GtsamFls(robot, initializer(robot.base_R_imu), detector, gravity_mps2=G, **kwargs)


@pytest.mark.parametrize("imu_rpy", [[0.3, 0.0, 0.5], [np.pi, 0.0, 0.5]], ids=["tilted-mount", "upside-down-mount"])
def test_gtsam_fls_tracks_a_base_swaying_on_fixed_feet(imu_rpy: list[float]) -> None:
    """Frames check, as for gtsam_inekf: the smoother's NavState is the IMU, body points the base.

    Measured 0.5 mm and 0.006 deg. An identity body_P_imu gives 36 mm, body points
    relative to the IMU 138 mm, the IMU reported as the base 54 mm (no lever arm) or 33 deg
    (no mount rotation). The upside-down mount makes the full-contact initialisation throw
    and exercises the restart.
    """
    robot, stream, R, p, t0 = swaying_on_fixed_feet(imu_rpy)
    est = _fls(robot)
    outs = _run(est, stream)

    assert outs[0].stamp_s < t0 and outs[-1].stamp_s == pytest.approx(t0 + 3.0, abs=DT)
    assert len(outs) == sum(isinstance(m, ImuSample) and m.stamp_s >= outs[0].stamp_s for m in stream)  # one per IMU sample
    pos_err = max(np.linalg.norm(o.world_p_base - p(o.stamp_s)) for o in outs)
    rot_err = max(np.linalg.norm(so3_log(matrix_from_quat_xyzw(o.world_q_base_xyzw).T @ R(o.stamp_s))) for o in outs)
    vel_err = max(np.linalg.norm(o.world_v_base - (p(o.stamp_s + 1e-4) - p(o.stamp_s - 1e-4)) / 2e-4) for o in outs)
    assert pos_err < 3e-3, f"base position off by {pos_err * 1e3:.1f} mm"
    assert np.degrees(rot_err) < 0.05
    assert vel_err < 0.01, f"base velocity off by {vel_err * 1e3:.1f} mm/s"  # the lever arm ω × r is in it
    s = est.summary()
    assert s["contact_updates"] >= 30 and s["gtsam_errors"] == s["restarts"]
    assert s["restarts"] == (1 if imu_rpy[0] == np.pi else 0)
    assert all(o.pose_covariance is None and o.velocity_covariance is None for o in outs)  # no covariance in the bindings


def test_gtsam_fls_stands_still_through_nans(go1_robot, rng: np.random.Generator) -> None:
    stream, injected = _inject_nans(_standing_stream(go1_robot, rng))
    est = _fls(go1_robot)
    outs = _run(est, stream)
    assert len(outs) > 500
    assert all(np.all(np.isfinite(o.world_p_base)) and np.all(np.isfinite(o.world_v_base)) for o in outs)
    assert est.summary()["rejected_nonfinite"] >= injected["imu"] + injected["joints"]
    assert outs[0].world_p_base[2] == pytest.approx(0.311, abs=0.005)  # start height from kinematics
    assert np.linalg.norm(outs[-1].world_p_base - outs[0].world_p_base) < 0.02


@pytest.fixture(scope="module")
def walk_log(tmp_path_factory) -> Path:
    from fgquad.sim import simulate

    path = tmp_path_factory.mktemp("fls") / "walk.mcap"
    simulate(load_config(CONFIGS / "scenarios" / "default.yaml", overrides=WALK), path)
    return path


def test_gtsam_fls_on_a_simulated_lap(walk_log: Path) -> None:
    """End to end through the registry and the pipeline on one 12 m lap of the default square."""
    from fgquad import pipeline
    from fgquad.eval.metrics import evaluate

    cfg = load_config(CONFIGS / "scenarios" / "default.yaml", overrides=WALK)
    out = pipeline.run(walk_log, cfg, ["gtsam_fls"])
    res = out.results["gtsam_fls"]
    m = evaluate(out.truth.trajectory(), {"gtsam_fls": res.trajectory()}, None, cfg.eval)["estimators"]["gtsam_fls"]
    # measured: ATE 0.069 m, end 0.064 m, roll/pitch RMSE 0.13/0.08 deg, velocity 0.042 m/s (gtsam_inekf: the same)
    assert m["ate_rmse_m"] < 0.1, m["ate_rmse_m"]
    assert m["end_xy_m"] < 0.1, m["end_xy_m"]
    assert m["rmse_rpy_deg"]["roll"] < 0.3 and m["rmse_rpy_deg"]["pitch"] < 0.3
    assert m["rmse_velocity_mps"] < 0.07
    assert res.summary["gtsam_errors"] == 0 and res.summary["init_static"]
    assert res.timing()["output_rate_hz"] == pytest.approx(400.0, rel=0.01)


def test_gtsam_fls_config_and_registry(go1_robot) -> None:
    from fgquad.estimators.base import make_estimator

    assert load_config().estimators.gtsam_fls.lag_s == 2.0
    est = make_estimator("gtsam_fls", load_config(), go1_robot)
    assert isinstance(est, GtsamFls) and est.lag_s == 2.0
    with pytest.raises(ConfigError):  # EKF-only parameter: GTSAM's smoother has no foothold random walk
        load_config(overrides={"estimators": {"gtsam_fls": {"foothold_process_sigma_m": 1e-3}}})
    with pytest.raises(ConfigError):
        load_config(overrides={"estimators": {"gtsam_fls": {"lag_s": 0.0}}})
    with pytest.raises(ValueError):
        _fls(go1_robot, lag_s=-1.0)


@pytest.mark.slow
def test_gtsam_fls_on_the_real_go1_lap(go1_log: Path) -> None:
    from fgquad.estimators.base import make_estimator
    from fgquad.estimators.runner import run_estimators
    from fgquad.io.reader import LogReader
    from fgquad.robot import load_robot

    config = load_config(CONFIGS / "go1_square.yaml")
    robot = load_robot(config.robot)
    reader = LogReader(go1_log, config.topics, robot.foot_names, required=("imu", "joint_states", "ground_truth_pose"))
    results, truth = run_estimators(iter(reader), {"gtsam_fls": make_estimator("gtsam_fls", config, robot)})
    res = results["gtsam_fls"]
    end_xy, end_yaw, ate = _end_drift(res, truth)
    # measured: 0.139 m, 6.1 deg, ATE 0.219 m (gtsam_inekf: 0.138 m, 6.1 deg, 0.219 m);
    # without the config's accel_noise: 0.34 m, ATE 0.45 m
    assert end_xy < 0.25, f"end xy {end_xy:.3f} m"
    assert abs(end_yaw) < 8.0, f"end yaw {end_yaw:.2f} deg"
    assert ate < 0.3, f"ATE {ate:.3f} m"
    s = res.summary
    assert s["gtsam_errors"] == 0 and s["init_static"] and s["contact_updates"] > 400
    np.testing.assert_allclose(s["bias_gyro_radps"], s["gyro_bias_radps"], atol=1e-6)  # GTSAM's bias prior holds it
    assert res.timing()["output_rate_hz"] == pytest.approx(400.0, rel=0.02)
