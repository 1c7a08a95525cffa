"""Every factor's Jacobians against numerical derivatives on random inputs, and against a
built-in GTSAM factor where one has the same residual."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import B, L, V, X
from gtsam.utils.numerical_derivative import numericalDerivative21, numericalDerivative22

import factors
from factors.leg_kinematic import leg_kinematic_residual
from factors.leg_velocity import leg_velocity_residual

N_DRAWS = 10


def random_pose(rng: np.random.Generator) -> gtsam.Pose3:
    return gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(0.0, 1.0, 3)), rng.normal(0.0, 2.0, 3))


def dims(values: gtsam.Values, key: int) -> int:
    return {"x": 6, "v": 3, "b": 6, "l": 3}[gtsam.Symbol(key).string()[0]]


def numerical_jacobians(factor: gtsam.NoiseModelFactor, values: gtsam.Values, h: float = 1e-6) -> list[np.ndarray]:
    """Central differences of the whitened error along each variable's tangent space."""
    out = []
    for key in factor.keys():
        n = dims(values, key)
        J = np.zeros((factor.dim(), n))
        for i in range(n):
            cols = []
            for s in (+h, -h):
                delta = gtsam.VectorValues()
                for other in factor.keys():
                    d = np.zeros(dims(values, other))
                    if other == key:
                        d[i] = s
                    delta.insert(other, d)
                cols.append(factor.whitenedError(values.retract(delta)))
            J[:, i] = (cols[0] - cols[1]) / (2 * h)
        out.append(J)
    return out


def analytic_jacobians(factor: gtsam.NoiseModelFactor, values: gtsam.Values) -> list[np.ndarray]:
    """The whitened Jacobian blocks of the factor's linearisation, in key order."""
    A, _ = factor.linearize(values).jacobian()
    blocks, c = [], 0
    for key in factor.keys():
        n = dims(values, key)
        blocks.append(A[:, c : c + n])
        c += n
    return blocks


def assert_jacobians_match(factor: gtsam.NoiseModelFactor, values: gtsam.Values, atol: float = 1e-5) -> None:
    for a, n in zip(analytic_jacobians(factor, values), numerical_jacobians(factor, values)):
        np.testing.assert_allclose(a, n, atol=atol * max(1.0, np.abs(n).max()))


def random_cov(rng: np.random.Generator, n: int, scale: float) -> np.ndarray:
    A = rng.normal(0.0, scale, (n, n))
    return A @ A.T + scale**2 * np.eye(n)


# ----------------------------------------------------------------------------- leg kinematic


def test_leg_kinematic_residual_jacobians_match_numerical(rng):
    for _ in range(N_DRAWS):
        pose, foot, meas = random_pose(rng), rng.normal(0.0, 2.0, 3), rng.normal(0.0, 0.3, 3)
        _, H_pose, H_foot = leg_kinematic_residual(pose, foot, meas)
        f = lambda T, p: leg_kinematic_residual(T, p, meas, jacobians=False)[0]  # noqa: E731
        np.testing.assert_allclose(H_pose, numericalDerivative21(f, pose, foot), atol=1e-6)
        np.testing.assert_allclose(H_foot, numericalDerivative22(f, pose, foot), atol=1e-6)


def test_leg_kinematic_factor_jacobians_match_numerical(rng):
    for _ in range(N_DRAWS):
        values = gtsam.Values()
        values.insert(X(0), random_pose(rng))
        values.insert(L(3), rng.normal(0.0, 2.0, 3))
        factor = factors.make_leg_kinematic_factor((X(0), L(3)), rng.normal(0.0, 0.3, 3), random_cov(rng, 3, 0.01))
        assert_jacobians_match(factor, values)


def test_leg_kinematic_factor_agrees_with_builtin_known_landmark_factor(rng):
    """With the foothold fixed, the residual is GTSAM's KnownLandmarkFactor (C++): same error, same pose Jacobian."""
    for _ in range(N_DRAWS):
        pose, foot, meas = random_pose(rng), rng.normal(0.0, 2.0, 3), rng.normal(0.0, 0.3, 3)
        model = factors.gaussian(random_cov(rng, 3, 0.01))
        ours = factors.make_leg_kinematic_factor((X(0), L(0)), meas, model)
        builtin = gtsam.KnownLandmarkFactorPose3(X(0), foot, meas, model)
        values = gtsam.Values()
        values.insert(X(0), pose)
        values.insert(L(0), foot)
        np.testing.assert_allclose(ours.unwhitenedError(values), builtin.unwhitenedError(values), atol=1e-12)
        A_ours = analytic_jacobians(ours, values)[0]
        A_builtin, _ = builtin.linearize(values).jacobian()
        np.testing.assert_allclose(A_ours, A_builtin, atol=1e-9)


def test_foot_point_covariance_is_encoder_noise_through_the_jacobian(rng):
    J = rng.normal(0.0, 0.3, (3, 12))
    cov = factors.foot_point_covariance(J, 1e-3, floor_m=0.0)
    samples = rng.normal(0.0, 1e-3, (20000, 12)) @ J.T
    np.testing.assert_allclose(np.cov(samples.T), cov, rtol=0.05, atol=1e-9)
    assert np.allclose(factors.foot_point_covariance(J, 0.0, 0.01), 1e-4 * np.eye(3))


# ----------------------------------------------------------------------------- leg velocity


def test_leg_velocity_residual_jacobians_match_numerical(rng):
    for _ in range(N_DRAWS):
        pose, vel, meas = random_pose(rng), rng.normal(0.0, 1.0, 3), rng.normal(0.0, 1.0, 3)
        _, H_pose, H_vel = leg_velocity_residual(pose, vel, meas)
        f = lambda T, v: leg_velocity_residual(T, v, meas, jacobians=False)[0]  # noqa: E731
        np.testing.assert_allclose(H_pose, numericalDerivative21(f, pose, vel), atol=1e-6)
        np.testing.assert_allclose(H_vel, numericalDerivative22(f, pose, vel), atol=1e-6)


def test_leg_velocity_factor_jacobians_and_zero_at_truth(rng):
    for _ in range(N_DRAWS):
        pose, vel = random_pose(rng), rng.normal(0.0, 1.0, 3)
        values = gtsam.Values()
        values.insert(X(1), pose)
        values.insert(V(1), vel)
        body_v = pose.rotation().unrotate(vel)
        factor = factors.make_leg_velocity_factor((X(1), V(1)), body_v, random_cov(rng, 3, 0.05))
        assert np.allclose(factor.unwhitenedError(values), 0.0, atol=1e-12)
        shifted = factors.make_leg_velocity_factor((X(1), V(1)), body_v + 0.1, random_cov(rng, 3, 0.05))
        assert_jacobians_match(shifted, values)


# ----------------------------------------------------------------------------- contact


def test_contact_factor_is_robust_and_slip_factor_is_a_point_between(rng):
    values = gtsam.Values()
    values.insert(X(0), random_pose(rng))
    foot = rng.normal(0.0, 1.0, 3)
    values.insert(L(0), foot)
    values.insert(L(1), foot + np.array([0.03, 0.0, 0.0]))
    meas = values.atPose3(X(0)).transformTo(foot) + np.array([0.2, 0.0, 0.0])  # a 20 sigma outlier
    cov = 0.01**2 * np.eye(3)
    gauss = factors.make_contact_factor((X(0), L(0)), meas, cov, kernel=None)
    huber = factors.make_contact_factor((X(0), L(0)), meas, cov, kernel="huber", k=1.345)
    cauchy = factors.make_contact_factor((X(0), L(0)), meas, cov, kernel="cauchy", k=1.0)
    assert gauss.error(values) == pytest.approx(0.5 * 20.0**2, rel=1e-6)
    assert huber.error(values) < 0.2 * gauss.error(values)  # linear, not quadratic, in the outlier
    assert cauchy.error(values) < huber.error(values)
    inlier = factors.make_contact_factor((X(0), L(0)), meas - np.array([0.195, 0.0, 0.0]), cov, kernel="huber")
    assert inlier.error(values) == pytest.approx(0.5 * 0.5**2, rel=1e-6)  # quadratic inside the threshold
    assert_jacobians_match(factors.make_contact_factor((X(0), L(0)), meas, cov, kernel=None), values)
    slip = factors.make_slip_factor((L(0), L(1)), 0.05)
    np.testing.assert_allclose(slip.unwhitenedError(values), [0.03, 0.0, 0.0], atol=1e-12)
    assert_jacobians_match(slip, values)
    with pytest.raises(ValueError, match="unknown robust kernel"):
        factors.make_contact_factor((X(0), L(0)), meas, cov, kernel="tukeyish")


def test_terrain_factor_weighs_only_the_height_and_is_robust(rng):
    values = gtsam.Values()
    foot = rng.normal(0.0, 1.0, 3)
    values.insert(L(0), foot)
    terrain = factors.make_terrain_height_factor(L(0), foot[2] - 0.01, 0.02, kernel=None)
    assert terrain.error(values) == pytest.approx(0.5 * 0.5**2, rel=1e-3)  # a 1 cm step at 2 cm: half a sigma
    shifted = gtsam.Values()
    shifted.insert(L(0), foot + np.array([5.0, -5.0, 0.0]))  # 5 m away in x and y: costs ~nothing
    assert terrain.error(shifted) == pytest.approx(terrain.error(values), abs=5e-5)
    assert_jacobians_match(terrain, values)
    step = gtsam.Values()
    step.insert(L(0), foot + np.array([0.0, 0.0, 0.2]))  # a 20 cm step up: 10 sigma
    gauss = factors.make_terrain_height_factor(L(0), foot[2], 0.02, kernel=None)
    huber = factors.make_terrain_height_factor(L(0), foot[2], 0.02, kernel="huber")
    assert gauss.error(step) == pytest.approx(0.5 * 10.0**2, rel=1e-3)
    assert huber.error(step) == pytest.approx(1.345 * (10.0 - 1.345 / 2), rel=1e-3)  # linear beyond k: k (|r| - k/2)


# ----------------------------------------------------------------------------- pose prior / between


def test_pose_covariance_conversion_matches_sampling(rng):
    """Sample (δp world, δθ body) from a covariance, compose, and measure GTSAM's tangent spread."""
    pose = random_pose(rng)
    cov = random_cov(rng, 6, 0.02)
    samples = rng.multivariate_normal(np.zeros(6), cov, 20000)
    R = pose.rotation().matrix()
    xi = []
    for s in samples:
        perturbed = gtsam.Pose3(gtsam.Rot3(R @ gtsam.Rot3.Expmap(s[3:]).matrix()), pose.translation() + s[:3])
        xi.append(pose.localCoordinates(perturbed))
    converted = factors.pose_covariance_to_gtsam(cov, R)
    np.testing.assert_allclose(np.cov(np.array(xi).T), converted, atol=0.03 * np.abs(converted).max())


def test_pose_prior_and_between_factors_jacobians(rng):
    values = gtsam.Values()
    a, b = random_pose(rng), random_pose(rng)
    values.insert(X(0), a)
    values.insert(X(1), b)
    prior = factors.make_pose_prior_factor(X(0), a.compose(gtsam.Pose3.Expmap(rng.normal(0, 0.1, 6))), random_cov(rng, 6, 0.05))
    between = factors.make_pose_between_factor((X(0), X(1)), a.between(b).compose(gtsam.Pose3.Expmap(rng.normal(0, 0.1, 6))),
                                               random_cov(rng, 6, 0.05))
    assert_jacobians_match(prior, values)
    assert_jacobians_match(between, values)
    assert prior.error(values) > 0.0 and between.error(values) > 0.0


# ----------------------------------------------------------------------------- IMU


def test_imu_factor_zero_at_true_motion_and_jacobians(rng):
    """A constant body-frame acceleration and rate, integrated exactly, gives the true end state."""
    params = factors.make_preintegration_params(1e-3, 1e-2, 1e-5, 1e-4)
    bias = gtsam.imuBias.ConstantBias(np.array([0.05, -0.02, 0.01]), np.array([0.001, 0.002, -0.003]))
    pim = gtsam.PreintegratedCombinedMeasurements(params, bias)
    omega, acc_world = np.array([0.1, -0.2, 0.3]), np.array([0.2, 0.1, -0.1])
    start = gtsam.NavState(random_pose(rng), rng.normal(0.0, 0.5, 3))
    dt, n = 0.0025, 40
    state = start
    g = np.array([0.0, 0.0, -9.81])
    for _ in range(n):  # the truth: rotate at omega, accelerate at acc_world (world)
        R = state.attitude()
        f_body = R.unrotate(acc_world - g)
        pim.integrateMeasurement(f_body + bias.accelerometer(), omega + bias.gyroscope(), dt)
        R_mid = R.compose(gtsam.Rot3.Expmap(omega * dt))
        p = state.position() + state.velocity() * dt + 0.5 * acc_world * dt**2
        state = gtsam.NavState(gtsam.Pose3(R_mid, p), state.velocity() + acc_world * dt)
    values = gtsam.Values()
    values.insert(X(0), start.pose())
    values.insert(V(0), start.velocity())
    values.insert(X(1), state.pose())
    values.insert(V(1), state.velocity())
    values.insert(B(0), bias)
    values.insert(B(1), bias)
    factor = factors.make_imu_factor((X(0), V(0), X(1), V(1), B(0), B(1)), pim)
    err = factor.unwhitenedError(values)
    assert np.abs(err[:3]).max() < 1e-3  # rotation: the f_body sampling at the interval start is first order
    assert np.abs(err[3:9]).max() < 2e-3
    wrong = gtsam.Values(values)
    wrong.update(V(1), state.velocity() + 0.1)
    assert factor.error(wrong) > 100.0 * max(factor.error(values), 1e-6)
    assert_jacobians_match(factor, wrong, atol=1e-4)


def test_zero_rate_factor_weighs_the_gyro_bias_only(rng):
    """The mean gyro at a standstill is the gyro part of the bias; the accelerometer part stays free."""
    for _ in range(N_DRAWS):
        bias = gtsam.imuBias.ConstantBias(rng.normal(0.0, 0.05, 3), rng.normal(0.0, 0.003, 3))
        values = gtsam.Values()
        values.insert(B(1), bias)
        factor = factors.make_zero_rate_factor(B(1), bias.gyroscope(), 1.0e-8)
        assert np.allclose(factor.unwhitenedError(values), 0.0, atol=1e-15)
        off = factors.make_zero_rate_factor(B(1), bias.gyroscope() + np.array([1e-4, 0.0, -2e-4]), 1.0e-8)
        np.testing.assert_allclose(off.unwhitenedError(values), [-1e-4, 0.0, 2e-4], atol=1e-12)
        assert off.error(values) == pytest.approx(0.5 * (1e-8 + 4e-8) / 1e-8)
        assert_jacobians_match(off, values)
        moved = gtsam.Values()
        moved.insert(B(1), gtsam.imuBias.ConstantBias(bias.accelerometer() + 1.0, bias.gyroscope()))
        assert off.error(moved) == pytest.approx(off.error(values))  # the accelerometer bias is not its business
