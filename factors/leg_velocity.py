"""Leg velocity factor: the body-frame velocity measured by the stance legs on (X, V).

Residual, for X = world_T_imu and V = world_v_imu (see the package docstring):

    r(X, V) = world_R_imuᵀ world_v_imu − imu_v_imu                               (4)

with the Jacobians, for X ← X·(Exp δθ, δt) and V ← V + δv,

    ∂r/∂δθ = [world_R_imuᵀ V]×,   ∂r/∂δt = 0,   ∂r/∂δv = world_R_imuᵀ.

``imu_v_imu`` is the legs' base velocity moved to the IMU point by the caller:
imu_R_base (base_v_base + base_ω × base_p_imu). No built-in GTSAM factor has this
residual, so this is a ``CustomFactor``.
"""

from __future__ import annotations

import gtsam
import numpy as np

from factors.leg_kinematic import skew
from factors.noise import bind_custom, gaussian, robust


def leg_velocity_residual(
    world_T_imu: gtsam.Pose3, world_v_imu: np.ndarray, imu_v_imu: np.ndarray, jacobians: bool = True
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Eq. (4). Returns r (3,), ∂r/∂X (3, 6) in (δθ, δt) order, ∂r/∂V (3, 3)."""
    R = world_T_imu.rotation().matrix()
    body_v = R.T @ np.asarray(world_v_imu, float)
    r = body_v - imu_v_imu
    if not jacobians:
        return r, None, None
    return r, np.hstack([skew(body_v), np.zeros((3, 3))]), R.T


def make_leg_velocity_factor(
    keys: tuple[int, int],
    imu_v_imu: np.ndarray,
    covariance: np.ndarray,
    kernel: str | None = None,
    k: float = 1.345,
) -> gtsam.CustomFactor:
    """Bind eq. (4): keys (X pose, V velocity); 3x3 covariance [m²/s²], optional robust kernel."""
    model = robust(gaussian(covariance), kernel, k)
    return bind_custom(keys, model, leg_velocity_residual, gtsam.Values.atVector, np.array(imu_v_imu, float))
