"""The base yaw from the stance feet, for bridging an IMU stall (front end step 6).

While the IMU is silent the legs are the only rotation sensor left. Feet in stance are
world-fixed points (the rolling feet's anchors), so a pair of them that stays in stance
keeps its foot-to-foot vector fixed in the world, and the base yaw since the pair landed
is minus the angle that vector turned through in the base frame:

    ψ(k) = ψ(k₀) − ∠(d(k₀), d(k)),   d = a_j − a_i  (base frame, projected on base x-y)

Each pair is measured against its own reference (the vector and the yaw when it became a
rigid stance pair), not differenced sample to sample: the encoder noise then stays a
bounded error per stance instead of a random walk at the joint rate, and a pair that was
briefly not rigid does not leave its one-sample jump behind. Several pairs are averaged;
a pair whose length drifts from its reference by more than ``rigid_tol_m`` (a foot
landing, lifting or slipping) is dropped and re-referenced when rigid again.

Between stances (a trot has tens of milliseconds where no pair is in stance) the yaw
runs on at the rate the anchored yaw had over the last ``hold_window_s``. Once the next
pair has been anchored for ``correct_after_s`` its own rate is known, and the yaw of the
gap is corrected to the mean of the rates before and after it (a linear change of rate
through the gap instead of a step): the correction is added to that sample's increment.

Only yaw is taken: the tilt the feet show is mostly their compliance, and gravity holds
roll and pitch. On the simulated Go1 square (exact kinematics, 100 Hz joints) the yaw the
legs give over any 2 s stretch is within 1.4° of the gyro's for 90 % of the stretches
(2.5° at worst); the earlier sample-to-sample rate held its last one-sample value between
stances and was within 6.4° (11° at worst). On the real Go1 lap the stance feet slip in
the turns and the legs see about 82 % of the yaw whichever way it is measured.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from fgquad.frontend import yaw_kernels as yk
from fgquad.kernels import grown_rings

RIGID_TOL_M = 0.005  # a stance pair whose length drifts further from its reference is not world-fixed [m]
HOLD_WINDOW_S = 0.1  # the anchored yaw's rate over this long runs on between stances [s]
CORRECT_AFTER_S = 0.05  # a stance anchored this long gives its rate to correct the gap before it [s]
RING_ROWS = 256  # anchored yaws held to start with (0.1 s of them at up to 2.5 kHz; grown when full)


class StanceYaw:
    """The base yaw [rad] since the bridge started, from the stance feet.

    The state lives in arrays, stepped by :func:`fgquad.frontend.yaw_kernels.stance_yaw_update`
    (one compiled call per joint sample); they are made at the first sample, for its number of feet.

    Args:
        rate0_radps: the yaw rate to hold until a pair is anchored (the last gyro reading).
        rigid_tol_m, hold_window_s, correct_after_s: see the module docstring.
    """

    def __init__(self, rate0_radps: float, rigid_tol_m: float = RIGID_TOL_M, hold_window_s: float = HOLD_WINDOW_S,
                 correct_after_s: float = CORRECT_AFTER_S) -> None:
        self._s = np.zeros(yk.S_SIZE)
        self._s[yk.S_RIGID_TOL], self._s[yk.S_HOLD_WINDOW], self._s[yk.S_CORRECT_AFTER] = rigid_tol_m, hold_window_s, correct_after_s
        yk.reset_stance_yaw(self._s, np.zeros((0, 7)), np.zeros(2, dtype=np.int64), float(rate0_radps))
        self._refs: np.ndarray | None = None  # per foot pair: see yaw_kernels
        self._pairs: tuple[np.ndarray, np.ndarray] | None = None
        self._ring = np.zeros((RING_ROWS, 2))  # the anchored (stamp, yaw)
        self._ring_at = np.zeros(2, dtype=np.int64)

    @property
    def yaw(self) -> float:
        return float(self._s[yk.S_YAW])

    @property
    def rate(self) -> float:
        """The smooth rate: anchored, or held [rad/s]."""
        return float(self._s[yk.S_RATE])

    @property
    def held_samples(self) -> int:
        return int(self._s[yk.S_HELD])

    def update(self, stamp_s: float, base_p_feet: np.ndarray, stance: Sequence[bool]) -> float:
        """Advance to ``stamp_s`` with the feet (base frame) and their stance flags; returns the yaw increment [rad]."""
        return yk.stance_yaw_update(*self.kernel_state(len(base_p_feet)), float(stamp_s),
                                    np.ascontiguousarray(base_p_feet, dtype=float), tuple(stance))

    def kernel_state(self, n_feet: int) -> tuple[np.ndarray, ...]:
        """The arrays the kernels step (made at the first sample, the ring grown before it can fill):
        state, references, pair indices i and j, ring of anchored yaws, its first row and count."""
        if self._refs is None:
            self._pairs = yk.foot_pairs(n_feet)
            self._refs = np.zeros((len(self._pairs[0]), 7))
        if self._ring_at[1] >= len(self._ring) - 1:
            (self._ring,) = grown_rings(self._ring_at, self._ring)
        return self._s, self._refs, self._pairs[0], self._pairs[1], self._ring, self._ring_at


class LegYawBias:
    """What the stance feet's yaw reads over the gyro while the robot steps, learnt while the IMU works.

    Real feet slip and real kinematics are not exact: on the real Go1 lap the stance feet's
    yaw (:class:`StanceYaw`, run beside the gyro) falls behind the gyro by about 2.6°/s while
    the robot trots, turning or not (a least-squares fit over 2 s windows: a rate offset of
    −2.6°/s, a gain error of −3 %; the offset alone halves the rms error of 2 s of legs-only
    yaw, 7.3° → 3.9°), and agrees with it while it stands. On the simulated square the same
    fit gives an offset of 0.01°/s and 0.8° rms. So a :class:`StanceYaw` runs beside the IMU,
    and its yaw increments minus the gyro's over the samples where the robot steps (a foot out
    of stance within ``walk_window_s``) are summed in chunks of ``chunk_s`` of stepping. The
    chunks give the offset b̂ (their sum over their stepping time) and, from their spread about
    it, the legs' yaw noise q [rad²/s] and so the offset's own variance σ² = q / T. The bridge
    takes out b̂ · max(0, 1 − σ²/b̂²) while the robot steps: the offset in proportion to how
    far it stands out of its noise, nothing on a robot whose legs agree with the gyro (the
    simulator's ±0.2°/s of learnt noise, taken out as it was, made its 2 s gaps end 0.5 cm
    worse on average). The sums forget with a time constant of ``memory_s`` of stepping and
    nothing is taken out before ``min_chunks`` chunks. A joint interval longer than
    ``max_interval_s`` restarts the tracker (it would integrate its held rate across the hole).

    The tracker steps at every joint sample, as the bridge's does: stepped at every other one of
    the real log's 400 Hz joints it read the offset 15-25 % larger (its pairs are dropped later
    as they slip), so it would not measure the bridge it corrects. In Python it cost about 5 µs per
    joint sample, which made the ekf about 11 % slower on the real lap; it is one compiled call now
    (:mod:`fgquad.frontend.yaw_kernels`), which made the ekf 1.5-5 % faster than the Python tracker
    (``benchmarks/speed_ab.py``).

    Args:
        chunk_s, memory_s, min_chunks, walk_window_s, max_interval_s: see above ([s], a count).
    """

    def __init__(self, chunk_s: float = 0.5, memory_s: float = 20.0, min_chunks: int = 4, walk_window_s: float = 0.3,
                 max_interval_s: float = 0.05) -> None:
        self.min_chunks = min_chunks
        self._legs = StanceYaw(0.0)
        # the latest joint sample, the open chunk, the closed chunks' forgetting sums, the settings (yaw_kernels.B_*)
        self._b = np.zeros(yk.B_SIZE)
        self._b[yk.B_STAMP], self._b[yk.B_LAST_SWING] = np.nan, -math.inf
        self._b[yk.B_CHUNK_S], self._b[yk.B_MEMORY_S], self._b[yk.B_WALK_WINDOW_S], self._b[yk.B_MAX_INTERVAL_S] = (
            chunk_s, memory_s, walk_window_s, max_interval_s)

    @property
    def chunk_s(self) -> float:
        return float(self._b[yk.B_CHUNK_S])

    @property
    def memory_s(self) -> float:
        return float(self._b[yk.B_MEMORY_S])

    @property
    def walk_window_s(self) -> float:
        return float(self._b[yk.B_WALK_WINDOW_S])

    @property
    def max_interval_s(self) -> float:
        return float(self._b[yk.B_MAX_INTERVAL_S])

    @property
    def stepping_s(self) -> float:
        """The (forgetting) stepping time of the closed chunks [s]."""
        return float(self._b[yk.B_SUM_T])

    @property
    def last_swing_s(self) -> float:
        """The latest stamp with a foot out of stance [s]."""
        return float(self._b[yk.B_LAST_SWING])

    def offset(self) -> tuple[float, float]:
        """(b̂, σ): the legs' yaw rate minus the gyro's while stepping and its standard error [rad/s]."""
        a, e, t, n = self._b[yk.B_SUM_A : yk.B_SUM_N + 1].tolist()
        if self._b[yk.B_CHUNKS] < self.min_chunks or t <= 0.0:
            return 0.0, math.inf
        b = e / t
        q = max(a - 2.0 * b * e + b * b * t, 0.0) / n  # Σ (e_k − b t_k)² / t_k over the chunks, per chunk
        return b, math.sqrt(q / t)

    @property
    def rate_radps(self) -> float:
        """The offset the bridge takes out [rad/s]: b̂ · max(0, 1 − σ²/b̂²)."""
        b, sigma = self.offset()
        if b == 0.0 or not math.isfinite(sigma):
            return 0.0
        return b * max(0.0, 1.0 - (sigma / b) ** 2)

    def stepping(self, stamp_s: float, stance: Sequence[bool]) -> bool:
        """Whether the robot steps at ``stamp_s`` (updates the latest swing)."""
        return yk.stepping(self._b, float(stamp_s), tuple(stance))

    def update(self, stamp_s: float, base_p_feet: np.ndarray, stance: Sequence[bool], gyro_yaw_rate_radps: float) -> None:
        """One joint sample with the IMU working: the feet (base frame), their stance, the gyro's base z rate
        (:func:`fgquad.frontend.yaw_kernels.leg_yaw_bias_update`)."""
        yk.leg_yaw_bias_update(self._b, *self._legs.kernel_state(len(base_p_feet)), float(stamp_s),
                               np.ascontiguousarray(base_p_feet, dtype=float), tuple(stance), float(gyro_yaw_rate_radps))


def warm_up_yaw_kernels(n_feet: int) -> None:
    """Compile the kernels for ``n_feet`` feet (or load them from numba's disk cache) now, not at the first joint
    sample or the first IMU stall (cold, the first ``LegYawBias.update`` took 2.8 s; cached, ~13 ms)."""
    feet, stance = np.zeros((n_feet, 3)), [True] * n_feet
    bias, legs = LegYawBias(), StanceYaw(0.0)
    for t in (0.0, 0.01):
        bias.update(t, feet, stance, 0.0)
        legs.update(t, feet, stance)
    bias.stepping(0.0, stance)
