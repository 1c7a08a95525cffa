"""Keyframes and their factors, built from the front end's typed samples.

Shared by the online fixed-lag smoother (``graph``) and the full-batch re-optimisation
(``batch``): both see the same keyframes, variables and factors.

Per keyframe k (stamp t_k, a multiple of the keyframe period in IMU time):

    variables  X(k) = world_T_imu, V(k) = world_v_imu, B(k) = IMU bias; one foothold
               L(e) per contact episode e of a foot
    factors    CombinedImuFactor (X, V, B)(k−1) → (X, V, B)(k)   (mean-value IMU samples)
               contact: X(k) → L(e) for every stance foot (forward kinematics, robust)
               slip: L(e) → L(e') when the front end flagged the foot slipping
               terrain (optional, flat ground): z of L(e) at the first footholds' height
               leg velocity on (X(k), V(k))
               (``leg_factor: track`` instead: every leg velocity of the interval into k on
               (X, V, B)(k−1), the IMU carrying the state to its time, and no leg velocity at k)
               standstill: X(k−1) → X(k) no motion, when the robot stood still in between
                 (the interval's last joint sample and ``STANDSTILL_FRACTION`` of them at a standstill);
                 else zero rate: the mean gyro over the interval's joint samples at a standstill is
                 the gyro part of B(k−1), as the ekf's zero-rate update takes it per joint sample
               priors on X, V, B at the first keyframe (or a rebuild), from the EKF
               LiDAR: the scan-to-map pose as a robust prior on X(k) at the scan's time;
               without a map, the scan-to-scan increment as a between on X(k') → X(k)
               tags: the base pose from an image's mapped AprilTags, a robust prior on X(k)
               at the image's stamp; with ``tag_landmarks``, a Pose3 T(i) per unmapped tag
               i and a robust between X(k) → T(i) for each image that sees it (the
               landmark kept in the smoother's window for the smoother's life)

With LiDAR, a keyframe is also closed at every announced sweep end (the first IMU sample
at or after it, so the keyframe is the scan's up to one IMU interval), and the periodic
keyframe waits for an announced scan that is due within half a period; the same at every
announced camera image (``request_keyframe``). A scan's or an image's result arrives after
its processing time: it is added to its keyframe if that is still pending, else handed
back for the smoother's next update (``pose_factors``).

The leg measurements of t_k arrive late: the kinematic sample is held back by the
front end's lift-off guard, the leg velocity by its differentiator. A keyframe is
therefore *closed* at t_k (its IMU interval ends there) and *ready* once the first
kinematic sample and the first leg velocity at or after t_k have arrived, or
``wait_s`` after t_k without them.

All vectors in the IMU frame (see ``factors``): the front end's base-frame kinematics
are moved by imu_T_base here.
"""

from __future__ import annotations

import logging
import math
from bisect import bisect_left
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, L, V, X

import factors
from factors.leg_velocity_track import (
    LegVelocityTrack,
    make_leg_velocity_track_factor,
    preintegrate_to,
    track_covariance,
)
from fgquad.estimators.base import StateEstimate
from fgquad.frontend.leg_velocity import KinematicSample, LegVelocity
from fgquad.frontend.samples import LidarPose, TagPose, TagSighting
from fgquad.frontend.static_init import (
    InitialState,
    floored_noise,
    static_gyro_bias_sigma,
)
from fgquad.geometry import quat_xyzw_from_matrix

if TYPE_CHECKING:
    from fgquad.estimators.ekf import ImuNavState
    from fgquad.frontend.samples import LegSample, LidarResult, TagResult
    from fgquad.robot import RobotModel

log = logging.getLogger(__name__)

# An interval between keyframes is a standstill when its last joint sample is (its joints were
# still over the last ``still_window_s``, as long as a keyframe interval) and this fraction of its
# samples are: the front end's speed test alone flickers at a standstill (5 % of the samples of the
# default simulation read above 0.02 m/s), and requiring all of them left 3 of the 10 standing
# intervals before the walk, so the gyro bias the static window left was barely corrected.
STANDSTILL_FRACTION = 0.8
ZERO_RATE_FLOOR = 1.0e-4  # [rad/s] under the zero-rate factor's standard deviation (the ekf's, ``LegOdometryEkf._standstill``),
# and times the interval under the standstill factor's rotation sigma (an interval longer than 0.1 s)
GAP_SPACINGS = 2.5  # a keyframe's leg velocity is across a gap when its neighbours are this many usual spacings apart
# (two samples or more missing: jittered stamps and one lost sample stay under it)


@dataclass
class NavGuess:
    """A navigation state of the IMU frame, as a guess or a smoothed value.

    Attributes:
        pose: world_T_imu.
        velocity: world_v_imu [m/s].
        bias: IMU bias (accel [m/s²], gyro [rad/s]; IMU frame).
    """

    pose: gtsam.Pose3
    velocity: np.ndarray
    bias: gtsam.imuBias.ConstantBias

    def nav_state(self) -> gtsam.NavState:
        return gtsam.NavState(self.pose, self.velocity)


@dataclass
class NavPriorCovariance:
    """Prior covariances in GTSAM's tangent spaces: pose (δθ, δt_body) 6x6, velocity 3x3, bias (accel, gyro) 6x6."""

    pose: np.ndarray
    velocity: np.ndarray
    bias: np.ndarray


@dataclass
class Keyframe:
    """One keyframe, from closing to ready.

    Attributes:
        index: k.
        stamp_s: t_k [s].
        guess: the initial value of X(k), V(k), B(k).
        pim: the IMU interval from the previous keyframe (None for the first).
        imu_omega: bias-corrected gyro at t_k, IMU frame [rad/s] (lever arm of the leg velocity).
        prior: priors on X, V, B (first keyframe, or a rebuild).
        kinematics: the first kinematic sample at or after t_k.
        leg: the leg velocity (base frame) and its covariance at t_k, slipping feet left out.
        factors, values, timestamps: what the keyframe adds to the graph (filled when ready).
    """

    index: int
    stamp_s: float
    guess: NavGuess
    pim: gtsam.PreintegratedCombinedMeasurements | None
    imu_omega: np.ndarray
    prior: NavPriorCovariance | None = None
    kinematics: KinematicSample | None = None
    leg: tuple[np.ndarray, np.ndarray] | None = None
    factors: gtsam.NonlinearFactorGraph = field(default_factory=gtsam.NonlinearFactorGraph)
    values: gtsam.Values = field(default_factory=gtsam.Values)
    timestamps: dict[int, float] = field(default_factory=dict)
    timed_out: bool = False
    prev_stamp_s: float | None = None  # t_(k-1)
    gyro_R: np.ndarray | None = None  # the gyro-integrated rotation at t_k (arbitrary origin)
    start_gyro_R: np.ndarray | None = None  # ... and at t_(k-1)
    displacement: LegDisplacement | None = None  # the preintegrated leg odometry of the interval into t_k
    standstill: bool = False  # the robot stood still over the whole interval into this keyframe
    zero_rate: tuple[np.ndarray, float] | None = None  # (mean gyro [rad/s], seconds) over the interval's standstill joint samples
    episode_flags: tuple[list[bool], list[bool]] | None = None  # (broken, slipped) per foot since the previous keyframe
    light: bool = False  # a leg-odometry sub-keyframe: IMU, leg odometry and standstill factors only (no kinematics or leg velocity)
    track: LegTrack | None = None  # the interval's IMU and leg velocities (``leg_factor: track``)


class LegTrack:
    """One keyframe interval's mean-value IMU samples and leg velocities (IMU point, IMU frame), for
    :mod:`factors.leg_velocity_track`: the bias the interval's preintegration starts from, per IMU sample
    (end stamp, length, ω, f), per leg velocity (time, velocity, covariance)."""

    def __init__(self, start_s: float, bias: np.ndarray) -> None:
        self.start_s = start_s
        self.bias = bias
        self.imu: list[tuple[float, float, np.ndarray, np.ndarray]] = []
        self.legs: list[tuple[float, np.ndarray, np.ndarray]] = []


class LegDisplacement:
    """Leg velocities integrated over one keyframe interval, in the frame of its first keyframe."""

    def __init__(self) -> None:
        self.delta_p = np.zeros(3)
        self.covariance = np.zeros((3, 3))
        self.covered_s = 0.0
        self.n = 0

    def add(self, R0: np.ndarray, R1: np.ndarray, v0: np.ndarray, v1: np.ndarray, cov: np.ndarray, dt: float) -> None:
        """A trapezoid: velocities v0, v1 (rotated by R0, R1 into the interval's frame) over dt."""
        self.add_displacement(0.5 * (R0 @ v0 + R1 @ v1) * dt, R0, R1, cov, dt)

    def add_displacement(self, delta_p: np.ndarray, R0: np.ndarray, R1: np.ndarray, cov: np.ndarray, dt: float) -> None:
        """A displacement (the interval's frame) over dt, its velocities' covariance ``cov`` (body frame,
        rotated by the mean of R0 and R1) counted as one trapezoid's."""
        R = 0.5 * (R0 + R1)
        self.delta_p += delta_p
        self.covariance += R @ cov @ R.T * (dt * dt)
        self.covered_s += dt
        self.n += 1


class KeyframeBuilder:
    """Turn the front end's results into keyframes with factors.

    Args:
        robot: kinematics and the IMU mount.
        pim_params: IMU preintegration parameters (``factors.make_preintegration_params``).
        keyframe_rate_hz: keyframes per second of IMU time.
        leg_odometry_substeps: states per keyframe interval: ``n - 1`` light keyframes between two keyframes
            carry only the IMU, the leg odometry and the standstill factors (built-in GTSAM factors: no
            kinematics, no leg velocity), so that the leg odometry is cut at ``n`` times the keyframe rate;
            1: none.
        keyframe_on_contact_events: also a keyframe when a foot's stance changes.
        keyframe_jitter: each interval is the period times 1 + jitter · u, u in [−1, 1) never repeating
            (:meth:`_interval`); 0: the fixed period; below 0.5, so that an interval stays longer than the
            half period within which a measurement is matched to a keyframe.
        wait_s: how long a closed keyframe waits for its leg measurements [s].
        encoder_sigma_rad: encoder noise for the kinematic covariance.
        kinematic_floor_m: per-axis model-error standard deviation of a foot position [m].
        contact_kernel, contact_kernel_k: robust kernel of the contact factors.
        slip_sigma_m: tie between a slipped foot's old and new foothold [m].
        leg_velocity: add the leg-velocity factor.
        leg_velocity_noise_scale: factor on the leg-velocity covariance.
        slip_handling: split the foothold of a foot the front end flags slipping, and leave
            it out of the leg velocity (else slips are ignored, only the robust kernel acts).
        leg_odometry: add the preintegrated leg-odometry factor between keyframes
            (``factors.leg_odometry``: every leg velocity, not one per keyframe).
        leg_odometry_noise_scale: factor on its covariance (the leg velocities are
            correlated over the differentiator window, so their independent sum is optimistic).
        leg_odometry_adaptive: also times the ekf's online leg-noise factor (``on_leg``'s
            ``leg_noise_factor``: what the innovations say the legs are worth on this robot and log).
        leg_factor: how the leg odometry's velocities enter: ``"odometry"``, one displacement between
            two states (``factors.leg_odometry``), with the leg-velocity factor at each keyframe; ``"track"``,
            each velocity a measurement of the velocity the IMU carries from the interval's first state
            (``factors.leg_velocity_track``: the ekf's measurement model), no leg-velocity factor (its sample
            is one of them). Both need ``leg_odometry``.
        leg_track_noise_scale: factor on the track's leg covariances (times the ekf's online factor with
            ``leg_odometry_adaptive``).
        leg_odometry_min_coverage: the fraction of the interval the leg velocities must cover (the
            displacement of an uncovered part is missing from the factor, not in its covariance: a
            gap in the leg velocities longer than ``MAX_GAP_S`` over 15 ms of an interval at 0.6 m/s
            left it 9 mm short, 20σ; so nearly all of it).
        standstill_sigmas: (rotation [rad], translation [m]) of the zero-motion factor between
            keyframes when the robot stood still over the interval (the graph's version of
            the ekf's zero-rate update); None: off.
        terrain_sigma_m: flat ground: every new foothold's height tied to that of the first
            footholds by a robust prior of this standard deviation [m]; None: off.
        lidar_kernel, lidar_kernel_k: robust kernel of the LiDAR pose factors.
        tag_kernel, tag_kernel_k: robust kernel of the tag pose factors.
        tag_landmarks: the unmapped tags' sightings as landmarks (with ``base_T_camera``, the camera mount).
    """

    MAX_GAP_S = 0.1  # the longest span of missing leg velocities the leg odometry interpolates over [s]
    GYRO_HISTORY_S = 2.0  # how far back leg velocities look up the gyro-integrated rotation [s] (they are ~30 ms late)

    def __init__(
        self,
        robot: RobotModel,
        pim_params: gtsam.PreintegrationCombinedParams,
        keyframe_rate_hz: float = 10.0,
        keyframe_on_contact_events: bool = False,
        leg_odometry_substeps: int = 1,
        keyframe_jitter: float = 0.0,
        wait_s: float = 0.1,
        encoder_sigma_rad: float = 1.0e-3,
        kinematic_floor_m: float = 0.003,
        contact_kernel: str | None = "huber",
        contact_kernel_k: float = 1.345,
        slip_sigma_m: float = 0.05,
        leg_velocity: bool = True,
        leg_velocity_noise_scale: float = 1.0,
        standstill_sigmas: tuple[float, float] | None = (1.0e-5, 1.0e-3),
        slip_handling: bool = True,
        leg_odometry: bool = True,
        leg_odometry_noise_scale: float = 2.0,
        leg_odometry_adaptive: bool = True,
        leg_odometry_min_coverage: float = 0.99,
        leg_factor: str = "odometry",
        leg_track_noise_scale: float = 1.0,
        terrain_sigma_m: float | None = None,
        lidar_kernel: str | None = "huber",
        lidar_kernel_k: float = 1.345,
        tag_kernel: str | None = "huber",
        tag_kernel_k: float = 1.345,
        tag_landmarks: bool = False,
        base_T_camera: np.ndarray | None = None,
    ) -> None:
        self.robot = robot
        self.pim_params = pim_params
        if leg_odometry_substeps < 1:
            raise ValueError("leg_odometry_substeps must be at least 1")
        self.full_period_s = 1.0 / keyframe_rate_hz  # between keyframes with kinematics and leg velocity
        self.substeps = int(leg_odometry_substeps)
        self.period_s = self.full_period_s / self.substeps  # between states (light keyframes included)
        self._last_full_s = -math.inf  # the last keyframe that was not light
        if not 0.0 <= keyframe_jitter < 0.5:  # an interval stays longer than the half period _near_after matches within
            raise ValueError("keyframe_jitter must be in [0, 0.5)")
        self.jitter = keyframe_jitter
        self._interval_s = self._interval(0)  # the open interval's length: the next keyframe is due after it
        self.on_contact_events = keyframe_on_contact_events
        self.wait_s = wait_s
        self.encoder_sigma = encoder_sigma_rad
        self.floor = kinematic_floor_m
        self.kernel, self.kernel_k = contact_kernel, contact_kernel_k
        self.slip_sigma = slip_sigma_m
        self.use_leg_velocity = leg_velocity
        self.leg_velocity_scale = leg_velocity_noise_scale
        self.slip_handling = slip_handling
        self.use_leg_odometry = leg_odometry
        self.leg_odometry_scale = leg_odometry_noise_scale
        self.leg_odometry_adaptive = leg_odometry_adaptive
        self._leg_noise_factor = 1.0  # the ekf's, at the latest leg sample
        self.leg_odometry_min_coverage = leg_odometry_min_coverage
        if leg_factor not in ("odometry", "track"):
            raise ValueError(f"leg_factor must be 'odometry' or 'track', got {leg_factor!r}")
        self.leg_track = leg_factor == "track" and leg_odometry  # (the track is a way of taking the leg odometry)
        self.leg_track_scale = leg_track_noise_scale
        self._open_track: LegTrack | None = None
        self.terrain_sigma = terrain_sigma_m
        self.ground_z: float | None = None  # the first footholds' height (flat ground)
        # (t, gyro-integrated R, ω, the mean specific force of the interval ending at t) per IMU sample, GYRO_HISTORY_S
        self._gyro: deque[tuple[float, np.ndarray, np.ndarray, np.ndarray]] = deque()
        self._gyro_R = np.eye(3)
        self._last_closed_gyro_R = np.eye(3)
        self._bias_gyro = np.zeros(3)
        self._open_displacement = LegDisplacement()
        self._last_leg: tuple[float, np.ndarray, np.ndarray, np.ndarray] | None = None  # (t, gyro R, imu_v, imu_cov)
        self._leg_dt: float | None = None  # the usual spacing of the leg velocities [s]
        self.standstill_sigmas = None if standstill_sigmas is None else [standstill_sigmas[0]] * 3 + [standstill_sigmas[1]] * 3
        self.base_R_imu = np.asarray(robot.base_R_imu, float)
        self.imu_R_base = self.base_R_imu.T
        self.base_p_imu = np.asarray(robot.base_p_imu, float)
        self._p_imu = self.base_p_imu.tolist()
        self.n_feet = len(robot.foot_names)
        self.foot_names = list(robot.foot_names)
        self.pim: gtsam.PreintegratedCombinedMeasurements | None = None  # the open interval since the last keyframe
        self.pending: deque[Keyframe] = deque()
        self.last_stamp_s: float | None = None  # t of the last closed keyframe
        self.next_index = 0
        self._next_foothold = 0
        self._episode: list[int | None] = [None] * self.n_feet  # active foothold key per foot
        self._broken = [True] * self.n_feet  # left stance (or history restarted) since the last keyframe's sample
        self._slipped = [False] * self.n_feet  # flagged slipping since the last keyframe's sample
        self._still = [0, 0, False]  # since the last keyframe closed: joint samples at a standstill, all of them, the latest's flag
        self._rate = [np.zeros(3), 0.0]  # gyro sum · dt and seconds since the last joint sample
        self._still_rate = [np.zeros(3), 0.0]  # ... over the joint samples at a standstill since the last keyframe closed
        self._seen_sample: KinematicSample | None = None
        self._seen_leg: LegVelocity | None = None
        self._seen_fused: tuple[float, tuple[np.ndarray, np.ndarray] | None] | None = None
        self._last_stance: np.ndarray | None = None
        self._contact_event = False
        self.lidar_kernel, self.lidar_kernel_k = lidar_kernel, lidar_kernel_k
        self.tag_kernel, self.tag_kernel_k = tag_kernel, tag_kernel_k
        self.tag_landmarks = tag_landmarks
        # tag id -> the keyframe whose values hold its landmark variable, in the current segment
        self._landmarks: dict[int, int] = {}
        self._landmark_segment = 0  # a new segment (restart) gets new landmark keys: batch keeps the old ones
        self._scan_ends: deque[float] = deque()  # announced sweep ends without a keyframe yet
        self._scan_keyframes: dict[float, int] = {}  # sweep end -> keyframe index
        self._imu_T_base = gtsam.Pose3(gtsam.Rot3(self.imu_R_base), -self.imu_R_base @ self.base_p_imu)
        self._imu_T_camera = self._imu_T_base.compose(gtsam.Pose3(np.eye(4) if base_T_camera is None else np.asarray(base_T_camera, float)))
        self.counters: dict[str, int] = {
            "keyframes": 0, "contact_factors": 0, "footholds": 0, "slip_splits": 0,
            "leg_velocity_factors": 0, "keyframes_without_kinematics": 0, "keyframes_without_leg_velocity": 0,
            "standstill_factors": 0, "zero_rate_factors": 0, "leg_odometry_factors": 0, "keyframes_without_leg_odometry": 0,
            "terrain_factors": 0, "lidar_pose_factors": 0, "lidar_between_factors": 0, "lidar_results_without_keyframe": 0,
            "leg_velocity_across_gap": 0,  # keyframes in a gap of the leg velocities: no velocity factor (of keyframes_without_leg_velocity)
            "light_keyframes": 0,  # leg-odometry sub-keyframes (of keyframes)
            "keyframe_requests_dropped": 0,  # scans and images announced at a time no keyframe has (an IMU gap, stall)
        }  # and tag_pose_factors, tag_results_without_keyframe once there are tag results

    # ------------------------------------------------------------------ IMU

    @property
    def gyro_noise(self) -> float:
        """The preintegration's white gyro noise density [rad/s/√Hz] (after :meth:`floor_imu_noise`)."""
        return math.sqrt(float(self.pim_params.getGyroscopeCovariance()[0, 0]))

    def floor_imu_noise(self, init: InitialState | None) -> bool:
        """Raise the preintegration's white-noise densities to what the IMU showed at rest (never lower them);
        whether either was raised (:func:`fgquad.frontend.static_init.floored_noise`)."""
        p = self.pim_params
        gyro, accel = self.gyro_noise, math.sqrt(float(p.getAccelerometerCovariance()[0, 0]))
        gyro_f, accel_f, floored = floored_noise(gyro, accel, init)
        if floored:
            log.warning("graph: IMU noise below what the IMU shows at rest (gyro %.2g -> %.2g rad/s/sqrt(Hz), accel %.2g -> "
                        "%.2g m/s^2/sqrt(Hz)): using the latter", gyro, gyro_f, accel, accel_f)
            p.setGyroscopeCovariance(np.eye(3) * gyro_f**2)
            p.setAccelerometerCovariance(np.eye(3) * accel_f**2)
            self.counters["imu_noise_floored"] = 1
        return floored

    def start_prior(
        self, state: ImuNavState, init: InitialState | None, gyro_bias_prior_sigma: float
    ) -> tuple[NavGuess, NavPriorCovariance]:
        """The first keyframe's guess and priors (``graph`` and ``batch``): the preintegration's noise floored at
        what the IMU showed at rest, then the ekf's state and marginals with the gyro bias's σ what the static
        window determined, never more than ``gyro_bias_prior_sigma`` (:func:`static_gyro_bias_sigma`)."""
        self.floor_imu_noise(init)
        return prior_from_ekf(state, static_gyro_bias_sigma(self.gyro_noise, init, gyro_bias_prior_sigma))

    def restart(self, stamp_s: float, guess: NavGuess, prior: NavPriorCovariance, imu_omega: np.ndarray) -> None:
        """Start (or start again) with a first keyframe at ``stamp_s`` carrying priors."""
        self.pending.clear()
        self._episode = [None] * self.n_feet
        self._broken = [True] * self.n_feet
        self._slipped = [False] * self.n_feet
        self._open_displacement = LegDisplacement()
        self._scan_keyframes.clear()
        self._rate = [np.zeros(3), 0.0]
        while self._scan_ends and self._scan_ends[0] < stamp_s - 1e-9:  # in the IMU gap or stall (or before the start):
            self._scan_ends.popleft()  # no keyframe has its time; the result will count as without a keyframe
            self.counters["keyframe_requests_dropped"] += 1
        self._landmarks.clear()
        self._landmark_segment += 1
        self._close(stamp_s, guess, imu_omega, pim=None, prior=prior)

    def integrate(self, stamp_s: float, omega_mean: np.ndarray, f_mean: np.ndarray, dt: float, omega: np.ndarray) -> None:
        """One IMU interval of mean-value samples (IMU frame) ending at ``stamp_s`` into the open interval;
        ``omega`` is the gyro sample at ``stamp_s``."""
        self.pim.integrateMeasurement(f_mean, omega_mean, dt)
        if self._open_track is not None:
            self._open_track.imu.append((stamp_s, dt, omega_mean, f_mean))
        rate = self._rate
        rate[0] = rate[0] + omega_mean * dt
        rate[1] += dt
        if self.use_leg_odometry:
            self._gyro_R = self._gyro_R @ gtsam.Rot3.Expmap((omega_mean - self._bias_gyro) * dt).matrix()
            hist = self._gyro
            hist.append((stamp_s, self._gyro_R, omega - self._bias_gyro, f_mean))
            while stamp_s - hist[0][0] > self.GYRO_HISTORY_S:
                hist.popleft()

    def keyframe_due(self, stamp_s: float) -> bool:
        if self.last_stamp_s is None:
            return False
        scans = self._scan_ends
        while scans and scans[0] <= self.last_stamp_s + 1e-9:  # ended before the last keyframe: that keyframe is its
            self._scan_keyframes[scans.popleft()] = self.next_index - 1
        if scans and scans[0] <= stamp_s + 1e-9:
            return True
        elapsed = stamp_s - self.last_stamp_s
        if elapsed >= self._interval_s - 1e-9:
            return not (scans and scans[0] <= stamp_s + 0.5 * self.period_s)  # a scan's keyframe is due soon: wait for it
        return self._contact_event and elapsed >= 0.25 * self.period_s

    # ------------------------------------------------------------------ LiDAR

    def on_scan(self, end_s: float) -> None:
        """A sweep ending at ``end_s`` was announced: a keyframe will be closed there."""
        if not self._scan_ends or end_s > self._scan_ends[-1]:
            self._scan_ends.append(end_s)

    def request_keyframe(self, stamp_s: float) -> None:
        """A camera image at ``stamp_s`` was announced: a keyframe will be closed there (in time order
        with the announced sweep ends)."""
        ends = self._scan_ends
        i = bisect_left(ends, stamp_s)
        if i == len(ends) or ends[i] != stamp_s:
            ends.insert(i, stamp_s)

    def lidar_factors(self, result: LidarResult) -> gtsam.NonlinearFactorGraph | None:
        """The factors of a scan's result (:meth:`pose_factors`)."""
        return self.pose_factors(result)

    def pose_factors(self, result: LidarResult | TagResult) -> gtsam.NonlinearFactorGraph | None:
        """The factors of a scan's or an image's result: added to its keyframe if still pending (returns
        None), else returned for the caller to add to the graph with its next update."""
        if isinstance(result, TagSighting):
            return self._landmark_factor(result) if self.tag_landmarks else None
        if isinstance(result, TagPose):
            k = self._scan_keyframes.get(result.stamp_s)
            if k is None:
                self.counters["tag_results_without_keyframe"] = self.counters.get("tag_results_without_keyframe", 0) + 1
                return None
            world_T_imu = gtsam.Pose3(result.world_T_base).compose(self._imu_T_base.inverse())
            Ad = self._imu_T_base.AdjointMap()
            factor = factors.make_pose_prior_factor(X(k), world_T_imu, Ad @ result.covariance @ Ad.T, self.tag_kernel, self.tag_kernel_k)
            self.counters["tag_pose_factors"] = self.counters.get("tag_pose_factors", 0) + 1
        elif isinstance(result, LidarPose):
            k = self._scan_keyframes.get(result.stamp_s)
            if k is None:
                self.counters["lidar_results_without_keyframe"] += 1
                return None
            world_T_imu = gtsam.Pose3(result.world_T_base).compose(self._imu_T_base.inverse())
            Ad = self._imu_T_base.AdjointMap()
            factor = factors.make_pose_prior_factor(X(k), world_T_imu, Ad @ result.covariance @ Ad.T, self.lidar_kernel, self.lidar_kernel_k)
            self.counters["lidar_pose_factors"] += 1
        else:
            k, k0 = self._scan_keyframes.get(result.stamp_s), self._scan_keyframes.get(result.previous_s)
            if k is None or k0 is None or k0 >= k:
                self.counters["lidar_results_without_keyframe"] += 1
                return None
            imu0_T_imu1 = self._imu_T_base.compose(gtsam.Pose3(result.delta)).compose(self._imu_T_base.inverse())
            Ad = self._imu_T_base.AdjointMap()
            factor = factors.make_pose_between_factor((X(k0), X(k)), imu0_T_imu1, Ad @ result.covariance @ Ad.T, self.lidar_kernel, self.lidar_kernel_k)
            self.counters["lidar_between_factors"] += 1
        graph = gtsam.NonlinearFactorGraph()
        graph.add(factor)
        for kf in self.pending:
            if kf.index == k:
                kf.factors.push_back(graph)
                return None
        return graph

    def landmark_key(self, tag_id: int) -> int:
        """The key of tag ``tag_id``'s landmark in the current segment."""
        return gtsam.symbol("t", self._landmark_segment * 100_000 + tag_id)

    def _landmark_factor(self, sighting: TagSighting) -> gtsam.NonlinearFactorGraph | None:
        """X(k) → T(i) for an unmapped tag seen at keyframe k; a new landmark is started only on a pending keyframe."""
        k = self._scan_keyframes.get(sighting.stamp_s)
        pending = next((kf for kf in self.pending if kf.index == k), None)
        holder = self._landmarks.get(sighting.tag_id)
        # (a sighting before the keyframe that brings its landmark, arrived after it: a factor on a variable
        # the smoother would not have yet)
        if k is None or (holder is None and pending is None) or (holder is not None and holder > k):
            self.counters["tag_sightings_unused"] = self.counters.get("tag_sightings_unused", 0) + 1
            return None
        key = self.landmark_key(sighting.tag_id)
        imu_T_tag = self._imu_T_camera.compose(gtsam.Pose3(sighting.camera_T_tag))
        if holder is None:
            pending.values.insert(key, pending.guess.pose.compose(imu_T_tag))
            self._landmarks[sighting.tag_id] = pending.index
            self.counters["tag_landmarks"] = self.counters.get("tag_landmarks", 0) + 1
        graph = gtsam.NonlinearFactorGraph()
        graph.add(factors.make_pose_between_factor((X(k), key), imu_T_tag, sighting.covariance, self.tag_kernel, self.tag_kernel_k))
        self.counters["tag_landmark_factors"] = self.counters.get("tag_landmark_factors", 0) + 1
        if pending is not None:
            pending.factors.push_back(graph)
            return None
        return graph

    def keyframe_index_of(self, stamp_s: float) -> int | None:
        """The keyframe closed for the sweep ending (or the image taken) at ``stamp_s``."""
        return self._scan_keyframes.get(stamp_s)

    def close_keyframe(self, stamp_s: float, guess: NavGuess, imu_omega: np.ndarray) -> Keyframe:
        """End the open IMU interval at ``stamp_s``: a new keyframe, pending until its leg measurements arrive."""
        return self._close(stamp_s, guess, imu_omega, pim=self.pim, prior=None)

    def _close(
        self, stamp_s: float, guess: NavGuess, imu_omega: np.ndarray,
        pim: gtsam.PreintegratedCombinedMeasurements | None, prior: NavPriorCovariance | None,
    ) -> Keyframe:
        kf = Keyframe(self.next_index, stamp_s, guess, pim, np.asarray(imu_omega, float), prior)
        requested = False
        while self._scan_ends and self._scan_ends[0] <= stamp_s + 1e-9:
            self._scan_keyframes[self._scan_ends.popleft()] = kf.index
            requested = True
        # light: between keyframes, neither the first nor one a scan, an image or a contact event asked for
        kf.light = (pim is not None and not requested and not self._contact_event
                    and stamp_s - self._last_full_s < self.full_period_s - 0.5 * self.period_s)
        if not kf.light:
            self._last_full_s = stamp_s
        kf.prev_stamp_s, kf.gyro_R = self.last_stamp_s if pim is not None else None, self._gyro_R
        kf.start_gyro_R, self._last_closed_gyro_R = self._last_closed_gyro_R, self._gyro_R
        kf.displacement, self._open_displacement = self._open_displacement, LegDisplacement()
        if self.leg_track:
            kf.track, self._open_track = self._open_track, LegTrack(stamp_s, np.asarray(guess.bias.vector(), float))
        self._bias_gyro = np.asarray(guess.bias.gyroscope(), float)
        self.next_index += 1
        flagged, total, latest = self._still
        kf.standstill = pim is not None and latest and total > 0 and flagged >= STANDSTILL_FRACTION * total
        self._still = [0, 0, False]
        rate_sum, rate_s = self._still_rate
        kf.zero_rate = (rate_sum / rate_s, rate_s) if pim is not None and rate_s > 0.0 else None
        self._still_rate = [np.zeros(3), 0.0]
        self.pending.append(kf)
        self.pim = gtsam.PreintegratedCombinedMeasurements(self.pim_params, guess.bias)
        self.last_stamp_s = stamp_s
        self._interval_s = self._interval(kf.index + 1)
        self._contact_event = False
        self.counters["keyframes"] += 1
        return kf

    def _interval(self, k: int) -> float:
        """The length of the interval that keyframe ``k`` closes: the period times 1 + jitter · u_k, u_k in [−1, 1) from
        the golden-ratio sequence (deterministic, evenly spread, never periodic).

        Periodic keyframes lock onto a periodic gait: with the trot's pair switch every 0.3 s and a keyframe
        every 0.1 s, every touchdown falls at the same place in its interval, and whatever error the factors
        make at that gait phase adds up instead of averaging over the phases.
        """
        u = 2.0 * ((k * _GOLDEN) % 1.0) - 1.0
        return self.period_s * (1.0 + self.jitter * u)

    # ------------------------------------------------------------------ joints

    def on_leg(self, leg_sample: LegSample, slipping_feet: frozenset[str], leg_noise_factor: float = 1.0,
               velocity_rejected: bool = False) -> None:
        """Take the front end's result of one joint sample, with the feet the ekf's slip test left out,
        the ekf's online leg-noise factor (``LegOdometryEkf.leg_noise_factor``) and whether the ekf's
        χ² gate left out its velocity.

        A gated-out velocity is left out here too, as if every stance foot slipped (the leg
        odometry bridges it from its neighbours): the gate saw it disagree with the state beyond
        both covariances, the evidence the slip test uses per foot. With the slip test made 10x
        lenient (2.5 m/s) on the real lap, the ekf's gate still rejected 2426 leg samples but the
        graph integrated them, and ended 0.28 m off (ATE 0.33 m); leaving them out: 0.10 m.

        A keyframe takes the kinematics and the leg velocity of its own time t_k,
        interpolated linearly between the samples either side of it (the samples are
        2.5 ms apart at 400 Hz, but the vertical velocity of a trot changes by ~1 cm/s
        in that time, which the keyframes, sampling the gait at a few fixed phases,
        would otherwise see as a bias).
        """
        self._leg_noise_factor = leg_noise_factor
        still = self._still
        still[0] += leg_sample.standstill
        still[1] += 1
        still[2] = leg_sample.standstill
        if leg_sample.standstill:  # the gyro since the previous joint sample read the bias alone
            self._still_rate[0] = self._still_rate[0] + self._rate[0]
            self._still_rate[1] += self._rate[1]
        self._rate = [np.zeros(3), 0.0]
        sample = leg_sample.kinematics
        if sample is not None and sample is not self._seen_sample:
            before, self._seen_sample = self._seen_sample, sample
            self._track_episodes(sample, slipping_feet)
            for kf in self.pending:
                if not kf.light and kf.kinematics is None and _near_after(sample.stamp_s, kf.stamp_s, self.full_period_s):
                    kf.kinematics = _interpolate_kinematics(before, sample, kf.stamp_s)
                    self._freeze_episode_flags(kf)
                    break
        leg = leg_sample.velocity
        if leg is not None and leg is not self._seen_leg:
            self._seen_leg = leg
            t = leg.stamp_s - leg.delay_s
            fused = None if velocity_rejected else _fuse_without(leg, slipping_feet if self.slip_handling else frozenset())
            before, self._seen_fused = self._seen_fused, (t, fused)
            if self.use_leg_odometry:
                (self._track_leg if self.leg_track else self._integrate_leg)(t, self._seen_fused[1])
            for kf in self.pending:
                if not kf.light and kf.leg is None and _near_after(t, kf.stamp_s, self.full_period_s):
                    if before is not None and self._leg_dt is not None and t - before[0] > GAP_SPACINGS * self._leg_dt:
                        kf.leg = _ACROSS_GAP  # a straight line across a gap misses the touchdown's fall and rise
                        self.counters["leg_velocity_across_gap"] += 1
                    else:
                        kf.leg = _interpolate_velocity(before, self._seen_fused, kf.stamp_s)
                    break

    def _integrate_leg(self, t: float, fused: tuple[np.ndarray, np.ndarray] | None) -> None:
        """Add the span from the previous leg velocity to this one (of time ``t``) to the displacement
        of the interval(s) it overlaps, by the trapezoidal rule.

        Leg velocities are missing at some gait phases (no foot qualifies around a
        touchdown); a span over such a gap (up to ``MAX_GAP_S``) is interpolated, with its
        covariance inflated by the number of samples it stands for.
        """
        if fused is None:
            return  # every stance foot slipping: the span is bridged from the last good velocity to the next
        at = self._gyro_at(t)
        if at is None:
            return
        prev = self._last_leg
        R_t, omega = at
        imu_v, imu_cov = self._to_imu(fused, omega)
        self._last_leg = (t, R_t, imu_v, imu_cov)
        if prev is None or not t > prev[0] or t - prev[0] > self.MAX_GAP_S:
            return
        t_prev, R_prev, v_prev, cov_prev = prev
        span_dt = t - t_prev
        if self._leg_dt is None or span_dt < 1.5 * self._leg_dt:
            self._leg_dt = span_dt if self._leg_dt is None else 0.9 * self._leg_dt + 0.1 * span_dt
        inflation = max(1.0, span_dt / self._leg_dt)
        cov = 0.5 * inflation * (cov_prev + imu_cov)
        bridge = imu_shaped_bridge(self._gyro, t_prev, t, R_prev @ v_prev, R_t @ imu_v) if inflation > 1.5 else None
        spans = [(kf.prev_stamp_s, kf.stamp_s, kf) for kf in self.pending if kf.prev_stamp_s is not None]
        spans.append((self.last_stamp_s, float("inf"), None))
        for start, end, kf in spans:
            lo, hi = max(t_prev, start), min(t, end)
            if hi <= lo:
                continue
            acc = self._open_displacement if kf is None else kf.displacement
            start_R = self._last_closed_gyro_R if kf is None else kf.start_gyro_R
            R0, R1 = start_R.T @ R_prev, start_R.T @ R_t
            if bridge is None:
                if lo == t_prev and hi == t:
                    acc.add(R0, R1, v_prev, imu_v, cov, hi - lo)
                else:  # the part of a span on one side of a keyframe: the trapezoid of its own ends' velocities
                    u0, u1 = R0 @ v_prev, R1 @ imu_v
                    w = (0.5 * (lo + hi) - t_prev) / span_dt  # the mean of the two ends' interpolation weights
                    acc.add_displacement((u0 + w * (u1 - u0)) * (hi - lo), R0, R1, cov, hi - lo)
            else:  # the gap's displacement from the bridged velocities; the covariance as one trapezoid's
                acc.add_displacement(start_R.T @ _integrate_piecewise_linear(*bridge, lo, hi), R0, R1, cov, hi - lo)

    def _track_leg(self, t: float, fused: tuple[np.ndarray, np.ndarray] | None) -> None:
        """``leg_factor: track``: the leg velocity of time ``t`` into the interval it falls in, moved to the IMU
        point and frame (its lever arm with the gyro at ``t``) and its covariance scaled."""
        if fused is None:
            return  # every stance foot slipping, or the ekf's gate left it out: the IMU carries the velocity
        at = self._gyro_at(t)
        if at is None:
            return
        imu_v, imu_cov = self._to_imu(fused, at[1])
        imu_cov = self.leg_track_scale * (self._leg_noise_factor if self.leg_odometry_adaptive else 1.0) * imu_cov
        self._last_leg = (t, at[0], imu_v, imu_cov)
        track = self._open_track if self.last_stamp_s is not None and t > self.last_stamp_s else None
        if track is None:
            track = next((kf.track for kf in self.pending if kf.track is not None and kf.track.start_s < t <= kf.stamp_s), None)
        if track is not None:
            track.legs.append((t, imu_v, imu_cov))

    def _to_imu(self, fused: tuple[np.ndarray, np.ndarray], imu_omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A base velocity and its covariance (base frame) as the IMU point's velocity in the IMU frame, the lever
        arm with the IMU-frame rate ``imu_omega``: imu_R_base (v + ω × base_p_imu), imu_R_base Σ base_R_imu."""
        base_v, cov = fused
        return self.imu_R_base @ (base_v + self._lever_velocity(imu_omega)), self.imu_R_base @ cov @ self.imu_R_base.T

    def _lever_velocity(self, imu_omega: np.ndarray) -> np.ndarray:
        """base ω × base_p_imu (base frame), with ω the IMU-frame rate: the IMU point's velocity relative to the base's."""
        (wx, wy, wz), (rx, ry, rz) = (self.base_R_imu @ imu_omega).tolist(), self._p_imu
        return np.array((wy * rz - wz * ry, wz * rx - wx * rz, wx * ry - wy * rx))  # np.cross costs ~10x on 3-vectors

    def _gyro_at(self, t: float) -> tuple[np.ndarray, np.ndarray] | None:
        """(gyro-integrated rotation, bias-corrected ω) of the IMU sample nearest ``t``."""
        hist = self._gyro
        if not hist or t < hist[0][0] - 0.01:
            return None
        k = bisect_left(hist, t, key=_first)
        if k >= len(hist):
            k = len(hist) - 1
        elif k > 0 and t - hist[k - 1][0] < hist[k][0] - t:
            k -= 1
        return hist[k][1], hist[k][2]

    def _track_episodes(self, sample: KinematicSample, slipping_feet: frozenset[str]) -> None:
        stance = sample.stance
        for i in range(self.n_feet):
            if not stance[i] or not sample.contiguous:
                self._broken[i] = True
        for foot in slipping_feet if self.slip_handling else ():
            self._slipped[self.foot_names.index(foot)] = True
        if self._last_stance is not None and not np.array_equal(stance, self._last_stance):
            self._contact_event = self.on_contact_events
        self._last_stance = np.array(stance, bool)

    def _freeze_episode_flags(self, kf: Keyframe) -> None:
        kf.episode_flags = (list(self._broken), list(self._slipped))
        self._broken = [False] * self.n_feet
        self._slipped = [False] * self.n_feet

    # ------------------------------------------------------------------ ready keyframes

    def ready(self, now_s: float) -> list[Keyframe]:
        """Keyframes whose measurements are in (or timed out), in order, with their factors built."""
        out = []
        while self.pending:
            kf = self.pending[0]
            complete = ((kf.light or (kf.kinematics is not None and (kf.leg is not None or not self.use_leg_velocity)))
                        and (not self.use_leg_odometry or self._leg_odometry_reached(kf.stamp_s)))
            if not complete and now_s - kf.stamp_s < self.wait_s:
                break
            kf.timed_out = not complete
            self.pending.popleft()
            self._build(kf)
            out.append(kf)
        return out

    def _leg_odometry_reached(self, stamp_s: float) -> bool:
        """A leg velocity of time ``stamp_s`` or later has been integrated: the interval ending there is
        complete. (The leg velocities come ``delay_s`` late; without this wait a keyframe built as soon as its
        kinematics were in lost the end of its interval, when the leg-velocity factor did not hold it back.)"""
        last = self._last_leg
        return last is not None and last[0] >= stamp_s - 1e-9

    def _build(self, kf: Keyframe) -> None:
        k, t = kf.index, kf.stamp_s
        g = kf.guess
        kf.values.insert(X(k), g.pose)
        kf.values.insert(V(k), g.velocity)
        kf.values.insert(B(k), g.bias)
        kf.timestamps.update({X(k): t, V(k): t, B(k): t})
        for tag_id, holder in self._landmarks.items():  # the landmarks stay in the window
            if holder <= k:  # (a landmark a later keyframe brings is not in the smoother before it)
                kf.timestamps[self.landmark_key(tag_id)] = t
        if kf.prior is not None:
            kf.factors.add(gtsam.PriorFactorPose3(X(k), g.pose, factors.gaussian(kf.prior.pose)))
            kf.factors.add(gtsam.PriorFactorVector(V(k), g.velocity, factors.gaussian(kf.prior.velocity)))
            kf.factors.add(gtsam.PriorFactorConstantBias(B(k), g.bias, factors.gaussian(kf.prior.bias)))
        if kf.pim is not None:
            kf.factors.add(factors.make_imu_factor((X(k - 1), V(k - 1), X(k), V(k), B(k - 1), B(k)), kf.pim))
        if kf.standstill and self.standstill_sigmas is not None:
            # the base did not move: no rotation (this observes the gyro bias, yaw's included) and no translation
            sigmas = list(self.standstill_sigmas)
            sigmas[:3] = [max(s, ZERO_RATE_FLOOR * (t - kf.prev_stamp_s)) for s in sigmas[:3]]  # the ekf's rate floor over the interval
            kf.factors.add(factors.make_pose_between_factor((X(k - 1), X(k)), gtsam.Pose3(), np.diag(sigmas) ** 2))
            self.counters["standstill_factors"] += 1
        elif kf.zero_rate is not None and self.standstill_sigmas is not None:  # (only set on an interval with IMU)
            # part of the interval at a standstill (its start or end, or a flicker of the speed test): those
            # samples' gyro mean is the bias (white noise σ_g²/T, and the ekf's 1e-4 rad/s floor)
            mean, seconds = kf.zero_rate
            kf.factors.add(factors.make_zero_rate_factor(B(k - 1), mean, self.gyro_noise**2 / seconds + ZERO_RATE_FLOOR**2))
            self.counters["zero_rate_factors"] += 1
        if kf.light:
            self.counters["light_keyframes"] += 1
        else:
            self._add_contacts(kf)
            self._add_leg_velocity(kf)
        self._add_leg_odometry(kf)

    def _add_contacts(self, kf: Keyframe) -> None:
        sample = kf.kinematics
        if sample is None:
            self.counters["keyframes_without_kinematics"] += 1
            self._episode = [None] * self.n_feet  # continuity unknown: new episodes next time
            return
        broken, slipped = kf.episode_flags
        k, t = kf.index, kf.stamp_s
        jacobians = self.robot.foot_jacobians(sample.q) if sample.q is not None else None
        for i in range(self.n_feet):
            if not sample.stance[i] or not np.all(np.isfinite(sample.base_p_feet[i])):
                self._episode[i] = None
                continue
            imu_p_foot = self.imu_R_base @ (sample.base_p_feet[i] - self.base_p_imu)
            cov_base = (
                factors.foot_point_covariance(jacobians[i], self.encoder_sigma, self.floor)
                if jacobians is not None else self.floor**2 * np.eye(3)
            )
            cov = self.imu_R_base @ cov_base @ self.imu_R_base.T
            old = self._episode[i]
            if old is None or broken[i] or slipped[i]:
                key = L(self._next_foothold)
                self._next_foothold += 1
                world_p_foot = kf.guess.pose.transformFrom(imu_p_foot)
                kf.values.insert(key, world_p_foot)
                self.counters["footholds"] += 1
                if self.terrain_sigma is not None:
                    if self.ground_z is None:
                        self.ground_z = float(world_p_foot[2])
                    kf.factors.add(factors.make_terrain_height_factor(key, self.ground_z, self.terrain_sigma, self.kernel, self.kernel_k))
                    self.counters["terrain_factors"] += 1
                if old is not None and slipped[i] and not broken[i]:
                    kf.factors.add(factors.make_slip_factor((old, key), self.slip_sigma))
                    self.counters["slip_splits"] += 1
                self._episode[i] = key
            key = self._episode[i]
            kf.factors.add(factors.make_contact_factor((X(k), key), imu_p_foot, cov, self.kernel, self.kernel_k))
            kf.timestamps[key] = t
            self.counters["contact_factors"] += 1

    def _add_leg_track(self, kf: Keyframe) -> None:
        tr = kf.track
        if tr is None or not tr.legs or not tr.imu or kf.prev_stamp_s is None:
            self.counters["keyframes_without_leg_odometry"] += 1
            return
        ends, dts, omegas, forces = (np.array(c, float) for c in zip(*tr.imu, strict=True))
        ts, vs, covs = (np.array(c, float) for c in zip(*tr.legs, strict=True))
        deltas = preintegrate_to(ends, dts, omegas, forces, tr.bias[:3], tr.bias[3:], tr.start_s, ts)
        since = ts - tr.start_s
        track = LegVelocityTrack(since, *deltas, vs, tr.bias, self.pim_params.n_gravity)
        accel_density = math.sqrt(float(self.pim_params.getAccelerometerCovariance()[0, 0]))
        k = kf.index - 1
        kf.factors.add(make_leg_velocity_track_factor((X(k), V(k), B(k)), track, track_covariance(covs, since, accel_density)))
        self.counters["leg_odometry_factors"] += 1
        self.counters["leg_track_samples"] = self.counters.get("leg_track_samples", 0) + len(ts)

    def _add_leg_odometry(self, kf: Keyframe) -> None:
        if self.leg_track:
            self._add_leg_track(kf)
            return
        d = kf.displacement
        if not self.use_leg_odometry or kf.prev_stamp_s is None or d is None:
            return
        if d.covered_s < self.leg_odometry_min_coverage * (kf.stamp_s - kf.prev_stamp_s):
            self.counters["keyframes_without_leg_odometry"] += 1
            return
        delta_R = kf.start_gyro_R.T @ kf.gyro_R
        kf.factors.add(factors.make_leg_odometry_factor(
            (X(kf.index - 1), X(kf.index)), delta_R, d.delta_p, self._leg_odometry_scale() * d.covariance
        ))
        self.counters["leg_odometry_factors"] += 1

    def _leg_odometry_scale(self) -> float:
        return self.leg_odometry_scale * (self._leg_noise_factor if self.leg_odometry_adaptive else 1.0)

    def _add_leg_velocity(self, kf: Keyframe) -> None:
        if not self.use_leg_velocity or self.leg_track:
            return
        if kf.leg is None or kf.leg is _ACROSS_GAP:
            self.counters["keyframes_without_leg_velocity"] += 1
            return
        imu_v, cov_imu = self._to_imu(kf.leg, kf.imu_omega)
        cov_imu = self.leg_velocity_scale * cov_imu
        kf.factors.add(factors.make_leg_velocity_factor((X(kf.index), V(kf.index)), imu_v, cov_imu))
        self.counters["leg_velocity_factors"] += 1


# A keyframe whose time falls in a gap of the leg velocities (no foot qualified around a touchdown): it
# gets no leg-velocity factor (the leg odometry bridges the gap with the accelerometer's shape). Linear
# interpolation across the gap was biased the same way at every touchdown that met a keyframe: with the
# gait's events on the keyframe grid (a 0.3 s trot phase, keyframes at 10 Hz) the graph ended 2-3x the
# ekf's error on a lap with a good gyro.
_ACROSS_GAP = (np.zeros(3), np.eye(3))


def _first(entry: tuple) -> float:
    return entry[0]


_GOLDEN = 0.5 * (math.sqrt(5.0) - 1.0)  # 1/φ: k/φ mod 1 spreads evenly over [0, 1) and never repeats


def _near_after(t: float, stamp_s: float, period_s: float) -> bool:
    """``t`` is at or after ``stamp_s``, by less than half a keyframe period (else it is another keyframe's)."""
    return stamp_s - 1e-9 <= t < stamp_s + 0.5 * period_s


def _interpolate_kinematics(before: KinematicSample | None, after: KinematicSample, t: float) -> KinematicSample:
    """The kinematic sample at ``t`` (between ``before`` and ``after``): foot points interpolated where both
    samples have the foot in stance and follow each other, else those of ``after``."""
    if before is None or not after.contiguous or before.stamp_s >= t or after.stamp_s <= t:
        return after
    w = (t - before.stamp_s) / (after.stamp_s - before.stamp_s)
    both = np.asarray(before.stance, bool) & np.asarray(after.stance, bool)
    feet = np.array(after.base_p_feet, float)
    feet[both] = (1.0 - w) * before.base_p_feet[both] + w * after.base_p_feet[both]
    return KinematicSample(t, feet, after.stance, after.contiguous, after.world_R_base, after.q)


def imu_shaped_bridge(hist: Sequence[tuple[float, np.ndarray, np.ndarray, np.ndarray]], t0: float, t1: float,
                      u0: np.ndarray, u1: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The IMU velocity across a gap in the leg velocities, in the gyro-integrated frame: u0 at t0, u1 at t1,
    and between them the shape the accelerometer gives, u(s) = u0 + ∫ R f + c (s − t0), with c making it end
    at u1. Gravity and the accelerometer bias are constant in that frame over a short gap
    (``KeyframeBuilder.MAX_GAP_S``), so c absorbs them; a straight line from u0 to u1 would miss the base's
    fall and rise around a touchdown, the same way at every step (a height drift).

    Args:
        hist: per IMU sample (stamp, gyro-integrated R, ω, the mean specific force f of the interval
            ending at the stamp), stamps increasing (``KeyframeBuilder``'s history).
        t0, t1: the gap's ends [s]; u0, u1: the velocities there (gyro-integrated frame).

    Returns:
        (times, velocities): the IMU stamps inside the gap with both ends, and u there; None when the
        history does not cover the gap.
    """
    if not hist or hist[0][0] > t0 or hist[-1][0] < t1:
        return None
    k = bisect_left(hist, t0, key=_first)
    times, accel = [t0], [np.zeros(3)]
    a = np.zeros(3)
    while k < len(hist) and hist[k][0] < t1:
        stamp, R, _, f = hist[k]
        a = a + R @ f * (stamp - times[-1])  # the part of the interval after t0, then whole intervals
        times.append(stamp)
        accel.append(a)
        k += 1
    if k < len(hist):  # the part of the next interval up to t1
        a = a + hist[k][1] @ hist[k][3] * (t1 - times[-1])
    times.append(t1)
    accel.append(a)
    ts, A = np.asarray(times), np.asarray(accel)
    c = (u1 - u0 - A[-1]) / (t1 - t0)
    return ts, u0 + A + np.outer(ts - t0, c)


def _integrate_piecewise_linear(ts: np.ndarray, us: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """∫ u over [lo, hi] for u linear between the nodes (ts, us), ts increasing and covering [lo, hi]."""
    grid = np.concatenate(([lo], ts[(ts > lo) & (ts < hi)], [hi]))
    u = np.stack([np.interp(grid, ts, us[:, i]) for i in range(3)], axis=1)
    return 0.5 * ((u[1:] + u[:-1]) * np.diff(grid)[:, None]).sum(axis=0)


def _interpolate_velocity(
    before: tuple[float, tuple[np.ndarray, np.ndarray] | None] | None,
    after: tuple[float, tuple[np.ndarray, np.ndarray] | None],
    t: float,
) -> tuple[np.ndarray, np.ndarray] | None:
    """The fused leg velocity at ``t`` from the (time, (v, cov)) either side; None if the later one has no feet."""
    t1, fused1 = after
    if fused1 is None or before is None or before[1] is None or before[0] >= t or t1 <= t:
        return fused1
    t0, (v0, _) = before
    w = (t - t0) / (t1 - t0)
    return (1.0 - w) * v0 + w * fused1[0], fused1[1]


def _fuse_without(leg: LegVelocity, left_out: frozenset[str]) -> tuple[np.ndarray, np.ndarray] | None:
    """The leg velocity fused over its feet minus ``left_out`` (information-weighted)."""
    if not left_out:
        return np.array(leg.base_v, float), np.array(leg.covariance, float)  # copies: the front end may reuse its buffers
    feet = [f for f in leg.feet if f not in left_out]
    if not feet:
        return None
    per_v, per_cov = leg.per_foot_v, leg.per_foot_cov  # each a new dict: built once
    info = sum(np.linalg.inv(per_cov[f]) for f in feet)
    vec = sum(np.linalg.solve(per_cov[f], per_v[f]) for f in feet)
    cov = np.linalg.inv(info)
    return cov @ vec, cov


def prior_from_ekf(state: ImuNavState, gyro_bias_sigma: float | None = None) -> tuple[NavGuess, NavPriorCovariance]:
    """The EKF's current IMU state and marginals in GTSAM's variables and tangent spaces.

    ESKF δx = [δp (world), δv (world), δθ (IMU, right), δb_a, δb_g]; GTSAM's Pose3
    tangent is (δθ, δt) with δt = world_R_imuᵀ δp. ``gyro_bias_sigma`` replaces the gyro
    bias standard deviation (at the start: what the static window actually determined,
    σ_g / √T, rather than the ekf's configured initial sigma), cross terms dropped.
    """
    R = state.world_R_imu
    P = state.covariance
    idx = [6, 7, 8, 0, 1, 2]  # (δθ, δp)
    Pxx = P[np.ix_(idx, idx)]
    T = np.eye(6)
    T[3:6, 3:6] = R.T
    pose_cov = T @ Pxx @ T.T
    bias_cov = P[9:15, 9:15].copy()
    if gyro_bias_sigma is not None:
        bias_cov[3:6, :] = bias_cov[:, 3:6] = 0.0
        bias_cov[3:6, 3:6] = gyro_bias_sigma**2 * np.eye(3)
    return guess_from_ekf(state), NavPriorCovariance(pose_cov, P[3:6, 3:6].copy(), bias_cov)


def guess_from_ekf(state: ImuNavState) -> NavGuess:
    """The ekf's IMU state as the graph's initial values."""
    return NavGuess(
        gtsam.Pose3(gtsam.Rot3(state.world_R_imu), state.world_p_imu),
        state.world_v_imu.copy(),
        gtsam.imuBias.ConstantBias(state.imu_accel_bias, state.imu_gyro_bias),
    )


def is_finite_nav(nav: NavGuess) -> bool:
    return bool(
        np.all(np.isfinite(nav.pose.matrix())) and np.all(np.isfinite(nav.velocity)) and np.all(np.isfinite(nav.bias.vector()))
    )


def base_estimate(
    stamp_s: float, nav: gtsam.NavState, omega_imu: np.ndarray, imu_R_base: np.ndarray, imu_p_base: np.ndarray,
    pose_cov: np.ndarray | None, vel_cov: np.ndarray | None,
) -> StateEstimate:
    """The base's state from the IMU frame's: world_T_base = world_T_imu imu_T_base, v_base = v_imu + R (ω × imu_p_base)."""
    R = nav.attitude().matrix()
    p = nav.position()
    v = nav.velocity()
    (wx, wy, wz), (rx, ry, rz) = omega_imu.tolist(), imu_p_base.tolist()
    lever = np.array((wy * rz - wz * ry, wz * rx - wx * rz, wx * ry - wy * rx))  # ω × imu_p_base (np.cross is slow on 3-vectors)
    world_R_base = R @ imu_R_base
    return StateEstimate(
        stamp_s=stamp_s,
        world_p_base=p + R @ imu_p_base,
        world_q_base_xyzw=quat_xyzw_from_matrix(world_R_base.tolist()),
        world_v_base=v + R @ lever,
        pose_covariance=pose_cov,
        velocity_covariance=vel_cov,
    )
