"""At-rest initialisation shared by the estimators: gravity alignment and gyro bias.

IMU samples are buffered until the last ``window_s`` of them are static; then

* world_R_imu is the tilt that takes the mean specific force to world up (yaw 0),
* world_R_base = world_R_imu · imu_R_base with its yaw set to 0 (the BASE starts at yaw 0),
* the gyro bias (IMU frame) is the mean gyro of the window.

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
from dataclasses import dataclass, field

import numpy as np

from fgquad.config import ImuNoiseConfig, InitConfig
from fgquad.geometry import remove_yaw, so3_exp, tilt_from_specific_force
from fgquad.measurements import ImuSample

log = logging.getLogger(__name__)

_GYRO_VAR_FLOOR = 1e-4**2  # [rad/s]^2: quantisation-level floor of the within-block variance
_ACCEL_VAR_FLOOR = 1e-3**2  # [m/s^2]^2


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
    ) -> None:
        self.imu_R_base = np.asarray(base_R_imu, float).T
        self.gravity = gravity_mps2
        self.window_s = window_s
        self.n_blocks = max(2, int(round(window_s / block_s)))
        self.max_variance_ratio = max_variance_ratio
        self.gyro_std_max = gyro_std_max_radps
        self.accel_std_max = accel_std_max_mps2
        self.gravity_tol = gravity_tol_mps2
        self.max_wait_s = max(max_wait_s, window_s)
        self.estimate_gyro_bias = estimate_gyro_bias
        self._stamps: list[float] = []
        self._omega: list[np.ndarray] = []
        self._f: list[np.ndarray] = []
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
        if self._stamps and sample.stamp_s <= self._stamps[-1]:
            return None
        self._stamps.append(sample.stamp_s)
        self._omega.append(np.asarray(sample.imu_omega, float))
        self._f.append(np.asarray(sample.imu_f, float))
        window = self._latest_window()
        if window is not None:
            if window.score <= self.max_variance_ratio:
                self.result = self._initial_state(window, static=True)
                return self.result
            if self._best is None or window.score < self._best.score:
                self._best = window
        if self._stamps[-1] - self._stamps[0] >= self.max_wait_s:
            self.result = self._fallback()
            return self.result
        return None

    # ------------------------------------------------------------------ stillness test

    def _latest_window(self) -> _Window | None:
        stamps = self._stamps
        t_end = stamps[-1]
        while self._start + 1 < len(stamps) and stamps[self._start + 1] <= t_end - self.window_s:
            self._start += 1
        if t_end - stamps[self._start] < self.window_s:
            return None  # buffer does not yet span a window
        n = len(stamps) - self._start
        if n < 2 * self.n_blocks:
            return None
        omega = np.asarray(self._omega[self._start :])
        f = np.asarray(self._f[self._start :])
        gyro_mean, f_mean = omega.mean(axis=0), f.mean(axis=0)
        score = max(_variance_ratio(omega, self.n_blocks, _GYRO_VAR_FLOOR), _variance_ratio(f, self.n_blocks, _ACCEL_VAR_FLOOR))
        quiet = (
            np.linalg.norm(omega.std(axis=0)) <= self.gyro_std_max
            and np.linalg.norm(f.std(axis=0)) <= self.accel_std_max
            and abs(np.linalg.norm(f_mean) - self.gravity) <= self.gravity_tol
        )
        if not quiet:
            score = np.inf
        return _Window(float(score), self._start, len(stamps) - 1, gyro_mean, f_mean)

    # ------------------------------------------------------------------ results

    def _initial_state(self, window: _Window, static: bool) -> InitialState:
        gyro_bias = window.gyro_mean.copy() if (static and self.estimate_gyro_bias) else np.zeros(3)
        world_R_imu = tilt_from_specific_force(window.f_mean)
        # carry the attitude from the window's end to the latest sample (fallback only)
        for k in range(window.end_index + 1, len(self._stamps)):
            dt = self._stamps[k] - self._stamps[k - 1]
            omega = 0.5 * (self._omega[k] + self._omega[k - 1]) - gyro_bias
            world_R_imu = world_R_imu @ so3_exp(omega * dt)
        world_R_base = remove_yaw(world_R_imu @ self.imu_R_base)
        state = InitialState(
            stamp_s=self._stamps[-1],
            world_R_base=world_R_base,
            world_p_base=np.zeros(3),
            world_v_base=np.zeros(3),
            imu_gyro_bias=gyro_bias,
            imu_accel_bias=np.zeros(3),
            static=static,
            window_s=(self._stamps[window.start_index], self._stamps[window.end_index]),
            imu_f_mean=window.f_mean.copy(),
        )
        self._stamps, self._omega, self._f = [], [], []
        return state

    def _fallback(self) -> InitialState:
        if self._best is None or not np.isfinite(self._best.score):
            log.warning("no quiet IMU window within %.1f s: initialising from the latest window", self.max_wait_s)
            window = self._latest_window() or _Window(np.inf, 0, len(self._stamps) - 1, np.zeros(3), np.mean(self._f, axis=0))
        else:
            window = self._best
            log.warning(
                "no static IMU window within %.1f s: using the stillest (variance ratio %.1f), gyro bias 0",
                self.max_wait_s,
                window.score,
            )
        return self._initial_state(window, static=False)


def _variance_ratio(x: np.ndarray, n_blocks: int, var_floor: float) -> float:
    """Largest per-axis ratio of between-block to within-block variance of ``x`` (N, 3)."""
    m = len(x) // n_blocks
    blocks = x[: m * n_blocks].reshape(n_blocks, m, x.shape[1])
    between = m * blocks.mean(axis=1).var(axis=0, ddof=1)
    within = np.maximum(blocks.var(axis=1, ddof=1).mean(axis=0), var_floor)
    return float(np.max(between / within))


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
    )
