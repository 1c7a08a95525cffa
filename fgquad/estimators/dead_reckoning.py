"""IMU dead reckoning: strapdown integration from an at-rest start. It drifts, by design.

The IMU point is integrated (its specific force is what the accelerometer measures; the
base's would differ by lever-arm terms) and the base pose is reported through the
extrinsic base_T_imu:

    world_R_base = world_R_imu · imu_R_base
    world_p_base = world_p_imu + world_R_imu · imu_p_base
    world_v_base = world_v_imu + world_R_imu · (imu_ω × imu_p_base)

Integration between IMU samples k-1 and k (trapezoidal, exact for linearly varying
acceleration), with the gyro bias b_g from the static initialisation:

    1. ω̄ = ½(ω_{k-1} + ω_k) - b_g,            R_k = R_{k-1} · Exp(ω̄ Δt)
    2. a_j = R_j f_j + g  for j = k-1, k       (g = (0, 0, -9.81) in the world)
    3. v_k = v_{k-1} + ½(a_{k-1} + a_k) Δt
    4. p_k = p_{k-1} + v_{k-1} Δt + (2 a_{k-1} + a_k) Δt² / 6
    5. P_k = F P_{k-1} Fᵀ + Q over the error state (δp, δv world; δθ right-perturbation of R)
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING, Any

import numpy as np

from fgquad.estimators.base import StateEstimate, register
from fgquad.frontend.static_init import (
    InitialState,
    StaticInitializer,
    initial_base_position,
    make_static_initializer,
)
from fgquad.geometry import quat_xyzw_from_matrix, skew, so3_exp
from fgquad.measurements import ImuSample, JointState, Measurement

if TYPE_CHECKING:
    from fgquad.config import FgquadConfig
    from fgquad.estimators.context import BuildContext
    from fgquad.robot import RobotModel

log = logging.getLogger(__name__)


class DeadReckoning:
    """IMU-only integration of the base state.

    Args:
        initializer: finds the static start (gravity alignment, gyro bias).
        base_R_imu, base_p_imu: IMU mount in the base frame.
        gravity_mps2: magnitude of gravity [m/s^2].
        gyro_noise: gyro white-noise density [rad/s/sqrt(Hz)] (covariance only).
        accel_noise: accelerometer white-noise density [m/s^2/sqrt(Hz)] (covariance only).
        initial_sigma_rot_rad: roll/pitch standard deviation at the start.
        initial_sigma_vel_mps: velocity standard deviation at the start.
        output_every: emit an estimate every this many IMU samples.
        robot: if given, the start height comes from the leg kinematics of the latest
            joint state (origin on the ground); else the base starts at the origin.
    """

    name = "dead_reckoning"

    def __init__(
        self,
        initializer: StaticInitializer,
        base_R_imu: np.ndarray = np.eye(3),
        base_p_imu: np.ndarray = np.zeros(3),
        gravity_mps2: float = 9.81,
        gyro_noise: float = 1.0e-3,
        accel_noise: float = 1.0e-2,
        initial_sigma_rot_rad: float = 0.01,
        initial_sigma_vel_mps: float = 0.01,
        output_every: int = 1,
        robot: RobotModel | None = None,
    ) -> None:
        self.initializer = initializer
        self.base_R_imu = np.asarray(base_R_imu, float)
        self.imu_R_base = self.base_R_imu.T
        self.imu_p_base = -self.imu_R_base @ np.asarray(base_p_imu, float)
        self.world_g = np.array([0.0, 0.0, -gravity_mps2])
        self.gyro_var = gyro_noise**2
        self.accel_var = accel_noise**2
        self.sigma_rot0 = initial_sigma_rot_rad
        self.sigma_vel0 = initial_sigma_vel_mps
        self.output_every = max(1, int(output_every))
        self.robot = robot
        self._q: np.ndarray | None = None  # latest joint configuration, until initialised
        self._initialised = False
        self._counters = {"imu_samples": 0, "rejected_nonfinite": 0, "rejected_stamp": 0, "imu_gaps": 0}
        self._since_output = 0

    # ------------------------------------------------------------------ interface

    def process(self, measurement: Measurement) -> StateEstimate | None:
        if isinstance(measurement, JointState):
            if self.robot is not None and not self._initialised and np.all(np.isfinite(measurement.positions)):
                self._q = self.robot.q_from_named(measurement.names, measurement.positions)
            return None
        if not isinstance(measurement, ImuSample):
            return None
        if not (np.all(np.isfinite(measurement.imu_omega)) and np.all(np.isfinite(measurement.imu_f))):
            self._counters["rejected_nonfinite"] += 1
            return None
        if not self._initialised:
            init = self.initializer.add(measurement)
            if init is None:
                return None
            self._start(init, measurement)
            return self._output(measurement.stamp_s)
        dt = measurement.stamp_s - self._stamp
        if dt <= 0.0:
            self._counters["rejected_stamp"] += 1
            return None
        if dt > 0.1:
            self._counters["imu_gaps"] += 1
        self._integrate(measurement, dt)
        self._counters["imu_samples"] += 1
        self._since_output += 1
        if self._since_output >= self.output_every:
            return self._output(measurement.stamp_s)
        return None

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = dict(self._counters)
        out["initialised"] = self._initialised
        if self._initialised:
            out["init_stamp_s"] = self._init_stamp
            out["init_static"] = self._init_static
            out["gyro_bias_radps"] = self.gyro_bias.tolist()
        return out

    # ------------------------------------------------------------------ steps

    def _start(self, init: InitialState, sample: ImuSample) -> None:
        base_p_feet = None
        if self.robot is not None and self._q is not None:
            base_p_feet = self.robot.base_p_feet(self._q)
        world_p_base = initial_base_position(init.world_R_base, base_p_feet)
        self.R = init.world_R_base @ self.base_R_imu
        self.p = world_p_base - self.R @ self.imu_p_base
        self.v = init.world_v_base.copy()
        self.gyro_bias = init.imu_gyro_bias.copy()
        self.accel_bias = init.imu_accel_bias.copy()
        self.P = np.diag(np.r_[np.zeros(3), np.full(3, self.sigma_vel0**2), np.zeros(3)])
        # tilt uncertainty is about the world x and y axes (yaw is 0 by definition); δθ is in the IMU frame
        self.P[6:9, 6:9] = self.R.T @ np.diag([self.sigma_rot0**2, self.sigma_rot0**2, 0.0]) @ self.R
        self._stamp = sample.stamp_s
        self._omega = np.asarray(sample.imu_omega, float) - self.gyro_bias
        self._f = np.asarray(sample.imu_f, float) - self.accel_bias
        self._initialised = True
        self._init_stamp = init.stamp_s
        self._init_static = init.static
        self._since_output = 0

    def _integrate(self, sample: ImuSample, dt: float) -> None:
        omega = np.asarray(sample.imu_omega, float) - self.gyro_bias
        f = np.asarray(sample.imu_f, float) - self.accel_bias
        # 1. attitude
        omega_mid = 0.5 * (self._omega + omega)
        dR = so3_exp(omega_mid * dt)
        R_prev, R = self.R, self.R @ dR
        # 2.-4. velocity and position
        a_prev = R_prev @ self._f + self.world_g
        a = R @ f + self.world_g
        self.p = self.p + self.v * dt + (2.0 * a_prev + a) * (dt * dt / 6.0)
        self.v = self.v + 0.5 * (a_prev + a) * dt
        # 5. covariance of (δp, δv, δθ)
        F = np.eye(9)
        F[0:3, 3:6] = np.eye(3) * dt
        F[3:6, 6:9] = -R_prev @ skew(0.5 * (self._f + f)) * dt
        F[6:9, 6:9] = dR.T
        self.P = F @ self.P @ F.T
        self.P[3:6, 3:6] += np.eye(3) * (self.accel_var * dt)
        self.P[6:9, 6:9] += np.eye(3) * (self.gyro_var * dt)
        self.R, self._omega, self._f, self._stamp = R, omega, f, sample.stamp_s

    def _output(self, stamp_s: float) -> StateEstimate:
        self._since_output = 0
        R_base = self.R @ self.imu_R_base
        p_base = self.p + self.R @ self.imu_p_base
        v_base = self.v + self.R @ np.cross(self._omega, self.imu_p_base)
        # (δp_imu, δθ_imu) -> (δp_base world, δθ_base right-perturbation)
        J = np.zeros((6, 9))
        J[0:3, 0:3] = np.eye(3)
        J[0:3, 6:9] = -self.R @ skew(self.imu_p_base)
        J[3:6, 6:9] = self.base_R_imu
        return StateEstimate(
            stamp_s=stamp_s,
            world_p_base=p_base,
            world_q_base_xyzw=quat_xyzw_from_matrix(R_base),
            world_v_base=v_base,
            pose_covariance=J @ self.P @ J.T,
            velocity_covariance=self.P[3:6, 3:6].copy(),
        )


@register("dead_reckoning", order=30)
def make_dead_reckoning(config: FgquadConfig, robot: RobotModel, context: BuildContext | None = None) -> DeadReckoning:
    """Factory: unpack the config into :class:`DeadReckoning` arguments."""
    dr = config.estimators.dead_reckoning
    noise = config.imu_noise
    return DeadReckoning(
        initializer=make_static_initializer(config.init, noise, robot.base_R_imu),
        base_R_imu=robot.base_R_imu,
        base_p_imu=robot.base_p_imu,
        gravity_mps2=noise.gravity_mps2,
        gyro_noise=noise.gyro_noise,
        accel_noise=noise.accel_noise,
        initial_sigma_rot_rad=dr.initial_sigma_rot_rad,
        initial_sigma_vel_mps=dr.initial_sigma_vel_mps,
        output_every=dr.output_every,
        robot=robot if config.init.height_from_kinematics else None,
    )
