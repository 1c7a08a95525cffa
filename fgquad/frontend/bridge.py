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
from collections import deque
from collections.abc import Sequence

import numpy as np

RIGID_TOL_M = 0.005  # a stance pair whose length drifts further from its reference is not world-fixed [m]
HOLD_WINDOW_S = 0.1  # the anchored yaw's rate over this long runs on between stances [s]
CORRECT_AFTER_S = 0.05  # a stance anchored this long gives its rate to correct the gap before it [s]
MIN_PAIR_XY_M = 0.05  # a pair shorter than this in the base x-y plane measures no yaw [m]


def _angle(d0: Sequence[float], d1: Sequence[float]) -> float:
    """The signed angle [rad] from d0 to d1 about z (their x-y projections)."""
    return math.atan2(d0[0] * d1[1] - d0[1] * d1[0], d0[0] * d1[0] + d0[1] * d1[1])


class StanceYaw:
    """The base yaw [rad] since the bridge started, from the stance feet.

    Args:
        rate0_radps: the yaw rate to hold until a pair is anchored (the last gyro reading).
        rigid_tol_m, hold_window_s, correct_after_s: see the module docstring.
    """

    def __init__(self, rate0_radps: float, rigid_tol_m: float = RIGID_TOL_M, hold_window_s: float = HOLD_WINDOW_S,
                 correct_after_s: float = CORRECT_AFTER_S) -> None:
        self.rigid_tol = rigid_tol_m
        self.hold_window = hold_window_s
        self.correct_after = correct_after_s
        self.yaw = 0.0
        self.rate = float(rate0_radps)  # the smooth rate: anchored, or held [rad/s]
        self._stamp: float | None = None
        self._offset = 0.0  # the corrections so far: the anchored yaw is reference - angle + offset
        self._refs: dict[tuple[int, int], tuple[tuple[float, float, float], float, float]] = {}  # pair -> (reference vector, its length, reference yaw - offset)
        self._anchored: deque[tuple[float, float]] = deque()  # (stamp, yaw) while some pair is anchored
        self._gap: list[float] | None = None  # [start, end, held rate] of the latest stretch without a pair
        self.held_samples = 0

    def update(self, stamp_s: float, base_p_feet: np.ndarray, stance: list[bool]) -> float:
        """Advance to ``stamp_s`` with the feet (base frame) and their stance flags; returns the yaw increment [rad]."""
        prev_yaw, prev_stamp, self._stamp = self.yaw, self._stamp, stamp_s
        feet = base_p_feet.tolist()  # plain floats: a handful of 3-vectors per sample
        if prev_stamp is None:  # the first sample references the pairs
            self._reference(feet, stance)
            return 0.0
        refs, yaws = self._refs, []
        for key, (d_ref, length, yaw_ref) in tuple(refs.items()):
            i, j = key
            fi, fj = feet[i], feet[j]
            dx, dy, dz = fj[0] - fi[0], fj[1] - fi[1], fj[2] - fi[2]
            if not (stance[i] and stance[j]) or abs(math.sqrt(dx * dx + dy * dy + dz * dz) - length) > self.rigid_tol:
                del refs[key]
            else:
                yaws.append(yaw_ref - _angle(d_ref, (dx, dy)))
        if yaws:
            self.yaw = sum(yaws) / len(yaws) + self._offset
            self._anchored.append((stamp_s, self.yaw))
            if self._gap is not None:
                self._correct_gap(stamp_s)
            self._forget(stamp_s)
            anchored = self._anchored
            cutoff = stamp_s - self.hold_window
            for k, (t0, y0) in enumerate(anchored):  # the oldest within the window (the first, or nearly)
                if t0 >= cutoff:
                    t1, y1 = anchored[-1]
                    if k < len(anchored) - 1 and t1 > t0:
                        self.rate = (y1 - y0) / (t1 - t0)
                    break
        else:
            if self._gap is None or self._gap[1] < prev_stamp:  # a new stretch without a pair: hold the recent rate
                self._gap = [prev_stamp, stamp_s, self.rate]
            self._gap[1] = stamp_s
            self.yaw += self.rate * (stamp_s - prev_stamp)
            self.held_samples += 1
        self._reference(feet, stance)
        return self.yaw - prev_yaw

    def _reference(self, feet: list[list[float]], stance: list[bool]) -> None:
        on = [i for i, s in enumerate(stance) if s]
        if len(self._refs) == len(on) * (len(on) - 1) // 2:  # every stance pair has its reference (the common case)
            return
        for k, i in enumerate(on):
            fi = feet[i]
            for j in on[k + 1:]:
                if (i, j) in self._refs:
                    continue
                fj = feet[j]
                d = (fj[0] - fi[0], fj[1] - fi[1], fj[2] - fi[2])
                if math.hypot(d[0], d[1]) >= MIN_PAIR_XY_M:
                    self._refs[(i, j)] = (d, math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]), self.yaw - self._offset)

    def _correct_gap(self, stamp_s: float) -> None:
        """The yaw of the last stretch without a pair, from the mean of the rates either side."""
        if self._gap is None or stamp_s - self._gap[1] < self.correct_after:
            return
        start, end, held = self._gap
        after = [(t, y) for t, y in self._anchored if t >= end]
        self._gap = None
        if len(after) < 2 or after[-1][0] <= after[0][0]:
            return
        rate_after = (after[-1][1] - after[0][1]) / (after[-1][0] - after[0][0])
        delta = 0.5 * (rate_after - held) * (end - start)
        self._offset += delta
        self.yaw += delta
        self._anchored = deque((t, y + delta) for t, y in self._anchored)

    def _forget(self, stamp_s: float) -> None:
        keep = max(self.hold_window, self.correct_after) if math.isfinite(self.correct_after) else self.hold_window
        while len(self._anchored) > 2 and self._anchored[0][0] < stamp_s - keep:
            self._anchored.popleft()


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
    as they slip), so it would not measure the bridge it corrects. It costs about 5 µs per joint
    sample, which made the ekf about 11 % slower on the real lap (``benchmarks/speed_ab.py``).

    Args:
        chunk_s, memory_s, min_chunks, walk_window_s, max_interval_s: see above ([s], a count).
    """

    def __init__(self, chunk_s: float = 0.5, memory_s: float = 20.0, min_chunks: int = 4, walk_window_s: float = 0.3,
                 max_interval_s: float = 0.05) -> None:
        self.chunk_s = chunk_s
        self.memory_s = memory_s
        self.min_chunks = min_chunks
        self.walk_window_s = walk_window_s
        self.max_interval_s = max_interval_s
        self._legs = StanceYaw(0.0)
        self._stamp: float | None = None  # the latest joint sample [s]
        self._chunk = [0.0, 0.0]  # the open chunk: legs' yaw minus the gyro's [rad], its stepping time [s]
        self._sums = [0.0, 0.0, 0.0, 0.0]  # over the closed chunks, forgetting: Σ e²/t, Σ e, Σ t, count
        self._chunks = 0  # closed chunks, not forgetting
        self.last_swing_s = -math.inf  # the latest stamp with a foot out of stance [s]

    @property
    def stepping_s(self) -> float:
        """The (forgetting) stepping time of the closed chunks [s]."""
        return self._sums[2]

    def offset(self) -> tuple[float, float]:
        """(b̂, σ): the legs' yaw rate minus the gyro's while stepping and its standard error [rad/s]."""
        a, e, t, n = self._sums
        if self._chunks < self.min_chunks or t <= 0.0:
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

    def stepping(self, stamp_s: float, stance: list[bool]) -> bool:
        """Whether the robot steps at ``stamp_s`` (updates the latest swing)."""
        if not all(stance):
            self.last_swing_s = stamp_s
        return stamp_s - self.last_swing_s < self.walk_window_s

    def update(self, stamp_s: float, base_p_feet: np.ndarray, stance: list[bool], gyro_yaw_rate_radps: float) -> None:
        """One joint sample with the IMU working: the feet (base frame), their stance, the gyro's base z rate."""
        prev, self._stamp = self._stamp, stamp_s
        stepping = self.stepping(stamp_s, stance)
        if prev is not None and stamp_s - prev > self.max_interval_s:  # restart the tracker here
            self._legs, self._chunk, prev = StanceYaw(0.0), [0.0, 0.0], None
        increment = self._legs.update(stamp_s, base_p_feet, stance)
        if prev is None or not stepping:  # a (re)start references the pairs; standing, the legs and the gyro agree
            return
        dt = stamp_s - prev
        chunk = self._chunk
        chunk[0] += increment - gyro_yaw_rate_radps * dt
        chunk[1] += dt
        if chunk[1] >= self.chunk_s:
            e, t = chunk
            keep = math.exp(-t / self.memory_s)
            a, se, st, n = self._sums
            self._sums = [a * keep + e * e / t, se * keep + e, st * keep + t, n * keep + 1.0]
            self._chunks += 1
            self._chunk = [0.0, 0.0]
