"""The leg-velocity track factor (factors/leg_velocity_track.py): preintegration, Jacobians, covariance."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from factors.leg_velocity_track import (
    LegVelocityTrack,
    make_leg_velocity_track_factor,
    preintegrate_to,
    track_covariance,
)

GRAVITY = np.array([0.0, 0.0, -9.81])


def _imu(rng: np.random.Generator, n: int = 25, rate: float = 1000.0) -> tuple[np.ndarray, ...]:
    dts = np.full(n, 1.0 / rate) * rng.uniform(0.8, 1.2, n)
    ends = 0.3 + np.cumsum(dts)
    omegas = rng.normal(0.0, 1.0, (n, 3))
    forces = -GRAVITY + rng.normal(0.0, 3.0, (n, 3))
    return ends, dts, omegas, forces


def _gtsam_preintegration(rng: np.random.Generator, dts: np.ndarray, omegas: np.ndarray, forces: np.ndarray
                          ) -> tuple[gtsam.imuBias.ConstantBias, gtsam.PreintegratedImuMeasurements]:
    """A random bias, and GTSAM's preintegration of the samples at it."""
    bias = gtsam.imuBias.ConstantBias(rng.normal(0, 0.1, 3), rng.normal(0, 0.01, 3))
    params = gtsam.PreintegrationParams.MakeSharedU(9.81)
    params.setAccelerometerCovariance(np.eye(3) * 1e-4)
    params.setGyroscopeCovariance(np.eye(3) * 1e-6)
    params.setIntegrationCovariance(np.eye(3) * 1e-8)
    pim = gtsam.PreintegratedImuMeasurements(params, bias)
    for dt, w, f in zip(dts, omegas, forces, strict=True):
        pim.integrateMeasurement(f, w, dt)
    return bias, pim


def test_the_preintegration_at_the_intervals_end_is_gtsams() -> None:
    rng = np.random.default_rng(1)
    ends, dts, omegas, forces = _imu(rng)
    bias, pim = _gtsam_preintegration(rng, dts, omegas, forces)
    dR, dv, *_ = preintegrate_to(ends, dts, omegas, forces, bias.accelerometer(), bias.gyroscope(), 0.3, ends[-1:])
    # GTSAM integrates on the tangent space (its own discretisation): the two agree to second order in ω dt
    np.testing.assert_allclose(dR[0], pim.deltaRij().matrix(), atol=1e-7)
    np.testing.assert_allclose(dv[0], pim.deltaVij(), atol=1e-7 * np.abs(dv[0]).max())


def test_a_query_inside_an_imu_interval_takes_its_mean_values_up_to_it() -> None:
    rng = np.random.default_rng(2)
    ends, dts, omegas, forces = _imu(rng, n=5)
    ba, bg = np.zeros(3), np.zeros(3)
    mid = ends[2] - 0.4 * dts[2]
    cut_dts = np.concatenate([dts[:2], [0.6 * dts[2]]])
    cut_ends = np.concatenate([ends[:2], [mid]])
    whole = preintegrate_to(cut_ends, cut_dts, omegas[:3], forces[:3], ba, bg, 0.3, np.array([mid]))
    part = preintegrate_to(ends, dts, omegas, forces, ba, bg, 0.3, np.array([ends[0], mid, ends[-1]]))
    for a, b in zip(whole, part, strict=True):
        np.testing.assert_allclose(a[0], b[1], atol=1e-12)


def test_the_bias_jacobians_of_the_deltas_are_the_finite_differences() -> None:
    rng = np.random.default_rng(3)
    ends, dts, omegas, forces = _imu(rng)
    ba, bg = rng.normal(0, 0.1, 3), rng.normal(0, 0.01, 3)
    q = np.array([ends[7] - 1e-4, ends[-1]])
    dR, dv, JRg, Jva, Jvg = preintegrate_to(ends, dts, omegas, forces, ba, bg, 0.3, q)
    eps = 1e-6
    for i in range(3):
        e = np.zeros(3)
        e[i] = eps
        _, dv2, *_ = preintegrate_to(ends, dts, omegas, forces, ba + e, bg, 0.3, q)
        np.testing.assert_allclose((dv2 - dv) / eps, Jva[:, :, i], atol=1e-6)
        dR3, dv3, *_ = preintegrate_to(ends, dts, omegas, forces, ba, bg + e, 0.3, q)
        np.testing.assert_allclose((dv3 - dv) / eps, Jvg[:, :, i], atol=1e-5)
        for j in range(2):
            log = gtsam.Rot3.Logmap(gtsam.Rot3(dR[j].T @ dR3[j]))
            np.testing.assert_allclose(log / eps, JRg[j][:, i], atol=1e-5)


def _track(rng: np.random.Generator) -> tuple[LegVelocityTrack, gtsam.Values]:
    ends, dts, omegas, forces = _imu(rng)
    b = np.concatenate([rng.normal(0, 0.1, 3), rng.normal(0, 0.01, 3)])
    ts = np.array([0.3, ends[5] - 3e-4, ends[12], ends[-1]])
    deltas = preintegrate_to(ends, dts, omegas, forces, b[:3], b[3:], 0.3, ts)
    track = LegVelocityTrack(ts - 0.3, *deltas, rng.normal(0, 0.5, (4, 3)), b, GRAVITY)
    values = gtsam.Values()
    values.insert(0, gtsam.Pose3(gtsam.Rot3.Expmap(rng.normal(0, 1, 3)), rng.normal(0, 1, 3)))
    values.insert(1, rng.normal(0, 0.5, 3))
    values.insert(2, gtsam.imuBias.ConstantBias(b[:3] + rng.normal(0, 0.05, 3), b[3:] + rng.normal(0, 0.005, 3)))
    return track, values


def test_the_residual_is_the_velocity_the_imu_carries_to_each_sample() -> None:
    rng = np.random.default_rng(4)
    ends, dts, omegas, forces = _imu(rng)
    b, pim = _gtsam_preintegration(rng, dts, omegas, forces)
    state = gtsam.NavState(gtsam.Rot3.Expmap(rng.normal(0, 1, 3)), rng.normal(0, 1, 3), rng.normal(0, 0.5, 3))
    at_end = pim.predict(state, b)  # the same bias: no first-order correction
    deltas = preintegrate_to(ends, dts, omegas, forces, b.accelerometer(), b.gyroscope(), 0.3, ends[-1:])
    track = LegVelocityTrack(ends[-1:] - 0.3, *deltas, np.zeros((1, 3)), b.vector(), GRAVITY)
    r, *_ = track.residual(state.pose(), state.velocity(), b.vector(), jacobians=False)
    np.testing.assert_allclose(r, at_end.bodyVelocity(), atol=1e-7 * np.abs(r).max())


def test_the_factors_jacobians_are_gtsams_numerical_ones() -> None:
    rng = np.random.default_rng(5)
    track, values = _track(rng)
    factor = make_leg_velocity_track_factor((0, 1, 2), track, np.eye(12) * 1e-4)
    analytic = factor.linearize(values)
    A, _ = analytic.jacobian()
    # central differences through the factor's own whitened error
    sqrt_info = np.linalg.cholesky(np.linalg.inv(np.eye(12) * 1e-4)).T
    cols = []
    for key, dim in ((0, 6), (1, 3), (2, 6)):
        for i in range(dim):
            d = np.zeros(dim)
            d[i] = 1e-6
            plus, minus = gtsam.Values(values), gtsam.Values(values)
            if key == 0:
                plus.update(0, values.atPose3(0).retract(d))
                minus.update(0, values.atPose3(0).retract(-d))
            elif key == 1:
                plus.update(1, values.atVector(1) + d)
                minus.update(1, values.atVector(1) - d)
            else:
                bias = values.atConstantBias(2).vector()
                plus.update(2, gtsam.imuBias.ConstantBias((bias + d)[:3], (bias + d)[3:]))
                minus.update(2, gtsam.imuBias.ConstantBias((bias - d)[:3], (bias - d)[3:]))
            cols.append((factor.unwhitenedError(plus) - factor.unwhitenedError(minus)) / 2e-6)
    numerical = sqrt_info @ np.stack(cols, axis=1)
    np.testing.assert_allclose(A, numerical, atol=2e-4 * np.abs(numerical).max())


def test_the_samples_share_the_accelerometers_noise_up_to_the_earlier_ones_time() -> None:
    legs = np.stack([np.eye(3) * 1e-4] * 3)
    cov = track_covariance(legs, np.array([0.0, 0.01, 0.02]), 0.1)
    assert cov[0:3, 0:3] == pytest.approx(np.eye(3) * 1e-4)
    assert cov[3, 3] == pytest.approx(1e-4 + 0.01 * 0.01)
    assert cov[3, 6] == pytest.approx(0.01 * 0.01)
    assert cov[6, 8] == 0.0
    np.linalg.cholesky(cov)


def _skew_stack(v: np.ndarray) -> np.ndarray:
    S = np.zeros((len(v), 3, 3))
    S[:, 0, 1], S[:, 0, 2], S[:, 1, 2] = -v[:, 2], v[:, 1], -v[:, 0]
    S[:, 1, 0], S[:, 2, 0], S[:, 2, 1] = v[:, 2], -v[:, 1], v[:, 0]
    return S


def _numpy_residual(track: LegVelocityTrack, R: np.ndarray, v: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, ...]:
    """Eq. (5) written with numpy over the stack, as the docstring states it (the kernel's twin)."""
    db = b - track.bias
    dR = track.dR @ np.stack([gtsam.Rot3.Expmap(c).matrix() for c in np.einsum("mij,j->mi", track.JRg, db[3:])])
    dv = track.dv + np.einsum("mij,j->mi", track.Jva, db[:3]) + np.einsum("mij,j->mi", track.Jvg, db[3:])
    w_body = (v[None, :] + track.dt[:, None] * track.gravity[None, :]) @ R
    dRT = np.transpose(dR, (0, 2, 1))
    u = np.einsum("mij,mj->mi", dRT, w_body + dv)
    m = len(track.dt)
    H_X = np.concatenate([dRT @ _skew_stack(w_body), np.zeros((m, 3, 3))], axis=2).reshape(3 * m, 6)
    H_B = np.concatenate([dRT @ track.Jva, _skew_stack(u) @ track.JRg + dRT @ track.Jvg], axis=2).reshape(3 * m, 6)
    return (u - track.imu_v).reshape(-1), H_X, (dRT @ R.T).reshape(3 * m, 3), H_B


def test_the_compiled_residual_is_the_numpy_one() -> None:
    rng = np.random.default_rng(6)
    track, values = _track(rng)
    pose, v, b = values.atPose3(0), values.atVector(1), values.atConstantBias(2).vector()
    got = track.residual(pose, v, b)
    want = _numpy_residual(track, pose.rotation().matrix(), v, b)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_allclose(g, w, rtol=1e-12, atol=1e-12)
    r, *rest = track.residual(pose, v, b, jacobians=False)
    np.testing.assert_array_equal(r, got[0])
    assert rest == [None, None, None]
