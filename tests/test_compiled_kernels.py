"""The numba kernels of the ekf against the numpy / pinocchio computations they replace."""

from __future__ import annotations

import math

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


# ----------------------------------------------------------------------------- numpy twins
#
# Each twin is the docstring's equations in numpy (dense matrices, np.linalg, scipy's
# rotations), not the kernel's loops; the kernels must agree with them on every branch.

from scipy.spatial.transform import Rotation  # noqa: E402

from fgquad import kernels  # noqa: E402
from fgquad.estimators import eskf_core  # noqa: E402
from fgquad.estimators import ekf_kernels  # noqa: E402
from fgquad.frontend import leg_kernels  # noqa: E402
from fgquad.geometry import skew  # noqa: E402
from fgquad.robot.kinematics import chain_kinematics  # noqa: E402

# base_R_imu of configs/robots/go1_rotated_imu.yaml: 90° about z, then 180° about x
B_ROTATED = Rotation.from_euler("ZYX", [np.pi / 2, 0.0, np.pi]).as_matrix()
MOUNTS = [pytest.param(np.eye(3), id="identity-mount"), pytest.param(B_ROTATED, id="rotated-mount")]


def _spd(rng, n: int = 3, scale: float = 1.0) -> np.ndarray:
    A = rng.normal(size=(n, n))
    return scale * (A @ A.T + 0.5 * np.eye(n))


def _quat_twin(R: np.ndarray) -> np.ndarray:
    q = Rotation.from_matrix(R).as_quat()  # (x, y, z, w)
    return -q if q[3] < 0 else q


def _joseph_twin(P, H, Rn, r, consider=None):
    """Steps 6-7 of eskf_core: S, NIS, K, δx and the Joseph-form P; ``consider``: a unit
    direction of δθ and of δb_g whose gain rows are projected out (a Schmidt update)."""
    S = H @ P @ H.T + Rn
    nis = float(r @ np.linalg.solve(S, r))
    K = P @ H.T @ np.linalg.inv(S)
    if consider is not None:
        K[6:9] = (np.eye(3) - np.outer(consider, consider)) @ K[6:9]
        K[12:15] = (np.eye(3) - np.outer(consider, consider)) @ K[12:15]
    IKH = np.eye(15) - K @ H
    return nis, K @ r, IKH @ P @ IKH.T + K @ Rn @ K.T


def _inject_twin(p, v, R, b_a, b_g, P, dx):
    """Step 8 of eskf_core: the nominal state plus δx, P ← G P Gᵀ (symmetrised)."""
    G = np.eye(15)
    G[6:9, 6:9] = np.eye(3) - 0.5 * skew(dx[6:9])
    P1 = G @ P @ G.T
    return p + dx[0:3], v + dx[3:6], R @ Rotation.from_rotvec(dx[6:9]).as_matrix(), b_a + dx[9:12], b_g + dx[12:15], 0.5 * (P1 + P1.T)


def _assert_state(got, want, atol=1e-12, P_rtol=1e-9):
    for a, b in zip(got[:-1], want[:-1]):
        np.testing.assert_allclose(a, b, rtol=0, atol=atol)
    np.testing.assert_allclose(got[-1], want[-1], rtol=P_rtol, atol=1e-16)


# ------------------------------------------------------------------ fgquad.kernels


def test_shared_helpers_match_numpy(rng):
    for _ in range(20):
        a, b = rng.normal(size=3), rng.normal(size=3)
        np.testing.assert_allclose(kernels.cross3(*a, *b), np.cross(a, b), rtol=0, atol=1e-15)
        M = rng.normal(size=(3, 3))
        np.testing.assert_allclose(np.reshape(kernels.inv33(*M.ravel()), (3, 3)), np.linalg.inv(M), rtol=1e-10, atol=1e-12)
        A, Bm = rng.normal(size=(4, 15)), rng.normal(size=(15, 3))
        np.testing.assert_allclose(kernels.matmul(A, Bm), A @ Bm, rtol=1e-13, atol=1e-13)
        S = _spd(rng)
        inv = np.reshape(kernels.inv33(*S.ravel()), (3, 3))
        assert np.array_equal(inv, inv.T)  # a symmetric matrix's inverse is exactly symmetric
    singular = np.array([[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 1.0, 1.0]])
    assert not kernels.inv33_checked(*singular.ravel())[0]
    with pytest.raises(np.linalg.LinAlgError):
        kernels.inv33(*singular.ravel())


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-3, 0.7, 3.0])
def test_so3_exp_matches_rodrigues(rng, angle):
    for _ in range(5):
        axis = rng.normal(size=3)
        phi = angle * axis / np.linalg.norm(axis)
        want = Rotation.from_rotvec(phi).as_matrix()
        np.testing.assert_allclose(np.reshape(kernels.so3_exp9(*phi), (3, 3)), want, rtol=0, atol=1e-15)


@pytest.mark.parametrize(
    "R",
    [
        pytest.param(Rotation.from_rotvec([0.2, -0.1, 0.3]).as_matrix(), id="trace>0"),
        pytest.param(Rotation.from_rotvec([3.0, 0.2, -0.1]).as_matrix(), id="x-pivot"),
        pytest.param(Rotation.from_rotvec([0.1, 3.0, 0.2]).as_matrix(), id="y-pivot"),
        pytest.param(Rotation.from_rotvec([-0.2, 0.1, 3.0]).as_matrix(), id="z-pivot"),
        pytest.param(B_ROTATED, id="rotated-mount"),
        pytest.param(Rotation.from_rotvec([0.0, 0.0, np.pi]).as_matrix(), id="w=0"),
    ],
)
def test_quaternion_of_matrix_matches_scipy(R):
    q = np.array(kernels.quat_xyzw_from_rows(*R.ravel()))
    assert q[3] >= 0.0
    want = _quat_twin(R)
    if abs(q[3]) < 1e-12:  # w = 0: q and −q are the same rotation
        want = want * np.sign(want @ q)
    np.testing.assert_allclose(q, want, rtol=0, atol=1e-14)


@pytest.mark.parametrize("n", [1, 2, 4])
def test_information_fusion_matches_numpy(rng, n):
    zs, covs = rng.normal(size=(n + 1, 3)), np.array([_spd(rng, scale=0.01) for _ in range(n + 1)])  # the last row is unused
    (z, Sigma, infos) = kernels.fuse_information(zs, covs, n)
    I = np.linalg.inv(covs[:n])
    want_Sigma = np.linalg.inv(I.sum(axis=0))
    np.testing.assert_allclose(infos, I, rtol=1e-10)
    np.testing.assert_allclose(np.reshape(Sigma, (3, 3)), want_Sigma, rtol=1e-10)
    np.testing.assert_allclose(z, want_Sigma @ np.einsum("kij,kj->i", I, zs[:n]), rtol=1e-10, atol=1e-13)


# ------------------------------------------------------------------ eskf_core


def test_predict_kernel_matches_the_equations(rng):
    """Steps 1-5 of eskf_core's docstring, dense, against the compiled prediction (nominal state and P)."""
    for dt in (0.001, 0.0025, 0.005):
        f = _filter(rng)
        w0, w1 = rng.normal(size=3), rng.normal(size=3)
        a0, a1 = rng.normal(size=3) + [0, 0, 9.81], rng.normal(size=3) + [0, 0, 9.81]
        p, v, R, b_a, b_g, P = f.p.copy(), f.v.copy(), f.R.copy(), f.b_a.copy(), f.b_g.copy(), f.P.copy()
        w = 0.5 * (w0 + w1) - b_g
        E = Rotation.from_rotvec(w * dt).as_matrix()
        R1 = R @ E
        a = 0.5 * (R @ (a0 - b_a) + R1 @ (a1 - b_a)) + f.g
        F = np.eye(15)
        F[0:3, 3:6] = np.eye(3) * dt
        F[3:6, 6:9] = -R @ skew(0.5 * (a0 + a1) - b_a) * dt
        F[3:6, 9:12] = -R * dt
        F[6:9, 6:9] = E.T
        F[6:9, 12:15] = -np.eye(3) * dt
        n = NOISE
        Q = np.diag(np.r_[[n.accel**2 * dt**3 / 3] * 3, [n.accel**2 * dt] * 3, [n.gyro**2 * dt] * 3, [n.accel_bias_rw**2 * dt] * 3,
                          [n.gyro_bias_rw**2 * dt] * 3])  # fmt: skip
        P1 = F @ P @ F.T + Q
        assert f.predict(w0, a0, w1, a1, dt) is True and f.is_finite()
        np.testing.assert_allclose(f.R, R1, rtol=0, atol=1e-14)
        np.testing.assert_allclose(f.p, p + v * dt + 0.5 * a * dt * dt, rtol=0, atol=1e-13)
        np.testing.assert_allclose(f.v, v + a * dt, rtol=0, atol=1e-13)
        np.testing.assert_allclose(f.P, 0.5 * (P1 + P1.T), rtol=1e-11, atol=1e-17)
    assert f.predict(w0, a0 * np.nan, w1, a1, 0.0025) is False and not f.is_finite()  # its finiteness flag is is_finite's


def test_inject_kernel_matches_the_equations(rng):
    for scale in (0.0, 1e-10, 0.05):  # δθ = 0, below and above the Exp small-angle switch
        f = _filter(rng)
        dx = scale * rng.normal(size=15)
        want = _inject_twin(f.p, f.v, f.R, f.b_a, f.b_g, f.P, dx)
        _assert_state(eskf_core._inject_kernel(f.p, f.v, f.R, f.b_a, f.b_g, f.P, dx), want, atol=1e-14, P_rtol=1e-12)


def test_update3_kernel_branches(rng):
    """Accepted (= the Joseph form then the injection), gated out, gate off, and a singular S."""
    f = _filter(rng)
    _, H = f.body_velocity_model()
    Rn = np.diag([1e-4, 2e-4, 3e-4])
    state = (f.p, f.v, f.R, f.b_a, f.b_g, f.P)
    r = 0.01 * rng.normal(size=3)
    nis, dx, P_j = _joseph_twin(f.P, H, Rn, r)
    status, got_nis, *got = eskf_core._update3_kernel(*state, H, Rn, *r, f.gate(3), True)
    assert status == eskf_core.UPDATE_ACCEPTED and got_nis == pytest.approx(nis, rel=1e-10)
    _assert_state(got, _inject_twin(f.p, f.v, f.R, f.b_a, f.b_g, P_j, dx))
    big = np.array([50.0, 0.0, 0.0])
    status, got_nis, *got = eskf_core._update3_kernel(*state, H, Rn, *big, f.gate(3), True)
    assert status == eskf_core.UPDATE_REJECTED and got_nis > f.gate(3)
    assert all(a is b for a, b in zip(got, state))
    status, _, *got = eskf_core._update3_kernel(*state, H, Rn, *big, f.gate(3), False)
    assert status == eskf_core.UPDATE_ACCEPTED
    status, got_nis, *got = eskf_core._update3_kernel(*state, np.zeros((3, 15)), np.zeros((3, 3)), *r, f.gate(3), True)
    assert status == eskf_core.UPDATE_SINGULAR and got_nis == np.inf
    assert all(a is b for a, b in zip(got, state))


def test_all_finite_kernel(rng):
    f = _filter(rng)
    assert eskf_core._all_finite_kernel(f.p, f.v, f.R, f.P)
    for name, index in (("p", 1), ("v", 2), ("R", 4), ("P", 200)):
        arrays = {"p": f.p.copy(), "v": f.v.copy(), "R": f.R.copy(), "P": f.P.copy()}
        arrays[name].flat[index] = np.nan
        assert not eskf_core._all_finite_kernel(arrays["p"], arrays["v"], arrays["R"], arrays["P"])
        arrays[name].flat[index] = np.inf
        assert not eskf_core._all_finite_kernel(arrays["p"], arrays["v"], arrays["R"], arrays["P"])


# ------------------------------------------------------------------ ekf.py


@pytest.mark.parametrize("B", MOUNTS)
def test_output_kernel_matches_the_equations(rng, B):
    """Step 3 of ekf's _output_kernel docstring: base pose, velocity and covariances of the IMU state."""
    for _ in range(5):
        f = _filter(rng)
        r_lever = rng.normal(scale=0.1, size=3)
        imu_omega = rng.normal(size=3)
        B_is_identity = bool(np.array_equal(B, np.eye(3)))
        p_b, q_b, v_b, pose_cov, vel_cov = ekf_kernels.output_kernel(
            f.p, f.v, f.R, f.b_g, imu_omega, B, B_is_identity, r_lever, skew(r_lever) @ B, f.P
        )
        W = f.R @ B.T  # world_R_base
        omega = B @ (imu_omega - f.b_g)
        J = np.block([[np.eye(3), W @ skew(r_lever) @ B], [np.zeros((3, 3)), B]])
        sel = np.r_[0:3, 6:9]
        np.testing.assert_allclose(p_b, f.p - W @ r_lever, rtol=0, atol=1e-14)
        np.testing.assert_allclose(v_b, f.v - W @ np.cross(omega, r_lever), rtol=0, atol=1e-14)
        np.testing.assert_allclose(q_b, _quat_twin(W), rtol=0, atol=1e-14)
        np.testing.assert_allclose(pose_cov, J @ f.P[np.ix_(sel, sel)] @ J.T, rtol=1e-12, atol=1e-17)
        np.testing.assert_array_equal(vel_cov, f.P[3:6, 3:6])


def _leg_twin(f, use_past, h_past, lever, zs, covs, B, scale, slip_speed, slip_handling, gate, gated, keep_heading=False):
    """Steps 6-7 of ekf.py on the IMU state, from the equations: (status, slipping, state)."""
    v_body = f.R.T @ f.v
    h = np.asarray(h_past) if use_past else v_body
    H = np.zeros((3, 15))
    H[:, 3:6] = f.R.T
    H[:, 6:9] = skew(v_body)
    HPHt = H @ f.P @ H.T
    z_imu = [B.T @ (z + lever) for z in zs]  # imu_R_base (base_v + ω × base_p_imu)
    C_imu = [scale * B.T @ C @ B for C in covs]
    slipping, kept = [], []
    for z, C in zip(z_imu, C_imu):
        r = z - h
        slip = np.linalg.norm(r) > slip_speed and float(r @ np.linalg.solve(HPHt + C, r)) > gate
        slipping.append(slip)
        if not (slip and slip_handling):
            kept.append((z, C))
    state = (f.p, f.v, f.R, f.b_a, f.b_g, f.P)
    if not kept:
        return ekf_kernels.ALL_SLIPPING, slipping, state
    infos = [np.linalg.inv(C) for _, C in kept]
    Rn = np.linalg.inv(sum(infos))
    z = Rn @ sum(I @ z for I, (z, _) in zip(infos, kept))
    nis, dx, P_j = _joseph_twin(f.P, H, Rn, z - h, f.R[2] if keep_heading else None)  # world z in the IMU frame
    if gated and nis > gate:
        return eskf_core.UPDATE_REJECTED, slipping, state
    return eskf_core.UPDATE_ACCEPTED, slipping, _inject_twin(f.p, f.v, f.R, f.b_a, f.b_g, P_j, dx)


def _leg_case(rng, B, n_feet=4, slip_feet=(), scatter=0.01):
    """A filter and per-foot base velocities consistent with its state (up to ``scatter``), some feet off by 1 m/s."""
    f = _filter(rng)
    f.P = 1e-4 * f.P
    lever = rng.normal(scale=0.05, size=3)
    v_imu = f.R.T @ f.v
    zs = np.array([B @ v_imu - lever + rng.normal(scale=scatter, size=3) for _ in range(n_feet)])
    for k in slip_feet:
        zs[k] += [1.0, -0.5, 0.2]
    covs = np.array([_spd(rng, scale=1e-4) for _ in range(n_feet)])
    return f, lever, zs, covs


LEG_CASES = {
    # name: (slip feet, slip_handling, slip_speed, gated, scatter, use_past, expected status)
    "no-slip": ((), True, 0.25, True, 0.01, False, eskf_core.UPDATE_ACCEPTED),
    "past-velocity": ((), True, 0.25, True, 0.01, True, eskf_core.UPDATE_ACCEPTED),
    "one-slips-left-out": ((2,), True, 0.25, True, 0.01, False, eskf_core.UPDATE_ACCEPTED),
    "one-slips-kept": ((2,), False, 0.25, False, 0.01, False, eskf_core.UPDATE_ACCEPTED),
    "all-slipping": ((0, 1, 2, 3), True, 0.25, True, 0.01, False, ekf_kernels.ALL_SLIPPING),
    "gated-out": ((0, 1, 2, 3), True, 100.0, True, 0.01, False, eskf_core.UPDATE_REJECTED),
    "fast-but-consistent": ((), True, 0.0, True, 0.01, False, eskf_core.UPDATE_ACCEPTED),
}


@pytest.mark.parametrize("B", MOUNTS)
@pytest.mark.parametrize("case", list(LEG_CASES))
@pytest.mark.parametrize("scale", [1.0, 2.5])
@pytest.mark.parametrize("keep_heading", [False, True])
def test_leg_update_kernel_matches_the_equations(rng, B, case, scale, keep_heading):
    slip_feet, slip_handling, slip_speed, gated, scatter, use_past, expected = LEG_CASES[case]
    f, lever, zs, covs = _leg_case(rng, B, slip_feet=slip_feet, scatter=scatter)
    h_past = f.R.T @ f.v + 0.003 if use_past else np.zeros(3)
    B_is_identity = bool(np.array_equal(B, np.eye(3)))
    gate = f.gate(3)
    want_status, want_slip, want_state = _leg_twin(f, use_past, h_past, lever, zs, covs, B, scale, slip_speed, slip_handling, gate, gated,
                                                   keep_heading)
    status, slipping, *state, no_nis = ekf_kernels.leg_update_kernel(
        f.p, f.v, f.R, f.b_a, f.b_g, f.P, use_past, *h_past, *lever, zs, covs, B, B_is_identity, scale, slip_speed, slip_handling, gate, gated,
        keep_heading,
    )
    assert status == want_status == expected
    assert slipping.tolist() == want_slip
    assert slipping.tolist() == [k in slip_feet for k in range(len(zs))] or case == "gated-out"
    _assert_state(state, want_state, atol=1e-12, P_rtol=1e-8)
    # step 7'' on the prior state: the fused base velocity rotated into the IMU frame, its lever arm added
    base_v, base_cov = zs.mean(axis=0), covs[0]
    *_, nis = ekf_kernels.leg_update_kernel(
        f.p, f.v, f.R, f.b_a, f.b_g, f.P, use_past, *h_past, *lever, zs, covs, B, B_is_identity, scale, slip_speed, slip_handling, gate, gated,
        keep_heading, base_v, base_cov,
    )
    want_nis = ekf_kernels.velocity_nis_kernel(f.v, f.R, f.P, use_past, *h_past, B.T @ (base_v + lever), B.T @ base_cov @ B, scale)
    assert nis == pytest.approx(want_nis, rel=1e-9) and math.isfinite(nis)
    assert math.isnan(no_nis)  # not asked for
    if keep_heading and status == eskf_core.UPDATE_ACCEPTED:  # neither the attitude nor the gyro bias moved about world z
        dtheta = Rotation.from_matrix(f.R.T @ state[2]).as_rotvec()
        assert abs(f.R[2] @ dtheta) < 1e-12 * max(1.0, np.linalg.norm(dtheta)) + 1e-15
        assert abs(f.R[2] @ (state[4] - f.b_g)) < 1e-15
        assert np.linalg.norm(dtheta) > 0.0


def test_the_heading_is_a_consider_state_of_the_leg_update(rng):
    """With the heading kept, the leg update's covariance is the Joseph form of the projected gain:
    it stays symmetric positive definite, the heading variance does not shrink, and it is what the
    optimal update gives up on the heading alone (its other directions are still corrected)."""
    B = np.eye(3)
    f, lever, zs, covs = _leg_case(rng, B)
    f.P[8, 8] += 0.05**2  # an uncertain heading (as after an IMU gap): the optimal gain then turns it
    args = (f.p, f.v, f.R, f.b_a, f.b_g, f.P, False, 0.0, 0.0, 0.0, *lever, zs, covs, B, True, 1.0, 0.25, True, f.gate(3), True)
    _, _, *opt, _ = ekf_kernels.leg_update_kernel(*args, False)
    _, _, *kept, _ = ekf_kernels.leg_update_kernel(*args, True)
    u = f.R[2]
    heading_var = lambda P: u @ P[6:9, 6:9] @ u  # noqa: E731
    bias_var = lambda P: u @ P[12:15, 12:15] @ u  # noqa: E731
    assert np.all(np.linalg.eigvalsh(kept[-1]) > 0.0)
    assert heading_var(kept[-1]) >= heading_var(f.P) * (1 - 1e-9)
    assert bias_var(kept[-1]) >= bias_var(f.P) * (1 - 1e-9)
    assert heading_var(opt[-1]) < heading_var(f.P)
    np.testing.assert_allclose(kept[0], opt[0], atol=1e-6)  # the position and velocity corrections barely differ



@pytest.mark.parametrize("use_past", [False, True])
@pytest.mark.parametrize("scale", [1.0, 2.5])
def test_velocity_nis_kernel_matches_the_equations(rng, use_past, scale):
    """Step 7'' of ekf: r = z - h, S = H P H^T + scale C (H from body_velocity_model), NIS = r^T S^-1 r."""
    f = _filter(rng)
    f.P = 1e-4 * f.P
    h, H = f.body_velocity_model()
    h_past = h + 0.003 if use_past else np.zeros(3)
    z = h + rng.normal(scale=0.02, size=3)
    C = _spd(rng, scale=1e-4)
    r = z - (h_past if use_past else h)
    want = float(r @ np.linalg.solve(H @ f.P @ H.T + scale * C, r))
    got = ekf_kernels.velocity_nis_kernel(f.v, f.R, f.P, use_past, *h_past, z, C, scale)
    assert got == pytest.approx(want, rel=1e-9)
    assert math.isnan(ekf_kernels.velocity_nis_kernel(f.v, f.R, np.zeros((15, 15)), False, 0.0, 0.0, 0.0, z, np.zeros((3, 3)), 1.0))

# ------------------------------------------------------------------ leg_velocity.py


def _fuse_twin(per_v, per_enc, levers, gyro_var, floor):
    """_fuse_kernel's docstring: information-weighted mean, gyro noise through G once, per-foot covariances."""
    M = np.array([[[e[0], e[1], e[2]], [e[1], e[3], e[4]], [e[2], e[4], e[5]]] for e in per_enc]) + floor * np.eye(3)
    I = np.linalg.inv(M)
    Sigma = np.linalg.inv(I.sum(axis=0))
    v = Sigma @ np.einsum("kij,kj->i", I, per_v)
    G = Sigma @ sum(Ik @ skew(c) for Ik, c in zip(I, levers))
    per_cov = np.array([Mk + gyro_var * skew(c) @ skew(c).T for Mk, c in zip(M, levers)])
    return v, Sigma + gyro_var * G @ G.T, per_cov


@pytest.mark.parametrize("m", [1, 2, 4])
def test_fuse_kernel_matches_the_equations(rng, m):
    per_v = rng.normal(size=(m, 3))
    per_enc = np.array([_spd(rng, scale=1e-4)[np.triu_indices(3)] for _ in range(m)])
    levers = rng.normal(scale=0.2, size=(m, 3))
    got = leg_kernels.fuse_kernel(per_v, per_enc, levers, 1e-4, 1e-6)
    for a, b in zip(got, _fuse_twin(per_v, per_enc, levers, 1e-4, 1e-6)):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("rolling", [False, True])
def test_jacobian_velocity_kernel_matches_the_equations(rng, rolling):
    F, n, nq = 4, 3, 12
    jac = rng.normal(size=(F, n, 6))
    contact = rng.normal(scale=0.2, size=(F, 3))
    up = rng.normal(size=3)
    up /= np.linalg.norm(up)
    radius = rng.uniform(0.01, 0.03, size=F)
    cols = np.arange(F * n).reshape(F, n)
    qd, omega = rng.normal(size=nq), rng.normal(size=3)
    feet = np.array([0, 2, 3])
    qd_var, floor, gyro_var = 1e-4, 1e-6, 1e-5
    v, cov, per_v, per_cov = leg_kernels.jacobian_velocity_kernel(feet, jac, contact, up, radius, rolling, cols, qd, omega, qd_var, floor, gyro_var)
    want_v, enc = [], []
    for i in feet:
        Jp, Jw = jac[i, :, 0:3].T, jac[i, :, 3:6].T  # 3 x n
        Jc = Jp + radius[i] * skew(up) @ Jw if rolling else Jp
        want_v.append(-(Jc @ qd[cols[i]] + np.cross(omega, contact[i])))
        enc.append((qd_var * Jc @ Jc.T)[np.triu_indices(3)])
    np.testing.assert_allclose(per_v, want_v, rtol=1e-12, atol=1e-14)
    for a, b in zip((v, cov, per_cov), _fuse_twin(np.array(want_v), np.array(enc), contact[feet], gyro_var, floor)):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("lag", [0, 2, 4])
def test_slope_derivative_kernel_is_the_differentiators_line_on_a_ring(rng, lag):
    """q̇ and Σ c² from the window's rows of a ring that wraps inside the window: the first-order
    least-squares weights (LeastSquaresDifferentiator.weights) on the same stamps."""
    from fgquad.frontend.differentiator import LeastSquaresDifferentiator

    H, n, nq = 13, 5, 12
    stamps = np.cumsum(rng.uniform(0.0015, 0.0035, size=40))  # jittered stamps
    q = rng.normal(size=(40, nq))
    for last in (39, 38, 27):  # the window 35..39 wraps the ring (rows 9..12, 0)
        ring_t, ring_q = np.zeros(H), np.zeros((H, nq))
        for k in range(last + 1):  # sample k in row k % H, up to the newest
            ring_t[k % H], ring_q[k % H] = stamps[k], q[k]
        qd, gain = leg_kernels.slope_derivative_kernel(ring_t, ring_q, last, n, lag)
        c = LeastSquaresDifferentiator(n, 1, lag).weights(stamps[last - n + 1 : last + 1])
        np.testing.assert_allclose(qd, c @ q[last - n + 1 : last + 1], rtol=1e-12, atol=1e-9)
        assert gain == pytest.approx(float(c @ c), rel=1e-12)
        t_eval = stamps[last - lag]
        line = rng.normal(size=nq)  # exact on a line through any offset
        ring_line = ring_q.copy()
        for k in range(last - n + 1, last + 1):
            ring_line[k % H] = 3.0 + line * (stamps[k] - t_eval)
        np.testing.assert_allclose(leg_kernels.slope_derivative_kernel(ring_t, ring_line, last, n, lag)[0], line, rtol=1e-9)


def test_roll_kernel_matches_the_equations(rng):
    """s ← s − dθ × s + r (dφ × u), dφ = dθ + ½ (J_ω(k−1) + J_ω(k)) Δq; anchors a = c − s; feet not in stance at both: s = 0."""
    F, n, nq = 4, 3, 12
    stance1, stance0 = np.array([True, True, False, True]), np.array([True, False, True, True])
    contact = rng.normal(scale=0.2, size=(F, 3))
    J1, J0 = rng.normal(size=(F, n, 6)), rng.normal(size=(F, n, 6))
    q1, q0 = rng.normal(size=nq), rng.normal(size=nq)
    cols = np.arange(F * n).reshape(F, n)
    w0, w1 = rng.normal(size=3), rng.normal(size=3)
    u0, u1 = np.array([0.0, 0.1, 1.0]), np.array([0.05, 0.1, 1.0])
    rolled = rng.normal(scale=0.01, size=(F, 3))
    radius = rng.uniform(0.01, 0.03, size=F)
    dt = 0.01
    anchors, s = leg_kernels.roll_kernel(stance1, stance0, contact, J1, J0, q1, q0, cols, w0, w1, u0, u1, rolled, radius, dt)
    dtheta, u = 0.5 * (w0 + w1) * dt, 0.5 * (u0 + u1)
    for i in range(F):
        if stance1[i] and stance0[i]:
            dq = q1[cols[i]] - q0[cols[i]]
            dphi = dtheta + 0.5 * (J0[i, :, 3:6] + J1[i, :, 3:6]).T @ dq
            want = rolled[i] - np.cross(dtheta, rolled[i]) + radius[i] * np.cross(dphi, u)
        else:
            want = np.zeros(3)
        np.testing.assert_allclose(s[i], want, rtol=0, atol=1e-15)
        np.testing.assert_allclose(anchors[i], contact[i] - want, rtol=0, atol=1e-15)


# ------------------------------------------------------------------ robot/kinematics.py


def test_chain_kinematics_matches_transforms_on_every_axis_kind(rng):
    """Foot points and LOCAL_WORLD_ALIGNED Jacobians by chained 4x4 transforms, for x, y, z and unaligned axes."""
    F, n = 2, 4
    kinds = np.array([[0, 1, 2, 3], [3, 2, 1, 0]])
    axis = np.zeros((F, n, 3))
    for f in range(F):
        for k in range(n):
            if kinds[f, k] < 3:
                axis[f, k, kinds[f, k]] = 1.0
            else:
                a = rng.normal(size=3)
                axis[f, k] = a / np.linalg.norm(a)
    joint_R = Rotation.from_rotvec(rng.normal(scale=0.5, size=(F * n, 3))).as_matrix().reshape(F, n, 3, 3)
    joint_t = rng.normal(scale=0.1, size=(F, n, 3))
    frame_R = np.tile(np.eye(3), (F, 1, 1))
    frame_t = rng.normal(scale=0.1, size=(F, 3))
    q_index = np.arange(F * n).reshape(F, n)
    q = rng.uniform(-1.5, 1.5, size=F * n)
    up = np.array([0.1, -0.2, 0.97]) / np.linalg.norm([0.1, -0.2, 0.97])
    radius = np.array([0.02, 0.025])
    for rolling in (False, True):
        contact, jac = chain_kinematics(q, up, radius, rolling, q_index, joint_R, joint_t, kinds, axis, frame_R, frame_t)
        for f in range(F):
            T = np.eye(4)
            origins, omegas = [], []
            for k in range(n):
                step = np.eye(4)
                step[:3, :3] = joint_R[f, k] @ Rotation.from_rotvec(axis[f, k] * q[q_index[f, k]]).as_matrix()
                step[:3, 3] = joint_t[f, k]
                T = T @ step
                origins.append(T[:3, 3].copy())
                omegas.append(T[:3, :3] @ axis[f, k])
            p = T[:3, :3] @ frame_t[f] + T[:3, 3]
            np.testing.assert_allclose(contact[f], p - radius[f] * up if rolling else p, rtol=0, atol=1e-14)
            for k in range(n):
                np.testing.assert_allclose(jac[f, k, 3:6], omegas[k], rtol=0, atol=1e-14)
                np.testing.assert_allclose(jac[f, k, 0:3], np.cross(origins[k] - p, omegas[k]), rtol=0, atol=1e-14)


# ----------------------------------------------------------------------------- the ekf's velocity history


class _PythonVelocityHistory:
    """The deque of (stamp, R̂ᵀ v̂, gyro sample) and its interpolated lookup that ``VelocityHistory`` replaced."""

    def __init__(self, history_s: float) -> None:
        from collections import deque

        self.history_s = history_s
        self.hist = deque()

    def remember(self, stamp_s, R, v, imu_omega) -> None:
        self.hist.append((stamp_s, R.T @ v, imu_omega))
        while len(self.hist) > 2 and stamp_s - self.hist[1][0] > self.history_s:
            self.hist.popleft()

    def body_velocity_at(self, stamp_s, b_g, lever):
        from bisect import bisect_left

        hist = self.hist
        if not hist or stamp_s >= hist[-1][0]:
            return None
        k = bisect_left(hist, stamp_s, key=lambda e: e[0])
        if k == 0:
            (hx, hy, hz), (wx, wy, wz) = hist[0][1].tolist(), hist[0][2].tolist()
        else:
            (t0, h0, w0), (t1, h1, w1) = hist[k - 1], hist[k]
            w = (stamp_s - t0) / (t1 - t0)
            u = 1.0 - w
            (x0, y0, z0), (x1, y1, z1) = h0.tolist(), h1.tolist()
            hx, hy, hz = u * x0 + w * x1, u * y0 + w * y1, u * z0 + w * z1
            (x0, y0, z0), (x1, y1, z1) = w0.tolist(), w1.tolist()
            wx, wy, wz = u * x0 + w * x1, u * y0 + w * y1, u * z0 + w * z1
        bx, by, bz = b_g.tolist()
        wx, wy, wz = wx - bx, wy - by, wz - bz
        rx, ry, rz = lever.tolist()
        return [hx - (wy * rz - wz * ry), hy - (wz * rx - wx * rz), hz - (wx * ry - wy * rx)]


@pytest.mark.parametrize(("rate_hz", "jitter"), [(400.0, 0.4), (5000.0, 0.4), (256.0, 0.0)])
def test_the_compiled_velocity_history_gives_what_the_deque_gave_to_the_bit(rng, rate_hz: float, jitter: float) -> None:
    """Jittered (or exact) IMU stamps with stalls longer than the history (at 5 kHz the ring must grow), lookups before, inside and after the kept span, at a
    sample's own stamp, after a clear, and on a copy that the original then runs ahead of: every answer equal."""
    from fgquad.estimators.velocity_history import VelocityHistory

    history_s = 0.1 if jitter else 25.0 / 256.0  # without jitter, binary fractions: a sample exactly history_s old
    new, old = VelocityHistory(history_s, capacity=8), _PythonVelocityHistory(history_s)
    lever = rng.normal(0.0, 0.1, 3)
    t, stamps, n_found = 0.0, [], 0
    for k in range(2000):
        t += (1.0 + rng.uniform(-jitter, jitter)) / rate_hz + (0.25 if k % 500 == 250 else 0.0)  # now and then a stall
        stamps.append(t)
        R, v, w = so3_exp(rng.normal(size=3)), rng.normal(size=3), rng.normal(size=3)
        new.remember(t, R, v, w)
        old.remember(t, R, v, w)
        assert len(new) == len(old.hist)
        b_g = rng.normal(0.0, 1e-3, 3)
        queries = [t - rng.uniform(0.0, 1.5 * history_s), t, t + 1e-3, stamps[max(0, k - 3)], t - 2.0 * history_s]
        for q in queries:
            got, want = new.body_velocity_at(q, b_g, lever), old.body_velocity_at(q, b_g, lever)
            assert got == want, (k, q)
            n_found += got is not None
        if k == 700:
            snapshot_new, snapshot_old = new.copy(), list(old.hist)
        if k == 1300:
            new.clear()
            old.hist.clear()
            assert new.body_velocity_at(t - 0.01, b_g, lever) is None
    assert n_found > 3000
    q = stamps[690]
    from collections import deque

    old.hist = deque(snapshot_old)
    assert snapshot_new.body_velocity_at(q, np.zeros(3), lever) == old.body_velocity_at(q, np.zeros(3), lever) is not None


@pytest.mark.parametrize("B", MOUNTS)
@pytest.mark.parametrize("remember", [True, False])
def test_the_fused_imu_step_is_the_prediction_the_history_and_the_output_in_turn(rng, B: np.ndarray, remember: bool) -> None:
    """``imu_step_kernel`` gives, to the bit, what the filter's ``predict``, ``VelocityHistory.remember`` and
    ``output_kernel`` give called one after the other."""
    from fgquad.estimators.velocity_history import VelocityHistory

    base_p_imu = rng.normal(0.0, 0.05, 3)
    lever_skew_B = skew(base_p_imu) @ B
    fused, apart = VelocityHistory(0.1, capacity=4), VelocityHistory(0.1, capacity=4)
    gyro_fused, gyro_apart = np.zeros(3), np.zeros(3)
    for k in range(12):  # the history's ring grows on the way
        f = _filter(rng)
        w0, w1 = rng.normal(size=3), rng.normal(size=3)
        a0, a1 = rng.normal(size=3) + [0, 0, 9.81], rng.normal(size=3) + [0, 0, 9.81]
        dt, stamp = 0.0025, 0.0025 * k
        p, v, R, P, finite, *out = ekf_kernels.imu_step_kernel(
            f.p, f.v, f.R, f.b_a, f.b_g, f.P, f.g, f.process_noise(dt), w0, a0, w1, a1, dt, remember, *fused.buffers(),
            stamp, 0.1, gyro_fused, B, bool(np.array_equal(B, np.eye(3))), base_p_imu, lever_skew_B,
        )
        assert f.predict(w0, a0, w1, a1, dt) == finite
        if remember:
            apart.remember(stamp, f.R, f.v, w1)
        gyro_apart += w1
        want = ekf_kernels.output_kernel(f.p, f.v, f.R, f.b_g, w1, B, bool(np.array_equal(B, np.eye(3))), base_p_imu, lever_skew_B, f.P)
        for got, exp in zip((p, v, R, P, *out), (f.p, f.v, f.R, f.P, *want)):
            assert np.array_equal(got, exp)
        assert np.array_equal(gyro_fused, gyro_apart)
        assert len(fused) == len(apart) == (k + 1 if remember else 0)
        assert fused.body_velocity_at(stamp - 0.001, f.b_g, base_p_imu) == apart.body_velocity_at(stamp - 0.001, f.b_g, base_p_imu)
