"""``kin``: leg-kinematic base position (paper Algorithm 1, or 2) with IMU orientation.

No filter: the position is what the stance legs say, rotated into the world by an
orientation from the IMU alone. Per measurement:

    IMU sample     1. (before the start) static initialisation: gravity-aligned attitude,
                      gyro bias from the standing window, height from leg kinematics
                   2. attitude: R ← R · Exp((ω̄ − b_g + k_p e) Δt), ω̄ the mean of the two
                      samples, and the tilt correction (Mahony) e = a × (Rᵀ e_z) from the
                      measured up direction a = f̂ (specific force, minus the centripetal
                      term ω × v of the leg velocity) when | |f| − g | is small; with
                      k_i > 0 also b_g ← b_g − k_i e Δt. Yaw comes from the gyro alone
                      (e is perpendicular to up).
                   3. output at IMU rate: the latest position, the current orientation,
                      world_v_base = world_R_base · base_v (latest leg velocity)
    foot sensor,   4. contact source (threshold hysteresis, or the contact state machine)
    gait plan
    joint state    5. leg odometry (``LegOdometry``): base velocity and world-fixed foot points
                   6. position by Algorithm 1 and Algorithm 2 (both are kept; ``algorithm``
                      picks the output, the summary has the other's end point); a step no
                      foot supports coasts on the last velocity for ``max_coast_s``
                   7. nominal covariance: δp += noise of the step, and the heading error
                      carried along it (δp ← δp − R [Δp_b]× δθ); δθ grows with gyro noise

The IMU attitude is the IMU's; the base's is world_R_imu · imu_R_base.
"""

from __future__ import annotations

import logging
import math
from collections import Counter, deque
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from fgquad.errors import ConfigError
from fgquad.estimators.base import StateEstimate, register
from fgquad.estimators.leg_position import FootholdLegPosition, IncrementalLegPosition
from fgquad.frontend.contact_threshold import ThresholdContactDetector
from fgquad.frontend.leg_velocity import (
    LegOdometry,
    LegVelocity,
    cross,
    make_leg_odometry,
)
from fgquad.frontend.static_init import (
    InitialState,
    StaticInitializer,
    initial_base_position,
    make_static_initializer,
)
from fgquad.geometry import matmul33, quat_xyzw_from_matrix, skew, so3_exp_rows
from fgquad.measurements import (
    FootForce,
    GaitPlan,
    ImuSample,
    JointState,
    Measurement,
    all_finite,
)

if TYPE_CHECKING:
    from fgquad.config import FgquadConfig, FootConfig
    from fgquad.estimators.context import BuildContext
    from fgquad.frontend.contact import ContactDetector
    from fgquad.robot import RobotModel

log = logging.getLogger(__name__)

_E_Z = np.array([0.0, 0.0, 1.0])
_EYE6 = np.eye(6)


# ----------------------------------------------------------------------------- contact sources


class ContactSource(Protocol):
    """Where the stance flags come from: fed the measurements, asked per joint sample."""

    def process(self, measurement: Measurement) -> None: ...

    def stance(self, stamp_s: float, base_p_feet: np.ndarray | None) -> dict[str, bool]:
        """Foot name -> in stance at ``stamp_s``; ``base_p_feet`` (F, 3) for kinematic fallbacks."""
        ...

    def summary(self) -> dict[str, Any]: ...


class ThresholdContacts:
    """Contact from the per-foot force hysteresis (:class:`ThresholdContactDetector`)."""

    def __init__(self, detector: ThresholdContactDetector) -> None:
        self.detector = detector

    def process(self, measurement: Measurement) -> None:
        if isinstance(measurement, FootForce):
            self.detector.update(measurement.foot, measurement.value)

    def stance(self, stamp_s: float, base_p_feet: np.ndarray | None) -> dict[str, bool]:
        return self.detector.contacts()

    def summary(self) -> dict[str, Any]:
        return dict(self.detector.summary())


class StateMachineContacts:
    """Contact from the contact state machine (:class:`fgquad.frontend.contact.ContactDetector`)."""

    def __init__(self, detector: ContactDetector) -> None:
        self.detector = detector

    def process(self, measurement: Measurement) -> None:
        if isinstance(measurement, FootForce):
            if np.isfinite(measurement.value):
                self.detector.on_force(measurement)
        elif isinstance(measurement, GaitPlan):
            self.detector.on_plan(measurement)

    def stance(self, stamp_s: float, base_p_feet: np.ndarray | None) -> dict[str, bool]:
        if base_p_feet is not None and np.all(np.isfinite(base_p_feet)):
            self.detector.on_joints(stamp_s, base_p_feet)
        return {foot: bool(c.in_contact) for foot, c in self.detector.contacts(stamp_s).items()}

    def summary(self) -> dict[str, Any]:
        return dict(self.detector.summary())


# ----------------------------------------------------------------------------- the estimator


class KinematicOdometry:
    """Leg-kinematic position with IMU orientation (the paper's "Kin").

    Args:
        robot: kinematics and the IMU mount.
        initializer: static start (gravity alignment, gyro bias).
        contacts: stance flags per joint sample.
        leg_odometry: base velocity and world-fixed foot points per joint sample.
        gravity_mps2: magnitude of gravity [m/s^2].
        algorithm: 1 (per-sample displacement) or 2 (footholds) for the output position.
        tilt_gain: Mahony proportional gain k_p of the accelerometer tilt correction [1/s].
        tilt_accel_tol_mps2: correct only while | |f| − g | is below this [m/s^2].
        acceleration_compensation: what is removed from the specific force before the tilt
            correction: ``"leg"`` the world acceleration from the change of the leg velocity
            (world frame) over ``acceleration_window_s``, ``"centripetal"`` ω × v only, ``"none"``.
        acceleration_window_s: span of the leg-velocity difference [s].
        gyro_bias_gain: Mahony integral gain k_i [1/s^2]; 0 = the static-start bias only.
        max_coast_s: longest run of unsupported steps moved on the last velocity [s].
        gyro_noise: gyro white-noise density, for the nominal covariance [rad/s/sqrt(Hz)].
        initial_sigma_rot_rad: roll/pitch standard deviation at the start.
        output_every: emit an estimate every this many IMU samples.
    """

    name = "kin"

    def __init__(
        self,
        robot: RobotModel,
        initializer: StaticInitializer,
        contacts: ContactSource,
        leg_odometry: LegOdometry,
        gravity_mps2: float = 9.81,
        algorithm: int = 1,
        tilt_gain: float = 0.3,
        tilt_accel_tol_mps2: float = 1.0,
        acceleration_compensation: str = "leg",
        acceleration_window_s: float = 0.1,
        gyro_bias_gain: float = 0.0,
        max_coast_s: float = 0.2,
        gyro_noise: float = 1.0e-3,
        initial_sigma_rot_rad: float = 0.01,
        output_every: int = 1,
    ) -> None:
        if algorithm not in (1, 2):
            raise ValueError("kin: algorithm must be 1 or 2")
        self.robot = robot
        self.initializer = initializer
        self.contacts = contacts
        self.leg = leg_odometry
        self.gravity = float(gravity_mps2)
        self.algorithm = int(algorithm)
        self.k_p = float(tilt_gain)
        self.k_i = float(gyro_bias_gain)
        self.tilt_tol = float(tilt_accel_tol_mps2)
        if acceleration_compensation not in ("leg", "centripetal", "none"):
            raise ValueError("kin: acceleration_compensation must be 'leg', 'centripetal' or 'none'")
        self.accel_comp = acceleration_compensation
        self.accel_window_s = float(acceleration_window_s)
        self._world_v_hist: deque[tuple[float, np.ndarray]] = deque()
        self.max_coast_s = float(max_coast_s)
        self.gyro_var = float(gyro_noise) ** 2
        self.sigma_rot0 = float(initial_sigma_rot_rad)
        self.output_every = max(1, int(output_every))
        self.base_R_imu = np.asarray(robot.base_R_imu, float)
        self.imu_R_base = self.base_R_imu.T
        self._q: np.ndarray | None = None  # latest joints before the start (start height)
        self._imu: ImuSample | None = None
        self._initialised = False
        self._since_output = 0
        self._counters: Counter[str] = Counter()
        self._info: dict[str, Any] = {}
        self._leg_v: LegVelocity | None = None
        self._last_joint_s: float | None = None

    # ------------------------------------------------------------------ the stream

    def process(self, measurement: Measurement) -> StateEstimate | None:
        if isinstance(measurement, ImuSample):
            return self._on_imu(measurement)
        if isinstance(measurement, JointState):
            self._on_joints(measurement)
        elif isinstance(measurement, (FootForce, GaitPlan)):
            self.contacts.process(measurement)
        return None

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = dict(self._counters)
        out.update(self._info)
        out["initialised"] = self._initialised
        out["contact"] = self.contacts.summary()
        out["leg_odometry"] = self.leg.summary()
        if self._initialised:
            out["algorithm"] = self.algorithm
            out["alg1_end_world_p_base"] = self.alg1.world_p_base.tolist()
            out["alg2_end_world_p_base"] = self.alg2.world_p_base.tolist()
            out["alg1_alg2_end_difference_m"] = float(np.linalg.norm(self.alg1.world_p_base - self.alg2.world_p_base))
            for name, alg in (("alg1", self.alg1), ("alg2", self.alg2)):
                out[f"{name}_unsupported_steps"] = alg.coasting.unsupported
                out[f"{name}_coasted_steps"] = alg.coasting.coasted
            out["gyro_bias_radps"] = self.gyro_bias.tolist()
        return out

    # ------------------------------------------------------------------ IMU: 1.-3.

    def _on_imu(self, sample: ImuSample) -> StateEstimate | None:
        omega, f = np.asarray(sample.imu_omega, float), np.asarray(sample.imu_f, float)
        if not (all_finite(omega) and all_finite(f)):
            self._counters["rejected_nonfinite_imu"] += 1
            return None
        if not self._initialised:
            init = self.initializer.add(sample)
            if init is None:
                return None
            self._start(init, sample)
            return self._output(sample.stamp_s)
        dt = sample.stamp_s - self._imu.stamp_s
        if dt <= 0.0:
            self._counters["rejected_stamp_imu"] += 1
            return None
        if dt > 0.1:
            self._counters["imu_gaps"] += 1
        self._attitude(sample, dt)
        self._imu = sample
        self._counters["imu_samples"] += 1
        self._since_output += 1
        if self._since_output >= self.output_every:
            return self._output(sample.stamp_s)
        return None

    def _start(self, init: InitialState, sample: ImuSample) -> None:
        base_p_feet = None if self._q is None else self.robot.base_p_feet(self._q)
        world_p_base = initial_base_position(init.world_R_base, base_p_feet)
        self.R = init.world_R_base @ self.base_R_imu  # world_R_imu
        self.gyro_bias = init.imu_gyro_bias.copy()
        self.alg1 = IncrementalLegPosition(world_p_base, self.max_coast_s)
        self.alg2 = FootholdLegPosition(world_p_base, len(self.robot.foot_names), self.max_coast_s)
        self.P = np.zeros((6, 6))  # (δp world, δθ base right-perturbation)
        self.P[3:6, 3:6] = init.world_R_base.T @ np.diag([self.sigma_rot0**2, self.sigma_rot0**2, 0.0]) @ init.world_R_base
        self._imu = sample
        self._initialised = True
        self._since_output = 0
        self._info = {"init_stamp_s": init.stamp_s, "init_static": init.static}

    def _attitude(self, sample: ImuSample, dt: float) -> None:
        """2. Gyro integration with the Mahony tilt correction (on floats: numpy's call overhead dominates at 3x3)."""
        (w0x, w0y, w0z), (w1x, w1y, w1z) = np.asarray(self._imu.imu_omega, float).tolist(), np.asarray(sample.imu_omega, float).tolist()
        bx, by, bz = self.gyro_bias.tolist()
        wx, wy, wz = 0.5 * (w0x + w1x) - bx, 0.5 * (w0y + w1y) - by, 0.5 * (w0z + w1z) - bz
        fx, fy, fz = np.asarray(sample.imu_f, float).tolist()
        if self.accel_comp == "centripetal" and self._leg_v is not None:
            base_omega = self.base_R_imu @ np.array((wx, wy, wz))
            fx, fy, fz = (np.array((fx, fy, fz)) - self.imu_R_base @ cross(base_omega, self._leg_v.base_v)).tolist()
        elif self.accel_comp == "leg":
            fx, fy, fz = (np.array((fx, fy, fz)) - self.R.T @ self._world_acceleration(sample.stamp_s)).tolist()
        R = self.R.tolist()
        cx = cy = cz = 0.0
        norm = math.sqrt(fx * fx + fy * fy + fz * fz)
        if self.k_p > 0.0 and abs(norm - self.gravity) <= self.tilt_tol:
            ux, uy, uz = fx / norm, fy / norm, fz / norm
            r0, r1, r2 = R[2]
            ex, ey, ez = uy * r2 - uz * r1, uz * r0 - ux * r2, ux * r1 - uy * r0  # measured up × predicted up (IMU frame)
            k = self.k_p
            cx, cy, cz = k * ex, k * ey, k * ez
            if self.k_i > 0.0:
                k = self.k_i
                self.gyro_bias = np.array((bx - k * ex * dt, by - k * ey * dt, bz - k * ez * dt))
            self._counters["tilt_corrections"] += 1
        self.R = np.array(matmul33(R, so3_exp_rows((wx + cx) * dt, (wy + cy) * dt, (wz + cz) * dt)))
        q = self.gyro_var * dt
        P = self.P
        P[3, 3] += q
        P[4, 4] += q
        P[5, 5] += q

    def _world_acceleration(self, stamp_s: float) -> np.ndarray:
        """World acceleration of the base from the leg velocity over the last window (zero without one) [m/s^2]."""
        hist = self._world_v_hist
        while len(hist) > 2 and hist[1][0] <= hist[-1][0] - self.accel_window_s:
            hist.popleft()
        if len(hist) < 2 or stamp_s - hist[-1][0] > self.max_coast_s:
            return np.zeros(3)
        (t0, v0), (t1, v1) = hist[0], hist[-1]
        if t1 - t0 < 0.5 * self.accel_window_s:
            return np.zeros(3)
        return (v1 - v0) / (t1 - t0)

    def _output(self, stamp_s: float) -> StateEstimate:
        self._since_output = 0
        world_R_base = self.R @ self.imu_R_base
        alg = self.alg1 if self.algorithm == 1 else self.alg2
        world_v = np.zeros(3)
        v_cov = None
        world_p = alg.world_p_base.copy()
        leg = self._leg_v
        if leg is not None:
            # the position is that of the last step (G samples ago with the lift-off guard, longer if the
            # encoders stalled): carried forward on the last velocity, as the algorithms coast, for at most
            # max_coast_s; the velocity itself is reported while it is fresh
            world_v_last = world_R_base @ leg.base_v
            if self._last_joint_s is not None:
                world_p += world_v_last * min(max(0.0, stamp_s - self._last_joint_s), self.max_coast_s)
            if stamp_s - leg.stamp_s <= self.max_coast_s:
                world_v = world_v_last
                v_cov = world_R_base @ leg.covariance @ world_R_base.T
        return StateEstimate(
            stamp_s=stamp_s,
            world_p_base=world_p,
            world_q_base_xyzw=quat_xyzw_from_matrix(world_R_base),
            world_v_base=world_v,
            pose_covariance=self.P.copy(),
            velocity_covariance=v_cov,
        )

    # ------------------------------------------------------------------ joints: 4.-7.

    def _on_joints(self, js: JointState) -> None:
        if not all_finite(js.positions):
            self._counters["rejected_nonfinite_joints"] += 1
            return
        if not self._initialised:
            self._q = self.robot.q_from_named(js.names, js.positions)  # RobotError on unknown joints
            self.initializer.add_feet(js.stamp_s, self.robot.base_p_feet(self._q))
            return
        world_R_base = self.R @ self.imu_R_base
        omega = self.base_R_imu @ (np.asarray(self._imu.imu_omega, float) - self.gyro_bias)
        stance = self.contacts.stance(js.stamp_s, self.leg.base_p_feet)
        leg = self.leg.update(js, omega, stance, world_R_base)
        if leg is not None:
            self._leg_v = leg
            coast_v = world_R_base @ leg.base_v
            self._world_v_hist.append((leg.stamp_s - leg.delay_s, coast_v))
        else:
            coast_v = None if self._leg_v is None else world_R_base @ self._leg_v.base_v
        sample = self.leg.last_sample
        if sample is None:  # rejected (frozen, non-finite, stamp) or warming up: the output coasts, then holds
            self._counters["leg_samples_rejected"] += 1
            return
        R_at = sample.world_R_base if sample.world_R_base is not None else world_R_base
        before = self.alg1.world_p_base if self.algorithm == 1 else self.alg2.world_p_base
        supported = [self.alg1.update(R_at, sample, coast_v), self.alg2.update(R_at, sample, coast_v)]
        if not supported[self.algorithm - 1]:
            self._counters["unsupported_steps"] += 1
        after = self.alg1.world_p_base if self.algorithm == 1 else self.alg2.world_p_base
        dt = 0.0 if self._last_joint_s is None else sample.stamp_s - self._last_joint_s
        self._last_joint_s = sample.stamp_s
        self._propagate_covariance(R_at, after - before, dt)

    def _propagate_covariance(self, world_R_base: np.ndarray, world_dp: np.ndarray, dt: float) -> None:
        """7. δp_k = δp_{k−1} − R [Δp_b]× δθ + w, w ~ R Σ_v Rᵀ Δt² (nominal: steps taken as independent)."""
        F = _EYE6.copy()
        F[0:3, 3:6] = -world_R_base @ skew(world_R_base.T @ world_dp)
        self.P = F @ self.P @ F.T
        if self._leg_v is not None:
            self.P[0:3, 0:3] += world_R_base @ self._leg_v.covariance @ world_R_base.T * dt**2


def _threshold_detector(feet: list[FootConfig], overrides: dict[str, list[float]] | None) -> ThresholdContactDetector:
    """The robot's per-foot hysteresis, with kin's own [on, off] for the feet in ``overrides``.

    Raises:
        ConfigError: an override for an unknown foot, or not [on, off] with on >= off.
    """
    overrides = overrides or {}
    names = [f.name for f in feet]
    unknown = sorted(set(overrides) - set(names))
    if unknown:
        raise ConfigError(f"estimators.kin.stance_thresholds: unknown foot '{unknown[0]}' (feet: {', '.join(names)})")
    on, off = [], []
    for f in feet:
        pair = overrides.get(f.name, [f.force.threshold_on, f.force.threshold_off])
        if len(pair) != 2 or pair[1] > pair[0]:
            raise ConfigError(f"estimators.kin.stance_thresholds.{f.name}: give [on, off] with on >= off")
        on.append(float(pair[0]))
        off.append(float(pair[1]))
    return ThresholdContactDetector(names, on, off)


@register("kin", order=40)
def make_kin(config: FgquadConfig, robot: RobotModel, context: BuildContext | None = None) -> KinematicOdometry:
    """Factory: unpack the config into :class:`KinematicOdometry` arguments."""
    c = config.estimators.kin
    noise = config.imu_noise
    if c.contact == "fsm":
        from fgquad.frontend.contact import make_contact_detector as make_state_machine

        contacts: ContactSource = StateMachineContacts(make_state_machine(config, list(robot.foot_names)))
    elif c.contact == "threshold":
        contacts = ThresholdContacts(_threshold_detector(config.robot.feet, c.stance_thresholds))
    else:  # pragma: no cover - the config's Literal forbids it
        raise ConfigError(f"estimators.kin.contact: unknown source '{c.contact}'")
    return KinematicOdometry(
        robot=robot,
        initializer=make_static_initializer(config.init, noise, robot.base_R_imu),
        contacts=contacts,
        leg_odometry=make_leg_odometry(config, robot),
        gravity_mps2=noise.gravity_mps2,
        algorithm=c.algorithm,
        tilt_gain=c.tilt_gain,
        tilt_accel_tol_mps2=c.tilt_accel_tol_mps2,
        acceleration_compensation=c.acceleration_compensation,
        acceleration_window_s=c.acceleration_window_s,
        gyro_bias_gain=c.gyro_bias_gain,
        max_coast_s=c.max_coast_s,
        gyro_noise=noise.gyro_noise,
        initial_sigma_rot_rad=c.initial_sigma_rot_rad,
        output_every=c.output_every,
    )
