"""At-rest initialisation shared by the estimators: gravity alignment and gyro bias.

IMU samples are buffered until the last ``window_s`` of them are static; then

* world_R_imu is the tilt that takes the mean specific force to world up (yaw 0),
* world_R_base = world_R_imu · imu_R_base with its yaw set to 0 (the BASE starts at yaw 0),
* the gyro bias (IMU frame) is the mean gyro of the window, less the base rotation the
  stance feet saw over it (below).

A robot that stands still still sways: on the real Go1 the base turns at ~1e-3 rad/s in a
window that passes the stillness test, and the window's gyro mean moves by ~1.5e-3 rad/s
in yaw with where the window starts. Given the foot positions of the joint samples
(``add_feet``), the rigid rotation that carries the feet of the window's first block
(mean of its joint samples) onto those of its last block is the base's own rotation
between the two (the feet stand still on the ground), and the bias is the mean gyro
between the blocks' stamps less that rotation over the time between them. It is applied
only if the fit is rigid (RMS residual within ``kinematic_fit_tol_m``: no foot moved)
and the rotation stands out of the encoder noise. On the Go1 lap it takes the yaw bias
from 16e-4 to 3e-4 rad/s; windows starting at 0.7-1.2 s then agree within 5e-4 rad/s,
where their raw gyro means spread over 15e-4 (the sway is ~1.6e-3 rad/s in yaw).

"Static" is judged from the window split into blocks: per axis of gyro and specific
force, the variance of the block means times the block length over the mean
within-block variance (a one-way ANOVA F ratio, ~1 for white noise whatever its level)
must stay below ``max_variance_ratio``. Standing up, settling or swaying moves the block
means and fails the test even when the raw spread is small; vibration is caught by the
raw-spread bounds. On the real Go1 log (lying 0 s, standing up 0–0.5 s, settling to
~0.8 s, still until ~2 s) the first static window is ~0.9–1.9 s.

The wait is bounded: if nothing qualifies ``max_wait_s`` after the first sample, the
stillest window seen is used, its attitude carried to the current sample by the gyro,
and the gyro bias left at zero (``InitialState.static`` is False).

The initial position is the world origin, or, given the foot positions from leg
kinematics, the origin on the ground under the base: z = base height above the mean
foot height (GTSAM's legged filters assume terrain at z = 0 when they initialise).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from fgquad.config import ImuNoiseConfig, InitConfig
from fgquad.geometry import (
    DegenerateFitError,
    remove_yaw,
    rigid_fit,
    so3_exp,
    so3_log,
    tilt_from_specific_force,
)
from fgquad.measurements import ImuSample

log = logging.getLogger(__name__)

_GYRO_VAR_FLOOR = 1e-4**2  # [rad/s]^2: quantisation-level floor of the within-block variance
_ACCEL_VAR_FLOOR = 1e-3**2  # [m/s^2]^2
_VAR_FLOORS = np.array([_GYRO_VAR_FLOOR] * 3 + [_ACCEL_VAR_FLOOR] * 3)
_CHI2_3DOF_1PCT = 11.345  # the 99 % point of χ² with 3 degrees of freedom


@dataclass(slots=True)
class InitialState:
    """The state at the end of initialisation.

    Attributes:
        stamp_s: time of the state (the IMU sample that completed initialisation) [s].
        world_R_base: base orientation, yaw 0.
        world_p_base: base position [m] (zero until :func:`initial_base_position` sets z).
        world_v_base: base velocity [m/s] (zero: at rest).
        imu_gyro_bias: gyro bias in the IMU frame [rad/s].
        imu_accel_bias: accelerometer bias in the IMU frame [m/s^2] (zero: unobservable at rest).
        static: True if a static window was found, False for the bounded-wait fallback.
        window_s: (start, end) stamps of the window used [s].
        imu_f_mean: mean specific force of the window, IMU frame [m/s^2].
        imu_feet_rate: the base's mean angular rate over the window seen by the feet, IMU
            frame [rad/s] (subtracted from the gyro mean), or None when not used.
        imu_noise_floor: (gyro [rad/s/√Hz], accelerometer [m/s²/√Hz]) white-noise densities
            the IMU showed at rest: the RMS over the axes of the window's standard deviation
            times √(mean interval). None unless static. The estimators never assume the IMU
            much quieter than this (:func:`floored_noise`).
    """

    stamp_s: float
    world_R_base: np.ndarray
    world_p_base: np.ndarray
    world_v_base: np.ndarray
    imu_gyro_bias: np.ndarray
    imu_accel_bias: np.ndarray
    static: bool
    window_s: tuple[float, float]
    imu_f_mean: np.ndarray = field(default_factory=lambda: np.zeros(3))
    imu_feet_rate: np.ndarray | None = None
    imu_noise_floor: tuple[float, float] | None = None


def floored_noise(gyro: float, accel: float, init: InitialState | None) -> tuple[float, float, bool]:
    """(gyro, accel) noise densities, each raised to what the static window showed when it was configured below
    ``NOISE_FLOOR_MARGIN`` of it; and whether either was raised.

    A noise density configured below what the IMU measurably has at rest (a typo, a datasheet
    value for another rate or filter setting) makes a filter trust its integration more than it
    can: on the real Go1 lap an accelerometer assumed 10x quieter than its 0.01 m/s²/√Hz ended
    0.29 m off (kin: 0.17 m). The rest scatter is a floor, never a ceiling: a trotting robot
    vibrates far more than a standing one, so a larger configured value is kept.
    """
    if init is None or init.imu_noise_floor is None:
        return gyro, accel, False
    g, a = init.imu_noise_floor
    raise_g, raise_a = gyro < NOISE_FLOOR_MARGIN * g, accel < NOISE_FLOOR_MARGIN * a
    return (g if raise_g else gyro), (a if raise_a else accel), raise_g or raise_a


def static_gyro_bias_sigma(gyro_noise: float, init: InitialState | None, prior_sigma: float | None = None) -> float | None:
    """What a static start determines of the gyro bias [rad/s]: σ_g / √T over the window's length T, for the
    white gyro noise density σ_g an estimator uses (after :func:`floored_noise`), and never more than
    ``prior_sigma``, what was known of the bias before the window; None when the start was not static (the
    estimator's configured prior then stands).

    The window adds to what was known: with σ_g configured 10x too large (0.01 rad/s/√Hz on the real Go1,
    T = 1 s), σ_g / √T alone is 0.01 rad/s, five times the configured 2e-3 prior of a start without a
    window, and the leg updates then took the legs' systematic errors into the gyro bias and the attitude
    (the ekf ended 0.94 m off, kin 0.17 m). The mean stays the window's (the prior's zero is not blended
    in), so the smaller σ rather than the two's combination.
    """
    if init is None or not init.static:
        return None
    length = init.window_s[1] - init.window_s[0]
    if length <= 0.0:
        return None
    sigma = gyro_noise / math.sqrt(length)
    return sigma if prior_sigma is None else min(sigma, prior_sigma)


# A configured density is raised only when it is below this fraction of the measured one: the
# window's estimate scatters by a few per cent (1 s at 400 Hz), and a datasheet value near it is
# as good; what the floor catches is a value off by a factor (units, rate, a typo).
NOISE_FLOOR_MARGIN = 0.5


@dataclass(slots=True)
class _Window:
    score: float
    start_index: int
    end_index: int  # inclusive
    gyro_mean: np.ndarray
    f_mean: np.ndarray


class StaticInitializer:
    """Find a static IMU window and initialise attitude and gyro bias from it.

    Args:
        base_R_imu: IMU orientation in the base frame.
        gravity_mps2: magnitude of gravity [m/s^2].
        window_s: length of the static window [s].
        block_s: block length for the stillness test [s].
        max_variance_ratio: bound on the between/within-block variance ratio, per axis.
        gyro_std_max_radps: bound on the norm of the per-axis gyro standard deviation.
        accel_std_max_mps2: bound on the norm of the per-axis specific-force standard deviation.
        gravity_tol_mps2: bound on | |mean specific force| - g |.
        max_wait_s: give up waiting this long after the first sample and use the stillest window.
        estimate_gyro_bias: take the window's mean gyro as the bias (else zero).
        kinematic_gyro_bias: subtract the base rotation seen by the feet (``add_feet``).
        kinematic_fit_tol_m: largest RMS residual of the rigid fit of the feet.
    """

    def __init__(
        self,
        base_R_imu: np.ndarray = np.eye(3),
        gravity_mps2: float = 9.81,
        window_s: float = 1.0,
        block_s: float = 0.1,
        max_variance_ratio: float = 3.5,
        gyro_std_max_radps: float = 0.1,
        accel_std_max_mps2: float = 1.0,
        gravity_tol_mps2: float = 0.5,
        max_wait_s: float = 10.0,
        estimate_gyro_bias: bool = True,
        kinematic_gyro_bias: bool = True,
        kinematic_fit_tol_m: float = 0.001,
    ) -> None:
        self.imu_R_base = np.asarray(base_R_imu, float).T
        self.gravity = gravity_mps2
        self.window_s = window_s
        self.n_blocks = max(2, int(round(window_s / block_s)))
        self.block_s = block_s
        self.max_variance_ratio = max_variance_ratio
        self.gyro_std_max = gyro_std_max_radps
        self.accel_std_max = accel_std_max_mps2
        self.gravity_tol = gravity_tol_mps2
        self.max_wait_s = max(max_wait_s, window_s)
        self.estimate_gyro_bias = estimate_gyro_bias
        self.kinematic_gyro_bias = kinematic_gyro_bias
        self.kinematic_fit_tol_m = kinematic_fit_tol_m
        self._feet: list[tuple[float, np.ndarray]] = []
        self._buffer = _ImuBuffer()
        self._start = 0  # first index still inside a window ending at the latest sample
        self._best: _Window | None = None
        self.result: InitialState | None = None

    def add(self, sample: ImuSample) -> InitialState | None:
        """Buffer one IMU sample; return the initial state once it is found, else None.

        Non-finite samples are ignored. After initialisation the result is returned again
        for every call (the caller should stop feeding).
        """
        if self.result is not None:
            return self.result
        if not (np.all(np.isfinite(sample.imu_omega)) and np.all(np.isfinite(sample.imu_f))):
            return None
        buffer = self._buffer
        if buffer.n and sample.stamp_s <= buffer.stamps[buffer.n - 1]:
            return None
        buffer.append(sample.stamp_s, sample.imu_omega, sample.imu_f)
        window = self._latest_window()
        if window is not None:
            if window.score <= self.max_variance_ratio:
                self.result = self._initial_state(window, static=True)
                return self.result
            if self._best is None or window.score < self._best.score:
                self._best = window
        if buffer.stamps[buffer.n - 1] - buffer.stamps[0] >= self.max_wait_s:
            self.result = self._fallback()
            return self.result
        return None

    def add_feet(self, stamp_s: float, base_p_feet: np.ndarray) -> None:
        """Buffer one joint sample's foot positions in the base frame, (F, 3) [m], until initialised."""
        if self.result is None and self.kinematic_gyro_bias and np.all(np.isfinite(base_p_feet)):
            self._feet.append((stamp_s, np.array(base_p_feet, float)))

    def _feet_rotation(self, t0: float, t1: float) -> tuple[np.ndarray, float, float] | None:
        """The base's rotation seen by the feet between the first and last block of [t0, t1].

        Feet fixed in the world give base_p_feet(t) = R(t)ᵀ (f − p(t)), so the first set
        maps onto the last by base0_R_base1ᵀ and a translation. Each end is the mean of
        its block's joint samples (encoder noise averages down), at the block's mean stamp.
        The rotation counts only if it stands out of its own noise (χ², 3 dof, 1 %), the
        noise being the scatter of the single samples' rotations about their block's mean:
        a robot that truly stands still (a simulation) keeps the gyro mean unchanged.

        Returns:
            (rotation vector of base0_R_base1 in the base frame [rad], stamp of the first
            block, stamp of the last block), or None if a block has too few samples, the
            feet do not fit rigidly (or cannot: fewer than three feet off one line) or
            the rotation is within its noise.
        """
        if not self._feet:
            return None
        stamps = np.array([s for s, _ in self._feet])
        first = (stamps >= t0) & (stamps <= t0 + self.block_s)
        last = (stamps >= t1 - self.block_s) & (stamps <= t1)
        if first.sum() < 3 or last.sum() < 3:
            return None
        feet = np.array([p for _, p in self._feet])
        p0, p1 = feet[first].mean(axis=0), feet[last].mean(axis=0)
        s0, s1 = float(stamps[first].mean()), float(stamps[last].mean())
        if s1 - s0 <= 0.5 * (t1 - t0):
            return None
        try:
            rot, trans = rigid_fit(p0, p1)
        except DegenerateFitError:  # the feet do not determine a rotation (a biped's two feet)
            return None
        rms = float(np.sqrt(np.mean(np.sum((p1 - (p0 @ rot.T + trans)) ** 2, axis=1))))
        if rms > self.kinematic_fit_tol_m:
            log.info("static window: the feet moved (rigid-fit RMS %.1f mm); gyro bias from the gyro alone", rms * 1e3)
            return None
        rotation = so3_log(rot.T)
        var = sum(_rotation_scatter(feet[block], mean) / block.sum() for block, mean in ((first, p0), (last, p1)))
        if float(np.sum(rotation**2 / np.maximum(var, 1e-18))) < _CHI2_3DOF_1PCT:
            return None
        return rotation, s0, s1

    # ------------------------------------------------------------------ stillness test

    def _latest_window(self) -> _Window | None:
        buffer = self._buffer
        stamps, n_all = buffer.stamps, buffer.n
        t_end = stamps[n_all - 1]
        while self._start + 1 < n_all and stamps[self._start + 1] <= t_end - self.window_s:
            self._start += 1
        if t_end - stamps[self._start] < self.window_s:
            return None  # buffer does not yet span a window
        n = n_all - self._start
        if n < 2 * self.n_blocks:
            return None
        mean, var, score = buffer.window_statistics(self._start, n_all, self.n_blocks, _VAR_FLOORS)
        gyro_mean, f_mean = mean[:3], mean[3:]
        quiet = (
            math.sqrt(float(var[:3].sum())) <= self.gyro_std_max
            and math.sqrt(float(var[3:].sum())) <= self.accel_std_max
            and abs(float(np.linalg.norm(f_mean)) - self.gravity) <= self.gravity_tol
        )
        if not quiet:
            score = math.inf
        return _Window(float(score), self._start, n_all - 1, gyro_mean, f_mean)

    # ------------------------------------------------------------------ results

    def _initial_state(self, window: _Window, static: bool) -> InitialState:
        b = self._buffer
        all_stamps, all_omega, all_f = b.stamps[: b.n], b.values[: b.n, :3], b.values[: b.n, 3:]
        gyro_bias = window.gyro_mean.copy() if (static and self.estimate_gyro_bias) else np.zeros(3)
        feet_rate = None
        if static and self.estimate_gyro_bias and self.kinematic_gyro_bias:
            seen = self._feet_rotation(all_stamps[window.start_index], all_stamps[window.end_index])
            if seen is not None:
                rotation, s0, s1 = seen
                stamps = all_stamps[window.start_index : window.end_index + 1]
                span = (stamps >= s0) & (stamps <= s1)
                feet_rate = self.imu_R_base @ rotation / (s1 - s0)
                gyro_bias = all_omega[window.start_index : window.end_index + 1][span].mean(axis=0) - feet_rate
        world_R_imu = tilt_from_specific_force(window.f_mean)
        # carry the attitude from the window's end to the latest sample (fallback only)
        for k in range(window.end_index + 1, b.n):
            dt = all_stamps[k] - all_stamps[k - 1]
            omega = 0.5 * (all_omega[k] + all_omega[k - 1]) - gyro_bias
            world_R_imu = world_R_imu @ so3_exp(omega * dt)
        world_R_base = remove_yaw(world_R_imu @ self.imu_R_base)
        noise_floor = None
        n = window.end_index - window.start_index
        if static and n >= 2:
            dt = float(all_stamps[window.end_index] - all_stamps[window.start_index]) / n
            omega = all_omega[window.start_index : window.end_index + 1]
            f = all_f[window.start_index : window.end_index + 1]
            rms = lambda x: float(np.sqrt(np.mean(x.var(axis=0))))
            noise_floor = (rms(omega) * dt**0.5, rms(f) * dt**0.5)
        state = InitialState(
            stamp_s=float(all_stamps[-1]),
            world_R_base=world_R_base,
            world_p_base=np.zeros(3),
            world_v_base=np.zeros(3),
            imu_gyro_bias=gyro_bias,
            imu_accel_bias=np.zeros(3),
            static=static,
            window_s=(float(all_stamps[window.start_index]), float(all_stamps[window.end_index])),
            imu_f_mean=window.f_mean.copy(),
            imu_feet_rate=feet_rate,
            imu_noise_floor=noise_floor,
        )
        self._buffer, self._feet = _ImuBuffer(), []
        return state

    def _fallback(self) -> InitialState:
        if self._best is None or not np.isfinite(self._best.score):
            log.warning("no quiet IMU window within %.1f s: initialising from the latest window", self.max_wait_s)
            b = self._buffer
            window = self._latest_window() or _Window(np.inf, 0, b.n - 1, np.zeros(3), b.values[: b.n, 3:].mean(axis=0))
        else:
            window = self._best
            log.warning(
                "no static IMU window within %.1f s: using the stillest (variance ratio %.1f), gyro bias 0",
                self.max_wait_s,
                window.score,
            )
        return self._initial_state(window, static=False)


def _rotation_scatter(samples: np.ndarray, mean: np.ndarray) -> np.ndarray:
    """Per-axis variance of the rotations carrying ``mean`` (F, 3) onto each of ``samples`` (N, F, 3) [rad²]."""
    rotations = np.array([so3_log(rigid_fit(mean, p)[0]) for p in samples])
    return rotations.var(axis=0, ddof=1)


class _ImuBuffer:
    """The buffered IMU samples as growing arrays: stamps (N,) and values (N, 6), gyro then specific force.

    Beside them, prefix sums of the values less the first sample and of their squares, so that
    the stillness test of the window ending at each new sample costs O(blocks), not O(window)
    (the values less the first sample keep the sums' cancellation at the deviations' scale).
    """

    def __init__(self, capacity: int = 1024) -> None:
        self.n = 0
        self.stamps = np.empty(capacity)
        self.values = np.empty((capacity, 6))
        self._sum = np.zeros((capacity + 1, 6))  # row k: sum of the first k (values - reference)
        self._sum_sq = np.zeros((capacity + 1, 6))
        self._reference: np.ndarray | None = None

    def append(self, stamp_s: float, omega: np.ndarray, f: np.ndarray) -> None:
        n = self.n
        if n == len(self.stamps):
            grow = lambda a, rows: np.concatenate([a, np.empty((rows,) + a.shape[1:])])
            self.stamps, self.values = grow(self.stamps, n), grow(self.values, n)
            self._sum, self._sum_sq = grow(self._sum, n), grow(self._sum_sq, n)
        x = self.values[n]
        x[:3], x[3:] = omega, f
        self.stamps[n] = stamp_s
        if self._reference is None:
            self._reference = x.copy()
        d = x - self._reference
        np.add(self._sum[n], d, out=self._sum[n + 1])
        np.add(self._sum_sq[n], d * d, out=self._sum_sq[n + 1])
        self.n = n + 1

    def window_statistics(self, start: int, end: int, n_blocks: int, var_floor: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """Per value of samples [start, end): the mean, the variance (ddof 0), and the stillness score.

        The score is the largest over the values of the between-block over the within-block variance
        (a one-way ANOVA F ratio) of ``n_blocks`` equal blocks from ``start`` (the samples that do not
        fill a block left out), the within-block variance floored at ``var_floor`` (6,).
        """
        n = end - start
        total, total_sq = self._sum[end] - self._sum[start], self._sum_sq[end] - self._sum_sq[start]
        mean_d = total / n
        var = np.maximum(total_sq / n - mean_d * mean_d, 0.0)
        m = n // n_blocks
        edges = start + m * np.arange(n_blocks + 1)
        block, block_sq = np.diff(self._sum[edges], axis=0), np.diff(self._sum_sq[edges], axis=0)
        block_mean = block / m
        within = np.maximum(((block_sq - block * block_mean) / (m - 1)).mean(axis=0), var_floor)
        between = m * block_mean.var(axis=0, ddof=1)
        return self._reference + mean_d, var, float(np.max(between / within))


def initial_base_position(world_R_base: np.ndarray, base_p_feet: np.ndarray | None) -> np.ndarray:
    """Start position: the origin on the ground under the base when feet are known.

    Args:
        world_R_base: initial base orientation.
        base_p_feet: (n_feet, 3) foot positions in the base frame from leg kinematics, or None.

    Returns:
        world_p_base [m]: (0, 0, height of the base above the mean foot height), or zeros.
    """
    if base_p_feet is None or len(base_p_feet) == 0 or not np.all(np.isfinite(base_p_feet)):
        return np.zeros(3)
    world_z_feet = (np.asarray(base_p_feet, float) @ world_R_base.T)[:, 2]
    return np.array([0.0, 0.0, -float(np.mean(world_z_feet))])


def make_static_initializer(init: InitConfig, imu_noise: ImuNoiseConfig, base_R_imu: np.ndarray) -> StaticInitializer:
    """Build a :class:`StaticInitializer` from ``InitConfig`` and ``ImuNoiseConfig``."""
    return StaticInitializer(
        base_R_imu=base_R_imu,
        gravity_mps2=imu_noise.gravity_mps2,
        window_s=init.static_window_s,
        block_s=init.static_block_s,
        max_variance_ratio=init.static_max_variance_ratio,
        gyro_std_max_radps=init.static_gyro_std_max_radps,
        accel_std_max_mps2=init.static_accel_std_max_mps2,
        gravity_tol_mps2=init.static_gravity_tol_mps2,
        max_wait_s=init.max_wait_s,
        estimate_gyro_bias=init.estimate_gyro_bias,
        kinematic_gyro_bias=init.kinematic_gyro_bias,
        kinematic_fit_tol_m=init.kinematic_fit_tol_m,
    )
