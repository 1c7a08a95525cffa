"""The 15-state error-state Kalman filter of the IMU, with the paper's mean-value integration.

The filter tracks the IMU frame ``i`` (fixed on the base): nominal state
``x = (world_p_imu, world_v_imu, world_R_imu, b_a, b_g)`` and error state

    δx = [δp, δv, δθ, δb_a, δb_g]   (15),  R = R̂ · Exp(δθ)  (right perturbation),

biases in the IMU frame. Gravity g = (0, 0, −9.81) m/s².

Prediction over one IMU interval [t_k, t_{k+1}] (the paper's eq. 2, mean-value
integration), with gyro ω and specific force f in the IMU frame:

    1. ω̄ = ½(ω_k + ω_{k+1}) − b_g
    2. R_{k+1} = R_k · Exp(ω̄ Δt)
    3. ā = ½(R_k (f_k − b_a) + R_{k+1} (f_{k+1} − b_a)) + g        (world frame)
    4. p_{k+1} = p_k + v_k Δt + ½ ā Δt²,   v_{k+1} = v_k + ā Δt
    5. P ← F P Fᵀ + Q with, to first order,
           δp' = δp + δv Δt
           δv' = δv − R̄ [f̄ − b_a]× δθ Δt − R̄ δb_a Δt        (R̄ = R_k, f̄ = ½(f_k + f_{k+1}))
           δθ' = Exp(ω̄ Δt)ᵀ δθ − δb_g Δt
           δb' = δb
       Q = diag(σ_a² Δt³/3 … on δp, σ_a² Δt on δv, σ_g² Δt on δθ, σ_ba² Δt, σ_bg² Δt) with the
       continuous noise densities σ (white accel noise enters δp through δv).

Update with a measurement z = h(x) + n, n ~ N(0, R_n), linearised as r = z − h(x̂) ≈ H δx:

    6. S = H P Hᵀ + R_n;  reject if rᵀ S⁻¹ r > χ²(dim r, gate probability)
    7. K = P Hᵀ S⁻¹;  δx = K r;  P ← (I − K H) P (I − K H)ᵀ + K R_n Kᵀ   (Joseph form)
    8. inject: p += δp, v += δv, R ← R Exp(δθ), b_a += δb_a, b_g += δb_g;
       P ← G P Gᵀ with G = I except G_θθ = I − ½[δθ]× (the reset Jacobian).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from fgquad.geometry import inv33, matmul33, so3_exp_rows

P_, V_, TH_, BA_, BG_ = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15)
GRAVITY = np.array([0.0, 0.0, -9.81])


@dataclass
class ImuNoise:
    """Continuous-time densities: gyro [rad/s/√Hz], accel [m/s²/√Hz], bias random walks."""

    gyro: float
    accel: float
    gyro_bias_rw: float
    accel_bias_rw: float


@dataclass
class UpdateResult:
    accepted: bool
    nis: float  # normalised innovation squared rᵀ S⁻¹ r
    dim: int


class ErrorStateKalmanFilter:
    """15-state ESKF of the IMU frame. Pure state and numpy: no measurements types, no config.

    Args:
        world_p, world_v, world_R: initial IMU position [m], velocity [m/s], orientation.
        accel_bias, gyro_bias: initial biases, IMU frame.
        P0: initial 15x15 covariance in the δx order of the module docstring.
        noise: IMU noise densities.
        gravity: world gravity vector [m/s²].
        gate_probability: probability of the χ² gate (e.g. 0.999); None disables gating.
    """

    def __init__(
        self,
        world_p: np.ndarray,
        world_v: np.ndarray,
        world_R: np.ndarray,
        accel_bias: np.ndarray,
        gyro_bias: np.ndarray,
        P0: np.ndarray,
        noise: ImuNoise,
        gravity: np.ndarray = GRAVITY,
        gate_probability: float | None = 0.999,
    ) -> None:
        self.p = np.array(world_p, float)
        self.v = np.array(world_v, float)
        self.R = np.array(world_R, float)
        self.b_a = np.array(accel_bias, float)
        self.b_g = np.array(gyro_bias, float)
        self.P = np.array(P0, float)
        self.noise = noise
        self.g = np.asarray(gravity, float)
        self.gate_probability = gate_probability
        self._chi2: dict[int, float] = {}
        self._F = np.eye(15)  # the transition's constant entries; predict() fills in the others
        self._q_key: tuple[float, ...] | None = None  # what the cached diagonal of Q was computed for
        self._q = np.zeros(15)

    # ------------------------------------------------------------------ prediction

    def predict(self, omega0: np.ndarray, f0: np.ndarray, omega1: np.ndarray, f1: np.ndarray, dt: float) -> None:
        """Propagate over one IMU interval with the samples at its two ends (mean-value integration)."""
        # on floats, written out: at 3x3, numpy's per-call overhead is many times the arithmetic
        (w0x, w0y, w0z), (w1x, w1y, w1z) = omega0.tolist(), omega1.tolist()
        (a0x, a0y, a0z), (a1x, a1y, a1z) = f0.tolist(), f1.tolist()
        (bgx, bgy, bgz), (bax, bay, baz) = self.b_g.tolist(), self.b_a.tolist()
        R0 = self.R.tolist()
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R0
        # 1.-2. attitude with the mean bias-corrected rate
        E = so3_exp_rows((0.5 * (w0x + w1x) - bgx) * dt, (0.5 * (w0y + w1y) - bgy) * dt, (0.5 * (w0z + w1z) - bgz) * dt)
        (e00, e01, e02), (e10, e11, e12), (e20, e21, e22) = E
        n00, n01, n02 = r00 * e00 + r01 * e10 + r02 * e20, r00 * e01 + r01 * e11 + r02 * e21, r00 * e02 + r01 * e12 + r02 * e22
        n10, n11, n12 = r10 * e00 + r11 * e10 + r12 * e20, r10 * e01 + r11 * e11 + r12 * e21, r10 * e02 + r11 * e12 + r12 * e22
        n20, n21, n22 = r20 * e00 + r21 * e10 + r22 * e20, r20 * e01 + r21 * e11 + r22 * e21, r20 * e02 + r21 * e12 + r22 * e22
        # 3. mean world acceleration of the two ends
        ux, uy, uz = a0x - bax, a0y - bay, a0z - baz
        sx, sy, sz = a1x - bax, a1y - bay, a1z - baz
        gx, gy, gz = self.g.tolist()
        ax = 0.5 * ((r00 * ux + r01 * uy + r02 * uz) + (n00 * sx + n01 * sy + n02 * sz)) + gx
        ay = 0.5 * ((r10 * ux + r11 * uy + r12 * uz) + (n10 * sx + n11 * sy + n12 * sz)) + gy
        az = 0.5 * ((r20 * ux + r21 * uy + r22 * uz) + (n20 * sx + n21 * sy + n22 * sz)) + gz
        # 4. position and velocity
        (px, py, pz), (vx, vy, vz) = self.p.tolist(), self.v.tolist()
        self.p = np.array((px + vx * dt + 0.5 * ax * dt * dt, py + vy * dt + 0.5 * ay * dt * dt, pz + vz * dt + 0.5 * az * dt * dt))
        self.v = np.array((vx + ax * dt, vy + ay * dt, vz + az * dt))
        self.R = np.array(((n00, n01, n02), (n10, n11, n12), (n20, n21, n22)))
        # 5. covariance: F P Fᵀ + Q, Q diagonal
        F = self._F
        F.ravel()[_F_ENTRIES] = _transition_entries(R0, E, 0.5 * (a0x + a1x) - bax, 0.5 * (a0y + a1y) - bay, 0.5 * (a0z + a1z) - baz, dt)
        P = F @ self.P @ F.T
        P.ravel()[::16] += self._process_noise(dt)
        P += P.T
        P *= 0.5
        self.P = P

    def transition(
        self, omega0: np.ndarray, f0: np.ndarray, omega1: np.ndarray, f1: np.ndarray, dt: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Error-state transition F and process noise Q of step 5 at the current nominal state."""
        w = (0.5 * (omega0 + omega1) - self.b_g) * dt
        f_mean = 0.5 * (f0 + f1) - self.b_a
        F = np.eye(15)
        F.flat[_F_ENTRIES] = _transition_entries(self.R.tolist(), so3_exp_rows(*w.tolist()), *f_mean.tolist(), dt)
        return F, np.diag(self._process_noise(dt))

    def _process_noise(self, dt: float) -> np.ndarray:
        """The diagonal of Q (step 5)."""
        n = self.noise
        key = (dt, n.accel, n.gyro, n.accel_bias_rw, n.gyro_bias_rw)
        if key != self._q_key:  # the IMU interval is mostly the same from sample to sample
            q_p = n.accel**2 * dt**3 / 3.0
            q_v = n.accel**2 * dt
            q_th = n.gyro**2 * dt
            q_ba = n.accel_bias_rw**2 * dt
            q_bg = n.gyro_bias_rw**2 * dt
            self._q_key = key
            self._q = np.array([q_p, q_p, q_p, q_v, q_v, q_v, q_th, q_th, q_th, q_ba, q_ba, q_ba, q_bg, q_bg, q_bg])
        return self._q

    # ------------------------------------------------------------------ update

    def gate(self, dim: int) -> float:
        """χ² threshold for a residual of dimension ``dim`` (inf when gating is off)."""
        if self.gate_probability is None:
            return np.inf
        t = self._chi2.get(dim)
        if t is None:
            t = self._chi2[dim] = float(chi2.ppf(self.gate_probability, dim))
        return t

    def nis(self, residual: np.ndarray, H: np.ndarray, R_noise: np.ndarray) -> float:
        S = H @ self.P @ H.T + R_noise
        return float(residual @ np.linalg.solve(S, residual))

    def update(self, residual: np.ndarray, H: np.ndarray, R_noise: np.ndarray, gated: bool = True) -> UpdateResult:
        """Apply r ≈ H δx + n (steps 6-8). Returns whether the gate accepted it and its NIS."""
        PHt = self.P @ H.T
        return self._update_projected(residual, H, R_noise, PHt, H @ PHt, gated)

    def _update_projected(
        self, residual: np.ndarray, H: np.ndarray, R_noise: np.ndarray, PHt: np.ndarray, HPHt: np.ndarray, gated: bool
    ) -> UpdateResult:
        """:meth:`update` with P Hᵀ and H P Hᵀ given (for a caller that needed them first)."""
        dim = len(residual)
        S = HPHt + R_noise
        if dim == 3:  # S⁻¹ in closed form for the usual 3-vector measurements (LAPACK's overhead dominates at 3x3)
            try:
                (s00, s01, s02), (s10, s11, s12), (s20, s21, s22) = inv33(S.tolist())
            except np.linalg.LinAlgError:
                return UpdateResult(False, np.inf, dim)
            r0, r1, r2 = residual.tolist()
            nis = r0 * (s00 * r0 + s01 * r1 + s02 * r2) + r1 * (s10 * r0 + s11 * r1 + s12 * r2) + r2 * (s20 * r0 + s21 * r1 + s22 * r2)
        else:
            try:
                S_inv_r = np.linalg.solve(S, residual)
            except np.linalg.LinAlgError:
                return UpdateResult(False, np.inf, dim)
            nis = float(residual @ S_inv_r)
        if not math.isfinite(nis) or (gated and nis > self.gate(dim)):
            return UpdateResult(False, nis, dim)
        # 7. gain, correction, Joseph-form covariance
        if dim == 3:
            K = PHt @ np.array(((s00, s10, s20), (s01, s11, s21), (s02, s12, s22)))  # P Hᵀ S⁻ᵀ
        else:
            K = np.linalg.solve(S, PHt.T).T
        dx = K @ residual
        IKH = _EYE15 - K @ H
        self.P = IKH @ self.P @ IKH.T + K @ R_noise @ K.T
        # 8. injection and reset
        self.inject(dx)
        return UpdateResult(True, nis, dim)

    def inject(self, dx: np.ndarray) -> None:
        d0, d1, d2, d3, d4, d5, x, y, z, d9, d10, d11, d12, d13, d14 = dx.tolist()
        (p0, p1, p2), (v0, v1, v2) = self.p.tolist(), self.v.tolist()
        (a0, a1, a2), (g0, g1, g2) = self.b_a.tolist(), self.b_g.tolist()
        self.p = np.array((p0 + d0, p1 + d1, p2 + d2))
        self.v = np.array((v0 + d3, v1 + d4, v2 + d5))
        self.b_a = np.array((a0 + d9, a1 + d10, a2 + d11))
        self.b_g = np.array((g0 + d12, g1 + d13, g2 + d14))
        self.R = np.array(matmul33(self.R.tolist(), so3_exp_rows(x, y, z)))
        # P ← G P Gᵀ: G is the identity but for G_θθ = I − ½[δθ]×, so only the θ rows and columns change
        G_th = np.array(((1.0, 0.5 * z, -0.5 * y), (-0.5 * z, 1.0, 0.5 * x), (0.5 * y, -0.5 * x, 1.0)))
        P = self.P.copy()
        P[TH_] = G_th @ P[TH_]
        P[:, TH_] = P[:, TH_] @ G_th.T
        P += P.T
        P *= 0.5
        self.P = P

    # ------------------------------------------------------------------ measurement models

    def body_velocity_model(self) -> tuple[np.ndarray, np.ndarray]:
        """h(x) = R̂ᵀ v̂ (the IMU velocity in the IMU frame) and its 3x15 Jacobian H."""
        Rt = self.R.T
        v_body = Rt @ self.v
        x, y, z = v_body.tolist()
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self.R.tolist()
        H = np.zeros((3, 15))
        H[:, 3:9] = ((r00, r10, r20, 0.0, -z, y), (r01, r11, r21, z, 0.0, -x), (r02, r12, r22, -y, x, 0.0))  # [Rᵀ, [v_body]×]
        return v_body, H

    def gyro_bias_model(self) -> tuple[np.ndarray, np.ndarray]:
        """h(x) = b̂_g: a zero-rate update at standstill observes the gyro bias directly."""
        H = np.zeros((3, 15))
        H[:, BG_] = _EYE3
        return self.b_g.copy(), H

    def is_finite(self) -> bool:
        # a finite sum means every term is finite; otherwise (or on an overflow of the sum) look closer
        if math.isfinite(sum(self.p.tolist()) + sum(self.v.tolist()) + sum(self.R.ravel().tolist())) and np.isfinite(self.P).all():
            return True
        return bool(
            np.isfinite(self.p).all() and np.isfinite(self.v).all() and np.isfinite(self.R).all() and np.isfinite(self.P).all()
        )


# F is the identity but for these blocks (row-major flat indices, in the order _transition_entries gives them)
_F_ENTRIES = np.array(
    [r * 15 + r + 3 for r in range(3)]  # δp' ← δv Δt
    + [r * 15 + c for r in range(3, 6) for c in range(6, 9)]  # δv' ← δθ
    + [r * 15 + c for r in range(3, 6) for c in range(9, 12)]  # δv' ← δb_a
    + [r * 15 + c for r in range(6, 9) for c in range(6, 9)]  # δθ' ← δθ
    + [r * 15 + r + 6 for r in range(6, 9)]  # δθ' ← δb_g
)
_EYE3 = np.eye(3)
_EYE15 = np.eye(15)


def _transition_entries(R: list[list[float]], E: list[list[float]], fx: float, fy: float, fz: float, dt: float) -> list[float]:
    """The non-identity entries of F (step 5), in ``_F_ENTRIES`` order.

    Args:
        R: R̄ = R_k (rows); E: Exp(ω̄ Δt) (rows); (fx, fy, fz): f̄ − b_a; dt: Δt.
    """
    out = [dt, dt, dt]
    for r0, r1, r2 in R:  # −R̄ [f̄]× Δt: row i is −(R̄_i × f̄) Δt
        out += ((r2 * fy - r1 * fz) * dt, (r0 * fz - r2 * fx) * dt, (r1 * fx - r0 * fy) * dt)
    for r0, r1, r2 in R:  # −R̄ Δt
        out += (-r0 * dt, -r1 * dt, -r2 * dt)
    out += (E[0][0], E[1][0], E[2][0], E[0][1], E[1][1], E[2][1], E[0][2], E[1][2], E[2][2])  # Exp(ω̄ Δt)ᵀ
    out += (-dt, -dt, -dt)
    return out
