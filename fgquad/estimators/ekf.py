"""``ekf``: the paper's loosely coupled leg odometry (Kin + EKF) as a 15-state ESKF.

The filter core (``eskf_core.ErrorStateKalmanFilter``) states the error-state order and
the equations. This module wires the proprioceptive front end into it, per measurement:

    IMU sample     1. (before the start) static initialisation: gravity-aligned attitude,
                      gyro bias from the standing window, height from leg kinematics
                   2. prediction over the last IMU interval (mean-value integration)
                   3. output at IMU rate: the base pose, velocity and covariance
    foot sensor    4. contact state machine (sensor + planned gait when there is one)
    gait plan      4. contact state machine
    joint state    5. leg velocity of every stance foot (Jacobian or the paper's eq. 3)
                   6. slip: a stance foot whose world velocity (from kinematics and the
                      current estimate) exceeds a speed and fails a χ² test is left out
                   7. update with the fused velocity of the remaining feet, χ²-gated
                   8. standstill (all feet planted, joints still): zero-rate update of
                      the gyro bias

The ESKF runs on the IMU frame; the leg velocity, measured for the base, is moved to the
IMU point: imu_v_imu = imu_R_base (base_v_base + base_ω × base_p_imu).
"""

from __future__ import annotations

import logging
from collections import Counter, deque
from typing import TYPE_CHECKING, Any

import numpy as np

from fgquad.errors import RobotError
from fgquad.estimators.base import StateEstimate, register
from fgquad.estimators.eskf_core import BG_, ErrorStateKalmanFilter, ImuNoise
from fgquad.frontend.static_init import InitialState, StaticInitializer, initial_base_position, make_static_initializer
from fgquad.geometry import quat_xyzw_from_matrix, skew
from fgquad.measurements import FootForce, GaitPlan, ImuSample, JointState, Measurement

if TYPE_CHECKING:
    from fgquad.config import FgquadConfig
    from fgquad.frontend.contact import ContactDetector
    from fgquad.frontend.leg_odometry import LegOdometry, LegVelocity
    from fgquad.robot import RobotModel

log = logging.getLogger(__name__)


class LegOdometryEkf:
    """The paper's Kin + EKF leg odometry.

    Args:
        robot: kinematics and the IMU mount (base_T_imu).
        initializer: static start.
        contact: the contact state machine.
        leg_odometry: per-foot base velocity from the joints.
        noise: IMU noise densities the filter assumes.
        gravity_mps2: magnitude of gravity.
        initial_sigmas: (roll/pitch [rad], yaw [rad], position [m], velocity [m/s],
            accel bias [m/s²], gyro bias [rad/s]) at the start.
        gate_probability: χ² gate of the leg-velocity update (None: no gate).
        slip_speed_mps: world speed of a stance foot above which it may be slipping.
        slip_handling: leave slipping feet out (else they are fused like the others).
        leg_noise_scale: factor on the leg-velocity covariance (model error, compliance).
        standstill_update: zero-rate update of the gyro bias at standstill.
        standstill_speed_mps: fused leg speed below which the robot may be still.
        delay_compensation: compare a delayed leg velocity (``LegVelocity.delay_s``) with
            the filter's velocity of that time, kept for ``history_s``.
    """

    name = "ekf"

    def __init__(
        self,
        robot: RobotModel,
        initializer: StaticInitializer,
        contact: ContactDetector,
        leg_odometry: LegOdometry,
        noise: ImuNoise,
        gravity_mps2: float = 9.81,
        initial_sigmas: tuple[float, float, float, float, float, float] = (0.01, 1e-3, 0.01, 0.05, 0.05, 2e-3),
        gate_probability: float | None = 0.999,
        slip_speed_mps: float = 0.25,
        slip_handling: bool = True,
        leg_noise_scale: float = 1.0,
        standstill_update: bool = True,
        standstill_speed_mps: float = 0.02,
        delay_compensation: bool = True,
        history_s: float = 0.1,
    ) -> None:
        self.robot = robot
        self.initializer = initializer
        self.contact = contact
        self.leg = leg_odometry
        self.noise = noise
        self.gravity = np.array([0.0, 0.0, -gravity_mps2])
        self.initial_sigmas = initial_sigmas
        self.gate_probability = gate_probability
        self.slip_speed = slip_speed_mps
        self.slip_handling = slip_handling
        self.leg_noise_scale = leg_noise_scale
        self.standstill_update = standstill_update
        self.standstill_speed = standstill_speed_mps
        self.delay_compensation = delay_compensation
        self._history: deque[tuple[float, np.ndarray]] = deque(maxlen=max(2, int(history_s * 1000)))
        self.base_R_imu = np.asarray(robot.base_R_imu, float)
        self.imu_R_base = self.base_R_imu.T
        self.base_p_imu = np.asarray(robot.base_p_imu, float)
        self.filter: ErrorStateKalmanFilter | None = None
        self._imu: ImuSample | None = None  # the latest IMU sample (end of the last interval)
        self._dt = 1.0 / 400.0  # the latest IMU interval [s]
        self._q: np.ndarray | None = None
        self._gyro_sum = np.zeros(3)
        self._gyro_n = 0
        self._counters: Counter[str] = Counter()
        self._info: dict[str, Any] = {}

    # ------------------------------------------------------------------ the stream

    def process(self, m: Measurement) -> StateEstimate | None:
        if isinstance(m, ImuSample):
            return self._on_imu(m)
        if isinstance(m, JointState):
            self._on_joints(m)
        elif isinstance(m, FootForce):
            if np.isfinite(m.value):
                self.contact.on_force(m)
            else:
                self._counters["rejected_nonfinite_force"] += 1
        elif isinstance(m, GaitPlan):
            self.contact.on_plan(m)
        return None

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = dict(self._counters)
        out.update(self._info)
        out["contact"] = self.contact.summary()
        out["leg_odometry"] = self.leg.summary()
        if self.filter is not None:
            out["accel_bias_mps2"] = self.filter.b_a.tolist()
            out["gyro_bias_radps"] = self.filter.b_g.tolist()
        return out

    # ------------------------------------------------------------------ IMU: 1.-3.

    def _on_imu(self, sample: ImuSample) -> StateEstimate | None:
        if not (np.all(np.isfinite(sample.imu_omega)) and np.all(np.isfinite(sample.imu_f))):
            self._counters["rejected_nonfinite_imu"] += 1
            return None
        if self.filter is None:
            init = self.initializer.add(sample)
            if init is None:
                return None
            self._start(init, sample)
            return self._output(sample.stamp_s)
        prev = self._imu
        dt = sample.stamp_s - prev.stamp_s
        if dt <= 0.0:
            self._counters["rejected_stamp"] += 1
            return None
        if dt > 0.1:
            self._counters["imu_gaps"] += 1
        self.filter.predict(prev.imu_omega, prev.imu_f, sample.imu_omega, sample.imu_f, dt)
        self._imu, self._dt = sample, dt
        if self.delay_compensation:
            self._history.append((sample.stamp_s, self.filter.R.T @ self.filter.v))
        self._gyro_sum += sample.imu_omega
        self._gyro_n += 1
        self._counters["imu_samples"] += 1
        if not self.filter.is_finite():
            self._counters["diverged_restarts"] += 1
            self._restart_from_last_output()
        return self._output(sample.stamp_s)

    def _start(self, init: InitialState, sample: ImuSample) -> None:
        base_p_feet = None if self._q is None else self.robot.base_p_feet(self._q)
        world_R_base = init.world_R_base
        world_p_base = initial_base_position(world_R_base, base_p_feet)
        world_R_imu = world_R_base @ self.base_R_imu
        world_p_imu = world_p_base + world_R_base @ self.base_p_imu
        s_tilt, s_yaw, s_p, s_v, s_ba, s_bg = self.initial_sigmas
        P0 = np.diag(np.r_[[s_p**2] * 3, [s_v**2] * 3, [s_tilt**2, s_tilt**2, s_yaw**2], [s_ba**2] * 3, [s_bg**2] * 3])
        # tilt/yaw sigmas are about world axes; δθ is in the IMU frame
        P0[6:9, 6:9] = world_R_imu.T @ P0[6:9, 6:9] @ world_R_imu
        self.filter = ErrorStateKalmanFilter(
            world_p_imu, np.zeros(3), world_R_imu, init.imu_accel_bias, init.imu_gyro_bias, P0, self.noise,
            gravity=self.gravity, gate_probability=self.gate_probability,
        )
        self._imu = sample
        self._info = {"init_stamp_s": init.stamp_s, "init_static": init.static, "init_gyro_bias_radps": init.imu_gyro_bias.tolist()}
        self._last_output: StateEstimate | None = None

    def _restart_from_last_output(self) -> None:
        """Keep running after a numerical failure: restart at the last good output, loosely."""
        last = self._last_output
        if last is None:
            return
        s_tilt, s_yaw, s_p, s_v, s_ba, s_bg = self.initial_sigmas
        from fgquad.geometry import matrix_from_quat_xyzw

        world_R_base = matrix_from_quat_xyzw(last.world_q_base_xyzw)
        self.filter = ErrorStateKalmanFilter(
            last.world_p_base + world_R_base @ self.base_p_imu, last.world_v_base, world_R_base @ self.base_R_imu,
            np.zeros(3), np.asarray(self._info.get("init_gyro_bias_radps", np.zeros(3))),
            np.diag(np.r_[[0.1**2] * 3, [0.2**2] * 3, [s_tilt**2] * 2, [s_yaw**2], [s_ba**2] * 3, [s_bg**2] * 3]),
            self.noise, gravity=self.gravity, gate_probability=self.gate_probability,
        )

    def _output(self, stamp_s: float) -> StateEstimate:
        f = self.filter
        omega_base = self.base_R_imu @ (self._imu.imu_omega - f.b_g)
        world_R_base = f.R @ self.imu_R_base
        world_p_base = f.p - world_R_base @ self.base_p_imu
        world_v_base = f.v - world_R_base @ _cross(omega_base, self.base_p_imu)
        # (δp_imu, δθ_imu) -> (δp_base, δθ_base): δθ_b = B δθ_i, δp_b = δp_i + R_wb [r]x δθ_b
        J = np.zeros((6, 6))
        J[0:3, 0:3] = np.eye(3)
        J[3:6, 3:6] = self.base_R_imu
        J[0:3, 3:6] = world_R_base @ skew(self.base_p_imu) @ self.base_R_imu
        idx = np.r_[0:3, 6:9]
        pose_cov = J @ f.P[np.ix_(idx, idx)] @ J.T
        out = StateEstimate(
            stamp_s=stamp_s,
            world_p_base=world_p_base,
            world_q_base_xyzw=quat_xyzw_from_matrix(world_R_base),
            world_v_base=world_v_base,
            pose_covariance=pose_cov,
            velocity_covariance=f.P[3:6, 3:6].copy(),
        )
        self._last_output = out
        return out

    # ------------------------------------------------------------------ joints: 5.-8.

    def _on_joints(self, js: JointState) -> None:
        if not np.all(np.isfinite(js.positions)):
            self._counters["rejected_nonfinite_joints"] += 1
            return
        self._q = self.robot.q_from_named(js.names, js.positions)  # RobotError on unknown joints
        if self.filter is None or self._imu is None:
            return
        f = self.filter
        omega_base = self.base_R_imu @ (self._imu.imu_omega - f.b_g)
        world_R_base = f.R @ self.imu_R_base
        contacts = self.contact.contacts(js.stamp_s)
        stance = {foot: c.in_contact for foot, c in contacts.items()}
        leg = self.leg.update(js, omega_base, stance, world_R_base)
        self.contact.on_joints(js.stamp_s, self.leg.base_p_feet, omega_base)
        if leg is None:
            self._counters["leg_updates_skipped"] += 1
            return
        self._leg_update(leg, omega_base)
        if self.standstill_update and len(leg.feet) == len(self.robot.foot_names):
            self._standstill(leg)
        self._gyro_sum[:] = 0.0
        self._gyro_n = 0

    def _leg_update(self, leg: LegVelocity, omega_base: np.ndarray) -> None:
        f = self.filter
        h, H = f.body_velocity_model()
        if self.delay_compensation and leg.delay_s > 0.0:
            h = self._past_body_velocity(leg.stamp_s - leg.delay_s, h)
        # base velocity (base frame) -> IMU velocity in the IMU frame: imu_R_base (v + ω × base_p_imu)
        lever = _cross(omega_base, self.base_p_imu)
        feet = leg.feet
        z = (np.array([leg.per_foot_v[ft] for ft in feet]) + lever) @ self.base_R_imu  # rows: imu_R_base @ v
        R_n = self.leg_noise_scale * np.einsum("ij,njk,kl->nil", self.imu_R_base, np.array([leg.per_foot_cov[ft] for ft in feet]), self.base_R_imu)
        # 6. slip test per stance foot: world speed of the foot and its χ² consistency
        r = z - h
        HPHt = H @ f.P @ H.T
        nis = np.einsum("ni,ni->n", r, np.linalg.solve(HPHt + R_n, r[:, :, None])[:, :, 0])
        speed = np.linalg.norm(r, axis=1)  # |R r| = |r|
        slipping = (speed > self.slip_speed) & (nis > f.gate(3))
        n_slip = int(np.count_nonzero(slipping))
        self._counters["slip_detected"] += n_slip
        keep = ~slipping if self.slip_handling else np.ones(len(feet), bool)
        if not keep.any():
            self._counters["leg_updates_all_slipping"] += 1
            return
        # 7. information-weighted fusion of the remaining feet, then one gated update
        info = np.linalg.inv(R_n[keep])
        R_fused = np.linalg.inv(info.sum(axis=0))
        z_fused = R_fused @ np.einsum("nij,nj->i", info, z[keep])
        result = f.update(z_fused - h, H, R_fused, gated=self.gate_probability is not None)
        self._counters["leg_updates" if result.accepted else "leg_updates_rejected"] += 1

    def _past_body_velocity(self, stamp_s: float, current: np.ndarray) -> np.ndarray:
        """h(x) at an earlier time: the nominal IMU velocity in the IMU frame, from the history.

        The leg velocity is that of ``stamp_s`` (the differentiator and the lift-off guard
        delay it); it is compared with the nominal state of that time, and the correction
        is applied to the current error state (H ≈ that of now over a few tens of ms).
        """
        hist = self._history
        if not hist or stamp_s >= hist[-1][0]:
            return current
        stamps = [e[0] for e in hist]
        k = int(np.searchsorted(stamps, stamp_s))
        if k == 0:
            return hist[0][1]
        (t0, h0), (t1, h1) = hist[k - 1], hist[k]
        w = (stamp_s - t0) / (t1 - t0)
        return (1.0 - w) * h0 + w * h1

    def _standstill(self, leg: LegVelocity) -> None:
        """8. All feet planted and the base not moving: the mean gyro reading is its bias."""
        if self._gyro_n == 0 or np.linalg.norm(leg.base_v) > self.standstill_speed or not self.leg.joints_still():
            return
        f = self.filter
        z = self._gyro_sum / self._gyro_n
        h, H = f.gyro_bias_model()
        # white gyro noise of density σ has variance σ²/Δt per sample; the mean of n has 1/n of it
        R_n = np.eye(3) * (self.noise.gyro**2 / (self._dt * self._gyro_n) + 1e-4**2)
        if f.update(z - h, H, R_n).accepted:
            self._counters["standstill_updates"] += 1


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """np.cross for two 3-vectors, without its generic-axis overhead."""
    return np.array((a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]))


@register("ekf")
def make_ekf(config: FgquadConfig, robot: RobotModel) -> LegOdometryEkf:
    """Factory: unpack the config into :class:`LegOdometryEkf` arguments."""
    from fgquad.frontend.contact import make_contact_detector
    from fgquad.frontend.leg_odometry import make_leg_odometry

    c = config.estimators.ekf
    n = config.imu_noise
    noise = ImuNoise(
        gyro=c.gyro_noise if c.gyro_noise is not None else n.gyro_noise,
        accel=c.accel_noise if c.accel_noise is not None else n.accel_noise,
        gyro_bias_rw=n.gyro_bias_rw,
        accel_bias_rw=n.accel_bias_rw,
    )
    return LegOdometryEkf(
        robot=robot,
        initializer=make_static_initializer(config.init, n, robot.base_R_imu),
        contact=make_contact_detector(config, list(robot.foot_names)),
        leg_odometry=make_leg_odometry(config, robot),
        noise=noise,
        gravity_mps2=n.gravity_mps2,
        initial_sigmas=(c.initial_sigma_tilt_rad, c.initial_sigma_yaw_rad, c.initial_sigma_pos_m, c.initial_sigma_vel_mps,
                        c.initial_sigma_accel_bias_mps2, c.initial_sigma_gyro_bias_radps),
        gate_probability=c.gate_probability,
        slip_speed_mps=c.slip_speed_mps,
        slip_handling=c.slip_handling,
        leg_noise_scale=c.leg_noise_scale,
        standstill_update=c.standstill_update,
        standstill_speed_mps=c.standstill_speed_mps,
        delay_compensation=c.delay_compensation,
    )
