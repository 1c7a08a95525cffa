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
from numba import njit
from scipy.stats import chi2

from fgquad.geometry import skew, so3_exp_rows
from fgquad.kernels import cross3, inv33_checked, so3_exp9

P_, V_, TH_, BA_, BG_ = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12), slice(12, 15)
GRAVITY = np.array([0.0, 0.0, -9.81])
UPDATE_SINGULAR, UPDATE_REJECTED, UPDATE_ACCEPTED = 0, 1, 2  # outcomes of the compiled update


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

    def predict(self, omega0: np.ndarray, f0: np.ndarray, omega1: np.ndarray, f1: np.ndarray, dt: float) -> bool:
        """Propagate over one IMU interval with the samples at its two ends (mean-value integration); returns
        whether the state and P are finite after it (:meth:`is_finite`, in the same compiled call)."""
        (w0x, w0y, w0z), (w1x, w1y, w1z) = omega0.tolist(), omega1.tolist()
        (a0x, a0y, a0z), (a1x, a1y, a1z) = f0.tolist(), f1.tolist()
        self.p, self.v, self.R, self.P, finite = _predict_kernel(
            self.p, self.v, self.R, self.b_a, self.b_g, self.P, self.g, self.process_noise(dt),
            w0x, w0y, w0z, a0x, a0y, a0z, w1x, w1y, w1z, a1x, a1y, a1z, dt,
        )
        return finite

    def transition(
        self, omega0: np.ndarray, f0: np.ndarray, omega1: np.ndarray, f1: np.ndarray, dt: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Error-state transition F and process noise Q of step 5 at the current nominal state."""
        w = (0.5 * (omega0 + omega1) - self.b_g) * dt
        f_mean = 0.5 * (f0 + f1) - self.b_a
        F = np.eye(15)
        F.flat[_F_ENTRIES] = _transition_entries(self.R.tolist(), so3_exp_rows(*w.tolist()), *f_mean.tolist(), dt)
        return F, np.diag(self.process_noise(dt))

    def process_noise(self, dt: float) -> np.ndarray:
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
        dim = len(residual)
        if dim == 3:  # the usual 3-vector measurement: steps 6-8 in one compiled call
            r0, r1, r2 = residual.tolist()
            status, nis, p, v, R, b_a, b_g, P = _update3_kernel(
                self.p, self.v, self.R, self.b_a, self.b_g, self.P, np.ascontiguousarray(H, float), np.ascontiguousarray(R_noise, float),
                r0, r1, r2, self.gate(3), gated,
            )
            if status == UPDATE_ACCEPTED:
                self.p, self.v, self.R, self.b_a, self.b_g, self.P = p, v, R, b_a, b_g, P
            return UpdateResult(status == UPDATE_ACCEPTED, nis, dim)
        PHt = self.P @ H.T
        S = H @ PHt + R_noise
        try:
            S_inv_r = np.linalg.solve(S, residual)
        except np.linalg.LinAlgError:
            return UpdateResult(False, np.inf, dim)
        nis = float(residual @ S_inv_r)
        if not math.isfinite(nis) or (gated and nis > self.gate(dim)):
            return UpdateResult(False, nis, dim)
        # 7. gain, correction, Joseph-form covariance
        K = np.linalg.solve(S, PHt.T).T
        dx = K @ residual
        IKH = _EYE15 - K @ H
        self.P = IKH @ self.P @ IKH.T + K @ R_noise @ K.T
        # 8. injection and reset
        self.inject(dx)
        return UpdateResult(True, nis, dim)

    def inject(self, dx: np.ndarray) -> None:
        """Step 8: add δx to the nominal state and reset P by G P Gᵀ."""
        self.p, self.v, self.R, self.b_a, self.b_g, self.P = _inject_kernel(
            self.p, self.v, self.R, self.b_a, self.b_g, self.P, np.ascontiguousarray(dx, float)
        )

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

    def point_height_model(self, imu_p_point: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """h(x) = e_zᵀ (p̂ + R̂ imu_p_point): the world height of a point fixed on the IMU frame, and its 1x15 H.

        With R = R̂ Exp(δθ), R x ≈ R̂ x − R̂ [x]× δθ, so H = [e_zᵀ, 0, −e_zᵀ R̂ [x]×, 0, 0].
        """
        x = np.asarray(imu_p_point, float)
        H = np.zeros((1, 15))
        H[0, 2] = 1.0
        H[0, TH_] = -self.R[2] @ skew(x)
        return np.array([self.p[2] + self.R[2] @ x]), H

    def gyro_bias_model(self) -> tuple[np.ndarray, np.ndarray]:
        """h(x) = b̂_g: a zero-rate update at standstill observes the gyro bias directly."""
        H = np.zeros((3, 15))
        H[:, BG_] = _EYE3
        return self.b_g.copy(), H

    def is_finite(self) -> bool:
        return _all_finite_kernel(self.p, self.v, self.R, self.P)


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


# ----------------------------------------------------------------------------- compiled kernels
#
# The per-sample steps in numba (compiled on first use, cached on disk): at 15x15, numpy's
# per-call overhead is many times the arithmetic. The nominal-state arithmetic is written
# in the same order as the float code it replaced; the covariance products sum over the
# non-zero entries of F and H only, which differs from dense BLAS products by rounding.
# Shared helpers (SO(3) exp, 3x3 inverse, cross product) live in fgquad.kernels; the numpy
# twins the tests hold these kernels to are in tests/test_compiled_kernels.py.


@njit(cache=True)
def _predict_kernel(p, v, R, b_a, b_g, P, g, q, w0x, w0y, w0z, a0x, a0y, a0z, w1x, w1y, w1z, a1x, a1y, a1z, dt):
    """Steps 1-5 of the module docstring; new (p, v, R, P) and whether they are all finite."""
    bgx, bgy, bgz = b_g[0], b_g[1], b_g[2]
    bax, bay, baz = b_a[0], b_a[1], b_a[2]
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R[0, 0], R[0, 1], R[0, 2], R[1, 0], R[1, 1], R[1, 2], R[2, 0], R[2, 1], R[2, 2]
    # 1.-2. attitude with the mean bias-corrected rate
    e00, e01, e02, e10, e11, e12, e20, e21, e22 = so3_exp9(
        (0.5 * (w0x + w1x) - bgx) * dt, (0.5 * (w0y + w1y) - bgy) * dt, (0.5 * (w0z + w1z) - bgz) * dt
    )
    R1 = np.empty((3, 3))
    R1[0, 0], R1[0, 1], R1[0, 2] = r00 * e00 + r01 * e10 + r02 * e20, r00 * e01 + r01 * e11 + r02 * e21, r00 * e02 + r01 * e12 + r02 * e22
    R1[1, 0], R1[1, 1], R1[1, 2] = r10 * e00 + r11 * e10 + r12 * e20, r10 * e01 + r11 * e11 + r12 * e21, r10 * e02 + r11 * e12 + r12 * e22
    R1[2, 0], R1[2, 1], R1[2, 2] = r20 * e00 + r21 * e10 + r22 * e20, r20 * e01 + r21 * e11 + r22 * e21, r20 * e02 + r21 * e12 + r22 * e22
    # 3. mean world acceleration of the two ends
    ux, uy, uz = a0x - bax, a0y - bay, a0z - baz
    sx, sy, sz = a1x - bax, a1y - bay, a1z - baz
    ax = 0.5 * ((r00 * ux + r01 * uy + r02 * uz) + (R1[0, 0] * sx + R1[0, 1] * sy + R1[0, 2] * sz)) + g[0]
    ay = 0.5 * ((r10 * ux + r11 * uy + r12 * uz) + (R1[1, 0] * sx + R1[1, 1] * sy + R1[1, 2] * sz)) + g[1]
    az = 0.5 * ((r20 * ux + r21 * uy + r22 * uz) + (R1[2, 0] * sx + R1[2, 1] * sy + R1[2, 2] * sz)) + g[2]
    # 4. position and velocity
    p1, v1 = np.empty(3), np.empty(3)
    p1[0], p1[1], p1[2] = p[0] + v[0] * dt + 0.5 * ax * dt * dt, p[1] + v[1] * dt + 0.5 * ay * dt * dt, p[2] + v[2] * dt + 0.5 * az * dt * dt
    v1[0], v1[1], v1[2] = v[0] + ax * dt, v[1] + ay * dt, v[2] + az * dt
    # 5. covariance F P Fᵀ + Q over F's blocks: A = −R̄ [f̄]× Δt (δv ← δθ), B = −R̄ Δt (δv ← δb_a), E = Exp(ω̄ Δt)
    fx, fy, fz = 0.5 * (a0x + a1x) - bax, 0.5 * (a0y + a1y) - bay, 0.5 * (a0z + a1z) - baz
    A = np.empty((3, 3))
    B = np.empty((3, 3))
    for i in range(3):
        c0, c1, c2 = R[i, 0], R[i, 1], R[i, 2]
        x, y, z = cross3(fx, fy, fz, c0, c1, c2)  # row i of −R̄ [f̄]× is −(R̄_i × f̄) = f̄ × R̄_i
        A[i, 0], A[i, 1], A[i, 2] = x * dt, y * dt, z * dt
        B[i, 0], B[i, 1], B[i, 2] = -c0 * dt, -c1 * dt, -c2 * dt
    Et = np.empty((3, 3))  # the δθ block of F: Eᵀ
    Et[0, 0], Et[0, 1], Et[0, 2] = e00, e10, e20
    Et[1, 0], Et[1, 1], Et[1, 2] = e01, e11, e21
    Et[2, 0], Et[2, 1], Et[2, 2] = e02, e12, e22
    FP = P.copy()  # rows 9-14 of F are the identity
    for c in range(15):
        for i in range(3):
            FP[i, c] = P[i, c] + dt * P[i + 3, c]
            FP[i + 3, c] = (P[i + 3, c] + (A[i, 0] * P[6, c] + A[i, 1] * P[7, c] + A[i, 2] * P[8, c])
                            + (B[i, 0] * P[9, c] + B[i, 1] * P[10, c] + B[i, 2] * P[11, c]))  # fmt: skip
            FP[i + 6, c] = (Et[i, 0] * P[6, c] + Et[i, 1] * P[7, c] + Et[i, 2] * P[8, c]) - dt * P[i + 12, c]
    M = FP.copy()  # (F P) Fᵀ: the same on the columns
    for r in range(15):
        for i in range(3):
            M[r, i] = FP[r, i] + dt * FP[r, i + 3]
            M[r, i + 3] = (FP[r, i + 3] + (A[i, 0] * FP[r, 6] + A[i, 1] * FP[r, 7] + A[i, 2] * FP[r, 8])
                           + (B[i, 0] * FP[r, 9] + B[i, 1] * FP[r, 10] + B[i, 2] * FP[r, 11]))  # fmt: skip
            M[r, i + 6] = (Et[i, 0] * FP[r, 6] + Et[i, 1] * FP[r, 7] + Et[i, 2] * FP[r, 8]) - dt * FP[r, i + 12]
    for i in range(15):
        M[i, i] += q[i]
    P1 = np.empty((15, 15))
    for i in range(15):
        for j in range(15):
            P1[i, j] = (M[i, j] + M[j, i]) * 0.5
    return p1, v1, R1, P1, _all_finite_kernel(p1, v1, R1, P1)


@njit(cache=True)
def _update3_core(P, H, Rn, r0, r1, r2, gate, gated, cx, cy, cz):
    """Steps 6-7 for a 3-vector residual (H 3x15): (status, NIS, δx, the Joseph-form P).

    (cx, cy, cz): a unit direction (IMU frame) that the update must not correct, neither
    of δθ nor of the gyro bias δb_g (Schmidt "consider" directions: those rows of the gain
    are projected out, the Joseph form keeps P consistent with that gain), or zeros for the
    optimal gain. The heading and the rate bias that drives it are unobservable together:
    with only the heading kept, its spurious correction went into the bias instead.
    """
    PHt = np.zeros((15, 3))  # P Hᵀ
    for i in range(15):
        for j in range(15):
            a = P[i, j]
            PHt[i, 0] += a * H[0, j]
            PHt[i, 1] += a * H[1, j]
            PHt[i, 2] += a * H[2, j]
    HPHt = np.zeros((3, 3))
    for i in range(3):
        for j in range(15):
            a = H[i, j]
            HPHt[i, 0] += a * PHt[j, 0]
            HPHt[i, 1] += a * PHt[j, 1]
            HPHt[i, 2] += a * PHt[j, 2]
    a, b, c = HPHt[0, 0] + Rn[0, 0], HPHt[0, 1] + Rn[0, 1], HPHt[0, 2] + Rn[0, 2]
    d, e, f = HPHt[1, 0] + Rn[1, 0], HPHt[1, 1] + Rn[1, 1], HPHt[1, 2] + Rn[1, 2]
    g, h, i = HPHt[2, 0] + Rn[2, 0], HPHt[2, 1] + Rn[2, 1], HPHt[2, 2] + Rn[2, 2]
    # 6. S⁻¹ and the gate
    ok, s00, s01, s02, s10, s11, s12, s20, s21, s22 = inv33_checked(a, b, c, d, e, f, g, h, i)
    if not ok:
        return UPDATE_SINGULAR, math.inf, np.zeros(15), P
    nis = r0 * (s00 * r0 + s01 * r1 + s02 * r2) + r1 * (s10 * r0 + s11 * r1 + s12 * r2) + r2 * (s20 * r0 + s21 * r1 + s22 * r2)
    if not math.isfinite(nis) or (gated and nis > gate):
        return UPDATE_REJECTED, nis, np.zeros(15), P
    # 7. K = P Hᵀ S⁻ᵀ (as the float code had it), δx = K r, P ← (I − K H) P (I − K H)ᵀ + K R_n Kᵀ
    K = np.empty((15, 3))
    dx = np.empty(15)
    for k in range(15):
        x, y, z = PHt[k, 0], PHt[k, 1], PHt[k, 2]
        K[k, 0], K[k, 1], K[k, 2] = x * s00 + y * s01 + z * s02, x * s10 + y * s11 + z * s12, x * s20 + y * s21 + z * s22
    if cx != 0.0 or cy != 0.0 or cz != 0.0:  # K_θ ← (I − c cᵀ) K_θ
        for j in range(3):
            a = cx * K[6, j] + cy * K[7, j] + cz * K[8, j]
            K[6, j] -= a * cx
            K[7, j] -= a * cy
            K[8, j] -= a * cz
            a = cx * K[12, j] + cy * K[13, j] + cz * K[14, j]  # and the gyro bias about it: K_bg ← (I − c cᵀ) K_bg
            K[12, j] -= a * cx
            K[13, j] -= a * cy
            K[14, j] -= a * cz
    for k in range(15):
        dx[k] = K[k, 0] * r0 + K[k, 1] * r1 + K[k, 2] * r2
    # H's non-zero columns: elsewhere (I − K H) is the identity, whose zeros only add exact zeros to the dense products
    used = np.zeros(15, np.bool_)
    for j in range(15):
        used[j] = H[0, j] != 0.0 or H[1, j] != 0.0 or H[2, j] != 0.0
    IKH = np.zeros((15, 15))
    for k in range(15):
        k0, k1, k2 = K[k, 0], K[k, 1], K[k, 2]
        for j in range(15):
            if used[j]:
                IKH[k, j] = -(k0 * H[0, j] + k1 * H[1, j] + k2 * H[2, j])
        IKH[k, k] += 1.0
    T = np.zeros((15, 15))  # (I − K H) P; every entry summed over j in order, the loop over c vectorises
    for r in range(15):
        for j in range(15):
            if used[j] or j == r:
                a = IKH[r, j]
                for c in range(15):
                    T[r, c] += a * P[j, c]
    IKHt = IKH.T.copy()
    P1 = np.zeros((15, 15))  # T (I − K H)ᵀ
    for r in range(15):
        for j in range(15):
            a = T[r, j]
            if used[j]:
                for c in range(15):
                    P1[r, c] += a * IKHt[j, c]
            else:
                P1[r, j] += a * IKHt[j, j]
    for r in range(15):  # + (K R_n) Kᵀ
        k0, k1, k2 = K[r, 0], K[r, 1], K[r, 2]
        x = k0 * Rn[0, 0] + k1 * Rn[1, 0] + k2 * Rn[2, 0]
        y = k0 * Rn[0, 1] + k1 * Rn[1, 1] + k2 * Rn[2, 1]
        z = k0 * Rn[0, 2] + k1 * Rn[1, 2] + k2 * Rn[2, 2]
        for c in range(15):
            P1[r, c] += x * K[c, 0] + y * K[c, 1] + z * K[c, 2]
    return UPDATE_ACCEPTED, nis, dx, P1


@njit(cache=True)
def _inject_kernel(p, v, R, b_a, b_g, P, dx):
    """Step 8: new (p, v, R, b_a, b_g, P) with δx injected and P ← G P Gᵀ."""
    p1, v1, ba1, bg1 = np.empty(3), np.empty(3), np.empty(3), np.empty(3)
    for k in range(3):
        p1[k], v1[k], ba1[k], bg1[k] = p[k] + dx[k], v[k] + dx[3 + k], b_a[k] + dx[9 + k], b_g[k] + dx[12 + k]
    x, y, z = dx[6], dx[7], dx[8]
    e00, e01, e02, e10, e11, e12, e20, e21, e22 = so3_exp9(x, y, z)
    R1 = np.empty((3, 3))
    for r in range(3):
        a0, a1, a2 = R[r, 0], R[r, 1], R[r, 2]
        R1[r, 0], R1[r, 1], R1[r, 2] = a0 * e00 + a1 * e10 + a2 * e20, a0 * e01 + a1 * e11 + a2 * e21, a0 * e02 + a1 * e12 + a2 * e22
    # G is the identity but for G_θθ = I − ½[δθ]×, so only the θ rows and columns change
    G = np.empty((3, 3))
    G[0, 0], G[0, 1], G[0, 2] = 1.0, 0.5 * z, -0.5 * y
    G[1, 0], G[1, 1], G[1, 2] = -0.5 * z, 1.0, 0.5 * x
    G[2, 0], G[2, 1], G[2, 2] = 0.5 * y, -0.5 * x, 1.0
    Q = P.copy()
    for c in range(15):
        for r in range(3):
            Q[6 + r, c] = G[r, 0] * P[6, c] + G[r, 1] * P[7, c] + G[r, 2] * P[8, c]
    M = Q.copy()
    for r in range(15):
        for c in range(3):
            M[r, 6 + c] = Q[r, 6] * G[c, 0] + Q[r, 7] * G[c, 1] + Q[r, 8] * G[c, 2]
    P1 = np.empty((15, 15))
    for i in range(15):
        for j in range(15):
            P1[i, j] = (M[i, j] + M[j, i]) * 0.5
    return p1, v1, R1, ba1, bg1, P1


@njit(cache=True)
def _update3_kernel(p, v, R, b_a, b_g, P, H, Rn, r0, r1, r2, gate, gated, cx=0.0, cy=0.0, cz=0.0):
    """Steps 6-8 for a 3-vector residual: (status, NIS, p, v, R, b_a, b_g, P), the state unchanged unless accepted."""
    status, nis, dx, P1 = _update3_core(P, H, Rn, r0, r1, r2, gate, gated, cx, cy, cz)
    if status != UPDATE_ACCEPTED:
        return status, nis, p, v, R, b_a, b_g, P
    p1, v1, R1, ba1, bg1, P2 = _inject_kernel(p, v, R, b_a, b_g, P1, dx)
    return status, nis, p1, v1, R1, ba1, bg1, P2


@njit(cache=True)
def _all_finite_kernel(p, v, R, P):
    """Whether every entry of the nominal position, velocity, attitude and of P is finite."""
    for a in (p.ravel(), v.ravel()):
        for x in a:
            if not math.isfinite(x):
                return False
    for a in (R.ravel(), P.ravel()):
        for x in a:
            if not math.isfinite(x):
                return False
    return True
