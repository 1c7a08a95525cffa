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

import numpy as np

RIGID_TOL_M = 0.005  # a stance pair whose length drifts further from its reference is not world-fixed [m]
HOLD_WINDOW_S = 0.1  # the anchored yaw's rate over this long runs on between stances [s]
CORRECT_AFTER_S = 0.05  # a stance anchored this long gives its rate to correct the gap before it [s]
MIN_PAIR_XY_M = 0.05  # a pair shorter than this in the base x-y plane measures no yaw [m]


def _angle(d0: np.ndarray, d1: np.ndarray) -> float:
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
        self._refs: dict[tuple[int, int], tuple[np.ndarray, float]] = {}  # pair -> (reference vector, reference yaw - offset)
        self._anchored: deque[tuple[float, float]] = deque()  # (stamp, yaw) while some pair is anchored
        self._gap: list[float] | None = None  # [start, end, held rate] of the latest stretch without a pair
        self.held_samples = 0

    def update(self, stamp_s: float, base_p_feet: np.ndarray, stance: list[bool]) -> float:
        """Advance to ``stamp_s`` with the feet (base frame) and their stance flags; returns the yaw increment [rad]."""
        prev_yaw, prev_stamp, self._stamp = self.yaw, self._stamp, stamp_s
        if prev_stamp is None:  # the first sample references the pairs
            self._reference(base_p_feet, stance)
            return 0.0
        dt = stamp_s - prev_stamp
        for (i, j), (d_ref, _) in list(self._refs.items()):
            if not (stance[i] and stance[j]) or abs(float(np.linalg.norm(base_p_feet[j] - base_p_feet[i]) - np.linalg.norm(d_ref))) > self.rigid_tol:
                del self._refs[(i, j)]
        if self._refs:
            yaws = [yaw_ref - _angle(d_ref, base_p_feet[j] - base_p_feet[i]) for (i, j), (d_ref, yaw_ref) in self._refs.items()]
            self.yaw = float(np.mean(yaws)) + self._offset
            self._anchored.append((stamp_s, self.yaw))
            self._correct_gap(stamp_s)
            self._forget(stamp_s)
            recent = [(t, y) for t, y in self._anchored if t >= stamp_s - self.hold_window]
            if len(recent) >= 2 and recent[-1][0] > recent[0][0]:
                self.rate = (recent[-1][1] - recent[0][1]) / (recent[-1][0] - recent[0][0])
        else:
            if self._gap is None or self._gap[1] < prev_stamp:  # a new stretch without a pair: hold the recent rate
                self._gap = [prev_stamp, stamp_s, self.rate]
            self._gap[1] = stamp_s
            self.yaw += self.rate * dt
            self.held_samples += 1
        self._reference(base_p_feet, stance)
        return self.yaw - prev_yaw

    def _reference(self, base_p_feet: np.ndarray, stance: list[bool]) -> None:
        on = [i for i, s in enumerate(stance) if s]
        for k, i in enumerate(on):
            for j in on[k + 1:]:
                d = base_p_feet[j] - base_p_feet[i]
                if (i, j) not in self._refs and math.hypot(d[0], d[1]) >= MIN_PAIR_XY_M:
                    self._refs[(i, j)] = (d.copy(), self.yaw - self._offset)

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
