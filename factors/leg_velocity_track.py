"""Every leg velocity of a keyframe interval as a measurement of the state at its start.

The ekf is corrected by every leg velocity: each measures the IMU's velocity at its own
time, which the IMU carries from the previous state. This factor gives the graph the same
measurements. For the samples j of the interval that starts at keyframe i (time t_i), with
the IMU preintegrated from t_i to t_j at the bias estimate b̄ of keyframe i (ΔR_j, Δv_j and
their bias Jacobians, :func:`preintegrate_to`), Δt_j = t_j − t_i and gravity g (world):

    R_j = R_i ΔR_j Exp(J^R_g δb_g)
    v_j = v_i + g Δt_j + R_i (Δv_j + J^v_a δb_a + J^v_g δb_g)
    r_j(X_i, V_i, B_i) = R_jᵀ v_j − imu_v_j                                      (5)

with δb = B_i − b̄ and ``imu_v_j`` the legs' velocity of the IMU point in the IMU frame
(the caller's: imu_R_base (base_v + base_ω × base_p_imu)). Stacked over the samples, one
factor on (X_i, V_i, B_i). The Jacobians, for X ← X·(Exp δθ, δt), V ← V + δv, B ← B + δb:

    ∂r_j/∂δθ = ΔR_jᵀ [R_iᵀ w_j]×  (w_j = v_i + g Δt_j),   ∂r_j/∂δt = 0,
    ∂r_j/∂δv = ΔR_jᵀ R_iᵀ,   ∂r_j/∂δb_a = ΔR_jᵀ J^v_a,   ∂r_j/∂δb_g = [r_j + imu_v_j]× J^R_g + ΔR_jᵀ J^v_g

(ΔR_j here with its bias correction). The noise of sample j is the legs' covariance plus what
the accelerometer's white noise σ_a adds to v_j by t_j; the samples share that part up to the
earlier one's time: Cov(r_j, r_l) = δ_jl Σ_j + σ_a² min(Δt_j, Δt_l) I. (The IMU factor over the
same interval uses that noise too; the cross-correlation is left out.)

The leg odometry (``leg_odometry``) uses the same velocities as one displacement between
two poses; this factor keeps them as velocities, as the ekf does, and lets the IMU carry them
into the positions.
"""

from __future__ import annotations

import math

import gtsam
import numpy as np
from numba import njit

from factors.noise import gaussian


@njit(cache=True)
def _exp_and_right_jacobian(wx, wy, wz):
    """Exp(φ) and the right Jacobian J_r(φ) of SO(3), both 3x3."""
    th2 = wx * wx + wy * wy + wz * wz
    K = np.array(((0.0, -wz, wy), (wz, 0.0, -wx), (-wy, wx, 0.0)))
    K2 = K @ K
    if th2 < 1e-12:
        a, b, c = 1.0, 0.5, 1.0 / 6.0
    else:
        th = math.sqrt(th2)
        a = math.sin(th) / th
        b = (1.0 - math.cos(th)) / th2
        c = (th - math.sin(th)) / (th2 * th)
    eye = np.eye(3)
    return eye + a * K + b * K2, eye - b * K + c * K2


@njit(cache=True)
def _step(dR, dv, JRg, Jva, Jvg, omega, force, bias_a, bias_g, step):
    """One IMU interval of mean values (ω, f) over ``step`` seconds on the deltas (Forster et al.: the velocity and
    its Jacobians with the rotation before the step)."""
    w = omega - bias_g
    a = force - bias_a
    A = np.array(((0.0, -a[2], a[1]), (a[2], 0.0, -a[0]), (-a[1], a[0], 0.0)))
    Jva = Jva - dR * step
    Jvg = Jvg - (dR @ A @ JRg) * step
    dv = dv + (dR @ a) * step
    E, Jr = _exp_and_right_jacobian(w[0] * step, w[1] * step, w[2] * step)
    return dR @ E, dv, E.T @ JRg - Jr * step, Jva, Jvg


@njit(cache=True)
def preintegrate_to(ends: np.ndarray, dts: np.ndarray, omegas: np.ndarray, forces: np.ndarray, bias_a: np.ndarray,
                    bias_g: np.ndarray, start: float, queries: np.ndarray):
    """The IMU preintegrated from ``start`` to each of ``queries`` (increasing, at or after ``start``).

    Args:
        ends, dts: each IMU interval's end stamp and length [s] (increasing, the first starting at ``start``).
        omegas, forces: its mean gyro [rad/s] and specific force [m/s²] (IMU frame), shape (n, 3).
        bias_a, bias_g: the bias the deltas are taken at.
        start: t_i; queries: the sample times t_j (a query past the last interval: the deltas at its end).

    Returns:
        (ΔR (m, 3, 3), Δv (m, 3), J^R_g, J^v_a, J^v_g (m, 3, 3) each); a query inside an IMU interval takes that
        interval's mean values up to it.
    """
    m = len(queries)
    out_R = np.empty((m, 3, 3))
    out_v = np.empty((m, 3))
    out_JRg = np.empty((m, 3, 3))
    out_Jva = np.empty((m, 3, 3))
    out_Jvg = np.empty((m, 3, 3))
    dR, dv = np.eye(3), np.zeros(3)
    JRg, Jva, Jvg = np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((3, 3))
    t = start  # the end of the whole intervals taken so far
    k, n = 0, len(ends)
    for q in range(m):
        tq = queries[q]
        while k < n and ends[k] <= tq:
            dR, dv, JRg, Jva, Jvg = _step(dR, dv, JRg, Jva, Jvg, omegas[k], forces[k], bias_a, bias_g, dts[k])
            t = ends[k]
            k += 1
        if k < n and tq > t:  # part of the next interval
            pR, pv, pJRg, pJva, pJvg = _step(dR, dv, JRg, Jva, Jvg, omegas[k], forces[k], bias_a, bias_g, tq - t)
        else:
            pR, pv, pJRg, pJva, pJvg = dR, dv, JRg, Jva, Jvg
        out_R[q], out_v[q], out_JRg[q], out_Jva[q], out_Jvg[q] = pR, pv, pJRg, pJva, pJvg
    return out_R, out_v, out_JRg, out_Jva, out_Jvg


class LegVelocityTrack:
    """The preintegrated IMU at each leg sample of one interval, and eq. (5) on the state at its start.

    Args:
        dt: Δt_j (m,) [s]; dR, dv, JRg, Jva, Jvg: :func:`preintegrate_to`'s deltas at the samples, taken at ``bias``.
        imu_v: the samples' IMU velocity in the IMU frame (m, 3) [m/s].
        gravity: the world's gravity vector [m/s²].
    """

    def __init__(self, dt: np.ndarray, dR: np.ndarray, dv: np.ndarray, JRg: np.ndarray, Jva: np.ndarray,
                 Jvg: np.ndarray, imu_v: np.ndarray, bias: np.ndarray, gravity: np.ndarray) -> None:
        self.dt, self.dR, self.dv = dt, dR, dv
        self.JRg, self.Jva, self.Jvg = JRg, Jva, Jvg
        self.imu_v = imu_v
        self.bias = np.asarray(bias, float)  # (accel, gyro)
        self.gravity = np.asarray(gravity, float)

    def residual(self, pose: gtsam.Pose3, velocity: np.ndarray, bias: np.ndarray, jacobians: bool = True
                 ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None, np.ndarray | None]:
        """Eq. (5) stacked: r (3m,), ∂r/∂X (3m, 6) in (δθ, δt) order, ∂r/∂V (3m, 3), ∂r/∂B (3m, 6) in (δb_a, δb_g) order."""
        r, H_X, H_V, H_B = track_residual(
            pose.rotation().matrix(), np.asarray(velocity, float), np.asarray(bias, float), self.dt, self.dR, self.dv,
            self.JRg, self.Jva, self.Jvg, self.imu_v, self.bias, self.gravity, jacobians,
        )
        return (r, H_X, H_V, H_B) if jacobians else (r, None, None, None)


@njit(cache=True)
def track_residual(R, v, b, dt, dR0, dv0, JRg, Jva, Jvg, imu_v, bias0, gravity, jacobians):
    """Eq. (5) and its Jacobians for every sample (:meth:`LegVelocityTrack.residual`; the arrays as stored there)."""
    m = len(dt)
    r = np.empty(3 * m)
    H_X = np.zeros((3 * m, 6))
    H_V = np.empty((3 * m, 3))
    H_B = np.empty((3 * m, 6))
    dba = b[:3] - bias0[:3]
    dbg = b[3:] - bias0[3:]
    for j in range(m):
        phi = JRg[j] @ dbg
        E, _ = _exp_and_right_jacobian(phi[0], phi[1], phi[2])
        dRT = (dR0[j] @ E).T
        dv = dv0[j] + Jva[j] @ dba + Jvg[j] @ dbg
        w_body = R.T @ (v + dt[j] * gravity)
        u = dRT @ (w_body + dv)
        r[3 * j:3 * j + 3] = u - imu_v[j]
        if not jacobians:
            continue
        W = np.array(((0.0, -w_body[2], w_body[1]), (w_body[2], 0.0, -w_body[0]), (-w_body[1], w_body[0], 0.0)))
        U = np.array(((0.0, -u[2], u[1]), (u[2], 0.0, -u[0]), (-u[1], u[0], 0.0)))
        H_X[3 * j:3 * j + 3, 0:3] = dRT @ W
        H_V[3 * j:3 * j + 3] = dRT @ R.T
        H_B[3 * j:3 * j + 3, 0:3] = dRT @ Jva[j]
        H_B[3 * j:3 * j + 3, 3:6] = U @ JRg[j] + dRT @ Jvg[j]
    return r, H_X, H_V, H_B


def track_covariance(leg_covariances: np.ndarray, dt: np.ndarray, accel_noise_density: float) -> np.ndarray:
    """The stacked samples' covariance (3m, 3m): blockdiag(Σ_j) + σ_a² min(Δt_j, Δt_l) ⊗ I₃."""
    m = len(dt)
    shared = accel_noise_density**2 * np.minimum.outer(dt, dt)
    cov = np.kron(shared, np.eye(3))
    for j in range(m):
        cov[3 * j:3 * j + 3, 3 * j:3 * j + 3] += leg_covariances[j]
    return cov


def make_leg_velocity_track_factor(keys: tuple[int, int, int], track: LegVelocityTrack, covariance: np.ndarray
                                   ) -> gtsam.CustomFactor:
    """Bind eq. (5): keys (X_i, V_i, B_i), the stacked covariance (:func:`track_covariance`)."""

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list[np.ndarray] | None) -> np.ndarray:
        k = this.keys()
        r, H_X, H_V, H_B = track.residual(values.atPose3(k[0]), values.atVector(k[1]),
                                          values.atConstantBias(k[2]).vector(), H is not None)
        if H is not None:
            H[0], H[1], H[2] = H_X, H_V, H_B
        return r

    return gtsam.CustomFactor(gaussian(covariance), list(keys), error)
