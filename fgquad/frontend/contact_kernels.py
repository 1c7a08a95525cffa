"""Compiled kernels of the contact machine (numba, cached on disk).

:class:`fgquad.frontend.contact.ContactDetector` keeps every foot's state in arrays, and
these kernels step it: a foot-sensor reading (:func:`force_reading`), a plan
(:func:`plan_sample`), a joint sample (:func:`joint_sample`: the kinematic fallback,
:func:`kinematic_contacts`, and the feet that read it) and a query (:func:`stale_feet`). Their arithmetic is in the
order of the plain Python they replaced, so both give the same to the bit
(``tests/test_contact.py`` holds them to a plain-Python twin). What is not arithmetic stays
in Python: an evaluation returns flags (:data:`OUT_CHANGED`, :data:`REASON_CHANGED`,
:data:`FALLBACK_CHANGED`), and the detector then makes the new ``FootContact``, logs and
counts by name.

Sensor state (``state``, float64, (F, :data:`S_SIZE`), one row per foot, columns ``S_*``):
booleans are 0.0 / 1.0, a stamp that is not set is NaN (``S_LOADED_SINCE``,
``S_DISAGREE_SINCE``) or −inf (never seen), the plan's stance NaN before the first plan,
counts are exact integers. ``S_REASON`` is an index into :data:`REASONS`, ``S_FALLBACK`` into
:data:`FALLBACKS`, ``S_SOURCE`` into :data:`SOURCES`, ``S_MODE`` into
:data:`fgquad.frontend.contact_modes.ContactMode`'s members in their order. ``snap`` (F, F):
every foot's transitions at each foot's last own transition. ``shared`` (:data:`G_SIZE`,):
whether a stamp was seen, the first one, the latest joint sample's stamp and the joint samples
taken. ``params`` (:data:`P_SIZE`,): the detector's settings.

Kinematic state (``kin``, float64, (F, :data:`K_SIZE`)): the foot's base-frame position ``K_X``,
``K_Y``, ``K_Z`` [m], its vertical velocity ``K_VZ`` [m/s] over the velocity window, and
``K_CONTACT`` (1.0: in contact by kinematics). The feet's heights over the window are a
ring buffer shared by all feet (every joint sample gives every foot): ``ring_t`` (C,) the
stamps, ``ring_z`` (C, F) the heights, ``ring_at`` (head row, count); the caller grows it
(:func:`fgquad.kernels.grown_rings`) before it fills.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from fgquad.frontend.contact_modes import (
    CONFIDENCE_AGREE,
    CONFIDENCE_EDGE,
    CONFIDENCE_KINEMATICS,
    CONFIDENCE_MID_PHASE,
    CONFIDENCE_PLAN_ONLY,
    CONFIDENCE_UNAVAILABLE,
)

K_X, K_Y, K_Z, K_VZ, K_CONTACT = 0, 1, 2, 3, 4
K_SIZE = 5

(S_ON, S_OFF, S_VALUE, S_VALUE_S, S_RAW, S_RAW_SINCE, S_DEBOUNCED, S_DEBOUNCED_SINCE, S_LOADED_SINCE,
 S_PLAN, S_PHASE, S_PLAN_S, S_PLAN_TRANSITIONS, S_DISAGREE_SINCE,
 S_TRANSITIONS, S_LAST_TRANSITION, S_SNAP_PLAN, S_FROZEN_VALUE, S_FROZEN_SINCE, S_FROZEN_SNAP_PLAN,
 S_FROZEN_SNAP_OTHERS, S_STUCK, S_SINCE_STUCK, S_REASON,
 S_EVAL_S, S_KIN_SEEN, S_FALLBACK, S_IN_CONTACT, S_MODE, S_CONFIDENCE, S_SOURCE) = range(31)  # fmt: skip
S_SIZE = 31
"""Columns of the sensor state: 1. the sensor (thresholds in use, the latest reading and its stamp, hysteresis and
debounced states and since when, loaded without a break since); 2. the plan (stance, phase, stamp, its transitions,
disagreeing with the sensor since); 4. plausibility (the sensor's transitions, the latest's stamp, the plan's
transitions then; the reading the frozen check holds, since when, the plan's and the other feet's transitions then;
stuck, own transitions since; the reason code); the latest evaluation's stamp and the joint samples it had seen; the
output (fallback code, in contact, mode, confidence, source code)."""

G_STARTED, G_FIRST_S, G_KIN_S, G_KIN_N = 0, 1, 2, 3
G_SIZE = 4

(P_EDGE_FRACTION, P_PERSISTENCE_S, P_DEBOUNCE_S, P_MIN_EPISODE_S, P_PLAN_TIMEOUT_S, P_FROZEN_S, P_FROZEN_TOLERANCE,
 P_STUCK_TRANSITIONS, P_STUCK_MIN_S, P_RECOVER_TRANSITIONS, P_SENSOR_TIMEOUT_S, P_JOINTS_TIMEOUT_S) = range(12)  # fmt: skip
P_SIZE = 12

REASONS = (None, "missing", "stuck", "frozen")
"""Why a sensor is implausible, by ``S_REASON`` code."""
FALLBACKS = (None, "plan", "kinematics", "none")
"""What replaces an implausible sensor, by ``S_FALLBACK`` code."""
SOURCES = ("sensor+plan", "sensor", "plan", "kinematics")
"""What decided the contact, by ``S_SOURCE`` code."""
_MISSING, _STUCK, _FROZEN = 1, 2, 3
_PLAN, _KINEMATICS, _NONE = 1, 2, 3
_FROM_SENSOR_PLAN, _FROM_SENSOR, _FROM_PLAN, _FROM_KINEMATICS = 0, 1, 2, 3  # sources
# ContactMode's members, by code: their order in the enum
_STANCE, _SWING, _CONTACT_EARLY_SWING, _CONTACT_SWING, _CONTACT_LATE_SWING = 0, 1, 2, 3, 4
_SWING_EARLY_CONTACT, _SWING_CONTACT, _SWING_LATE_CONTACT = 5, 6, 7
N_MODES = 8

OUT_CHANGED, REASON_CHANGED, FALLBACK_CHANGED = 1, 2, 4
"""An evaluation's flags: the output (in contact, mode, confidence or source), the implausibility reason, the
fallback changed."""

_EPS_S = 1e-6  # stamps are rounded to nanoseconds: durations compare with a tolerance


@njit(cache=True)
def kinematic_contacts(kin, ring_t, ring_z, ring_at, stamp, base_p_feet, support, wx, wy, window_s,
                       height_tol, height_off, velocity_tol, rise_off):  # fmt: skip
    """One joint sample: the feet's positions and vertical velocities, then their kinematic contacts.

    A foot is in contact when it is near the lowest other foot in contact (by a source other
    than kinematics: ``support``; all other feet if there is none besides it) and does not move
    vertically relative to it, beyond the ``-(ω × (p_f − p_ref))_z`` that the base's rotation
    (``wx``, ``wy`` [rad/s], base frame) gives two fixed points. Entering takes ``height_tol``
    and ``velocity_tol`` (either way), staying ``height_off`` and ``rise_off`` (upwards only).

    Returns False, changing nothing, when a position is not finite.
    """
    n = base_p_feet.shape[0]
    for i in range(n):
        for k in range(3):
            if not np.isfinite(base_p_feet[i, k]):
                return False
    size = ring_t.shape[0]
    head, count = int(ring_at[0]), int(ring_at[1])
    row = (head + count) % size
    ring_t[row] = stamp
    for i in range(n):
        ring_z[row, i] = base_p_feet[i, 2]
    count += 1
    since = stamp - window_s
    while count > 2 and ring_t[(head + 1) % size] <= since:  # the oldest kept: the newest at least the window old
        head = (head + 1) % size
        count -= 1
    ring_at[0], ring_at[1] = head, count
    t0 = ring_t[head]
    for i in range(n):
        z = base_p_feet[i, 2]
        kin[i, K_VZ] = (z - ring_z[head, i]) / (stamp - t0) if stamp > t0 else 0.0
        kin[i, K_X], kin[i, K_Y], kin[i, K_Z] = base_p_feet[i, 0], base_p_feet[i, 1], z
    if n < 2:
        return True
    n_support = 0
    for g in range(n):
        if support[g]:
            n_support += 1
    for f in range(n):
        from_support = n_support > 1 or (n_support == 1 and not support[f])
        ref = -1
        for g in range(n):
            if g != f and (support[g] or not from_support) and (ref < 0 or kin[g, K_Z] < kin[ref, K_Z]):
                ref = g
        dz = kin[f, K_Z] - kin[ref, K_Z]
        dv = kin[f, K_VZ] - kin[ref, K_VZ] + (wx * (kin[f, K_Y] - kin[ref, K_Y]) - wy * (kin[f, K_X] - kin[ref, K_X]))
        if kin[f, K_CONTACT] != 0.0:
            on = dz <= height_off and dv <= rise_off
        else:
            on = dz <= height_tol and abs(dv) <= velocity_tol
        kin[f, K_CONTACT] = 1.0 if on else 0.0
    return True


# ----------------------------------------------------------------------------- the sensor machine


@njit(cache=True)
def _others_transitions(state, i):
    """The sensor transitions of the feet other than ``i`` whose sensors are plausible."""
    n = 0.0
    for g in range(state.shape[0]):
        if g != i and state[g, S_REASON] == 0.0:
            n += state[g, S_TRANSITIONS]
    return n


@njit(cache=True)
def _track_disagreement(state, i, t):
    plan = state[i, S_PLAN]
    if math.isnan(plan) or state[i, S_RAW] == plan:  # no plan yet, or the sensor agrees
        state[i, S_DISAGREE_SINCE] = math.nan
    elif math.isnan(state[i, S_DISAGREE_SINCE]):
        state[i, S_DISAGREE_SINCE] = t


@njit(cache=True)
def _start(shared, t):
    """The first stamp seen (kept, as it came, even when it is not finite)."""
    if shared[G_STARTED] == 0.0:
        shared[G_STARTED], shared[G_FIRST_S] = 1.0, t


@njit(cache=True)
def sensor_reading(state, snap, shared, i, value, t, params):
    """A finite reading of foot ``i`` before its evaluation: the frozen check's reference, the hysteresis, the
    debounce, the transition bookkeeping, the disagreement with the plan and the stuck check (module docstring of
    :mod:`fgquad.frontend.contact`, steps 1 and 4). The caller has set the thresholds (``S_ON``, ``S_OFF``)."""
    _start(shared, t)
    s = state[i]
    s[S_VALUE], s[S_VALUE_S] = value, t
    if not abs(value - s[S_FROZEN_VALUE]) <= params[P_FROZEN_TOLERANCE]:  # also true for the first (NaN) value
        s[S_FROZEN_VALUE], s[S_FROZEN_SINCE] = value, t
        s[S_FROZEN_SNAP_PLAN], s[S_FROZEN_SNAP_OTHERS] = s[S_PLAN_TRANSITIONS], _others_transitions(state, i)
    # 1. hysteresis and debounce
    first = s[S_RAW_SINCE] == -math.inf
    raw = value >= s[S_ON] if (first or s[S_RAW] == 0.0) else value > s[S_OFF]
    if first:
        s[S_RAW], s[S_RAW_SINCE], s[S_DEBOUNCED], s[S_DEBOUNCED_SINCE] = (1.0 if raw else 0.0), t, (1.0 if raw else 0.0), t
    elif raw != (s[S_RAW] != 0.0):
        s[S_RAW], s[S_RAW_SINCE] = (1.0 if raw else 0.0), t
        s[S_TRANSITIONS] += 1.0
        s[S_LAST_TRANSITION] = t
        s[S_SNAP_PLAN] = s[S_PLAN_TRANSITIONS]
        for g in range(state.shape[0]):
            snap[i, g] = state[g, S_TRANSITIONS]
        if s[S_STUCK] != 0.0:
            s[S_SINCE_STUCK] += 1.0
    if (s[S_DEBOUNCED] != s[S_RAW] and t - s[S_RAW_SINCE] >= params[P_DEBOUNCE_S] - _EPS_S
            and t - s[S_DEBOUNCED_SINCE] >= params[P_MIN_EPISODE_S] - _EPS_S):  # fmt: skip
        s[S_DEBOUNCED], s[S_DEBOUNCED_SINCE] = s[S_RAW], t
    if s[S_RAW] != 0.0:
        if math.isnan(s[S_LOADED_SINCE]):
            s[S_LOADED_SINCE] = t
    else:
        s[S_LOADED_SINCE] = math.nan
    _track_disagreement(state, i, t)
    # 4. stuck: no transition while the plan (or the other feet) made 2 * stuck_cycles of them
    first_s = shared[G_FIRST_S]
    if s[S_STUCK] != 0.0:
        if s[S_SINCE_STUCK] >= params[P_RECOVER_TRANSITIONS]:
            s[S_STUCK] = 0.0
        return
    last = s[S_LAST_TRANSITION]
    if t - (first_s if first_s > last else last) < params[P_STUCK_MIN_S]:  # noqa: FURB136  (Python max: a NaN start kept)
        return
    plan = s[S_PLAN]
    if not math.isnan(plan) and t - s[S_PLAN_S] <= params[P_PLAN_TIMEOUT_S]:
        activity = s[S_PLAN_TRANSITIONS] - s[S_SNAP_PLAN]
    else:
        others = np.empty(state.shape[0])
        n = 0
        for g in range(state.shape[0]):
            if g != i and state[g, S_REASON] == 0.0:
                others[n] = state[g, S_TRANSITIONS] - snap[i, g]
                n += 1
        activity = np.sort(others[:n])[n // 2] if n else 0.0  # the upper median
    if activity >= params[P_STUCK_TRANSITIONS]:
        s[S_STUCK], s[S_SINCE_STUCK] = 1.0, 0.0


@njit(cache=True)
def _implausible_reason(state, shared, i, t, params):
    s = state[i]
    if s[S_VALUE_S] == -math.inf:
        start = shared[G_FIRST_S] if shared[G_STARTED] != 0.0 else t
        return _MISSING if t - start > params[P_SENSOR_TIMEOUT_S] else 0
    if t - s[S_VALUE_S] > params[P_SENSOR_TIMEOUT_S]:
        return _MISSING
    if s[S_STUCK] != 0.0:
        return _STUCK
    if not t - s[S_FROZEN_SINCE] < params[P_FROZEN_S] and (  # frozen while the plan or the other feet changed contact
            s[S_PLAN_TRANSITIONS] - s[S_FROZEN_SNAP_PLAN] >= 2.0 or _others_transitions(state, i) - s[S_FROZEN_SNAP_OTHERS] >= 2.0):
        return _FROZEN
    return 0


@njit(cache=True)
def _classify(raw, plan_stance, phase, edge_fraction):
    """``contact_modes.classify``, by mode code."""
    if raw == plan_stance:
        return _STANCE if plan_stance else _SWING
    early = phase < edge_fraction
    late = phase >= 1.0 - edge_fraction
    if raw:  # loaded during a planned swing
        if early:
            return _CONTACT_EARLY_SWING
        return _CONTACT_LATE_SWING if late else _CONTACT_SWING
    if early:  # unloaded during a planned stance
        return _SWING_EARLY_CONTACT
    return _SWING_LATE_CONTACT if late else _SWING_CONTACT


@njit(cache=True)
def _sensor_confidence(s):
    """0.5 at the middle of the hysteresis band, 1 half a band width beyond its edge on the reported side."""
    on, off = s[S_ON], s[S_OFF]
    width = max(on - off, 1e-9 * max(abs(on), 1.0))
    d = (s[S_VALUE] - 0.5 * (on + off)) / width
    c = 0.5 + 0.5 * (d if s[S_DEBOUNCED] != 0.0 else -d)
    return 1.0 if c >= 1.0 else (c if c > 0.0 else 0.0)  # noqa: FURB136  (NaN, from an infinite threshold: 0)


@njit(cache=True)
def evaluate(state, shared, kin, i, t, params):
    """Foot ``i``'s contact at ``t`` (steps 2-4 of :mod:`fgquad.frontend.contact`'s docstring) into its output
    columns; returns the flags of what changed."""
    s = state[i]
    s[S_EVAL_S] = t
    s[S_KIN_SEEN] = shared[G_KIN_N]
    if s[S_VALUE_S] == -math.inf or s[S_STUCK] != 0.0 or not t - s[S_FROZEN_SINCE] < params[P_FROZEN_S]:
        reason = _implausible_reason(state, shared, i, t, params)
    else:  # the common outcomes
        reason = _MISSING if t - s[S_VALUE_S] > params[P_SENSOR_TIMEOUT_S] else 0
    flags = 0
    if reason != s[S_REASON]:
        s[S_REASON] = reason
        flags |= REASON_CHANGED
    plan = s[S_PLAN]
    plan_ok = not math.isnan(plan) and t - s[S_PLAN_S] <= params[P_PLAN_TIMEOUT_S]
    fallback = 0
    mode = -1
    if reason == 0 and s[S_VALUE_S] > -math.inf:
        if plan_ok:  # the sensor merged with the plan
            raw, plan_stance = s[S_RAW] != 0.0, plan != 0.0
            mode = _classify(raw, plan_stance, s[S_PHASE], params[P_EDGE_FRACTION])
            source = _FROM_SENSOR_PLAN
            if raw == plan_stance:
                in_contact, confidence = raw, CONFIDENCE_AGREE
            elif mode == _CONTACT_EARLY_SWING or mode == _CONTACT_LATE_SWING or mode == _SWING_EARLY_CONTACT or mode == _SWING_LATE_CONTACT:
                in_contact, confidence = raw, CONFIDENCE_EDGE
            else:
                since = s[S_DISAGREE_SINCE]
                persisted = not math.isnan(since) and s[S_VALUE_S] - since >= params[P_PERSISTENCE_S] - _EPS_S
                in_contact, confidence = (raw if persisted else plan_stance), CONFIDENCE_MID_PHASE
        else:
            in_contact, confidence, source = s[S_DEBOUNCED] != 0.0, _sensor_confidence(s), _FROM_SENSOR
    elif reason == 0:  # no reading yet, and not for long
        if plan_ok:
            in_contact, confidence, source = plan != 0.0, CONFIDENCE_PLAN_ONLY, _FROM_PLAN
        else:
            in_contact, confidence, source = False, 0.0, _FROM_SENSOR
    elif plan_ok:
        fallback = _PLAN
        in_contact, confidence, source = plan != 0.0, CONFIDENCE_PLAN_ONLY, _FROM_PLAN
    elif t - shared[G_KIN_S] <= params[P_JOINTS_TIMEOUT_S]:
        fallback = _KINEMATICS
        in_contact, confidence, source = kin[i, K_CONTACT] != 0.0, CONFIDENCE_KINEMATICS, _FROM_KINEMATICS
    else:
        fallback = _NONE
        in_contact, confidence, source = s[S_RAW] != 0.0, CONFIDENCE_UNAVAILABLE, _FROM_SENSOR
    if mode < 0:  # decided by one source
        mode = _STANCE if in_contact else _SWING
    if fallback != s[S_FALLBACK]:
        s[S_FALLBACK] = fallback
        flags |= FALLBACK_CHANGED
    if (s[S_IN_CONTACT] != 0.0) == in_contact and s[S_MODE] == mode and s[S_CONFIDENCE] == confidence and s[S_SOURCE] == source:
        return flags
    s[S_IN_CONTACT], s[S_MODE], s[S_CONFIDENCE], s[S_SOURCE] = (1.0 if in_contact else 0.0), mode, confidence, source
    return flags | OUT_CHANGED


@njit(cache=True)
def force_reading(state, snap, shared, kin, i, value, t, params, mode_samples):
    """A finite reading of foot ``i`` whole (:func:`sensor_reading`, then :func:`evaluate`); counts the foot's mode
    in ``mode_samples`` and returns the evaluation's flags."""
    sensor_reading(state, snap, shared, i, value, t, params)
    flags = evaluate(state, shared, kin, i, t, params)
    mode_samples[int(state[i, S_MODE])] += 1
    return flags


@njit(cache=True)
def plan_sample(state, shared, kin, t, feet, stance, phase, params, flags):
    """A gait plan: feet[k] (a row, or −1 for a foot the detector does not have) planned in stance (``stance[k]``) at
    ``phase[k]``; each named foot evaluated, its flags in ``flags`` (zero for the others)."""
    _start(shared, t)
    flags[:] = 0
    for k in range(feet.shape[0]):
        i = feet[k]
        if i < 0:
            continue
        s = state[i]
        planned = 1.0 if stance[k] else 0.0
        if not math.isnan(s[S_PLAN]) and planned != s[S_PLAN]:
            s[S_PLAN_TRANSITIONS] += 1.0
        s[S_PLAN], s[S_PHASE], s[S_PLAN_S] = planned, float(phase[k]), t
        _track_disagreement(state, i, t)
        flags[i] |= evaluate(state, shared, kin, i, t, params)


@njit(cache=True)
def joint_sample(kin, ring_t, ring_z, ring_at, t, base_p_feet, support, wx, wy, window_s, height_tol, height_off,
                 velocity_tol, rise_off, state, shared, params, flags):  # fmt: skip
    """A joint sample: the kinematic contacts (:func:`kinematic_contacts`, its arguments first), then the feet that
    read them (an implausible sensor, or the kinematic fallback) evaluated at ``t``, their flags in ``flags``.

    Returns -1 (nothing changed) when a position is not finite, else whether any flag is set.
    """
    if not kinematic_contacts(kin, ring_t, ring_z, ring_at, t, base_p_feet, support, wx, wy, window_s, height_tol,
                              height_off, velocity_tol, rise_off):  # fmt: skip
        return -1
    shared[G_KIN_S] = t
    shared[G_KIN_N] += 1.0
    any_flag = 0
    for i in range(state.shape[0]):
        flags[i] = 0
        if state[i, S_FALLBACK] == _KINEMATICS or state[i, S_REASON] != 0.0:
            flags[i] = evaluate(state, shared, kin, i, t, params)
            if flags[i] != 0:
                any_flag = 1
    return any_flag


@njit(cache=True)
def _unchanged_since_evaluation(state, shared, i, t, params):
    """Whether evaluating foot ``i`` at ``t`` would give what its last evaluation gave.

    True only when nothing the evaluation reads has changed since: no input for the foot (every reading and plan ends
    in an evaluation; a joint sample changes the kinematics, which only a foot with an implausible sensor reads: its
    seen count behind the detector's), and none of its time limits (reading timeout, plan timeout, kinematics
    timeout) crossed between the two stamps. The frozen check, which also reads the other feet, and the start without
    a reading are always re-evaluated. Then the evaluation's stamp moves to ``t``.
    """
    s = state[i]
    e = s[S_EVAL_S]
    if (s[S_KIN_SEEN] != shared[G_KIN_N] and s[S_REASON] != 0.0) or s[S_VALUE_S] == -math.inf:
        return False
    frozen_s = params[P_FROZEN_S]
    if t - s[S_FROZEN_SINCE] >= frozen_s or e - s[S_FROZEN_SINCE] >= frozen_s:
        return False
    timeout = params[P_SENSOR_TIMEOUT_S]
    if (t - s[S_VALUE_S] > timeout) != (e - s[S_VALUE_S] > timeout):
        return False
    timeout = params[P_PLAN_TIMEOUT_S]
    if not math.isnan(s[S_PLAN]) and (t - s[S_PLAN_S] <= timeout) != (e - s[S_PLAN_S] <= timeout):
        return False
    timeout = params[P_JOINTS_TIMEOUT_S]
    if (t - shared[G_KIN_S] <= timeout) != (e - shared[G_KIN_S] <= timeout):
        return False
    s[S_EVAL_S] = t
    return True


@njit(cache=True)
def stale_feet(state, shared, kin, t, params, flags):
    """A query at ``t``: every foot whose evaluation could have changed since its last evaluated again, its flags in
    ``flags``; returns whether any flag is set."""
    any_flag = False
    for i in range(state.shape[0]):
        flags[i] = 0
        if t != state[i, S_EVAL_S] and not _unchanged_since_evaluation(state, shared, i, t, params):
            flags[i] = evaluate(state, shared, kin, i, t, params)
            any_flag = any_flag or flags[i] != 0
    return any_flag
