"""The ESKF core: Jacobians against numerical derivatives, gating, consistency."""

from __future__ import annotations

import numpy as np
import pytest

from fgquad.estimators.eskf_core import BA_, BG_, P_, TH_, V_, ErrorStateKalmanFilter, ImuNoise
from fgquad.geometry import so3_exp, so3_log

NOISE = ImuNoise(gyro=1e-3, accel=1e-2, gyro_bias_rw=1e-5, accel_bias_rw=1e-4)


def _filter(rng, P0=None) -> ErrorStateKalmanFilter:
    return ErrorStateKalmanFilter(
        rng.normal(size=3), rng.normal(size=3), so3_exp(rng.normal(size=3)), 0.1 * rng.normal(size=3), 0.01 * rng.normal(size=3),
        np.eye(15) * 1e-4 if P0 is None else P0, NOISE,
    )


def _perturbed(f: ErrorStateKalmanFilter, dx: np.ndarray) -> ErrorStateKalmanFilter:
    g = ErrorStateKalmanFilter(f.p.copy(), f.v.copy(), f.R.copy(), f.b_a.copy(), f.b_g.copy(), f.P.copy(), f.noise)
    g.p += dx[P_]
    g.v += dx[V_]
    g.R = g.R @ so3_exp(dx[TH_])
    g.b_a += dx[BA_]
    g.b_g += dx[BG_]
    return g


def _error(a: ErrorStateKalmanFilter, b: ErrorStateKalmanFilter) -> np.ndarray:
    return np.r_[b.p - a.p, b.v - a.v, so3_log(a.R.T @ b.R), b.b_a - a.b_a, b.b_g - a.b_g]


def test_prediction_jacobian_matches_numerical_propagation(rng):
    """F of step 5 against finite differences of the nominal propagation (steps 1-4)."""
    dt, eps = 0.0025, 1e-6
    for _ in range(5):
        f = _filter(rng)
        w0, w1 = rng.normal(size=3), rng.normal(size=3)
        a0, a1 = rng.normal(size=3) + [0, 0, 9.81], rng.normal(size=3) + [0, 0, 9.81]
        F, Q = f.transition(w0, a0, w1, a1, dt)
        nominal = _perturbed(f, np.zeros(15))
        nominal.predict(w0, a0, w1, a1, dt)
        Fn = np.empty((15, 15))
        for k in range(15):
            e = np.zeros(15)
            e[k] = eps
            g = _perturbed(f, e)
            g.predict(w0, a0, w1, a1, dt)
            Fn[:, k] = _error(nominal, g) / eps
        # first order in dt: the filter neglects O(dt²) couplings (e.g. δp from δθ)
        np.testing.assert_allclose(F, Fn, atol=2e-4)
        assert np.all(np.diag(Q) > 0)
        # and a wrong sign in the attitude coupling would be caught
        assert np.abs(F[V_, TH_] - Fn[V_, TH_]).max() < 0.05 * np.abs(Fn[V_, TH_]).max()


def test_body_velocity_jacobian(rng):
    f = _filter(rng)
    h0, H = f.body_velocity_model()
    eps = 1e-7
    for k in range(15):
        e = np.zeros(15)
        e[k] = eps
        h1, _ = _perturbed(f, e).body_velocity_model()
        np.testing.assert_allclose((h1 - h0) / eps, H[:, k], atol=1e-6)


def test_point_height_jacobian(rng):
    f = _filter(rng)
    x = np.array([0.19, -0.11, -0.32])  # a foot in the IMU frame
    h0, H = f.point_height_model(x)
    assert h0[0] == pytest.approx((f.p + f.R @ x)[2])
    eps = 1e-7
    for k in range(15):
        e = np.zeros(15)
        e[k] = eps
        h1, _ = _perturbed(f, e).point_height_model(x)
        np.testing.assert_allclose((h1 - h0) / eps, H[:, k], atol=1e-6)
    assert np.abs(H[0, TH_]).max() > 0.05  # the tilt moves a foot's height: the attitude columns are not empty


def test_update_corrects_towards_the_measurement_and_gates_outliers(rng):
    f = _filter(rng, P0=np.eye(15) * 0.01)
    h, H = f.body_velocity_model()
    R_n = np.eye(3) * 1e-4
    truth = h + np.array([0.05, -0.02, 0.01])
    res = f.update(truth - h, H, R_n)
    assert res.accepted
    h2, _ = f.body_velocity_model()
    assert np.linalg.norm(truth - h2) < 0.2 * np.linalg.norm(truth - h)
    p_before = f.p.copy()
    res = f.update(np.array([50.0, 0.0, 0.0]), f.body_velocity_model()[1], R_n)
    assert not res.accepted and res.nis > f.gate(3)
    np.testing.assert_array_equal(f.p, p_before)
    assert f.gate(3) == pytest.approx(16.266, abs=1e-3)  # χ²(3) at 0.999


def test_filter_is_consistent_on_a_moving_body_with_velocity_updates(rng):
    """Monte Carlo NEES of position/velocity/attitude stays near its dimension."""
    dt, n_steps, runs = 0.01, 300, 12
    nees = []
    for run in range(runs):
        r = np.random.default_rng(run)
        # truth: constant body rotation rate and acceleration, biases constant
        w_true, a_body = np.array([0.1, -0.2, 0.3]), np.array([0.2, 0.1, 0.0])
        b_a, b_g = np.array([0.05, -0.03, 0.02]), np.array([0.002, 0.001, -0.003])
        R, v, p = np.eye(3), np.zeros(3), np.zeros(3)
        P0 = np.diag(np.r_[[1e-6] * 3, [1e-6] * 3, [1e-6] * 3, [0.1**2] * 3, [0.01**2] * 3])
        f = ErrorStateKalmanFilter(p, v, R, np.zeros(3), np.zeros(3), P0, NOISE)
        x0 = r.multivariate_normal(np.zeros(15), P0)
        f.b_a, f.b_g = b_a - x0[BA_], b_g - x0[BG_]
        f_meas_prev = R.T @ (R @ a_body - f.g) + b_a + r.normal(scale=NOISE.accel / np.sqrt(dt), size=3)
        w_meas_prev = w_true + b_g + r.normal(scale=NOISE.gyro / np.sqrt(dt), size=3)
        for _ in range(n_steps):
            R1 = R @ so3_exp(w_true * dt)
            acc = 0.5 * (R @ a_body + R1 @ a_body)
            p, v, R = p + v * dt + 0.5 * acc * dt**2, v + acc * dt, R1
            f_meas = R.T @ (R @ a_body - f.g) + b_a + r.normal(scale=NOISE.accel / np.sqrt(dt), size=3)
            w_meas = w_true + b_g + r.normal(scale=NOISE.gyro / np.sqrt(dt), size=3)
            f.predict(w_meas_prev, f_meas_prev, w_meas, f_meas, dt)
            f_meas_prev, w_meas_prev = f_meas, w_meas
            z = R.T @ v + r.normal(scale=0.01, size=3)
            h, H = f.body_velocity_model()
            f.update(z - h, H, np.eye(3) * 1e-4, gated=False)
        err = np.r_[p - f.p, v - f.v, so3_log(f.R.T @ R)]
        nees.append(err @ np.linalg.solve(f.P[:9, :9], err))
    mean_nees = float(np.mean(nees))
    assert 3.0 < mean_nees < 20.0, mean_nees  # 9 expected; χ²(9·12)/12 has a 95 % band of about 6..12
