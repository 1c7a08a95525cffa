"""What the GTSAM 4.3 legged-estimator peers share: the adapter around ``gtsam.LeggedEstimator``.

``LeggedInvariantEKF`` (:mod:`.gtsam_inekf`) and ``LeggedFixedLagSmoother``
(:mod:`.gtsam_fls`) derive from the same GTSAM base and take the same inputs; what GTSAM
expects of them (established with ``help()`` and experiments on GTSAM 4.3.0, see
tests/test_estimators.py and tests/test_gtsam_fls.py):

* The navigation state is the **IMU** frame: ``estimate()`` is an ExtendedPose3d
  (world_R_imu, world_p_imu, world_v_imu, world_p_foot_1..k); ``predict`` takes the raw
  IMU-frame gyro and specific force: no rotation by ``body_P_imu``, no bias removed
  (GTSAM subtracts ``params.imuBias``, or its own bias estimate, itself).
* ``ContactMeasurement.bodyPoint`` is the foot in the **base** ("body") frame; GTSAM
  maps it into the IMU frame with ``body_P_imu`` (= base_T_imu), whose default is a
  made-up (0.3, 0, 0.15) m offset, so it is always set from the robot's IMU mount.
* The initial base covariance is 9 x 9 over (δθ, δp, δv), right-perturbation
  (NavState-local) coordinates, all three in the IMU frame.
* With ``useFullContactInitialization`` neither estimator propagates until the first
  full-contact update, and that update assumes terrain at z = 0: an initial height that
  disagrees with the footholds by more than a few centimetres (or a badly wrong initial
  velocity) makes GTSAM throw "indeterminate linear system". Hence the start height
  from leg kinematics, and a restart without that initialisation when it throws.

The adapter: contacts come from a per-foot force threshold with hysteresis; body points
from the leg kinematics of the latest joint state. They are processed after the IMU
prediction on every contact change and otherwise at ``contact_rate_hz``. A RuntimeError
from GTSAM is counted and the estimator restarted from the last good state. A subclass
says how to build its GTSAM estimator and how to read its covariance.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import gtsam
import numpy as np

from fgquad.estimators.base import StateEstimate
from fgquad.frontend.contact_threshold import (
    ThresholdContactDetector,
    make_contact_detector,
)
from fgquad.frontend.static_init import (
    InitialState,
    StaticInitializer,
    initial_base_position,
    make_static_initializer,
)
from fgquad.geometry import quat_xyzw_from_matrix, skew
from fgquad.measurements import FootForce, ImuSample, JointState, Measurement

if TYPE_CHECKING:
    from fgquad.config import FgquadConfig, GtsamLeggedConfig
    from fgquad.robot import RobotModel

log = logging.getLogger(__name__)


class GtsamLeggedPeer:
    """Run one of GTSAM's ``LeggedEstimator`` subclasses on the fgquad measurement stream.

    Subclasses set :attr:`name` and implement :meth:`_new_estimator` and
    :meth:`_nav_covariance`.

    Args:
        robot: leg kinematics (feet mapped by name) and the IMU mount.
        initializer: static start (gravity alignment, gyro bias).
        detector: contact per foot from the foot sensors; its feet are matched to the
            robot's by name.
        gravity_mps2: magnitude of gravity [m/s^2].
        gyro_noise, accel_noise: white-noise densities [rad/s/sqrt(Hz)], [m/s^2/sqrt(Hz)].
        integration_sigma: GTSAM preintegration integration noise.
        contact_rate_hz: rate of contact updates between contact changes.
        contact_sigma_m: per-axis standard deviation of a body-frame foot position [m].
        foothold_init_sigma_m: standard deviation of a new foothold [m].
        initial_sigma_rot_rad, initial_sigma_yaw_rad: roll/pitch and yaw standard deviation at the start.
        initial_sigma_pos_m, initial_sigma_vel_mps: position and velocity standard deviation at the start.
        use_full_contact_initialization: GTSAM's full-contact (terrain z = 0) initialisation.
        robust_contact_huber_k: Huber threshold on contact residuals, None for Gaussian.
        imu_midpoint: predict with the mean of consecutive IMU samples (else hold the previous one).
    """

    name = ""

    def __init__(
        self,
        robot: RobotModel,
        initializer: StaticInitializer,
        detector: ThresholdContactDetector,
        gravity_mps2: float = 9.81,
        gyro_noise: float = 1.0e-3,
        accel_noise: float = 1.0e-2,
        integration_sigma: float = 1.0e-3,
        contact_rate_hz: float = 10.0,
        contact_sigma_m: tuple[float, float, float] | list[float] = (0.03, 0.03, 0.02),
        foothold_init_sigma_m: float = 0.5,
        initial_sigma_rot_rad: float = 0.01,
        initial_sigma_yaw_rad: float = 1.0e-3,
        initial_sigma_pos_m: float = 0.01,
        initial_sigma_vel_mps: float = 0.05,
        use_full_contact_initialization: bool = True,
        robust_contact_huber_k: float | None = None,
        imu_midpoint: bool = True,
    ) -> None:
        self.robot = robot
        self.initializer = initializer
        self.detector = detector
        self.foot_names = list(robot.foot_names)
        missing = [f for f in self.foot_names if detector.index(f) is None]
        if missing:
            raise ValueError(f"contact detector lacks feet {missing}")
        self._detector_index = np.array([detector.index(f) for f in self.foot_names])
        self.base_R_imu = np.asarray(robot.base_R_imu, float)
        self.imu_R_base = self.base_R_imu.T
        self.imu_p_base = -self.imu_R_base @ np.asarray(robot.base_p_imu, float)
        self.contact_period_s = 1.0 / contact_rate_hz if contact_rate_hz > 0 else np.inf
        self.imu_midpoint = imu_midpoint
        self.sigmas0 = (initial_sigma_rot_rad, initial_sigma_yaw_rad, initial_sigma_pos_m, initial_sigma_vel_mps)
        self.foothold_init_sigma = foothold_init_sigma_m
        self.use_full_contact_initialization = use_full_contact_initialization
        self._param_args = dict(
            gravity=gravity_mps2,
            gyro_noise=gyro_noise,
            accel_noise=accel_noise,
            integration_sigma=integration_sigma,
            contact_sigma=np.asarray(contact_sigma_m, float),
            huber_k=robust_contact_huber_k,
        )
        self.gtsam_estimator: gtsam.LeggedEstimator | None = None
        self._last_good: gtsam.ExtendedPose3d | None = None  # estimate at the last output
        self._init_info: dict[str, Any] = {}
        self.gyro_bias = np.zeros(3)
        self._q: np.ndarray | None = None  # joint configuration of the latest joint state
        self._stamp = 0.0
        self._omega = np.zeros(3)
        self._f = np.zeros(3)
        self._last_contact_s = -np.inf
        self._contact_changed = False
        self._active = np.zeros(len(self.foot_names), bool)  # feet in the last processContacts call
        self._touched = np.zeros(len(self.foot_names), bool)  # touchdown since that call
        self._counters = {
            "imu_samples": 0,
            "contact_updates": 0,
            "gtsam_errors": 0,
            "restarts": 0,
            "rejected_nonfinite": 0,
            "rejected_stamp": 0,
            "contact_without_joints": 0,
        }

    # ------------------------------------------------------------------ what a subclass adds

    def _new_estimator(
        self, nav: gtsam.NavState, footholds: np.ndarray, base_cov: np.ndarray, params: gtsam.LeggedEstimatorParams
    ) -> gtsam.LeggedEstimator:
        """A new GTSAM estimator.

        Args:
            nav: world_T_imu and world_v_imu.
            footholds: 3 x k world foot positions, in :attr:`foot_names` order [m].
            base_cov: 9 x 9 covariance of (δθ, δp, δv), right-perturbation, IMU frame.
            params: the shared GTSAM parameters.
        """
        raise NotImplementedError

    def _nav_covariance(self) -> np.ndarray | None:
        """The current 9 x 9 covariance of (δθ, δp, δv) as in :meth:`_new_estimator`, or None."""
        raise NotImplementedError

    def _add_params(self, params: gtsam.LeggedEstimatorParams) -> None:
        """Set the parameters only one estimator uses (none by default)."""

    # ------------------------------------------------------------------ interface

    def process(self, measurement: Measurement) -> StateEstimate | None:
        if isinstance(measurement, ImuSample):
            return self._on_imu(measurement)
        if isinstance(measurement, JointState):
            if np.all(np.isfinite(measurement.positions)):
                self._q = self.robot.q_from_named(measurement.names, measurement.positions)  # RobotError on unknown joints
                if self.initializer.result is None:
                    self.initializer.add_feet(measurement.stamp_s, self.robot.base_p_feet(self._q))
            else:
                self._counters["rejected_nonfinite"] += 1
        elif isinstance(measurement, FootForce):
            i = self.detector.index(measurement.foot)
            if self.detector.update(measurement.foot, measurement.value) and i is not None:
                self._contact_changed = True
                if self.detector.in_contact[i]:
                    self._touched[self._foot_of_detector(i)] = True
        return None

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = dict(self._counters)
        out.update(self.detector.summary())
        out["initialised"] = self.gtsam_estimator is not None
        out.update(self._init_info)
        return out

    # ------------------------------------------------------------------ IMU: init, predict, contacts, output

    def _on_imu(self, sample: ImuSample) -> StateEstimate | None:
        omega, f = np.asarray(sample.imu_omega, float), np.asarray(sample.imu_f, float)
        if not (np.all(np.isfinite(omega)) and np.all(np.isfinite(f))):
            self._counters["rejected_nonfinite"] += 1
            return None
        if self.gtsam_estimator is None:
            init = self.initializer.add(sample)
            if init is None:
                return None
            self._start(init, sample)
            return self._output(sample.stamp_s)
        dt = sample.stamp_s - self._stamp
        if dt <= 0.0:
            self._counters["rejected_stamp"] += 1
            return None
        # 1. propagate the IMU state over [t_{k-1}, t_k]
        predict = self.gtsam_estimator.predict
        if self.imu_midpoint:
            self._guarded(self._last_good, predict, 0.5 * (self._omega + omega), 0.5 * (self._f + f), dt)
        else:
            self._guarded(self._last_good, predict, self._omega, self._f, dt)
        self._stamp, self._omega, self._f = sample.stamp_s, omega, f
        self._counters["imu_samples"] += 1
        # 2. contacts on every change, else at the contact rate
        if self._contact_changed or sample.stamp_s - self._last_contact_s >= self.contact_period_s - 1e-9:
            self._process_contacts(sample.stamp_s)
        return self._output(sample.stamp_s)

    def _start(self, init: InitialState, sample: ImuSample) -> None:
        base_p_feet = self._base_p_feet()
        world_R_base = init.world_R_base
        world_p_base = initial_base_position(world_R_base, base_p_feet)
        self.gyro_bias = init.imu_gyro_bias
        self._stamp = sample.stamp_s
        self._omega, self._f = np.asarray(sample.imu_omega, float), np.asarray(sample.imu_f, float)
        world_R_imu = world_R_base @ self.base_R_imu
        world_p_imu = world_p_base - world_R_imu @ self.imu_p_base
        if base_p_feet is None:  # no joints yet: footholds under the base, loosely
            base_p_feet = np.zeros((len(self.foot_names), 3))
        footholds = world_p_base[:, None] + world_R_base @ base_p_feet.T  # 3 x k
        s_rot, s_yaw, s_pos, s_vel = self.sigmas0
        # tilt and yaw uncertainty are about world axes; GTSAM's δθ is in the IMU frame
        rot_cov = world_R_imu.T @ np.diag([s_rot**2, s_rot**2, s_yaw**2]) @ world_R_imu
        self._build(world_R_imu, world_p_imu, init.world_v_base, footholds, rot_cov, s_pos, s_vel, self.use_full_contact_initialization)
        self._init_info = {"init_stamp_s": init.stamp_s, "init_static": init.static, "gyro_bias_radps": init.imu_gyro_bias.tolist()}
        self._active[:] = False
        self._touched[:] = self.detector.in_contact[self._detector_index]
        self._process_contacts(sample.stamp_s)

    def _build(
        self,
        world_R_imu: np.ndarray,
        world_p_imu: np.ndarray,
        world_v_imu: np.ndarray,
        footholds: np.ndarray,
        rot_cov: np.ndarray,
        sigma_pos: float,
        sigma_vel: float,
        full_contact_init: bool,
    ) -> None:
        """A new GTSAM estimator; base covariance over (δθ, δp, δv), δθ in the IMU frame."""
        base_cov = np.diag(np.r_[np.zeros(3), [sigma_pos**2] * 3, [sigma_vel**2] * 3])
        base_cov[0:3, 0:3] = rot_cov
        nav = gtsam.NavState(gtsam.Rot3(world_R_imu), np.asarray(world_p_imu, float), np.asarray(world_v_imu, float))
        params = self._params(full_contact_init)
        self.gtsam_estimator = self._new_estimator(nav, np.ascontiguousarray(footholds, float), base_cov, params)

    def _params(self, full_contact_init: bool) -> gtsam.LeggedEstimatorParams:
        a = self._param_args
        pim = gtsam.PreintegrationParams.MakeSharedU(a["gravity"])
        pim.setGyroscopeCovariance(np.eye(3) * a["gyro_noise"] ** 2)
        pim.setAccelerometerCovariance(np.eye(3) * a["accel_noise"] ** 2)
        pim.setIntegrationCovariance(np.eye(3) * a["integration_sigma"] ** 2)
        p = gtsam.LeggedEstimatorParams()
        p.preintegrationParams = pim
        p.body_P_imu = gtsam.Pose3(gtsam.Rot3(self.base_R_imu), -self.base_R_imu @ self.imu_p_base)
        p.imuBias = gtsam.imuBias.ConstantBias(np.zeros(3), np.asarray(self.gyro_bias, float))
        p.contactCovariance = np.diag(a["contact_sigma"] ** 2)
        p.footholdInitSigma = self.foothold_init_sigma
        p.useFullContactInitialization = full_contact_init
        p.useRobustContactNoise = a["huber_k"] is not None
        if a["huber_k"] is not None:
            p.robustContactHuberK = a["huber_k"]
        self._add_params(p)
        return p

    def _process_contacts(self, stamp_s: float) -> None:
        self._last_contact_s = stamp_s
        self._contact_changed = False
        in_contact = self.detector.in_contact[self._detector_index]
        base_p_feet = self._base_p_feet()
        if base_p_feet is None:
            self._counters["contact_without_joints"] += 1
            return
        touchdown = in_contact & (self._touched | ~self._active)
        contacts = []
        for i in np.flatnonzero(in_contact):
            c = gtsam.ContactMeasurement()
            c.foot = int(i)
            c.bodyPoint = base_p_feet[i]
            c.touchdown = bool(touchdown[i])
            contacts.append(c)
        if self._guarded(self.gtsam_estimator.estimate(), self.gtsam_estimator.processContacts, contacts):
            self._counters["contact_updates"] += 1
            self._active = in_contact.copy()
            self._touched[:] = False

    def _guarded(self, good: gtsam.ExtendedPose3d, call: Callable[..., None], *args: Any) -> bool:
        """Call into GTSAM; on RuntimeError restart from ``good``, the last good state."""
        try:
            call(*args)
            return True
        except RuntimeError as exc:
            self._counters["gtsam_errors"] += 1
            log.debug("gtsam error at t=%.3f: %s", self._stamp, (str(exc).strip().splitlines() or ["?"])[0])
            self._restart(good)
            return False

    def _restart(self, good: gtsam.ExtendedPose3d) -> None:
        """New estimator at the last good state; footholds from the current kinematics; no terrain assumption."""
        self._counters["restarts"] += 1
        R = good.rotation().matrix()
        p, v = np.asarray(good.x(0), float), np.asarray(good.x(1), float)
        footholds = np.asarray(good.xMatrix(), float)[:, 2:].copy()
        base_p_feet = self._base_p_feet()
        if base_p_feet is not None:
            world_p_base = p + R @ self.imu_p_base
            footholds = world_p_base[:, None] + (R @ self.imu_R_base) @ base_p_feet.T
        s_rot, _, s_pos, s_vel = self.sigmas0
        self._build(R, p, v, footholds, np.eye(3) * s_rot**2, s_pos, s_vel, full_contact_init=False)
        self._active[:] = False

    def _base_p_feet(self) -> np.ndarray | None:
        return None if self._q is None else self.robot.base_p_feet(self._q)

    def _foot_of_detector(self, detector_index: int) -> int:
        return int(np.flatnonzero(self._detector_index == detector_index)[0])

    def _output(self, stamp_s: float) -> StateEstimate:
        est = self._last_good = self.gtsam_estimator.estimate()
        R_imu = est.rotation().matrix()
        p_imu, v_imu = np.asarray(est.x(0), float), np.asarray(est.x(1), float)
        omega = self._omega - np.asarray(self.gtsam_estimator.estimateBias().gyroscope(), float)
        R_base = R_imu @ self.imu_R_base
        p_base = p_imu + R_imu @ self.imu_p_base
        v_base = v_imu + R_imu @ np.cross(omega, self.imu_p_base)
        pose_cov = vel_cov = None
        P = self._nav_covariance()
        if P is not None:
            # (δθ_imu, δp_imu local) -> (δp_base world, δθ_base right-perturbation)
            J = np.zeros((6, 6))
            J[0:3, 0:3] = -R_imu @ skew(self.imu_p_base)
            J[0:3, 3:6] = R_imu
            J[3:6, 0:3] = self.base_R_imu
            pose_cov = J @ P[0:6, 0:6] @ J.T
            vel_cov = R_imu @ P[6:9, 6:9] @ R_imu.T
        return StateEstimate(
            stamp_s=stamp_s,
            world_p_base=p_base,
            world_q_base_xyzw=quat_xyzw_from_matrix(R_base),
            world_v_base=v_base,
            pose_covariance=pose_cov,
            velocity_covariance=vel_cov,
        )


def legged_peer_options(config: FgquadConfig, c: GtsamLeggedConfig, robot: RobotModel) -> dict[str, Any]:
    """The :class:`GtsamLeggedPeer` constructor arguments from the config, ``c`` the peer's section."""
    noise = config.imu_noise
    own = noise.overridden(c.gyro_noise, c.accel_noise)
    return dict(
        robot=robot,
        initializer=make_static_initializer(config.init, noise, robot.base_R_imu),
        detector=make_contact_detector(config.robot.feet),
        gravity_mps2=noise.gravity_mps2,
        gyro_noise=own.gyro_noise,
        accel_noise=own.accel_noise,
        integration_sigma=c.integration_sigma,
        contact_rate_hz=c.contact_rate_hz,
        contact_sigma_m=c.contact_sigma_m,
        foothold_init_sigma_m=c.foothold_init_sigma_m,
        initial_sigma_rot_rad=c.initial_sigma_rot_rad,
        initial_sigma_yaw_rad=c.initial_sigma_yaw_rad,
        initial_sigma_pos_m=c.initial_sigma_pos_m,
        initial_sigma_vel_mps=c.initial_sigma_vel_mps,
        use_full_contact_initialization=c.use_full_contact_initialization,
        robust_contact_huber_k=c.robust_contact_huber_k,
        imu_midpoint=c.imu_midpoint,
    )
