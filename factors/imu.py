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
