"""Leg kinematic factor: a foothold point seen from the pose through forward kinematics.

Residual (all in the IMU frame ``i`` of X = world_T_imu, see the package docstring):

    r(X, f) = world_R_imuᵀ (world_p_foot − world_p_imu) − imu_p_foot(q)       (3)

with the Jacobians, for X ← X·(Exp δθ, δt) and f ← f + δf,

    ∂r/∂δθ = [world_R_imuᵀ (f − p)]×,   ∂r/∂δt = −I,   ∂r/∂δf = world_R_imuᵀ.

GTSAM has this as ``PoseToPointFactor`` in C++, but its Python wrapper does not ship
it, so this is a ``CustomFactor``. The noise is the encoder noise pushed through the
foot Jacobian (:func:`foot_point_covariance`).
"""

from __future__ import annotations

import gtsam
import numpy as np

from factors.noise import bind_custom, gaussian


def skew(v: np.ndarray) -> np.ndarray:
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def leg_kinematic_residual(
    world_T_imu: gtsam.Pose3, world_p_foot: np.ndarray, imu_p_foot: np.ndarray, jacobians: bool = True
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Eq. (3) of the module docstring.

    Returns:
        r (3,), ∂r/∂X (3, 6) in (δθ, δt) order, ∂r/∂f (3, 3); Jacobians None if not asked.
    """
    R = world_T_imu.rotation().matrix()
    seen = R.T @ (np.asarray(world_p_foot, float) - world_T_imu.translation())
    r = seen - imu_p_foot
    if not jacobians:
        return r, None, None
    H_pose = np.hstack([skew(seen), -np.eye(3)])
    return r, H_pose, R.T


def make_leg_kinematic_factor(
    keys: tuple[int, int], imu_p_foot: np.ndarray, noise: gtsam.noiseModel.Base | np.ndarray
) -> gtsam.CustomFactor:
    """Bind eq. (3): keys (X pose, foothold point); ``noise`` a model or a 3x3 covariance."""
    model = noise if isinstance(noise, gtsam.noiseModel.Base) else gaussian(noise)
    return bind_custom(keys, model, leg_kinematic_residual, gtsam.Values.atPoint3, np.array(imu_p_foot, float))


def foot_point_covariance(foot_jacobian: np.ndarray, encoder_sigma_rad: float, floor_m: float = 0.0) -> np.ndarray:
    """Covariance of a forward-kinematics foot position from encoder noise.

    Args:
        foot_jacobian: (3, n) ∂(base_p_foot)/∂q over the leg's joints (or all joints).
        encoder_sigma_rad: per-joint encoder standard deviation [rad].
        floor_m: isotropic standard deviation added for model error (link lengths,
            foot compliance, the contact point) [m].
    """
    J = np.asarray(foot_jacobian, float)
    return encoder_sigma_rad**2 * (J @ J.T) + floor_m**2 * np.eye(3)
