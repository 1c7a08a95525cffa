"""The proprioceptive front end: raw measurements in, typed samples out.

One object per run, shared by every estimator that consumes it (DESIGN, "Data flow").
Per raw measurement, in stamp order, it returns at most one
:data:`fgquad.frontend.samples.FrontendSample`:

    IMU sample    1. reject non-finite values; before the start, feed the static initialiser
                     and emit :class:`StaticInit` once it is done (nothing before)
                  2. after the start, reject stamps that do not increase; a gap longer than
                     ``max_imu_gap_samples`` typical intervals that the legs did not bridge
                     (no joint samples either) is emitted as :class:`ImuGap` (the estimators
                     must not integrate across it); else the sample passes through
    foot sensor   3. the contact state machine (nothing emitted)
    gait plan     3. the contact state machine (nothing emitted)
    joint state   4. before the start: the feet for the initialiser
                  5. after: contact states at the stamp, leg velocity of the stance feet
                     (Jacobian or eq. 3) and the kinematic sample, the kinematic contact
                     check, standstill: emitted as :class:`LegSample`
                  6. IMU stalled (the newest IMU sample is older than the gap limit): the
                     legs bridge it. The base yaw since the previous joint sample from the
                     stance feet (each rigid pair against its own reference, held between
                     stances: :mod:`fgquad.frontend.bridge`) replaces the gyro, and a virtual IMU sample at the
                     joint stamp (that rate, the specific force of an unaccelerated base)
                     rides on the leg sample (``LegSample.bridge``) for the estimators to
                     integrate; they inflate their covariance for it

The kinematics need the current attitude and gyro bias (world up for rolling feet, the
bias-corrected rate for ω × c): a :class:`StateFeedback` attached by the filter that
runs beside the front end (the ``ekf``) provides them. The front end knows nothing else
about its consumers.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from fgquad.frontend.bridge import LegYawBias, StanceYaw, warm_up_yaw_kernels
from fgquad.frontend.samples import FrontendSample, ImuGap, LegSample, StaticInit
from fgquad.measurements import (
    FootForce,
    GaitPlan,
    ImuSample,
    JointState,
    Measurement,
    all_finite,
)

if TYPE_CHECKING:
    from fgquad.config import FgquadConfig
    from fgquad.frontend.contact import ContactDetector
    from fgquad.frontend.leg_velocity import LegOdometry
    from fgquad.frontend.static_init import StaticInitializer
    from fgquad.robot import RobotModel

log = logging.getLogger(__name__)


class StateFeedback(Protocol):
    """What the front end needs of the state estimate: the IMU attitude and gyro bias now."""

    def imu_attitude_and_gyro_bias(self) -> tuple[np.ndarray, np.ndarray]:
        """(world_R_imu, imu gyro bias [rad/s]) of the latest state."""
        ...

    def imu_accel_bias(self) -> np.ndarray:
        """The accelerometer bias [m/s²], IMU frame, of the latest state."""
        ...


class FrontEnd:
    """Contact detection, leg kinematics and velocity, static initialisation.

    Args:
        robot: kinematics, feet and the IMU mount.
        initializer: the static start.
        contact: the contact state machine.
        leg_odometry: per-foot base velocity from the joints.
        standstill_speed_mps: fused leg speed at or below which the robot may be still.
        max_imu_gap_samples: an IMU interval longer than this many typical intervals is a
            gap (a fault), not an interval; the typical interval is learnt from the stream.
        leg_yaw_bias: learns, while the IMU works, the stance feet's yaw-rate offset against the
            gyro, which the bridge takes out of the legs' rate (None: the legs' rate as it is).
    """

    def __init__(
        self,
        robot: RobotModel,
        initializer: StaticInitializer,
        contact: ContactDetector,
        leg_odometry: LegOdometry,
        standstill_speed_mps: float = 0.02,
        max_imu_gap_samples: float = 10.0,
        gravity_mps2: float = 9.81,
        leg_yaw_bias: LegYawBias | None = None,
    ) -> None:
        self.robot = robot
        self.initializer = initializer
        self.contact = contact
        self.leg = leg_odometry
        self.standstill_speed = standstill_speed_mps
        self.max_imu_gap_samples = max_imu_gap_samples
        self._imu_dt: float | None = None  # the typical IMU interval [s] (a running mean of the ordinary ones)
        self.gravity = gravity_mps2
        self._bridging = False  # the IMU has stalled and the legs bridge it
        self._bridge_rate: np.ndarray | None = None  # the latest base rate the legs gave while bridging [rad/s]
        self._yaw: StanceYaw | None = None  # the stance feet's yaw while bridging
        self.leg_yaw_bias = leg_yaw_bias  # what the stance feet's yaw reads over the gyro's, learnt while the IMU works
        self._prev_feet: tuple[np.ndarray, tuple[bool, ...], float] | None = None  # (foot anchors, stance, stamp) of the previous joint sample
        self.base_R_imu = np.asarray(robot.base_R_imu, float)
        self._B_is_identity = bool(np.array_equal(self.base_R_imu, np.eye(3)))
        self.imu_R_base = self.base_R_imu.T
        self.n_feet = len(robot.foot_names)
        if not tuple(contact.feet) == tuple(robot.foot_names) == tuple(leg_odometry.foot_names):
            raise ValueError("the contact detector's and the leg velocity's feet must be the robot's, in its order")
        warm_up_yaw_kernels(self.n_feet)  # the learnt yaw offset's tracker and the bridge's
        self.feedback: StateFeedback | None = None
        self.started = False
        self._imu: ImuSample | None = None  # the latest accepted IMU sample after the start
        self._q: np.ndarray | None = None
        self._counters: Counter[str] = Counter()

    def attach(self, feedback: StateFeedback) -> None:
        """The filter whose attitude and gyro bias the kinematics use."""
        self.feedback = feedback

    def process(self, m: Measurement) -> FrontendSample | None:
        if isinstance(m, FootForce):  # the most frequent: one per foot per cycle
            if math.isfinite(m.value):
                self.contact.on_force(m)
            else:
                self._counters["rejected_nonfinite_force"] += 1
        elif isinstance(m, ImuSample):
            return self._on_imu(m)
        elif isinstance(m, JointState):
            return self._on_joints(m)
        elif isinstance(m, GaitPlan):
            self.contact.on_plan(m)
        return None

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = dict(self._counters)
        out["contact"] = self.contact.summary()
        out["leg_odometry"] = self.leg.summary()
        if self.leg_yaw_bias is not None:
            b, sigma = self.leg_yaw_bias.offset()
            out["leg_yaw_offset_dps"] = math.degrees(b)
            out["leg_yaw_offset_sigma_dps"] = math.degrees(sigma)
            out["leg_yaw_offset_taken_dps"] = math.degrees(self.leg_yaw_bias.rate_radps)
        return out

    # ------------------------------------------------------------------ IMU: 1.-2.

    def _on_imu(self, sample: ImuSample) -> FrontendSample | None:
        if not (all_finite(sample.imu_omega) and all_finite(sample.imu_f)):
            self._counters["rejected_nonfinite_imu"] += 1
            return None
        if not self.started:
            init = self.initializer.add(sample)
            if init is None:
                return None
            self.started, self._imu = True, sample
            base_p_feet = None if self._q is None else self.robot.base_p_feet(self._q)
            return StaticInit(sample.stamp_s, init, sample, base_p_feet)
        dt = sample.stamp_s - self._imu.stamp_s
        if dt <= 0.0:
            self._counters["rejected_stamp"] += 1
            return None
        self._imu = sample
        bridged, self._bridging = self._bridging, False
        if bridged:  # the IMU is back after the legs bridged it
            self._yaw = None
            log.info("IMU back at t=%.3f s", sample.stamp_s)
        if dt > self._gap_limit_s():
            self._counters["imu_gaps"] += 1
            self._counters["imu_gap_s"] += dt
            if self._counters["imu_gaps"] == 1:
                log.warning("IMU gap of %.3f s at t=%.3f s (%.0f samples): not integrated across; further gaps are counted",
                            dt, sample.stamp_s, dt / self._imu_dt)
            return ImuGap(sample.stamp_s, dt, sample)
        if not bridged:  # the interval since the legs' last virtual sample is not an IMU interval
            self._imu_dt = dt if self._imu_dt is None else self._imu_dt + 0.01 * (dt - self._imu_dt)
        return sample

    # ------------------------------------------------------------------ joints: 4.-5.

    def _on_joints(self, js: JointState) -> LegSample | None:
        if not all_finite(js.positions):
            self._counters["rejected_nonfinite_joints"] += 1
            return None
        self._q = self.robot.q_from_named(js.names, js.positions)  # RobotError on unknown joints
        if not self.started:
            self.initializer.add_feet(js.stamp_s, self.robot.base_p_feet(self._q))
            return None
        contacts = self.contact.contacts(js.stamp_s)
        stance = self.contact.stance()  # in the robot's foot order
        stance_flags = tuple(stance.tolist())
        bridging = self._bridging or js.stamp_s - self._imu.stamp_s > self._gap_limit_s()  # 6.
        world_R_imu, gyro_bias = self.feedback.imu_attitude_and_gyro_bias()
        if bridging:  # the legs' latest rate (the last gyro reading at first); this sample's comes from its feet below
            omega_base = self._bridge_rate if self._bridging else self.base_R_imu @ (self._imu.imu_omega - gyro_bias)
            world_R_base = world_R_imu @ self.imu_R_base
        elif self._B_is_identity:  # the products with the identity, exactly
            omega_base, world_R_base = self._imu.imu_omega - gyro_bias, world_R_imu
        else:
            omega_base, world_R_base = self.base_R_imu @ (self._imu.imu_omega - gyro_bias), world_R_imu @ self.imu_R_base
        leg = self.leg.update(js, omega_base, stance, world_R_base, self._q)
        feet_now = (self.leg.base_p_feet, stance_flags, js.stamp_s)
        feet_before, self._prev_feet = self._prev_feet, feet_now
        if bridging:
            bridge = self._bridge(js.stamp_s, feet_before, feet_now, omega_base, world_R_imu, gyro_bias)
        else:
            bridge = None
            if self.leg_yaw_bias is not None:
                self.leg_yaw_bias.update(js.stamp_s, feet_now[0], feet_now[1], float(omega_base[2]))
        self.contact.on_joints(js.stamp_s, self.leg.base_p_feet, omega_base)
        standstill = False
        if leg is not None and len(leg.feet) == self.n_feet:
            vx, vy, vz = leg.base_v.tolist()
            standstill = math.sqrt(vx * vx + vy * vy + vz * vz) <= self.standstill_speed and self.leg.joints_still()
        return LegSample(js.stamp_s, contacts, leg, self.leg.last_sample, self.leg.base_p_feet, omega_base, standstill, bridge)

    def _gap_limit_s(self) -> float:
        return math.inf if self._imu_dt is None else self.max_imu_gap_samples * self._imu_dt

    def _bridge(self, stamp_s: float, before: tuple[np.ndarray, tuple[bool, ...], float] | None,
                now: tuple[np.ndarray, tuple[bool, ...], float], held_omega: np.ndarray, world_R_imu: np.ndarray,
                gyro_bias: np.ndarray) -> ImuSample:
        """6. A virtual IMU sample at ``stamp_s`` from the legs: the base yaw their world-fixed points
        (the rolling feet's anchors) show since the previous joint sample (:class:`StanceYaw`), zero
        acceleration."""
        if not self._bridging:
            self._bridging = True
            self._counters["imu_gaps"] += 1
            if self._counters["imu_gaps"] == 1:
                log.warning("IMU stalled at t=%.3f s (last sample %.3f s): bridged on the legs; further gaps are counted",
                            stamp_s, self._imu.stamp_s)
        self._counters["imu_bridged_samples"] += 1
        if self._yaw is None:  # the first bridged sample: the pairs in stance at the previous joint sample are the references
            self._yaw = StanceYaw(float(held_omega[2]))
            if before is not None:
                self._yaw.update(before[2], before[0], before[1])
        held = self._yaw.held_samples
        increment = self._yaw.update(stamp_s, now[0], now[1])
        self._counters["imu_bridge_rate_held"] += self._yaw.held_samples - held
        offset = 0.0  # the legs' learnt yaw-rate offset, taken out while the robot steps
        if self.leg_yaw_bias is not None and self.leg_yaw_bias.stepping(stamp_s, now[1]):
            offset = self.leg_yaw_bias.rate_radps
            if before is not None:
                increment -= offset * (stamp_s - before[2])
        dt = stamp_s - self._imu.stamp_s  # the interval the estimators integrate this sample over
        base_omega = np.array([0.0, 0.0, increment / dt if dt > 0.0 else self._yaw.rate - offset])
        self._bridge_rate = np.array([0.0, 0.0, self._yaw.rate - offset])  # the smooth rate, for the next sample's ω × r
        imu_omega = self.imu_R_base @ base_omega + gyro_bias
        imu_f = world_R_imu.T @ np.array([0.0, 0.0, self.gravity]) + self.feedback.imu_accel_bias()
        self._imu = ImuSample(stamp_s, imu_omega, imu_f)
        return self._imu


def make_frontend(config: FgquadConfig, robot: RobotModel) -> FrontEnd:
    """Factory: the initialiser, the contact machine and the leg velocity from the config."""
    from fgquad.frontend.contact import make_contact_detector
    from fgquad.frontend.leg_velocity import make_leg_odometry
    from fgquad.frontend.static_init import make_static_initializer

    return FrontEnd(
        robot,
        initializer=make_static_initializer(config.init, config.imu_noise, robot.base_R_imu),
        contact=make_contact_detector(config, list(robot.foot_names)),
        leg_odometry=make_leg_odometry(config, robot),
        standstill_speed_mps=config.estimators.ekf.standstill_speed_mps,
        max_imu_gap_samples=config.frontend.max_imu_gap_samples,
        gravity_mps2=config.imu_noise.gravity_mps2,
        leg_yaw_bias=LegYawBias(max_interval_s=config.leg_odometry.max_joint_gap_s)
        if config.frontend.learn_leg_yaw_bias else None,
    )
