"""Compiled kernels of the stance feet's yaw (numba, cached on disk).

:class:`fgquad.frontend.bridge.StanceYaw` and :class:`fgquad.frontend.bridge.LegYawBias` keep
their state in arrays and step it here, one call per joint sample; the arithmetic is written
in the order the Python it replaced had it, so both give what that gave to the bit
(``tests/test_bridge.py`` holds the kernels to a plain-Python twin of that code).

State of a stance yaw (``s``, float64, :data:`S_SIZE`):

- ``S_YAW``, ``S_RATE``, ``S_STAMP`` (NaN before the first sample), ``S_OFFSET`` (the gap
  corrections so far), ``S_HELD`` (samples held on the rate), ``S_SEQ`` (the next reference's
  insertion number);
- ``S_GAP`` (1 while a stretch without a pair is open), ``S_GAP_START``, ``S_GAP_END``, ``S_GAP_RATE``;
- the settings ``S_RIGID_TOL``, ``S_HOLD_WINDOW``, ``S_CORRECT_AFTER``.

The references (``refs``, (P, 7), one row per foot pair i < j in ``pair_i``/``pair_j``): active,
insertion number, the reference vector (3), its length, the reference yaw minus the offset. The
pairs' yaws are averaged in the order their references were made, as the dict the Python kept
them in iterated. The anchored yaws (``ring``, (C, 2): stamp, yaw; ``ring_at``: first row, count)
are a ring buffer; the caller grows it (:func:`fgquad.kernels.grown_rings`) before it can fill.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

MIN_PAIR_XY_M = 0.05  # a pair shorter than this in the base x-y plane measures no yaw [m]

S_YAW, S_RATE, S_STAMP, S_OFFSET, S_HELD, S_SEQ = 0, 1, 2, 3, 4, 5
S_GAP, S_GAP_START, S_GAP_END, S_GAP_RATE = 6, 7, 8, 9
S_RIGID_TOL, S_HOLD_WINDOW, S_CORRECT_AFTER = 10, 11, 12
S_SIZE = 13

# a LegYawBias (``b``, float64, B_SIZE): the latest joint stamp (NaN: none), the open chunk (legs' yaw
# minus the gyro's, its stepping time), the closed chunks' forgetting sums (Σ e²/t, Σ e, Σ t, count),
# the closed chunks (not forgetting), the latest swing stamp, and the settings
B_STAMP, B_CHUNK_E, B_CHUNK_T, B_SUM_A, B_SUM_E, B_SUM_T, B_SUM_N, B_CHUNKS, B_LAST_SWING = 0, 1, 2, 3, 4, 5, 6, 7, 8
B_CHUNK_S, B_MEMORY_S, B_WALK_WINDOW_S, B_MAX_INTERVAL_S = 9, 10, 11, 12
B_SIZE = 13


def foot_pairs(n_feet: int) -> tuple[np.ndarray, np.ndarray]:
    """(i, j) of every foot pair i < j, in lexicographic order (the order references are made in)."""
    pairs = [(i, j) for i in range(n_feet) for j in range(i + 1, n_feet)]
    return np.array([p[0] for p in pairs], dtype=np.int64), np.array([p[1] for p in pairs], dtype=np.int64)


@njit(cache=True)
def _reference(s, refs, pair_i, pair_j, feet, stance):
    """References for the stance pairs that have none (and are long enough in x-y)."""
    n_on = 0
    for i in range(len(stance)):
        if stance[i]:
            n_on += 1
    n_refs = 0
    for p in range(len(pair_i)):
        if refs[p, 0] != 0.0:
            n_refs += 1
    if n_refs == n_on * (n_on - 1) // 2:  # every stance pair has its reference (the common case)
        return
    for p in range(len(pair_i)):
        i, j = pair_i[p], pair_j[p]
        if not (stance[i] and stance[j]) or refs[p, 0] != 0.0:
            continue
        d0, d1, d2 = feet[j, 0] - feet[i, 0], feet[j, 1] - feet[i, 1], feet[j, 2] - feet[i, 2]
        if math.hypot(d0, d1) >= MIN_PAIR_XY_M:
            refs[p, 0] = 1.0
            refs[p, 1] = s[S_SEQ]
            s[S_SEQ] += 1.0
            refs[p, 2], refs[p, 3], refs[p, 4] = d0, d1, d2
            refs[p, 5] = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            refs[p, 6] = s[S_YAW] - s[S_OFFSET]


@njit(cache=True)
def _correct_gap(s, ring, ring_at, stamp):
    """The yaw of the last stretch without a pair, from the mean of the rates either side."""
    if s[S_GAP] == 0.0 or stamp - s[S_GAP_END] < s[S_CORRECT_AFTER]:
        return
    start, end, held = s[S_GAP_START], s[S_GAP_END], s[S_GAP_RATE]
    s[S_GAP] = 0.0
    C, head, count = len(ring), ring_at[0], ring_at[1]
    n_after = 0
    t_first = y_first = t_last = y_last = 0.0
    for k in range(count):
        r = (head + k) % C
        if ring[r, 0] >= end:
            if n_after == 0:
                t_first, y_first = ring[r, 0], ring[r, 1]
            t_last, y_last = ring[r, 0], ring[r, 1]
            n_after += 1
    if n_after < 2 or t_last <= t_first:
        return
    rate_after = (y_last - y_first) / (t_last - t_first)
    delta = 0.5 * (rate_after - held) * (end - start)
    s[S_OFFSET] += delta
    s[S_YAW] += delta
    for k in range(count):
        r = (head + k) % C
        ring[r, 1] = ring[r, 1] + delta


@njit(cache=True)
def stance_yaw_update(s, refs, pair_i, pair_j, ring, ring_at, stamp, feet, stance):
    """Advance a stance yaw to ``stamp`` with the feet (base frame, (F, 3)) and their stance flags; the yaw increment [rad]."""
    prev_yaw, prev_stamp = s[S_YAW], s[S_STAMP]
    s[S_STAMP] = stamp
    if math.isnan(prev_stamp):  # the first sample references the pairs
        _reference(s, refs, pair_i, pair_j, feet, stance)
        return 0.0
    P = len(pair_i)
    n_yaws = 0
    total = 0.0
    last_seq = -1.0
    while True:  # the surviving references in the order they were made
        p_next, seq_next = -1, 0.0
        for p in range(P):
            if refs[p, 0] != 0.0 and refs[p, 1] > last_seq and (p_next < 0 or refs[p, 1] < seq_next):
                p_next, seq_next = p, refs[p, 1]
        if p_next < 0:
            break
        last_seq = seq_next
        p = p_next
        i, j = pair_i[p], pair_j[p]
        dx, dy, dz = feet[j, 0] - feet[i, 0], feet[j, 1] - feet[i, 1], feet[j, 2] - feet[i, 2]
        if not (stance[i] and stance[j]) or abs(math.sqrt(dx * dx + dy * dy + dz * dz) - refs[p, 5]) > s[S_RIGID_TOL]:
            refs[p, 0] = 0.0
        else:
            r0, r1 = refs[p, 2], refs[p, 3]
            total += refs[p, 6] - math.atan2(r0 * dy - r1 * dx, r0 * dx + r1 * dy)
            n_yaws += 1
    if n_yaws:
        s[S_YAW] = total / n_yaws + s[S_OFFSET]
        C = len(ring)
        ring[(ring_at[0] + ring_at[1]) % C, 0] = stamp
        ring[(ring_at[0] + ring_at[1]) % C, 1] = s[S_YAW]
        ring_at[1] += 1
        if s[S_GAP] != 0.0:
            _correct_gap(s, ring, ring_at, stamp)
        correct_after = s[S_CORRECT_AFTER]
        keep = max(s[S_HOLD_WINDOW], correct_after) if math.isfinite(correct_after) else s[S_HOLD_WINDOW]
        while ring_at[1] > 2 and ring[ring_at[0], 0] < stamp - keep:  # forget
            ring_at[0] = (ring_at[0] + 1) % C
            ring_at[1] -= 1
        cutoff = stamp - s[S_HOLD_WINDOW]
        head, count = ring_at[0], ring_at[1]
        for k in range(count):  # the oldest within the window (the first, or nearly)
            r = (head + k) % C
            t0, y0 = ring[r, 0], ring[r, 1]
            if t0 >= cutoff:
                last = (head + count - 1) % C
                t1, y1 = ring[last, 0], ring[last, 1]
                if k < count - 1 and t1 > t0:
                    s[S_RATE] = (y1 - y0) / (t1 - t0)
                break
    else:
        if s[S_GAP] == 0.0 or s[S_GAP_END] < prev_stamp:  # a new stretch without a pair: hold the recent rate
            s[S_GAP], s[S_GAP_START], s[S_GAP_RATE] = 1.0, prev_stamp, s[S_RATE]
        s[S_GAP_END] = stamp
        s[S_YAW] += s[S_RATE] * (stamp - prev_stamp)
        s[S_HELD] += 1.0
    _reference(s, refs, pair_i, pair_j, feet, stance)
    return s[S_YAW] - prev_yaw


@njit(cache=True)
def reset_stance_yaw(s, refs, ring_at, rate0):
    """A stance yaw started afresh (settings kept), holding ``rate0`` until a pair is anchored."""
    s[S_YAW], s[S_RATE], s[S_STAMP], s[S_OFFSET], s[S_HELD], s[S_SEQ] = 0.0, rate0, np.nan, 0.0, 0.0, 0.0
    s[S_GAP], s[S_GAP_START], s[S_GAP_END], s[S_GAP_RATE] = 0.0, 0.0, 0.0, 0.0
    refs[:, 0] = 0.0
    ring_at[0], ring_at[1] = 0, 0


@njit(cache=True)
def stepping(b, stamp, stance):
    """Whether the robot steps at ``stamp`` (a foot out of stance within the walk window); updates the latest swing."""
    for i in range(len(stance)):
        if not stance[i]:
            b[B_LAST_SWING] = stamp
            break
    return stamp - b[B_LAST_SWING] < b[B_WALK_WINDOW_S]


@njit(cache=True)
def leg_yaw_bias_update(b, s, refs, pair_i, pair_j, ring, ring_at, stamp, feet, stance, gyro_rate):
    """One joint sample of a LegYawBias with the IMU working (``fgquad.frontend.bridge.LegYawBias.update``)."""
    prev = b[B_STAMP]
    b[B_STAMP] = stamp
    walking = stepping(b, stamp, stance)
    if not math.isnan(prev) and stamp - prev > b[B_MAX_INTERVAL_S]:  # restart the tracker here
        reset_stance_yaw(s, refs, ring_at, 0.0)
        b[B_CHUNK_E], b[B_CHUNK_T] = 0.0, 0.0
        prev = np.nan
    increment = stance_yaw_update(s, refs, pair_i, pair_j, ring, ring_at, stamp, feet, stance)
    if math.isnan(prev) or not walking:  # a (re)start references the pairs; standing, the legs and the gyro agree
        return
    dt = stamp - prev
    b[B_CHUNK_E] += increment - gyro_rate * dt
    b[B_CHUNK_T] += dt
    if b[B_CHUNK_T] >= b[B_CHUNK_S]:
        e, t = b[B_CHUNK_E], b[B_CHUNK_T]
        keep = math.exp(-t / b[B_MEMORY_S])
        a, se, st, n = b[B_SUM_A], b[B_SUM_E], b[B_SUM_T], b[B_SUM_N]
        b[B_SUM_A], b[B_SUM_E], b[B_SUM_T], b[B_SUM_N] = a * keep + e * e / t, se * keep + e, st * keep + t, n * keep + 1.0
        b[B_CHUNKS] += 1.0
        b[B_CHUNK_E], b[B_CHUNK_T] = 0.0, 0.0
