"""IMU preintegration: parameters from the noise densities, and the CombinedImuFactor.

The built-in ``gtsam.CombinedImuFactor`` links (X_i, V_i, X_j, V_j, B_i, B_j): the
preintegrated rotation, velocity and position change between keyframes, and the bias
random walk between B_i and B_j. The navigation frame is the IMU's (see the package
docstring), so no ``body_P_sensor`` is set.
"""

from __future__ import annotations

import gtsam
import numpy as np


def make_preintegration_params(
    gyro_noise: float,
    accel_noise: float,
    gyro_bias_rw: float,
    accel_bias_rw: float,
    gravity_mps2: float = 9.81,
    integration_sigma: float = 1.0e-4,
) -> gtsam.PreintegrationCombinedParams:
    """Parameters for ``PreintegratedCombinedMeasurements`` (gravity along −z).

    Args:
        gyro_noise: white gyro noise density [rad/s/√Hz].
        accel_noise: white accelerometer noise density [m/s²/√Hz].
        gyro_bias_rw: gyro bias random walk [rad/s²/√Hz].
        accel_bias_rw: accelerometer bias random walk [m/s³/√Hz].
        gravity_mps2: magnitude of gravity.
        integration_sigma: position integration error [m/√s] (discretisation).
    """
    p = gtsam.PreintegrationCombinedParams.MakeSharedU(gravity_mps2)
    p.setGyroscopeCovariance(np.eye(3) * gyro_noise**2)
    p.setAccelerometerCovariance(np.eye(3) * accel_noise**2)
    p.setIntegrationCovariance(np.eye(3) * integration_sigma**2)
    p.setBiasOmegaCovariance(np.eye(3) * gyro_bias_rw**2)
    p.setBiasAccCovariance(np.eye(3) * accel_bias_rw**2)
    return p


def make_imu_factor(
    keys: tuple[int, int, int, int, int, int], pim: gtsam.PreintegratedCombinedMeasurements
) -> gtsam.CombinedImuFactor:
    """Bind a preintegrated interval: keys (X_i, V_i, X_j, V_j, B_i, B_j)."""
    return gtsam.CombinedImuFactor(*keys, pim)


def make_zero_rate_factor(key: int, imu_omega_mean: np.ndarray, variance: float) -> gtsam.CustomFactor:
    """The robot stood still while the gyro read ``imu_omega_mean`` on average (IMU frame [rad/s]): the gyro
    part of bias ``key`` is that mean, with ``variance`` [rad²/s²] per axis (σ_g² / T for a white density
    σ_g over T seconds). The graph's counterpart of the ekf's zero-rate update; 3-dof, the accelerometer
    bias is left free."""
    measured = np.array(imu_omega_mean, float)
    H = np.hstack([np.zeros((3, 3)), np.eye(3)])  # ConstantBias tangent (δb_a, δb_g)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, jacobians: list[np.ndarray] | None) -> np.ndarray:
        if jacobians is not None:
            jacobians[0] = H
        return np.asarray(values.atConstantBias(this.keys()[0]).gyroscope(), float) - measured

    return gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(3, float(np.sqrt(variance))), [key], error)
