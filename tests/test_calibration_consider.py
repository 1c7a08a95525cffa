"""What the calibration leaves unknown: the IMU's tilt against the legs' base frame and the gyro's scale,
carried beside the ekf's and the graph's covariances (``fgquad.estimators.calibration_consider``).

The compiled kernels against a numpy twin; then the simulator with a real robot's errors (its IMU
mounted a degree off the robot YAML's, or its gyro 1 % off in scale): the estimators' drift is what
the sensitivities predict, and the position NEES is honest with the consider term and not without it.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import CONFIGS, GO1_LOG
from scipy.spatial.transform import Rotation

from fgquad.estimators.calibration_consider import CalibrationConsider


def _twin_sensitivities(t, R, v):
    """A, b, ψ by plain numpy sums along a path (rectangle rule for A, midpoint ψ for b)."""
    yaw = np.unwrap(np.arctan2(R[:, 1, 0], R[:, 0, 0]))
    psi = yaw - yaw[0]
    dt = np.diff(t)
    A = np.zeros((3, 2))
    b = np.zeros(3)
    for k in range(1, len(t)):
        for j in range(2):
            A[:, j] += dt[k - 1] * np.cross(v[k], R[k][:, j])
        b += dt[k - 1] * 0.5 * (psi[k] + psi[k - 1]) * np.cross([0.0, 0.0, 1.0], v[k])
    return A, b, psi[-1]


def test_the_compiled_sensitivities_and_covariance_match_a_numpy_twin(rng):
    n = 400
    t = np.cumsum(rng.uniform(0.001, 0.004, n))
    yaw = np.cumsum(rng.normal(0.0, 0.05, n))  # several turns' worth, across ±π
    R = Rotation.from_euler("ZYX", np.c_[yaw, rng.normal(0, 0.05, n), rng.normal(0, 0.05, n)]).as_matrix()
    v = rng.normal(0.0, 0.5, (n, 3))
    c = CalibrationConsider.start(t[0], R[0], np.radians(1.0), 0.005)
    for k in range(1, n):
        c = c.advanced(t[k], R[k], v[k])
    A, b, psi = _twin_sensitivities(t, R, v)
    np.testing.assert_allclose(c.A, A, atol=1e-12)
    np.testing.assert_allclose(c.b, b, atol=1e-12)
    assert c.psi == pytest.approx(psi, abs=1e-12)

    base = rng.normal(size=(6, 6))
    pose0, vel0 = base @ base.T, np.eye(3) * 1e-4
    pose, vel = c.apply(pose0, vel0, R[-1], v[-1])
    T = np.zeros((6, 2))  # (δp, δθ) per tilt angle
    T[0:3] = A
    T[3:5] = np.eye(2)
    g = np.r_[b, -psi * R[-1][2]]  # per unit of scale error
    np.testing.assert_allclose(pose, pose0 + c.tilt_var * T @ T.T + c.scale_var * np.outer(g, g), atol=1e-12)
    Vt = np.stack([np.cross(v[-1], R[-1][:, j]) for j in range(2)], axis=1)
    gv = psi * np.cross([0.0, 0.0, 1.0], v[-1])
    np.testing.assert_allclose(vel, vel0 + c.tilt_var * Vt @ Vt.T + c.scale_var * np.outer(gv, gv), atol=1e-12)
    assert np.all(np.linalg.eigvalsh(pose) > 0.0)


def test_a_repeated_or_older_stamp_adds_no_time_and_a_pose_restarts_the_drift():
    R = np.eye(3)
    c = CalibrationConsider.start(1.0, R, 0.01, 0.01).advanced(1.1, R, np.array([1.0, 0.0, 0.0]))
    assert c.A[2, 1] == pytest.approx(0.1)  # 0.1 s forward at 1 m/s: δp_z per rad of φ_y is (e_x × e_y)_z dt
    for stamp in (1.1, 1.05):
        same = c.advanced(stamp, R, np.array([5.0, 5.0, 5.0]))
        np.testing.assert_array_equal(same.A, c.A)
        assert same.stamp_s == 1.1
    again = c.restarted(1.1, R)
    assert not np.any(again.A) and again.psi == 0.0 and again.tilt_var == c.tilt_var


def _run(tmp_path, name, mount_rpy_deg, gyro_scale, tilt_sigma_deg, scale_sigma):
    """One lap of the 3 m square (Go1 trot, 0.5 m/s) with the IMU's true mount or scale off; the ekf's
    first-pose-aligned position error, its σ and NEES, the orientation error, and the predicted drift."""
    from fgquad import pipeline
    from fgquad.config import load_config
    from fgquad.eval.metrics import evaluate
    from fgquad.sim import simulate

    config = load_config(CONFIGS / "scenarios" / "default.yaml", {
        "sim": {"duration_s": 36.0, "path": {"laps": 1.0}, "imu": {"mount_error_rpy_deg": mount_rpy_deg, "gyro_scale_error": gyro_scale}},
        "calibration_uncertainty": {"imu_tilt_sigma_deg": tilt_sigma_deg, "gyro_scale_sigma": scale_sigma},
    })
    log = tmp_path / f"{name}.mcap"
    simulate(config, log)
    out = pipeline.run(log, config, ["ekf"], require_ground_truth=True)
    reference, est = out.truth.trajectory(), out.results["ekf"].trajectory()
    metrics = evaluate(reference, {"ekf": est}, None, config.eval, name)["estimators"]["ekf"]
    R = Rotation.from_quat(est.orientations_quat_xyzw).as_matrix()
    c = CalibrationConsider.start(est.timestamps_s[0], R[0], 1.0, 1.0)
    for k in range(1, len(est)):
        c = c.advanced(est.timestamps_s[k], R[k], est.velocities_xyz[k])
    # the end error: both stand still there; first pose aligned as the metrics do (translation and yaw)
    yaw0 = Rotation.from_quat(reference.orientations_quat_xyzw[0]).as_euler("ZYX")[0] - Rotation.from_quat(
        est.orientations_quat_xyzw[0]).as_euler("ZYX")[0]
    Rz = Rotation.from_euler("z", yaw0).as_matrix()
    end = Rz @ (est.positions_xyz[-1] - est.positions_xyz[0]) - (reference.positions_xyz[-1] - reference.positions_xyz[0])
    half = len(est) // 2
    aligned = Rotation.from_matrix(Rz) * Rotation.from_quat(est.orientations_quat_xyzw[half:])
    ref_half = Rotation.from_quat(reference.orientations_quat_xyzw[np.searchsorted(reference.timestamps_s, est.timestamps_s[half:]).clip(0, len(reference) - 1)])
    dtheta = np.degrees((aligned.inv() * ref_half).as_rotvec()).mean(axis=0)
    return metrics, end, dtheta, c


# measured at the commit that added them (ekf; the graph agrees within 10 %):
#   pitch +1°:  end z −181 mm against −200 predicted; mean pitch error −0.99°; position NEES 2.34 (σ 1°), 271 without
#   scale 1 %:  end x +107 mm against +92 predicted;  position NEES 2.59 (σ 1 %), 22.3 without the term
@pytest.mark.slow
def test_an_imu_mounted_a_degree_off_drifts_the_height_as_predicted_and_the_covariance_carries_it(tmp_path):
    metrics, end, dtheta, c = _run(tmp_path, "pitch", [0.0, 1.0, 0.0], 0.0, 1.0, 0.0)
    phi = -np.radians([0.0, 1.0])  # the model's mount against the true one, about the base axes (δθ = φ)
    predicted = c.A @ phi
    assert predicted[2] < -0.15  # a degree over the 12 m lap: the real lap's size of height drift
    assert end[2] == pytest.approx(predicted[2], rel=0.2)
    assert dtheta[1] == pytest.approx(-1.0, abs=0.1)  # the base's pitch is the model mount's: a degree off
    assert 1.5 <= metrics["nees"]["position"] <= 6.0, metrics["nees"]
    off, *_ = _run(tmp_path, "pitch_unknown", [0.0, 1.0, 0.0], 0.0, 0.0, 0.0)
    assert off["nees"]["position"] > 10.0 and off["nees"]["orientation"] > 30.0, off["nees"]
    assert off["ate_rmse_m"] == pytest.approx(metrics["ate_rmse_m"], rel=1e-9)  # beside the filter: the estimate is the same


@pytest.mark.slow
def test_a_gyro_one_percent_off_in_scale_drifts_the_path_as_predicted_and_the_covariance_carries_it(tmp_path):
    metrics, end, _, c = _run(tmp_path, "scale", [0.0, 0.0, 0.0], 0.01, 0.0, 0.01)
    predicted = c.b * 0.01
    assert np.degrees(c.psi) == pytest.approx(360.0, abs=10.0)
    assert np.linalg.norm(predicted[:2]) > 0.05
    np.testing.assert_allclose(end[:2], predicted[:2], atol=0.3 * np.linalg.norm(predicted[:2]))
    assert 1.5 <= metrics["nees"]["position"] <= 6.0, metrics["nees"]
    off, *_ = _run(tmp_path, "scale_unknown", [0.0, 0.0, 0.0], 0.01, 0.0, 0.0)
    assert off["nees"]["position"] > 10.0, off["nees"]


@pytest.mark.slow
def test_the_real_lap_with_the_library_defaults_carries_its_height_drift(tmp_path):
    """The real Go1 lap's ekf height drifts 0.16 m (σ_z 2 cm without the term): position NEES 104, orientation 420."""
    if not GO1_LOG.is_file():
        pytest.skip(f"real data not found: {GO1_LOG}")
    from fgquad import pipeline
    from fgquad.config import load_config
    from fgquad.eval.metrics import evaluate

    config = load_config()
    out = pipeline.run(GO1_LOG, config, ["ekf", "graph"], require_ground_truth=True)
    reference = out.truth.trajectory()
    scored = evaluate(reference, {n: r.trajectory() for n, r in out.results.items()}, None, config.eval, "go1_square")["estimators"]
    # measured: ekf 28.1 / 6.5, graph 15.6 / 6.6 (position / orientation); the horizontal part is still too
    # confident (the heading's error along the lap, part of it the reference's clock: docs/covariance.md)
    assert scored["ekf"]["nees"]["position"] < 40.0 and scored["ekf"]["nees"]["orientation"] < 12.0, scored["ekf"]["nees"]
    assert scored["graph"]["nees"]["position"] < 25.0 and scored["graph"]["nees"]["orientation"] < 12.0, scored["graph"]["nees"]
