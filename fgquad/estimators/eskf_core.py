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

from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2

from fgquad.geometry import skew, so3_exp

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

    # ------------------------------------------------------------------ prediction

    def predict(self, omega0: np.ndarray, f0: np.ndarray, omega1: np.ndarray, f1: np.ndarray, dt: float) -> None:
        """Propagate over one IMU interval with the samples at its two ends (mean-value integration)."""
        F, Q = self.transition(omega0, f0, omega1, f1, dt)
        R0 = self.R
        # 1.-2. attitude with the mean bias-corrected rate
        R1 = R0 @ so3_exp((0.5 * (omega0 + omega1) - self.b_g) * dt)
        # 3. mean world acceleration of the two ends
        acc = 0.5 * (R0 @ (f0 - self.b_a) + R1 @ (f1 - self.b_a)) + self.g
        # 4. position and velocity
        self.p = self.p + self.v * dt + 0.5 * acc * dt * dt
        self.v = self.v + acc * dt
        self.R = R1
        # 5. covariance
        self.P = F @ self.P @ F.T + Q
        self.P = 0.5 * (self.P + self.P.T)

    def transition(
        self, omega0: np.ndarray, f0: np.ndarray, omega1: np.ndarray, f1: np.ndarray, dt: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Error-state transition F and process noise Q of step 5 at the current nominal state."""
        w = 0.5 * (omega0 + omega1) - self.b_g
        f_mean = 0.5 * (f0 + f1) - self.b_a
        F = np.eye(15)
        F[P_, V_] = np.eye(3) * dt
        F[V_, TH_] = -self.R @ skew(f_mean) * dt
        F[V_, BA_] = -self.R * dt
        F[TH_, TH_] = so3_exp(w * dt).T
        F[TH_, BG_] = -np.eye(3) * dt
        n = self.noise
        q = np.zeros(15)
        q[P_] = n.accel**2 * dt**3 / 3.0
        q[V_] = n.accel**2 * dt
        q[TH_] = n.gyro**2 * dt
        q[BA_] = n.accel_bias_rw**2 * dt
        q[BG_] = n.gyro_bias_rw**2 * dt
        return F, np.diag(q)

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
        S = H @ PHt + R_noise
        try:
            S_inv_r = np.linalg.solve(S, residual)
        except np.linalg.LinAlgError:
            return UpdateResult(False, np.inf, len(residual))
        nis = float(residual @ S_inv_r)
        if not np.isfinite(nis) or (gated and nis > self.gate(len(residual))):
            return UpdateResult(False, nis, len(residual))
        # 7. gain, correction, Joseph-form covariance
        K = np.linalg.solve(S, PHt.T).T
        dx = K @ residual
        IKH = np.eye(15) - K @ H
        self.P = IKH @ self.P @ IKH.T + K @ R_noise @ K.T
        # 8. injection and reset
        self.inject(dx)
        return UpdateResult(True, nis, len(residual))

    def inject(self, dx: np.ndarray) -> None:
        self.p = self.p + dx[P_]
        self.v = self.v + dx[V_]
        self.R = self.R @ so3_exp(dx[TH_])
        self.b_a = self.b_a + dx[BA_]
        self.b_g = self.b_g + dx[BG_]
        G = np.eye(15)
        G[TH_, TH_] = np.eye(3) - 0.5 * skew(dx[TH_])
        self.P = G @ self.P @ G.T
        self.P = 0.5 * (self.P + self.P.T)

    # ------------------------------------------------------------------ measurement models

    def body_velocity_model(self) -> tuple[np.ndarray, np.ndarray]:
        """h(x) = R̂ᵀ v̂ (the IMU velocity in the IMU frame) and its 3x15 Jacobian H."""
        v_body = self.R.T @ self.v
        H = np.zeros((3, 15))
        H[:, V_] = self.R.T
        H[:, TH_] = skew(v_body)
        return v_body, H

    def gyro_bias_model(self) -> tuple[np.ndarray, np.ndarray]:
        """h(x) = b̂_g: a zero-rate update at standstill observes the gyro bias directly."""
        H = np.zeros((3, 15))
        H[:, BG_] = np.eye(3)
        return self.b_g.copy(), H

    def is_finite(self) -> bool:
        return bool(
            np.all(np.isfinite(self.p)) and np.all(np.isfinite(self.v)) and np.all(np.isfinite(self.R)) and np.all(np.isfinite(self.P))
        )
