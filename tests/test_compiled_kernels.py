"""The numba kernels of the ekf against the numpy / pinocchio computations they replace."""

from __future__ import annotations

import numpy as np
import pytest

from fgquad.estimators.eskf_core import ErrorStateKalmanFilter, ImuNoise
from fgquad.frontend.leg_velocity import LegOdometry
from fgquad.geometry import so3_exp

NOISE = ImuNoise(gyro=1e-3, accel=1e-2, gyro_bias_rw=1e-5, accel_bias_rw=1e-4)


def _filter(rng) -> ErrorStateKalmanFilter:
    A = rng.normal(size=(15, 15))
    return ErrorStateKalmanFilter(
        rng.normal(size=3), rng.normal(size=3), so3_exp(rng.normal(size=3)), 0.1 * rng.normal(size=3), 0.01 * rng.normal(size=3),
        1e-3 * (A @ A.T + np.eye(15)), NOISE,
    )


def test_predicted_covariance_is_the_dense_transition(rng):
    """The block-wise F P Fᵀ + Q of the compiled prediction equals the dense product with ``transition``'s F."""
    for _ in range(5):
        f = _filter(rng)
        w0, w1 = rng.normal(size=3), rng.normal(size=3)
        a0, a1 = rng.normal(size=3) + [0, 0, 9.81], rng.normal(size=3) + [0, 0, 9.81]
        F, Q = f.transition(w0, a0, w1, a1, 0.0025)
        expected = F @ f.P @ F.T + Q
        f.predict(w0, a0, w1, a1, 0.0025)
        np.testing.assert_allclose(f.P, 0.5 * (expected + expected.T), rtol=1e-12, atol=1e-18)
        assert np.array_equal(f.P, f.P.T)


def test_compiled_update_is_the_joseph_form(rng):
    """Steps 6-8 in the kernel against the same equations in numpy."""
    for _ in range(5):
        f = _filter(rng)
        _, H = f.body_velocity_model()
        R_n = np.diag(rng.uniform(1e-4, 1e-2, size=3))
        r = 0.01 * rng.normal(size=3)
        P, p, R, b_g = f.P.copy(), f.p.copy(), f.R.copy(), f.b_g.copy()
        S = H @ P @ H.T + R_n
        K = P @ H.T @ np.linalg.inv(S)
        dx = K @ r
        IKH = np.eye(15) - K @ H
        P_joseph = IKH @ P @ IKH.T + K @ R_n @ K.T
        G = np.eye(15)
        th = dx[6:9]
        G[6:9, 6:9] = np.eye(3) - 0.5 * np.array([[0, -th[2], th[1]], [th[2], 0, -th[0]], [-th[1], th[0], 0]])
        P_reset = G @ P_joseph @ G.T
        res = f.update(r, H, R_n)
        assert res.accepted
        assert res.nis == pytest.approx(float(r @ np.linalg.solve(S, r)), rel=1e-10)
        np.testing.assert_allclose(f.p, p + dx[0:3], rtol=0, atol=1e-14)
        np.testing.assert_allclose(f.R, R @ so3_exp(th), rtol=0, atol=1e-14)
        np.testing.assert_allclose(f.b_g, b_g + dx[12:15], rtol=0, atol=1e-14)
        np.testing.assert_allclose(f.P, 0.5 * (P_reset + P_reset.T), rtol=1e-10, atol=1e-18)


def test_update_kernel_gates_and_leaves_the_state(rng):
    f = _filter(rng)
    _, H = f.body_velocity_model()
    p, P = f.p.copy(), f.P.copy()
    res = f.update(np.array([100.0, 0.0, 0.0]), H, 1e-6 * np.eye(3))
    assert not res.accepted and res.nis > f.gate(3)
    assert np.array_equal(f.p, p) and np.array_equal(f.P, P)


def test_compiled_foot_kinematics_match_pinocchio(go1_robot, rng):
    """The chain kinematics reproduce pinocchio's frame placements and LOCAL_WORLD_ALIGNED Jacobians."""
    leg = LegOdometry(go1_robot, rolling_feet=True)
    assert leg._chains is not None
    up = np.array([0.1, -0.2, 0.97])
    up /= np.linalg.norm(up)
    for _ in range(20):
        q = rng.uniform(-1.5, 1.5, size=go1_robot.nq)
        compiled = leg._kinematics(0.0, q, np.zeros(3), up, [True] * 4, None)
        contact, jac = leg._pinocchio_kinematics(q, up, [True] * 4)
        np.testing.assert_allclose(compiled.contact, contact, rtol=0, atol=1e-15)
        np.testing.assert_allclose(compiled.jac, jac, rtol=0, atol=1e-15)
    # and the positions are the robot model's
    np.testing.assert_allclose(compiled.contact + leg.radius[:, None] * up, go1_robot.base_p_feet(q), atol=1e-15)
