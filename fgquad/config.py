"""Configuration: one pydantic model per subsystem under one root.

Defaults live in code and describe the Go1 of ``example-robot-data`` and the default
simulation scenario. A YAML file only overrides them; unknown keys are an error
(``extra="forbid"`` on every model). ``robot_file`` in a YAML loads a robot YAML
(relative to the including file) before the file's own ``robot:`` overrides, and
``world_file`` a world YAML as ``sim.world`` in the same way.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import (
    Field,
    PositiveFloat,
    ValidationError,
    model_validator,
)

from fgquad.config_base import ConfigModel as _Model
from fgquad.errors import ConfigError
from fgquad.lidar.config import (
    GateConfig,
    GlobalRegistrationConfig,
    LidarPreprocessConfig,
    RegistrationConfig,
)

# ----------------------------------------------------------------------------- robot


class ForceSensorConfig(_Model):
    """Foot sensor thresholds in the sensor's raw units, with hysteresis (on > off)."""

    threshold_on: float = 50.0
    threshold_off: float = 25.0

    @model_validator(mode="after")
    def _hysteresis(self) -> ForceSensorConfig:
        if self.threshold_off > self.threshold_on:
            raise ValueError("threshold_off must not exceed threshold_on")
        return self


class FootConfig(_Model):
    """One foot: its name in the log (topic ``/feet/<name>/force``) and its URDF frame."""

    name: str
    frame: str
    force: ForceSensorConfig = Field(default_factory=ForceSensorConfig)


class ImuMountConfig(_Model):
    """IMU pose in the base frame: from a URDF frame, or given explicitly (overrides the frame)."""

    frame: str | None = "imu_link"
    base_p_imu: list[float] | None = None
    base_rpy_imu: list[float] | None = None


class LidarMountConfig(_Model):
    """LiDAR pose in the base frame: from a URDF frame, or given explicitly (overrides the frame).

    Nothing given: the identity (the LiDAR at the base origin).
    """

    frame: str | None = None
    base_p_lidar: list[float] | None = Field(None, min_length=3, max_length=3)  # [m]
    base_rpy_lidar: list[float] | None = Field(None, min_length=3, max_length=3)  # [rad]


def _go1_lidar() -> LidarMountConfig:
    # a VLP-16 on the Go1's back (as configs/robots/go1.yaml), not in its URDF
    return LidarMountConfig(base_p_lidar=[0.05, 0.0, 0.12], base_rpy_lidar=[0.0, 0.0, 0.0])


class CameraMountConfig(_Model):
    """A pinhole camera with plumb_bob distortion and its pose in the base frame.

    The camera frame is the ROS optical frame: z along the optical axis (forward), x right
    and y down in the image. The pose comes from a URDF frame (which must be such an optical
    frame) or is given explicitly (``base_p_camera`` [m], ``base_rpy_camera`` [rad], URDF
    roll-pitch-yaw of the optical frame in the base frame; overrides the frame). Nothing
    given: the identity. Intrinsics: ``width`` x ``height`` [px], ``K`` (3x3, row major
    [px]) and ``D`` = (k1, k2, p1, p2, k3), OpenCV's 5-coefficient model (ROS plumb_bob),
    for pixel centres at integer coordinates (OpenCV's convention).
    """

    frame: str | None = None
    base_p_camera: list[float] | None = Field(None, min_length=3, max_length=3)  # [m]
    base_rpy_camera: list[float] | None = Field(None, min_length=3, max_length=3)  # [rad]
    width: int = Field(640, ge=1)
    height: int = Field(480, ge=1)
    K: list[float] = Field(default_factory=lambda: [460.0, 0.0, 319.5, 0.0, 460.0, 239.5, 0.0, 0.0, 1.0], min_length=9, max_length=9)
    D: list[float] = Field(default_factory=lambda: [-0.05, 0.02, 0.0, 0.0, 0.0], min_length=5, max_length=5)


def _go1_camera() -> CameraMountConfig:
    # forward-looking on the front of the trunk (as configs/robots/go1.yaml); optical z = base x,
    # x = -base y, y = -base z
    return CameraMountConfig(base_p_camera=[0.28, 0.0, 0.05], base_rpy_camera=[-1.5707963267948966, 0.0, -1.5707963267948966])


def _go1_feet() -> list[FootConfig]:
    return [FootConfig(name=leg, frame=f"{leg}_foot") for leg in ("FL", "FR", "RL", "RR")]


class RobotConfig(_Model):
    """The robot as data: URDF, base frame, feet, joint-name map and sensor mounts.

    ``urdf`` is a path or an example-robot-data name (go1, a1, anymal_c, solo12, ...).
    ``joint_map`` maps log joint names to URDF joint names where they differ; names
    not in the map are used as they are.
    """

    name: str = "go1"
    urdf: str = "go1"
    base_frame: str = "base"
    feet: list[FootConfig] = Field(default_factory=_go1_feet)
    joint_map: dict[str, str] = Field(default_factory=dict)
    imu: ImuMountConfig = Field(default_factory=ImuMountConfig)
    lidar: LidarMountConfig = Field(default_factory=_go1_lidar)
    camera: CameraMountConfig = Field(default_factory=_go1_camera)
    standing_height_m: float = Field(0.30, gt=0.0)


# ----------------------------------------------------------------------------- sensors and topics


class TopicsConfig(_Model):
    """Log topic names; ``foot_force`` is a pattern with ``{foot}``."""

    imu: str = "/imu"
    joint_states: str = "/joint_states"
    foot_force: str = "/feet/{foot}/force"
    gait_plan: str = "/gait/plan"
    ground_truth_pose: str = "/ground_truth/pose"
    ground_truth_twist: str = "/ground_truth/twist"
    ground_truth_contact: str = "/ground_truth/contact"
    points: str = "/points"
    image: str = "/camera/image/compressed"
    camera_info: str = "/camera/camera_info"


class ImuNoiseConfig(_Model):
    """Continuous-time IMU noise densities and bias random walks, as the estimators assume."""

    gyro_noise: float = Field(1.0e-3, gt=0.0)  # [rad/s/sqrt(Hz)]
    accel_noise: float = Field(1.0e-2, gt=0.0)  # [m/s^2/sqrt(Hz)]
    gyro_bias_rw: float = Field(1.0e-5, gt=0.0)  # [rad/s^2/sqrt(Hz)]
    accel_bias_rw: float = Field(1.0e-4, gt=0.0)  # [m/s^3/sqrt(Hz)]
    gravity_mps2: float = Field(9.81, gt=0.0)

    def overridden(self, gyro_noise: float | None, accel_noise: float | None) -> ImuNoiseConfig:
        """These densities with an estimator's own ``gyro_noise`` / ``accel_noise`` (None: keep) applied."""
        update = {k: v for k, v in (("gyro_noise", gyro_noise), ("accel_noise", accel_noise)) if v is not None}
        return self.model_copy(update=update)


class CalibrationUncertaintyConfig(_Model):
    """What the robot's calibration is known to, carried beside the ``ekf``'s and ``graph``'s covariances
    (:mod:`fgquad.estimators.calibration_consider`): nothing the legs or the IMU measure reduces either.

    ``imu_tilt_sigma_deg``: the IMU's roll and pitch against the base frame the legs measure in (each axis).
    A degree is an assumption for a robot nobody calibrated, not a value measured here: the real Go1 lap's
    legs, IMU and motion capture disagree by about that much (docs/covariance.md), but that is the log the
    covariance is scored on, and no second recording checks it. ``gyro_scale_sigma``: the gyro's relative
    scale error about gravity (0.5 %: an assumption too). 0 for both: the model is exact (the simulated
    scenarios in configs/scenarios, whose robot is its URDF).
    """

    imu_tilt_sigma_deg: float = Field(1.0, ge=0.0)
    gyro_scale_sigma: float = Field(0.005, ge=0.0)


class InitConfig(_Model):
    """Initialisation at rest: the static window used for gravity alignment and gyro bias.

    A window of ``static_window_s`` is static when, split into blocks of ``static_block_s``,
    the spread of the block means is what white noise would give (per axis, the ratio of
    between-block to within-block variance stays below ``static_max_variance_ratio``; a
    robot standing up or swaying fails it however quiet the IMU), the raw spread is below
    the ``*_std_max`` bounds (vibration) and the mean specific force is g within
    ``static_gravity_tol_mps2``. If no window qualifies within ``max_wait_s`` of the first
    IMU sample, the stillest window seen is used (gyro bias then left at zero). With
    ``kinematic_gyro_bias`` the gyro bias is the window's mean gyro less the base rotation
    the standing feet saw over the window (the robot sways while it stands), if the feet
    fit rigidly within ``kinematic_fit_tol_m``.
    """

    static_window_s: float = Field(1.0, gt=0.0)
    estimate_gyro_bias: bool = True
    kinematic_gyro_bias: bool = True  # less the base rotation the standing feet saw over the window
    kinematic_fit_tol_m: float = Field(0.001, gt=0.0)  # the feet count as still if they fit rigidly within this RMS (Go1: 0.1 mm)
    static_block_s: float = Field(0.1, gt=0.0)
    static_max_variance_ratio: float = Field(3.5, gt=0.0)
    static_gyro_std_max_radps: float = Field(0.1, gt=0.0)
    static_accel_std_max_mps2: float = Field(1.0, gt=0.0)
    static_gravity_tol_mps2: float = Field(0.5, gt=0.0)
    max_wait_s: float = Field(10.0, ge=0.0)  # at least the window, whatever is set
    height_from_kinematics: bool = True  # start z = base height above the mean foot height


# ----------------------------------------------------------------------------- contact detection


class AutoThresholdConfig(_Model):
    """Self-calibrating foot-sensor thresholds from the two clusters of each foot's readings.

    Over the last ``window_s`` of readings (recomputed every ``update_every_s``) the
    readings are split in two (Otsu). The unloaded level is the median of the low
    cluster, its noise sigma from the MAD (floored at ``min_noise``); the loaded level is
    the ``loaded_quantile`` of the high cluster, or the standing level (all feet loaded
    for ``standing_window_s``) if that is lower. The split counts when both clusters
    hold ``min_cluster_fraction`` of the window and the levels are ``min_separation_sigma``
    noise sigmas apart. Then on = low + max(on_fraction * span, on_sigma * sigma) and
    off likewise, span = loaded - low. Until then the configured thresholds apply.
    """

    window_s: float = Field(8.0, gt=0.0)
    update_every_s: float = Field(0.5, gt=0.0)
    on_fraction: float = Field(0.35, gt=0.0, lt=1.0)
    off_fraction: float = Field(0.2, gt=0.0, lt=1.0)
    on_sigma: float = Field(4.0, ge=0.0)
    off_sigma: float = Field(2.5, ge=0.0)
    min_separation_sigma: float = Field(8.0, gt=0.0)
    min_cluster_fraction: float = Field(0.15, gt=0.0, lt=0.5)
    loaded_quantile: float = Field(0.1, ge=0.0, lt=1.0)
    min_noise: float = Field(1.0, gt=0.0)  # [raw units]; keeps quantised, nearly constant readings from looking bimodal
    standing_window_s: float = Field(1.0, gt=0.0)

    @model_validator(mode="after")
    def _ordered(self) -> AutoThresholdConfig:
        if self.off_fraction > self.on_fraction:
            raise ValueError("off_fraction must not exceed on_fraction")
        return self


class PlausibilityConfig(_Model):
    """When a foot sensor is implausible, and when it is trusted again.

    Frozen: the reading has not changed by more than ``frozen_tolerance`` for
    ``frozen_s`` while the plan or another foot changed contact. Stuck: no contact
    transition of this foot's sensor while its plan (or, without a plan, the median
    other foot) made ``2 * stuck_cycles`` transitions, and for at least ``stuck_min_s``.
    Missing: no reading for ``sensor_timeout_s``. A stuck sensor is trusted again after
    ``recover_transitions`` transitions of its own.
    """

    frozen_s: float = Field(1.0, gt=0.0)
    frozen_tolerance: float = Field(0.0, ge=0.0)
    stuck_cycles: int = Field(2, ge=1)
    stuck_min_s: float = Field(1.0, ge=0.0)
    recover_transitions: int = Field(2, ge=1)
    sensor_timeout_s: float = Field(0.5, gt=0.0)


class KinematicContactConfig(_Model):
    """Kinematic contact (fallback): a foot near the lowest stance feet and not moving relative to them.

    A foot is in contact when its base-frame z is within ``height_tol_m`` of the lowest
    other foot in contact and its z velocity relative to theirs is below
    ``velocity_tol_mps`` in magnitude; it leaves contact above ``height_off_m`` or when it
    rises faster than ``rise_off_mps`` relative to them. Velocities are differences over
    ``velocity_window_s``, with the base rotation's share removed when the caller passes
    the angular velocity.
    """

    # Tuned on both the simulator (vs its truth, F1 ~0.94) and the real Go1 log (vs its
    # foot sensors, F1 ~0.91): the real stance feet move ~0.15 m/s (median) relative to
    # each other (impacts, compliance), so the velocity gate is loose and height decides.
    height_tol_m: float = Field(0.02, gt=0.0)
    height_off_m: float = Field(0.03, gt=0.0)
    velocity_tol_mps: float = Field(0.3, gt=0.0)
    rise_off_mps: float = Field(0.3, gt=0.0)
    velocity_window_s: float = Field(0.02, gt=0.0)
    joints_timeout_s: float = Field(0.2, gt=0.0)


class ContactConfig(_Model):
    """Per-foot contact state machine: foot sensor + gait plan (paper Fig. 6), with fallbacks.

    ``threshold_mode``: ``configured`` uses ``robot.feet[i].force`` thresholds;
    ``auto`` calibrates them online (``auto``) and uses the configured ones until then.
    ``edge_fraction``: the early/late windows at the start/end of each planned phase,
    as a fraction of the phase. Within them the sensor decides at once; a mid-phase
    disagreement must last ``mid_phase_persistence_s`` before it overrides the plan.
    Without a plan a sensor flip must last ``debounce_s`` and may not end a contact or
    swing younger than ``min_episode_s`` (an impact bounce right after touchdown is not a
    lift-off). A plan older than ``plan_timeout_s`` counts as absent.
    """

    threshold_mode: Literal["configured", "auto"] = "configured"
    edge_fraction: float = Field(0.25, gt=0.0, lt=0.5)
    mid_phase_persistence_s: float = Field(0.04, ge=0.0)
    debounce_s: float = Field(0.005, ge=0.0)
    min_episode_s: float = Field(0.08, ge=0.0)
    plan_timeout_s: float = Field(0.2, gt=0.0)
    auto: AutoThresholdConfig = Field(default_factory=AutoThresholdConfig)
    plausibility: PlausibilityConfig = Field(default_factory=PlausibilityConfig)
    kinematics: KinematicContactConfig = Field(default_factory=KinematicContactConfig)


# ----------------------------------------------------------------------------- leg odometry


class LegOdometryConfig(_Model):
    """Base velocity from the stance legs (``frontend/leg_velocity.py``).

    ``method``: ``jacobian`` = −(J q̇ + ω × p) per stance foot, q̇ from a causal
    least-squares differentiator (``differentiator_*``: window N, polynomial order, lag in
    samples; null lag = the window centre for order 1, the newest sample for order 2) when
    the log has no joint velocities; ``window`` = the paper's eq. 3 over
    ``window_samples`` (n = 15), ω × p as the window mean or the latest (the paper).
    ``rolling_feet`` models the rolling foot sphere (radius from the URDF unless
    ``foot_radius_m``; a URDF without a foot sphere gives radius 0, point feet): on by
    default, because legged robots' feet are spheres that roll as the leg turns (the real
    Go1: library defaults ATE 0.143 -> 0.082 m with it; the simulator's feet roll too,
    ``sim.rolling_feet``).
    Covariance: encoder noise through the Jacobian, gyro noise through the lever arm, plus
    ``velocity_floor_mps`` per axis. Frozen encoders: positions unchanged for ``frozen_s``
    while |gyro| exceeds ``frozen_gyro_radps``.
    """

    method: Literal["jacobian", "window"] = "jacobian"
    encoder_sigma_rad: float = Field(1.0e-3, ge=0.0)
    joint_velocity_sigma_radps: float = Field(0.05, ge=0.0)  # logged joint velocities, when present
    gyro_sigma_radps: float = Field(0.02, ge=0.0)  # per gyro sample (density x sqrt(rate))
    velocity_floor_mps: float = Field(0.01, ge=0.0)
    differentiator_window: int = Field(5, ge=2)
    differentiator_order: Literal[1, 2] = 1
    differentiator_lag: int | None = Field(None, ge=0)  # less than the window (checked by the differentiator)
    window_samples: int = Field(15, ge=1)
    window_omega: Literal["mean", "latest"] = "mean"
    skip_touchdown_samples: int = Field(0, ge=0)
    liftoff_guard_samples: int = Field(0, ge=0)  # a foot counts at k − G only if still in stance at k
    rolling_feet: bool = True
    foot_radius_m: float | list[float] | None = None
    max_joint_gap_s: float = Field(0.05, gt=0.0)
    frozen_s: float = Field(0.03, gt=0.0)
    frozen_gyro_radps: float = Field(0.1, ge=0.0)
    still_window_s: float = Field(0.1, gt=0.0)
    still_tolerance_rad: float = Field(5.0e-3, ge=0.0)


# ----------------------------------------------------------------------------- estimators


class DeadReckoningConfig(_Model):
    """IMU-only integration; outputs every ``output_every`` IMU samples."""

    output_every: int = Field(1, ge=1)
    initial_sigma_rot_rad: float = Field(0.01, gt=0.0)  # roll/pitch after gravity alignment (yaw is 0 by definition)
    initial_sigma_vel_mps: float = Field(0.01, gt=0.0)


class GtsamLeggedConfig(_Model):
    """What the peers around GTSAM's legged estimators share (``gtsam.LeggedEstimatorParams``)."""

    contact_rate_hz: float = Field(10.0, gt=0.0)
    contact_sigma_m: list[PositiveFloat] = Field(default_factory=lambda: [0.03, 0.03, 0.02])
    foothold_init_sigma_m: float = Field(0.5, gt=0.0)
    initial_sigma_rot_rad: float = Field(0.01, gt=0.0)
    initial_sigma_pos_m: float = Field(0.01, gt=0.0)
    initial_sigma_vel_mps: float = Field(0.05, gt=0.0)
    initial_sigma_yaw_rad: float = Field(1.0e-3, gt=0.0)  # yaw is 0 by definition at the start
    integration_sigma: float = Field(1.0e-3, ge=0.0)  # GTSAM preintegration integration noise
    use_full_contact_initialization: bool = True  # GTSAM: (re)initialise from the first full contact, terrain z = 0
    robust_contact_huber_k: float | None = Field(None, gt=0.0)  # Huber kernel on contact residuals; None = Gaussian
    imu_midpoint: bool = True  # predict with the mean of consecutive samples (else hold the previous one)
    accel_noise: float | None = Field(None, gt=0.0)  # overrides imu_noise.accel_noise for this estimator [m/s^2/sqrt(Hz)]
    gyro_noise: float | None = Field(None, gt=0.0)  # overrides imu_noise.gyro_noise for this estimator [rad/s/sqrt(Hz)]


class GtsamInekfConfig(GtsamLeggedConfig):
    """Peer adapter around gtsam.LeggedInvariantEKF."""

    foothold_process_sigma_m: float = Field(1.0e-4, ge=0.0)  # foothold random walk [m/sqrt(s)]
    marginalize_leaving_foot: bool = True


class GtsamFlsConfig(GtsamLeggedConfig):
    """Peer adapter around gtsam.LeggedFixedLagSmoother (a new graph node at every contact update)."""

    lag_s: float = Field(2.0, gt=0.0)  # smoother window [s]


class EkfConfig(_Model):
    """The paper's leg-odometry ESKF (``ekf``). Noise overrides default to ``imu_noise``."""

    gyro_noise: float | None = Field(None, gt=0.0)  # [rad/s/sqrt(Hz)]
    accel_noise: float | None = Field(None, gt=0.0)  # [m/s^2/sqrt(Hz)]
    initial_sigma_tilt_rad: float = Field(0.01, gt=0.0)
    initial_sigma_yaw_rad: float = Field(1.0e-3, gt=0.0)
    # The start defines the world origin: x, y are 0 by definition and z is the base's height above the
    # mean stance foot from the kinematics (~1 mm). 1 cm here put a 1 cm floor under every position sigma.
    initial_sigma_pos_m: float = Field(1.0e-3, gt=0.0)
    initial_sigma_vel_mps: float = Field(0.05, gt=0.0)
    initial_sigma_accel_bias_mps2: float = Field(0.05, gt=0.0)
    initial_sigma_gyro_bias_radps: float = Field(2.0e-3, gt=0.0)
    gate_probability: float | None = Field(0.999, gt=0.0, lt=1.0)  # chi-square gate of the leg-velocity update; null: off
    slip_speed_mps: float = Field(0.25, gt=0.0)  # world speed of a stance foot above which it may be slipping
    slip_handling: bool = True
    leg_noise_scale: float = Field(1.0, gt=0.0)  # factor on the leg-velocity covariance
    standstill_update: bool = True
    standstill_speed_mps: float = Field(0.02, gt=0.0)
    delay_compensation: bool = True  # compare delayed leg velocities with the state of their time
    terrain: Literal["flat"] | None = None  # "flat": every stance episode's foot at the first one's height (as graph.terrain)
    terrain_sigma_m: float = Field(0.02, gt=0.0)  # standard deviation of that height, one χ²-gated update per episode [m]
    adapt_leg_noise: bool = True  # raise the leg-velocity noise online when the innovations say it is too small
    recover_after_s: float = Field(0.3, gt=0.0)  # no leg update accepted this long: re-anchor on the legs [s]
    leg_heading_update: bool = False  # let the leg-velocity updates turn the heading (they carry no information on it)


class KinConfig(_Model):
    """``kin``: leg-kinematic position (paper Algorithm 1 or 2) with IMU orientation.

    Orientation: gyro integration from the static start with a Mahony-style tilt
    correction of gain ``tilt_gain`` [1/s] from the specific force (only while its norm is
    within ``tilt_accel_tol_mps2`` of g; the base acceleration is removed first: ``leg`` =
    the change of the world leg velocity over ``acceleration_window_s``, ``centripetal`` =
    ω × v only, ``none``); ``gyro_bias_gain`` [1/s²] adds the
    integral term (roll/pitch gyro bias), 0 = off. With no foot supporting a step the
    position coasts on the last velocity for at most ``max_coast_s``.

    ``contact``: ``threshold`` = per-foot force hysteresis, with the thresholds of
    ``robot.feet[].force`` or, per foot named in ``stance_thresholds``, [on, off] of its
    own (a foot supports odometry only once it is loaded well above the touch threshold:
    on the real Go1 a foot reading below ~150 counts still moves at 0.1-0.7 m/s);
    ``fsm`` = the contact state machine (``contact`` section).
    """

    algorithm: Literal[1, 2] = 1
    contact: Literal["threshold", "fsm"] = "threshold"
    stance_thresholds: dict[str, list[float]] | None = None
    tilt_gain: float = Field(0.3, ge=0.0)
    tilt_accel_tol_mps2: float = Field(1.0, gt=0.0)
    acceleration_compensation: Literal["leg", "centripetal", "none"] = "leg"
    acceleration_window_s: float = Field(0.1, gt=0.0)
    gyro_bias_gain: float = Field(0.0, ge=0.0)
    max_coast_s: float = Field(0.2, ge=0.0)
    initial_sigma_rot_rad: float = Field(0.01, gt=0.0)
    output_every: int = Field(1, ge=1)


class GraphConfig(_Model):
    """``graph``: the iSAM2 fixed-lag smoother over keyframes, with the ``ekf`` as front end and fallback.

    Keyframes every 1/``keyframe_rate_hz`` s of IMU time (and, with
    ``keyframe_on_contact_events``, at a touchdown or lift-off), each interval optionally
    jittered by ``keyframe_jitter`` (docs/sweep.md, "Keyframe rate and jitter"). A keyframe's factors
    enter the smoother once its delayed leg measurements have arrived (at most
    ``measurement_wait_s`` later). Kinematic noise: ``encoder_sigma_rad`` (None: the
    ``leg_odometry`` value) through the foot Jacobian plus ``kinematic_floor_m`` per axis;
    contact factors use the ``contact_kernel`` (huber, cauchy or null) at
    ``contact_kernel_k`` standard deviations; a slipping foot starts a new foothold tied
    to the old one by ``slip_sigma_m``. The leg-velocity factor uses the leg odometry's
    covariance times ``leg_velocity_noise_scale``. Fallback to the ``ekf`` output when an
    update throws, gives a non-finite state, or takes longer than ``max_update_s`` of
    wall time; the smoother is rebuilt from the EKF and trusted again after
    ``recover_updates`` good updates.
    """

    keyframe_rate_hz: float = Field(10.0, gt=0.0)
    keyframe_on_contact_events: bool = False
    keyframe_jitter: float = Field(0.0, ge=0.0, lt=0.5)  # each interval 1/rate times 1 + jitter u, u in [-1, 1) (graph_builder)
    # states per keyframe interval: n - 1 light keyframes between two keyframes with only the IMU, leg-odometry and
    # standstill factors (built-in GTSAM factors), so that the leg odometry is cut n times finer; 1: none. 4 (eliminated,
    # as they were then): good-gyro grid graph mean ATE 0.274 -> 0.198 cm, standard sweep 0.825 -> 0.803, real lap
    # 0.0672 -> 0.0647 m (library defaults 0.0766 -> 0.0739), latency p99 on the real lap 4-6 -> 6-7 ms (docs/sweep.md,
    # "Leg-odometry sub-keyframes")
    leg_odometry_substeps: int = Field(4, ge=1)
    # "states": states of the smoother, marginalised by it light_keyframes_lag_s after their time (None: lag_s, as
    # the keyframes); "eliminated": eliminated before the smoother, linearised once at their guesses (one state per
    # keyframe interval in it). Eliminated, their fixed linearisation beside the relinearised keyframes made the gyro
    # bias about the vertical drift while the robot walked (0.24 mrad/s on a 45 s walk; unobservable, the ekf's moved
    # 0.001) and the heading with it. States for 0.2 s (two keyframe intervals, chosen for the update time: p50 5.8
    # against 7.9 ms eliminated on that walk; on the real lap a little more, latency p99 7.1 against 5.7 ms): standard
    # sweep graph 0.803 -> 0.764 cm (better in 52 of 72, yaw RMSE 0.622 -> 0.586 deg), good-gyro grid 0.1977 ->
    # 0.1973 cm, held-out robots 0.896 -> 0.845 cm (docs/sweep.md, "Light keyframes as short-lived states")
    light_keyframes: Literal["eliminated", "states"] = "states"
    light_keyframes_lag_s: float | None = Field(0.2, gt=0.0)  # at least a keyframe interval, at most lag_s (checked)
    lag_s: float = Field(2.0, gt=0.0)
    factorization: Literal["QR", "CHOLESKY"] = "QR"
    relinearize_threshold: float = Field(0.01, gt=0.0)
    relinearize_skip: int = Field(1, ge=1)
    measurement_wait_s: float = Field(0.1, ge=0.0)
    encoder_sigma_rad: float | None = Field(None, ge=0.0)
    kinematic_floor_m: float = Field(0.003, ge=0.0)
    contact_kernel: Literal["huber", "cauchy"] | None = "huber"
    contact_kernel_k: float = Field(1.345, gt=0.0)
    slip_sigma_m: float = Field(0.05, gt=0.0)
    slip_handling: bool = True  # split the foothold of a foot flagged slipping and leave it out of the leg velocity
    leg_velocity: bool = True
    # 2, chosen on standard-sweep cells (seed 0; graph ATE mean 1 -> 2 -> 3): fast 0.81 -> 0.66 ->
    # 0.59 cm (9 cells), slow trots 0.94 -> 0.92 -> 0.97 cm (4). The encoder-noise covariance leaves
    # out the leg velocity's model error (differentiator lag, impacts; the ekf learns it online),
    # and the sample is also inside the keyframe's leg-odometry integral. Checked on seed 1 and the
    # real lap (0.070 -> 0.067 m), not chosen on them (docs/sweep.md).
    leg_velocity_noise_scale: float = Field(2.0, gt=0.0)
    leg_odometry: bool = True  # the leg velocities preintegrated between keyframes (every sample, not one per keyframe)
    # 2 times the ekf's online leg-noise factor (it learns from its innovations what the legs are
    # worth: ~1 in the simulations, ~7 on the real lap with the library defaults). Was a fixed 10,
    # which whitened residuals show 3-5x too loose in sigma in the simulations (helper probe on the
    # sweep's go1-pace-slow). Chosen on the standard sweep (seeds 0 and 1, the cells it is scored on:
    # graph mean ATE 0.899 -> 0.879 cm, end xy 1.46 -> 1.30 cm, graph <= ekf 36 -> 41 of 72; a fixed
    # 3 gave 0.878 / 1.32 / 40, a fixed 1 0.885 / 1.28 / 39). Checked on what it was not chosen on:
    # default.yaml seeds 2 and 3 (graph ATE 1.68 -> 1.55, 1.33 -> 0.96 cm), the real lap with the
    # library defaults (0.091 -> 0.089 m, end 0.153 -> 0.108 m), but with go1_square.yaml worse (0.0673
    # -> 0.0679 m, RPE 8.6 -> 10.6 %: its velocity floor of 0.1 m/s already holds the legs' noise, the
    # ekf does not adapt, and the real legs' errors are correlated, which the factor does not see), so
    # that file keeps the fixed 10. docs/sweep.md.
    leg_odometry_noise_scale: float = Field(2.0, gt=0.0)
    leg_odometry_adaptive: bool = True  # the leg odometry's covariance also times the ekf's online leg-noise factor
    # how the leg odometry's velocities enter the graph: "odometry", one displacement between two states (and the
    # leg-velocity factor at each keyframe); "track", every velocity a measurement of the velocity the IMU carries from
    # its interval's first state, the ekf's measurement model (factors/leg_velocity_track.py). "track", measured
    # (graph mean ATE, odometry -> track): good-gyro grid seed 0 0.2034 -> 0.1805 cm (better in 32 of 36), standard
    # sweep 0.7637 -> 0.7748 cm (26 of 72; batch <= ekf 69 -> 72), held-out robots 0.8454 -> 0.8646 cm (10 of 36),
    # real lap 0.0638 -> 0.069 m (go1_square.yaml), 0.0705 -> 0.078 m (library defaults). So not the default
    # (docs/sweep.md, "Every leg velocity as the ekf takes it")
    leg_factor: Literal["odometry", "track"] = "odometry"
    leg_track_noise_scale: float = Field(1.0, gt=0.0)  # factor on the track's leg covariances (times the ekf's online factor)
    standstill_factor: bool = True  # zero motion between keyframes while the robot stands still (observes the gyro bias)
    # rotation [rad], translation [m] per keyframe interval. The rotation's 1e-5 rad is the ekf's zero-rate
    # floor (1e-4 rad/s) over a 0.1 s interval; it was 1e-4 rad, which with a good gyro (1e-4 rad/s/sqrt(Hz):
    # 3e-5 rad over an interval) took most of the standing intervals' weight off the gyro bias (its z sigma
    # 0.100 -> 0.093 mrad/s over a second of standing, the ekf's 0.100 -> 0.074; docs/sweep.md)
    standstill_sigmas: list[PositiveFloat] = Field(default_factory=lambda: [1.0e-5, 1.0e-3])
    terrain: Literal["flat"] | None = None  # "flat": flat, level ground; every foothold at the first footholds' height
    terrain_sigma_m: float = Field(0.02, gt=0.0)  # robust (contact_kernel) standard deviation of that height [m]
    integration_sigma: float = Field(1.0e-4, ge=0.0)  # preintegration discretisation noise [m/sqrt(s)]
    accel_noise: float | None = Field(None, gt=0.0)  # overrides imu_noise.accel_noise [m/s^2/sqrt(Hz)]
    gyro_noise: float | None = Field(None, gt=0.0)  # overrides imu_noise.gyro_noise [rad/s/sqrt(Hz)]
    covariance: bool = True  # output covariance from the smoother's marginals at keyframes
    max_update_s: float = Field(0.5, gt=0.0)
    max_velocity_disagreement_mps: float = Field(0.5, gt=0.0)  # body-frame velocity vs the ekf's: beyond it the graph has diverged
    max_jump_m: float = Field(0.3, gt=0.0)  # an update moving the newest keyframe further than this from its prediction: diverged
    recover_updates: int = Field(3, ge=1)
    # the online output between smoother updates: from the update on, the output the IMU carries to that sample moved
    # by the ekf's motion since it ("ekf"; R = C R_ekf, p = p_0 + C (p_ekf - p_ekf,0), v likewise, C = R_0 R_ekf,0^T),
    # which uses every leg velocity as it comes, or by IMU preintegration alone ("imu"). "ekf", measured: standard
    # sweep graph mean ATE 0.7637 -> 0.7615 cm (better in 51 of 72 cells, graph <= ekf 44 -> 46), good-gyro grid
    # 0.1973 -> 0.1922 cm (better in all 72), held-out robots 0.8454 -> 0.8423 cm (30 of 36), real lap 0.0638 ->
    # 0.0634 m (go1_square.yaml), 0.0705 -> 0.0705 m (library defaults). Not the default yet: on the ekf tests' short
    # lap it puts the online graph 5 % ahead of the batch (0.1678 against 0.1765 cm), against the batch <= graph target
    # (tests/test_graph.py); the batch's own states are what is behind there. docs/sweep.md, "The online output
    # carried by the ekf"
    output_motion: Literal["imu", "ekf"] = "imu"

    @model_validator(mode="after")
    def _light_lag(self) -> GraphConfig:
        # a light keyframe is up to a keyframe interval old when it goes in with the next keyframe: marginalised sooner,
        # it would leave the smoother in the update that adds it (GTSAM refuses, and every update would fail)
        interval = (1.0 + self.keyframe_jitter) / self.keyframe_rate_hz
        lag = self.light_keyframes_lag_s
        if lag is not None and not interval <= lag <= self.lag_s:
            raise ValueError(f"light_keyframes_lag_s {lag:g} s must be at least a keyframe interval ({interval:.3g} s with "
                             f"keyframe_rate_hz and keyframe_jitter) and at most lag_s ({self.lag_s:g} s); null: lag_s")
        return self


class BatchConfig(_Model):
    """``batch``: the graph's factors over the whole log, Levenberg-Marquardt, initialised from the EKF."""

    max_iterations: int = Field(50, ge=1)
    relative_error_tol: float = Field(1.0e-6, gt=0.0)
    imu_rate_output: bool = True  # also output between keyframes (IMU propagation from the smoothed keyframes)
    # the graph's leg_odometry_substeps for the batch, whose light keyframes are states (it relinearises everything);
    # None: the graph's. 4: over the standard sweep's 72 cells batch mean ATE 0.578 -> 0.564 cm, on the good-gyro
    # grid 0.255 -> 0.172 (docs/sweep.md, "Leg-odometry sub-keyframes")
    leg_odometry_substeps: int | None = Field(4, ge=1)


class EstimatorsConfig(_Model):
    dead_reckoning: DeadReckoningConfig = Field(default_factory=DeadReckoningConfig)
    gtsam_inekf: GtsamInekfConfig = Field(default_factory=GtsamInekfConfig)
    gtsam_fls: GtsamFlsConfig = Field(default_factory=GtsamFlsConfig)
    ekf: EkfConfig = Field(default_factory=EkfConfig)
    kin: KinConfig = Field(default_factory=KinConfig)
    graph: GraphConfig = Field(default_factory=GraphConfig)
    batch: BatchConfig = Field(default_factory=BatchConfig)


# ----------------------------------------------------------------------------- evaluation


class EvalConfig(_Model):
    """Scoring: association tolerance, RPE segment length, start/end windows."""

    max_time_diff_s: float = Field(0.01, gt=0.0)
    rpe_delta_m: float = Field(1.0, gt=0.0)
    path_smoothing_s: float = Field(0.1, ge=0.0)  # moving average over reference positions for path length / differentiated velocity [s]
    plots: bool = True


# ----------------------------------------------------------------------------- simulation


class PathSegmentConfig(_Model):
    """One piece of a ``sequence`` path, started where (and heading as) the previous one ends.

    ``straight``: ``size_m * laps`` metres; ``square`` / ``figure_eight``: as the path
    kinds, ``laps`` laps; ``turn``: a smoothed arc of ``angle_rad`` (left positive) at peak
    curvature 1/``corner_radius_m``.
    """

    kind: Literal["straight", "square", "figure_eight", "turn"] = "straight"
    size_m: float = Field(3.0, gt=0.0)
    laps: float = Field(1.0, gt=0.0)
    corner_radius_m: float = Field(0.3, ge=0.0)
    angle_rad: float = 1.5707963267948966


class PathConfig(_Model):
    """The base path; ``sequence`` chains ``segments``. The whole path is turned by
    ``heading0_rad`` and moved to start at ``origin_xy`` [m] (placing it in a world)."""

    kind: Literal["straight", "square", "figure_eight", "turn_in_place", "turn", "sequence"] = "square"
    size_m: float = Field(3.0, gt=0.0)
    speed_mps: float = Field(0.5, gt=0.0)
    yaw_rate_radps: float = Field(0.5, gt=0.0)
    laps: float = Field(2.0, gt=0.0)
    corner_radius_m: float = Field(0.3, ge=0.0)
    angle_rad: float = 1.5707963267948966  # turn only
    segments: list[PathSegmentConfig] = Field(default_factory=list)  # sequence only
    origin_xy: list[float] = Field(default_factory=lambda: [0.0, 0.0], min_length=2, max_length=2)
    heading0_rad: float = 0.0

    @model_validator(mode="after")
    def _segments(self) -> PathConfig:
        if (self.kind == "sequence") != bool(self.segments):
            raise ValueError("segments are given with kind 'sequence', and only then")
        return self


class GaitConfig(_Model):
    """The simulated gait: its footfall pattern and planned swing and stance per foot [s].

    ``pattern``: ``trot`` (diagonal pairs), ``pace`` (lateral pairs), ``bound`` (front and
    rear pairs), each pair half a cycle apart, or ``walk`` (one foot at a time, a quarter
    cycle apart, which needs ``stance_s >= 3 swing_s``). See :mod:`fgquad.sim.gait`.
    """

    pattern: Literal["trot", "walk", "pace", "bound"] = "trot"
    swing_s: float = Field(0.3, gt=0.0)
    stance_s: float = Field(0.3, gt=0.0)
    step_height_m: float = Field(0.08, ge=0.0)

    @model_validator(mode="after")
    def _one_foot_in_swing(self) -> GaitConfig:
        if self.pattern == "walk" and self.stance_s < 3.0 * self.swing_s - 1e-9:
            raise ValueError(
                f"a walk swings one foot at a time, so stance_s must be at least 3 * swing_s "
                f"(got swing_s {self.swing_s:g} s, stance_s {self.stance_s:g} s: need stance_s >= {3.0 * self.swing_s:g} s)"
            )
        return self


class SimRatesConfig(_Model):
    imu_hz: float = Field(400.0, gt=0.0)
    joints_hz: float = Field(100.0, gt=0.0)
    feet_hz: float = Field(100.0, gt=0.0)
    gait_plan_hz: float = Field(100.0, gt=0.0)
    ground_truth_hz: float = Field(100.0, gt=0.0)


class SimImuConfig(_Model):
    """Simulated IMU: white noise std per sample derived from densities, bias random walk."""

    gyro_noise: float = Field(1.0e-3, ge=0.0)  # [rad/s/sqrt(Hz)]
    accel_noise: float = Field(1.0e-2, ge=0.0)  # [m/s^2/sqrt(Hz)]
    gyro_bias_rw: float = Field(1.0e-5, ge=0.0)
    accel_bias_rw: float = Field(1.0e-4, ge=0.0)
    gyro_bias0: list[float] = Field(default_factory=lambda: [0.002, -0.001, 0.0015])
    accel_bias0: list[float] = Field(default_factory=lambda: [0.02, -0.015, 0.01])
    # A real robot's calibration errors (the estimators keep the robot YAML's model): the IMU's true mount is
    # the model's turned by these roll, pitch, yaw about the base axes [°], and its gyro reads (1 + scale) ω.
    mount_error_rpy_deg: list[float] = Field(default_factory=lambda: [0.0, 0.0, 0.0], min_length=3, max_length=3)
    gyro_scale_error: float = Field(0.0, gt=-0.5, lt=0.5)


class SimEncoderConfig(_Model):
    noise_rad: float = Field(1.0e-3, ge=0.0)
    resolution_rad: float = Field(2.0 * 3.141592653589793 / 2**14, ge=0.0)  # 0: no quantisation


class SimFootSensorConfig(_Model):
    """Pressure-like readings: offset + gain * normal load + noise, with timing jitter [s]."""

    offsets: list[float] = Field(default_factory=lambda: [5.0, -3.0, 8.0, 0.0])
    gains: list[float] = Field(default_factory=lambda: [1.0, 0.35, 0.8, 1.2])
    full_scale: float = Field(600.0, gt=0.0)
    noise: float = Field(8.0, ge=0.0)
    touchdown_jitter_s: float = Field(0.02, ge=0.0)  # std of early(-)/late(+) touchdown vs the plan
    liftoff_jitter_s: float = Field(0.02, ge=0.0)


class SlipConfig(_Model):
    """A stance foot sliding in the world by ``distance_m`` along ``direction`` at ``start_s``."""

    start_s: float = Field(ge=0.0)
    foot: str
    distance_m: float = Field(0.05, ge=0.0)
    duration_s: float = Field(0.1, gt=0.0)
    direction_xy: list[float] = Field(default_factory=lambda: [1.0, 0.0])


class WallConfig(_Model):
    """A wall from ``start_xy`` to ``end_xy`` [m] (its centre line), standing on z = 0."""

    kind: Literal["wall"]
    start_xy: list[float] = Field(min_length=2, max_length=2)
    end_xy: list[float] = Field(min_length=2, max_length=2)
    height_m: float = Field(3.0, gt=0.0)
    thickness_m: float = Field(0.2, gt=0.0)
    reflectivity: float = Field(0.5, ge=0.0, le=1.0)


class FloorConfig(_Model):
    """A horizontal rectangle at height ``z_m`` (``ceiling``: the same, seen from below), ``size_xy`` about ``center_xy``."""

    kind: Literal["floor", "ceiling"]
    center_xy: list[float] = Field(default_factory=lambda: [0.0, 0.0], min_length=2, max_length=2)
    size_xy: list[PositiveFloat] = Field(default_factory=lambda: [40.0, 40.0], min_length=2, max_length=2)
    z_m: float = 0.0
    reflectivity: float = Field(0.3, ge=0.0, le=1.0)


class BoxConfig(_Model):
    """A box: ``center`` [m] (x, y, z of its middle), ``size`` [m], turned by ``yaw_rad`` about z."""

    kind: Literal["box"]
    center: list[float] = Field(min_length=3, max_length=3)
    size: list[PositiveFloat] = Field(min_length=3, max_length=3)
    yaw_rad: float = 0.0
    reflectivity: float = Field(0.5, ge=0.0, le=1.0)


class CylinderConfig(_Model):
    """A vertical cylinder (pillar) on z = ``z0_m``: ``center_xy``, ``radius_m``, ``height_m``."""

    kind: Literal["cylinder"]
    center_xy: list[float] = Field(min_length=2, max_length=2)
    radius_m: float = Field(gt=0.0)
    height_m: float = Field(3.0, gt=0.0)
    z0_m: float = 0.0
    reflectivity: float = Field(0.5, ge=0.0, le=1.0)


class RampConfig(_Model):
    """A wedge rising from z = 0 to ``rise_m`` along its length: ``center_xy`` of its footprint,
    ``size_xy`` (length along the slope, width), uphill towards +x turned by ``yaw_rad``."""

    kind: Literal["ramp"]
    center_xy: list[float] = Field(min_length=2, max_length=2)
    size_xy: list[PositiveFloat] = Field(min_length=2, max_length=2)
    rise_m: float = Field(gt=0.0)
    yaw_rad: float = 0.0
    reflectivity: float = Field(0.5, ge=0.0, le=1.0)


PrimitiveConfig = Annotated[WallConfig | FloorConfig | BoxConfig | CylinderConfig | RampConfig, Field(discriminator="kind")]


class SimWorldConfig(_Model):
    """The 3D world the simulated LiDAR sees: primitives, a triangle mesh, or both.

    ``mesh`` is a PLY/OBJ/STL file (read with open3d), in world coordinates; a relative
    path in a YAML is resolved against that YAML's folder when the config is loaded.
    ``mesh_reflectivity`` applies to the whole mesh.
    """

    primitives: list[PrimitiveConfig] = Field(default_factory=list)
    mesh: str | None = None
    mesh_reflectivity: float = Field(0.5, ge=0.0, le=1.0)

    @model_validator(mode="after")
    def _not_empty(self) -> SimWorldConfig:
        if not self.primitives and self.mesh is None:
            raise ValueError("a world needs primitives or a mesh")
        return self


class SimLidarConfig(_Model):
    """A spinning multi-beam LiDAR; the defaults are a Velodyne VLP-16 at 10 Hz.

    ``rings`` beams evenly from ``elevation_min_deg`` to ``elevation_max_deg``, fired in
    the VLP-16's interleaved order ``firing_interval_s`` apart; the head turns clockwise
    (seen from above) by ``azimuth_step_deg`` per firing cycle, one turn per sweep, the
    sweep starting at ``start_azimuth_deg`` (180: the seam behind the sensor). Angles in
    degrees here because datasheets give them so. Each return: range + N(0,
    ``range_noise_m``), dropped with ``dropout_probability`` or outside
    [``min_range_m``, ``max_range_m``]; intensity 0-255 from the surface's reflectivity
    and the incidence angle (Lambertian), plus N(0, ``intensity_noise``).
    """

    rate_hz: float = Field(10.0, gt=0.0)
    rings: int = Field(16, ge=1)
    elevation_min_deg: float = -15.0
    elevation_max_deg: float = 15.0
    azimuth_step_deg: float = Field(0.2, gt=0.0)
    start_azimuth_deg: float = 180.0
    firing_interval_s: float = Field(2.304e-6, ge=0.0)  # VLP-16: one laser every 2.304 us within a 55.3 us cycle
    range_noise_m: float = Field(0.03, ge=0.0)
    min_range_m: float = Field(0.3, ge=0.0)
    max_range_m: float = Field(100.0, gt=0.0)
    dropout_probability: float = Field(0.01, ge=0.0, lt=1.0)
    intensity_noise: float = Field(2.0, ge=0.0)
    frame_id: str = "lidar"
    outages: list[tuple[float, float]] = Field(default_factory=list)  # (start [s], duration [s]): no scan then (a driver stall)

    @model_validator(mode="after")
    def _ranges(self) -> SimLidarConfig:
        if self.elevation_min_deg > self.elevation_max_deg or self.min_range_m >= self.max_range_m:
            raise ValueError("elevation_min_deg <= elevation_max_deg and min_range_m < max_range_m are needed")
        return self


class TagConfig(_Model):
    """An AprilTag in the world.

    ``size_m``: edge of the black border square (AprilTag's tag size); a white quiet zone
    one bit wide surrounds it. ``world_T_tag`` = [x, y, z [m], roll, pitch, yaw [rad]] (URDF
    roll-pitch-yaw) of the tag frame: origin at the tag centre, x right and y up as a viewer
    facing the tag sees it, z out of the face towards the viewer (OpenCV's
    SOLVEPNP_IPPE_SQUARE / ArUco marker frame). ``mapped``: whether the tag is in the map an
    estimator is given (unmapped tags are seen but unknown).
    """

    id: int = Field(ge=0, le=586)  # tag36h11 has 587 codes
    family: Literal["tag36h11"] = "tag36h11"
    size_m: float = Field(gt=0.0)
    world_T_tag: list[float] = Field(min_length=6, max_length=6)
    mapped: bool = True


class SimCameraConfig(_Model):
    """The simulated camera's imaging (its intrinsics and mount are ``robot.camera``).

    Images are 8-bit grey, rendered at ``supersample`` x the resolution where tags are and
    averaged down, scaled by ``exposure`` (1: the scene's nominal brightness), blurred by a
    Gaussian of ``blur_px`` [px], given white noise of ``noise_grey`` [grey levels], amplified
    by ``gain`` (signal and noise), clipped to 0-255 and encoded as ``format`` (``jpeg`` at
    ``jpeg_quality``). First image at 1/rate.
    """

    rate_hz: float = Field(30.0, gt=0.0)
    noise_grey: float = Field(2.0, ge=0.0)
    blur_px: float = Field(0.6, ge=0.0)
    exposure: float = Field(1.0, gt=0.0)
    gain: float = Field(1.0, gt=0.0)
    format: Literal["png", "jpeg"] = "png"
    jpeg_quality: int = Field(90, ge=1, le=100)
    supersample: int = Field(3, ge=1, le=8)
    frame_id: str = "camera"


class SimConfig(_Model):
    """The default: a Go1 trotting two laps of a 3 m square at 0.5 m/s (~24 m, 55 s)."""

    duration_s: float = Field(55.0, gt=0.0)
    standing_s: float = Field(2.0, ge=0.0)
    path: PathConfig = Field(default_factory=PathConfig)
    gait: GaitConfig = Field(default_factory=GaitConfig)
    rates: SimRatesConfig = Field(default_factory=SimRatesConfig)
    imu: SimImuConfig = Field(default_factory=SimImuConfig)
    encoders: SimEncoderConfig = Field(default_factory=SimEncoderConfig)
    foot_sensors: SimFootSensorConfig = Field(default_factory=SimFootSensorConfig)
    slips: list[SlipConfig] = Field(default_factory=list)
    # The feet are the URDF's collision spheres and roll without slipping in stance (the
    # Go1's, A1's, ANYmal's and Solo12's feet are spheres); false: point feet at the foot frame.
    rolling_feet: bool = True
    world: SimWorldConfig | None = None  # what the LiDAR sees (``world_file`` at the top of a YAML includes one)
    lidar: SimLidarConfig | None = None  # None: no /points
    camera: SimCameraConfig | None = None  # None: no camera streams
    tags: list[TagConfig] = Field(default_factory=list)  # what the camera sees
    seed: int = 0


class VariantConfig(_Model):
    """A named variant of a registered estimator, run beside it in the same ``compare``."""

    base: str  # the registered estimator (ekf, graph, batch, ...)
    lidar: bool = True  # false: the variant's front end and ekf never see the LiDAR
    camera: bool = True  # false: ... nor the camera's tags


class LidarConfig(_Model):
    """The LiDAR in the estimators (``frontend/lidar_stage.py``); unused when the log has no ``/points``.

    ``map``: a prior map (PLY/PCD, built by ``fgquad map``) to localise in; None: LiDAR
    odometry only (KISS-ICP scan-to-local-map increments between keyframes). The start
    in the map: ``init_map_T_base`` [x, y, z (m), roll, pitch, yaw (rad)] when the robot
    starts on a known spot, else global registration of the first scans.
    """

    enabled: bool = True
    map: str | None = None
    init_map_T_base: list[float] | None = Field(None, min_length=6, max_length=6)
    preprocess: LidarPreprocessConfig = Field(default_factory=LidarPreprocessConfig)
    registration: RegistrationConfig = Field(default_factory=RegistrationConfig)
    global_registration: GlobalRegistrationConfig = Field(default_factory=GlobalRegistrationConfig)
    gate: GateConfig = Field(default_factory=GateConfig)
    map_crop_radius_m: float = Field(12.0, gt=0.0)  # the map around the prediction that a scan is registered against
    # The map's own error, added to every scan-to-map covariance (the Hessian knows only the scan's
    # noise). A map from fgquad map carries its run's drift: on lidar_mapping the graph's keyframes
    # stay within ~±0.6 deg of the true yaw and ~3 cm (docs/lidar.md); lower both for a surveyed map.
    map_sigma_m: float = Field(0.03, gt=0.0)
    map_sigma_deg: float = Field(0.5, gt=0.0)
    latency_s: float | None = Field(None, ge=0.0)  # None: each scan's measured processing time, in log time
    # With a map, process the scans in a worker process beside the estimators (fgquad/lidar/worker.py);
    # a result is then due worker_latency_s (or latency_s) after its sweep end, or later if it took longer.
    worker: bool = True
    worker_latency_s: float = Field(0.1, gt=0.0)  # one sweep period: ~3x the measured processing (docs/lidar_speed.md)
    min_points: int = Field(100, ge=6)  # after preprocessing
    replay_history_s: float = Field(1.0, gt=0.0)  # how late a scan's pose may reach the ekf [s]
    odometry: bool = True  # KISS-ICP increments when there is no map
    odometry_voxel_m: float = Field(0.25, gt=0.0)
    kernel: Literal["huber", "cauchy"] | None = "huber"  # of the graph's LiDAR factors
    kernel_k: float = Field(1.345, gt=0.0)


class MappedTagConfig(_Model):
    """A tag of the tag map: ``world_T_tag`` in the map frame, [x, y, z [m], roll, pitch, yaw [rad]]
    or a row-major 4x4 (16 numbers), of the tag frame of :class:`TagConfig`; ``family`` and
    ``size_m`` default to the camera's."""

    id: int = Field(ge=0)
    family: str | None = None
    size_m: float | None = Field(None, gt=0.0)
    world_T_tag: list[float]

    @model_validator(mode="after")
    def _pose(self) -> MappedTagConfig:
        import numpy as np

        T = np.asarray(self.world_T_tag, float)
        if T.size not in (6, 16) or not np.all(np.isfinite(T)):
            raise ValueError(f"tag {self.id}: world_T_tag must be 6 finite numbers (x, y, z, roll, pitch, yaw) or a 4x4")
        if T.size == 16:
            R = T.reshape(4, 4)[:3, :3]
            if not (np.allclose(R.T @ R, np.eye(3), atol=1e-6) and np.linalg.det(R) > 0 and np.allclose(T[12:], [0, 0, 0, 1])):
                raise ValueError(f"tag {self.id}: world_T_tag is not a rigid transform (its 3x3 is not a rotation)")
        return self


class CameraConfig(_Model):
    """The camera's AprilTags in the estimators (``frontend/tag_stage.py``); unused without camera streams.

    ``tag_map``: the mapped tags (a list, or a YAML file holding one, relative paths against the
    working directory); None: no tag stage at all. One image in ``1 / rate_hz`` s is used, and a
    graph keyframe is put at its stamp. ``map_T_world`` is found from the first images that see
    mapped tags, once its standard deviations are under ``init_sigma_m`` and ``init_sigma_deg``.
    """

    enabled: bool = True
    tag_map: list[MappedTagConfig] | str | None = None
    family: str = "tag36h11"
    default_size_m: float = Field(0.16, gt=0.0)
    sigma_px: float = Field(1.0, gt=0.0)  # corner noise per axis [px]
    rate_hz: float = Field(10.0, gt=0.0)  # images used per second
    latency_s: float | None = Field(None, ge=0.0)  # None: each image's measured processing time, in log time
    gate_chi2: float = Field(27.856, gt=0.0)  # chi-square, 6 DoF, p = 0.9999
    max_reprojection_px: float = Field(3.0, gt=0.0)  # a tag reprojecting worse in the image's joint fit is dropped
    init_sigma_m: float = Field(0.005, gt=0.0)  # map_T_world is fixed once it is this certain
    init_sigma_deg: float = Field(0.2, gt=0.0)
    init_max_images: int = Field(30, ge=1)  # ... or after this many images with mapped tags
    replay_history_s: float = Field(1.0, gt=0.0)  # how late an image's pose may reach the ekf [s]
    kernel: Literal["huber", "cauchy"] | None = "huber"  # of the graph's tag factors
    kernel_k: float = Field(1.345, gt=0.0)
    landmarks: bool = False  # the unmapped tags as landmark variables of graph and batch

    @model_validator(mode="after")
    def _unique_ids(self) -> CameraConfig:
        if isinstance(self.tag_map, list):
            ids = [t.id for t in self.tag_map]
            twice = sorted({i for i in ids if ids.count(i) > 1})
            if twice:
                raise ValueError(f"tag id {twice[0]} is in the tag map twice")
        return self


class FrontendConfig(_Model):
    """The front end's fault handling (``frontend/frontend.py``)."""

    # An IMU interval longer than this many typical intervals (learnt from the stream, so
    # any rate works) is a gap: reported as a fault, never integrated across.
    max_imu_gap_samples: float = Field(10.0, gt=1.0)
    # While the IMU works, learn what the stance feet's yaw rate reads over the gyro's while
    # the robot steps (slip, kinematic error: about -2.6 deg/s on the real Go1 lap), and take
    # out as much of it as stands out of its noise when the legs bridge an IMU stall
    # (``frontend/bridge.py``, ``LegYawBias``).
    learn_leg_yaw_bias: bool = True


# ----------------------------------------------------------------------------- root


class FgquadConfig(_Model):
    """The root configuration."""

    robot: RobotConfig = Field(default_factory=RobotConfig)
    topics: TopicsConfig = Field(default_factory=TopicsConfig)
    imu_noise: ImuNoiseConfig = Field(default_factory=ImuNoiseConfig)
    calibration_uncertainty: CalibrationUncertaintyConfig = Field(default_factory=CalibrationUncertaintyConfig)
    init: InitConfig = Field(default_factory=InitConfig)
    contact: ContactConfig = Field(default_factory=ContactConfig)
    leg_odometry: LegOdometryConfig = Field(default_factory=LegOdometryConfig)
    frontend: FrontendConfig = Field(default_factory=FrontendConfig)
    lidar: LidarConfig = Field(default_factory=LidarConfig)
    camera: CameraConfig = Field(default_factory=CameraConfig)
    estimators: EstimatorsConfig = Field(default_factory=EstimatorsConfig)
    variants: dict[str, VariantConfig] = Field(default_factory=dict)
    eval: EvalConfig = Field(default_factory=EvalConfig)
    sim: SimConfig = Field(default_factory=SimConfig)


def deep_merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    """``override`` over ``base``: dicts merge key by key, anything else (lists too) replaces."""
    out = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def _read_yaml(path: Path) -> dict[str, Any]:
    try:
        data = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML ({exc.__class__.__name__})") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: top level must be a mapping")
    return data


def _resolve_mesh(world: Any, folder: Path) -> None:
    """A world's relative ``mesh`` path made absolute against the folder of the YAML that names it."""
    if isinstance(world, dict) and isinstance(world.get("mesh"), str):
        world["mesh"] = str((folder / world["mesh"]).resolve())


def _expand(path: Path) -> dict[str, Any]:
    """Read a YAML and resolve its ``robot_file`` and ``world_file`` includes (relative to the file).

    ``world_file`` loads a world YAML (a ``SimWorldConfig``) as ``sim.world`` before the
    file's own ``sim.world`` overrides; mesh paths resolve against the file naming them.
    """
    data = _read_yaml(path)
    sim = data.get("sim")
    if isinstance(sim, dict):
        _resolve_mesh(sim.get("world"), path.parent)
    world_file = data.pop("world_file", None)
    if world_file is not None:
        world_path = (path.parent / str(world_file)).resolve()
        world = _read_yaml(world_path)
        _resolve_mesh(world, world_path.parent)
        sim = data.get("sim") if isinstance(data.get("sim"), dict) else {}
        sim["world"] = deep_merge(world, sim.get("world") or {})
        data["sim"] = sim
    return include_robot_file(data, path.parent)


def include_robot_file(data: dict[str, Any], folder: Path) -> dict[str, Any]:
    """``data`` with its ``robot_file: PATH`` read into ``robot:``, under ``data``'s own ``robot:`` overrides.

    A URDF path in the robot YAML (one with a ``/`` or ending in ``.urdf``) resolves against
    that YAML's folder; any other ``urdf`` is an example-robot-data name and stays as it is.

    Args:
        data: a config dict; not changed.
        folder: what a relative ``robot_file`` is relative to.

    Raises:
        ConfigError: the robot YAML cannot be read.
    """
    out = dict(data)
    robot_file = out.pop("robot_file", None)
    if robot_file is None:
        return out
    robot_path = (folder / str(robot_file)).resolve()
    robot = _read_yaml(robot_path)
    urdf = robot.get("urdf")
    if isinstance(urdf, str) and ("/" in urdf or urdf.endswith(".urdf")):
        robot["urdf"] = str((robot_path.parent / urdf).resolve())
    out["robot"] = deep_merge(robot, out.get("robot") or {})
    return out


def _format_validation_error(exc: ValidationError, source: str) -> str:
    err = exc.errors()[0]
    where = ".".join(str(p) for p in err["loc"]) or "<root>"
    if err["type"] == "extra_forbidden":
        return f"{source}: unknown config key '{where}'"
    return f"{source}: {where}: {err['msg']}"


def load_config(path: str | Path | None = None, overrides: dict[str, Any] | None = None) -> FgquadConfig:
    """Build the root config from code defaults, an optional YAML file and overrides.

    Args:
        path: YAML file; None for the defaults.
        overrides: nested dict applied last.

    Raises:
        ConfigError: unreadable file, unknown key or invalid value.
    """
    data: dict[str, Any] = {}
    source = "defaults"
    if path is not None:
        data = _expand(Path(path))
        source = str(path)
    if overrides:
        data = deep_merge(data, overrides)
    try:
        return FgquadConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(_format_validation_error(exc, source)) from None


def simulated_robot(config: FgquadConfig) -> FgquadConfig:
    """``config`` for a log of fgquad's own simulator (``fgquad demo``): its robot is the URDF, so no calibration
    error to carry, unless the config sets ``calibration_uncertainty`` itself (configs/scenarios restate this)."""
    if "calibration_uncertainty" in config.model_fields_set:
        return config
    exact = CalibrationUncertaintyConfig(imu_tilt_sigma_deg=0.0, gyro_scale_sigma=0.0)
    return config.model_copy(update={"calibration_uncertainty": exact})


def write_resolved(config: FgquadConfig, out_dir: str | Path) -> Path:
    """Write the resolved config as ``config.yaml`` into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    target = out / "config.yaml"
    target.write_text(yaml.safe_dump(config.model_dump(mode="json"), sort_keys=False))
    return target
