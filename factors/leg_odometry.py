"""Preintegrated leg odometry: the base displacement between two keyframes from every leg velocity in between.

The front end measures the base velocity at the encoder rate (hundreds of Hz); a keyframe
graph at 10 Hz would use one sample in forty if it only had the velocity factor. Here
they are integrated between keyframes i and j, rotated into keyframe i's IMU frame with
the gyro-integrated relative rotation ΔR(t) (bias-corrected with the bias estimate of
keyframe i):

    Δp_ij = Σ_n ΔR(t_n) imu_v(t_n) δt_n,    Σ_ij = Σ_n ΔR(t_n) Σ_v(t_n) ΔR(t_n)ᵀ δt_n²

and bound as a built-in ``BetweenFactorPose3`` on (X_i, X_j) with the measured relative
pose (ΔR_ij, Δp_ij): the rotation part gets a loose standard deviation (the IMU factor
owns the rotation), the translation part Σ_ij moved into keyframe j's frame (GTSAM's
between error is expressed there: Log(measured⁻¹ X_i⁻¹ X_j)).
"""

from __future__ import annotations

import gtsam
import numpy as np

from factors.noise import gaussian


def make_leg_odometry_factor(
    keys: tuple[int, int], delta_R: np.ndarray, delta_p: np.ndarray, covariance: np.ndarray, rotation_sigma_rad: float = 1.0
) -> gtsam.BetweenFactorPose3:
    """Bind a preintegrated leg displacement: keys (X_i, X_j).

    Args:
        delta_R: gyro-integrated rotation of X_j relative to X_i.
        delta_p: displacement of the IMU from i to j, in X_i's frame [m].
        covariance: 3x3 covariance of ``delta_p`` (X_i's frame) [m²].
        rotation_sigma_rad: standard deviation of the rotation part (loose: the IMU factor
            already constrains it).
    """
    R = np.asarray(delta_R, float)
    cov = np.zeros((6, 6))
    cov[0:3, 0:3] = rotation_sigma_rad**2 * np.eye(3)
    cov[3:6, 3:6] = R.T @ np.asarray(covariance, float) @ R
    return gtsam.BetweenFactorPose3(keys[0], keys[1], gtsam.Pose3(gtsam.Rot3(R), np.asarray(delta_p, float)), gaussian(cov))
