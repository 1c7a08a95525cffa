"""The contact machine as it was in plain Python (at ee58a53), before it ran compiled: the twin that
``tests/test_contact.py`` holds :class:`fgquad.frontend.contact.ContactDetector` to, with ``==``.

Only the machine and its counters are kept (no summary, no factory); its kinematic fallback calls the same
``kinematic_contacts`` kernel, which has a twin of its own in ``tests/test_contact.py``.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from fgquad.frontend.contact_calibration import ThresholdCalibrator
from fgquad.frontend.contact_kernels import (
    K_CONTACT,
    K_SIZE,
    K_X,
    K_Z,
    kinematic_contacts,
)
from fgquad.frontend.contact_modes import (
    CONFIDENCE_AGREE,
    CONFIDENCE_EDGE,
    CONFIDENCE_KINEMATICS,
    CONFIDENCE_MID_PHASE,
    CONFIDENCE_PLAN_ONLY,
    CONFIDENCE_UNAVAILABLE,
    EDGE_MODES,
    ContactMode,
    FootContact,
    classify,
)
from fgquad.kernels import grown_rings
from fgquad.measurements import FootForce, GaitPlan

_EPS_S = 1e-6  # stamps are rounded to nanoseconds: durations compare with a tolerance


@dataclass(slots=True)
class _Foot:
    """The state of one foot's machine."""

    name: str
    on: float  # thresholds in use [raw units]: the configured ones until calibrated
    off: float
    calibrator: ThresholdCalibrator | None
    calibrated_at_s: float | None = None
    # 1. sensor
    value: float = math.nan
    value_s: float = -math.inf  # stamp of the last finite reading
    raw: bool = False  # hysteresis state
    raw_since_s: float = -math.inf  # when `raw` last changed
    debounced: bool = False
    debounced_since_s: float = -math.inf  # when `debounced` last changed
    loaded_since_s: float | None = None  # raw-loaded without a break since
    # 2. plan
    plan_stance: bool | None = None
    plan_phase: float = 0.0
    plan_s: float = -math.inf
    plan_transitions: int = 0
    disagree_since_s: float | None = None
    # 4. plausibility
    transitions: int = 0  # sensor (raw) transitions
    last_transition_s: float = -math.inf
    snap_plan: int = 0  # plan_transitions at the last own transition
    snap_others: tuple[int, ...] = ()  # every foot's transitions at the last own transition
    frozen_value: float = math.nan
    frozen_since_s: float = -math.inf
    frozen_snap: tuple[int, int] = (0, 0)  # (plan transitions, other feet's transitions) when the value last changed
    stuck: bool = False
    transitions_since_stuck: int = 0
    reason: str | None = None  # why the sensor is implausible now
    # kinematics: in the detector's arrays (:mod:`fgquad.frontend.contact_kernels`), row ``index``
    index: int = 0
    kin_seen: int = 0  # the joint samples the last evaluation had seen (fewer than the detector's: kinematics changed since)
    # output
    out: FootContact | None = None
    fallback: str | None = None
    fallback_since_s: float = 0.0
    eval_s: float = -math.inf  # stamp of the last evaluation


class PythonContactDetector:
    """Contact per foot from foot sensors, the gait plan and (as a fallback) kinematics.

    Construct it with plain values (use :func:`make_contact_detector` for a config);
    feed it measurements in time order; read :meth:`contacts`.

    Args:
        feet: foot names, as the measurements call them; ``on_joints`` rows follow this order.
        thresholds_on, thresholds_off: configured per-foot thresholds [raw units], on >= off.
        auto_thresholds: learn the thresholds online (configured ones until calibrated).
        edge_fraction: early/late window, as a fraction of a planned phase.
        mid_phase_persistence_s: how long a mid-phase disagreement must last to override the plan [s].
        debounce_s: how long a sensor flip must hold without a plan [s].
        min_episode_s: without a plan, the shortest contact or swing episode [s].
        plan_timeout_s: a plan older than this counts as absent [s].
        calibration: keyword arguments of :class:`ThresholdCalibrator` (auto mode).
        standing_window_s: all feet loaded this long = standing; gives the standing level (auto mode) [s].
        frozen_s, frozen_tolerance, stuck_cycles, stuck_min_s, recover_transitions,
            sensor_timeout_s: implausible-sensor rules (module docstring, step 4).
        kin_height_tol_m, kin_height_off_m, kin_velocity_tol_mps, kin_rise_off_mps, kin_velocity_window_s,
            joints_timeout_s: kinematic contact rules.
    """

    def __init__(
        self,
        feet: list[str],
        thresholds_on: list[float],
        thresholds_off: list[float],
        auto_thresholds: bool = False,
        edge_fraction: float = 0.25,
        mid_phase_persistence_s: float = 0.04,
        debounce_s: float = 0.005,
        min_episode_s: float = 0.08,
        plan_timeout_s: float = 0.2,
        calibration: dict[str, float] | None = None,
        standing_window_s: float = 1.0,
        frozen_s: float = 1.0,
        frozen_tolerance: float = 0.0,
        stuck_cycles: int = 2,
        stuck_min_s: float = 1.0,
        recover_transitions: int = 2,
        sensor_timeout_s: float = 0.5,
        kin_height_tol_m: float = 0.02,
        kin_height_off_m: float = 0.03,
        kin_velocity_tol_mps: float = 0.3,
        kin_rise_off_mps: float = 0.3,
        kin_velocity_window_s: float = 0.02,
        joints_timeout_s: float = 0.2,
    ) -> None:
        if not (len(feet) == len(thresholds_on) == len(thresholds_off)) or not feet:
            raise ValueError("one on and one off threshold per foot, at least one foot")
        if any(off > on for on, off in zip(thresholds_on, thresholds_off)):
            raise ValueError("threshold_off must not exceed threshold_on")
        if not 0.0 < edge_fraction < 0.5:
            raise ValueError("edge_fraction must lie in (0, 0.5)")
        self.feet = tuple(feet)
        self.auto_thresholds = bool(auto_thresholds)
        self.edge_fraction = float(edge_fraction)
        self.mid_phase_persistence_s = float(mid_phase_persistence_s)
        self.debounce_s = float(debounce_s)
        self.min_episode_s = float(min_episode_s)
        self.plan_timeout_s = float(plan_timeout_s)
        self.standing_window_s = float(standing_window_s)
        self.frozen_s = float(frozen_s)
        self.frozen_tolerance = float(frozen_tolerance)
        self.stuck_transitions = 2 * int(stuck_cycles)
        self.stuck_min_s = float(stuck_min_s)
        self.recover_transitions = int(recover_transitions)
        self.sensor_timeout_s = float(sensor_timeout_s)
        self.kin_height_tol_m = float(kin_height_tol_m)
        self.kin_height_off_m = float(kin_height_off_m)
        self.kin_velocity_tol_mps = float(kin_velocity_tol_mps)
        self.kin_rise_off_mps = float(kin_rise_off_mps)
        self.kin_velocity_window_s = float(kin_velocity_window_s)
        self.joints_timeout_s = float(joints_timeout_s)
        cal = dict(calibration or {})
        self._feet = [
            _Foot(name, float(on), float(off), ThresholdCalibrator(**cal) if self.auto_thresholds else None, index=i)
            for i, (name, on, off) in enumerate(zip(self.feet, thresholds_on, thresholds_off))
        ]
        n_feet = len(self._feet)
        self._kin = np.zeros((n_feet, K_SIZE))  # every foot's kinematic state (contact_kernels)
        self._kin[:, K_X:K_Z + 1] = math.nan
        self._ring_t, self._ring_z, self._ring_at = np.zeros(16), np.zeros((16, n_feet)), np.zeros(2, dtype=np.int64)
        self._kin_s = -math.inf  # the latest joint sample's stamp
        self._kin_n = 0  # joint samples taken
        self._support = np.zeros(n_feet, dtype=np.bool_)  # in contact by a source other than kinematics
        kinematic_contacts(self._kin.copy(), self._ring_t.copy(), self._ring_z.copy(), self._ring_at.copy(), 0.0,
                           np.zeros((n_feet, 3)), self._support, 0.0, 0.0, 0.02, 0.02, 0.03, 0.3, 0.3)  # compiled now, not on the first sample
        self._index = {name: i for i, name in enumerate(self.feet)}
        self._plan_index: dict[tuple[str, ...], list[int | None]] = {}
        self._standing_check_s = -math.inf
        self._standing_every_s = float(cal.get("update_every_s", 0.5))
        self._first_s: float | None = None
        self._changed = False
        self._contacts: dict[str, FootContact] = {}
        # counters
        self._fallbacks = {name: Counter() for name in self.feet}
        self._fallback_s = {name: Counter() for name in self.feet}
        self._implausible = {name: Counter() for name in self.feet}
        self._mode_samples: Counter[str] = Counter()
        self._mode_entries: Counter[str] = Counter()
        self._touchdowns = 0
        self._liftoffs = 0
        self._standing_levels = 0
        self.rejected_nonfinite = 0
        self.unknown_feet = 0
        for f in self._feet:
            f.snap_others = (0,) * len(self._feet)
            self._publish(f, _agreeing(f.name, False, 0.0, "sensor"), None, 0.0)

    # ------------------------------------------------------------------ inputs

    def on_force(self, m: FootForce) -> None:
        """One foot-sensor reading."""
        i = self._index.get(m.foot)
        if i is None:
            self.unknown_feet += 1
            return
        value = float(m.value)
        if not math.isfinite(value):
            self.rejected_nonfinite += 1
            return
        t = float(m.stamp_s)
        if self._first_s is None:
            self._first_s = t
        f = self._feet[i]
        f.value, f.value_s = value, t
        self._check_frozen(f, t)
        if f.calibrator is not None and f.reason is None and f.calibrator.add(t, value):
            f.on, f.off = f.calibrator.thresholds  # type: ignore[misc]
            if f.calibrated_at_s is None:
                f.calibrated_at_s = t
        self._update_sensor_state(i, f, t)
        if f.stuck or not t - max(f.last_transition_s, self._first_s) < self.stuck_min_s:  # else _check_stuck returns at once
            self._check_stuck(i, f, t)
        if self.auto_thresholds and t >= self._standing_check_s:
            self._standing_check_s = t + self._standing_every_s
            self._check_standing(t)
        out = self._evaluate(f, t)
        self._mode_samples[out.mode._value_] += 1

    def on_plan(self, m: GaitPlan) -> None:
        """The planned contact (stance flag and phase in [0, 1)) of every foot it names."""
        t = float(m.stamp_s)
        self._start(t)
        names = tuple(m.feet)
        index = self._plan_index.get(names)
        if index is None:
            index = self._plan_index[names] = [self._index.get(name) for name in names]
        for k, i in enumerate(index):
            if i is None:
                continue
            f = self._feet[i]
            stance = bool(m.stance[k])
            if f.plan_stance is not None and stance != f.plan_stance:
                f.plan_transitions += 1
            f.plan_stance, f.plan_phase, f.plan_s = stance, float(m.phase[k]), t
            self._track_disagreement(f, t)
            self._evaluate(f, t)

    def on_joints(self, stamp_s: float, base_p_feet: np.ndarray, base_omega: np.ndarray | None = None) -> None:
        """Foot positions for the kinematic fallback.

        Args:
            stamp_s: time [s].
            base_p_feet: foot positions in the base frame [m], shape (F, 3), rows in ``feet`` order.
            base_omega: base angular velocity in the base frame [rad/s], optional; removes the
                relative motion of the stance feet that the base's rotation causes (omega x p).
        """
        t = float(stamp_s)
        self._start(t)  # a foot whose sensor never reads becomes "missing" sensor_timeout_s after the joints start
        p = np.asarray(base_p_feet, dtype=float)
        if p.shape != (len(self._feet), 3):
            return
        wx, wy = (0.0, 0.0) if base_omega is None else (float(base_omega[0]), float(base_omega[1]))
        if not (math.isfinite(wx) and math.isfinite(wy)):
            wx, wy = 0.0, 0.0
        if self._ring_at[1] == len(self._ring_t):
            self._ring_t, self._ring_z = grown_rings(self._ring_at, self._ring_t, self._ring_z)
        if not kinematic_contacts(self._kin, self._ring_t, self._ring_z, self._ring_at, t, p, self._support, wx, wy,
                                  self.kin_velocity_window_s, self.kin_height_tol_m, self.kin_height_off_m,
                                  self.kin_velocity_tol_mps, self.kin_rise_off_mps):
            return  # a position not finite
        self._kin_s = t
        self._kin_n += 1
        for f in self._feet:
            if f.fallback == "kinematics" or f.reason is not None:
                self._evaluate(f, t)

    # ------------------------------------------------------------------ outputs

    def contacts(self, stamp_s: float) -> dict[str, FootContact]:
        """Contact of every foot at ``stamp_s`` (after the measurements fed so far).

        Returns a new dict; its FootContact values are replaced, never mutated, on change.
        """
        t = float(stamp_s)
        for f in self._feet:
            if t != f.eval_s and not self._unchanged_since_evaluation(f, t):
                self._evaluate(f, t)
        return dict(self._contacts)

    def _unchanged_since_evaluation(self, f: _Foot, t: float) -> bool:
        """Whether evaluating ``f`` at ``t`` would give what its last evaluation gave.

        True only when nothing the evaluation reads has changed since: no input for the
        foot (every reading and plan ends in an evaluation; a joint sample changes the kinematics,
        which only a foot with an implausible sensor reads: ``kin_seen`` behind the detector's count), and none of its time limits (reading
        timeout, plan timeout, kinematics timeout) crossed between the two stamps. The
        frozen check, which also reads the other feet, and the start without a reading are
        always re-evaluated.
        """
        e = f.eval_s
        if (f.kin_seen != self._kin_n and f.reason is not None) or f.value_s == -math.inf:
            return False
        if t - f.frozen_since_s >= self.frozen_s or e - f.frozen_since_s >= self.frozen_s:
            return False
        timeout = self.sensor_timeout_s
        if (t - f.value_s > timeout) != (e - f.value_s > timeout):
            return False
        timeout = self.plan_timeout_s
        if f.plan_stance is not None and (t - f.plan_s <= timeout) != (e - f.plan_s <= timeout):
            return False
        timeout = self.joints_timeout_s
        if (t - self._kin_s <= timeout) != (e - self._kin_s <= timeout):
            return False
        f.eval_s = t
        return True

    def changed(self) -> bool:
        out, self._changed = self._changed, False
        return out

    # ------------------------------------------------------------------ 1. sensor state

    def _start(self, t: float) -> None:
        if self._first_s is None:
            self._first_s = t

    def _calibrated(self, f: _Foot) -> bool:
        return f.calibrator is not None and f.calibrator.calibration is not None

    def _update_sensor_state(self, i: int, f: _Foot, t: float) -> None:
        """Hysteresis, debounce, transition bookkeeping and disagreement tracking for a new reading."""
        first = f.raw_since_s == -math.inf
        raw = f.value >= f.on if (first or not f.raw) else f.value > f.off
        if first:
            f.raw, f.raw_since_s, f.debounced, f.debounced_since_s = raw, t, raw, t
        elif raw != f.raw:
            f.raw, f.raw_since_s = raw, t
            f.transitions += 1
            f.last_transition_s = t
            f.snap_plan = f.plan_transitions
            f.snap_others = tuple(g.transitions for g in self._feet)
            if f.stuck:
                f.transitions_since_stuck += 1
        if f.debounced != f.raw and t - f.raw_since_s >= self.debounce_s - _EPS_S and t - f.debounced_since_s >= self.min_episode_s - _EPS_S:
            f.debounced, f.debounced_since_s = f.raw, t
        if f.raw:
            if f.loaded_since_s is None:
                f.loaded_since_s = t
        else:
            f.loaded_since_s = None
        self._track_disagreement(f, t)

    def _track_disagreement(self, f: _Foot, t: float) -> None:
        if f.plan_stance is None or f.raw == f.plan_stance:
            f.disagree_since_s = None
        elif f.disagree_since_s is None:
            f.disagree_since_s = t

    def _check_standing(self, t: float) -> None:
        """All feet loaded for the standing window: their median readings are the standing levels (auto mode)."""
        since = t - self.standing_window_s
        for f in self._feet:
            if f.reason is not None or f.loaded_since_s is None or f.loaded_since_s > since:
                return
        for f in self._feet:
            level = f.calibrator.recent_median(since) if f.calibrator is not None else None
            if level is not None:
                f.calibrator.set_standing_level(level)
        self._standing_levels += 1

    # ------------------------------------------------------------------ 4. plausibility

    def _others_transitions(self, f: _Foot) -> int:
        n = 0
        for g in self._feet:
            if g is not f and g.reason is None:
                n += g.transitions
        return n

    def _check_frozen(self, f: _Foot, t: float) -> None:
        if not abs(f.value - f.frozen_value) <= self.frozen_tolerance:  # also true for the first (NaN) value
            f.frozen_value, f.frozen_since_s = f.value, t
            f.frozen_snap = (f.plan_transitions, self._others_transitions(f))

    def _is_frozen(self, f: _Foot, t: float) -> bool:
        if t - f.frozen_since_s < self.frozen_s:
            return False
        plan0, others0 = f.frozen_snap
        return f.plan_transitions - plan0 >= 2 or self._others_transitions(f) - others0 >= 2

    def _check_stuck(self, i: int, f: _Foot, t: float) -> None:
        if f.stuck:
            if f.transitions_since_stuck >= self.recover_transitions:
                f.stuck = False
            return
        since = t - max(f.last_transition_s, self._first_s if self._first_s is not None else t)
        if since < self.stuck_min_s:
            return
        if f.plan_stance is not None and t - f.plan_s <= self.plan_timeout_s:
            activity = f.plan_transitions - f.snap_plan
        else:
            others = [g.transitions - f.snap_others[j] for j, g in enumerate(self._feet) if j != i and g.reason is None]
            others.sort()
            activity = others[len(others) // 2] if others else 0  # the upper median
        if activity >= self.stuck_transitions:
            f.stuck, f.transitions_since_stuck = True, 0

    def _implausible_reason(self, f: _Foot, t: float) -> str | None:
        if f.value_s == -math.inf:
            start = self._first_s if self._first_s is not None else t
            return "missing" if t - start > self.sensor_timeout_s else None
        if t - f.value_s > self.sensor_timeout_s:
            return "missing"
        if f.stuck:
            return "stuck"
        if self._is_frozen(f, t):
            return "frozen"
        return None

    # ------------------------------------------------------------------ kinematics

    def _kinematics_fresh(self, t: float) -> bool:
        return t - self._kin_s <= self.joints_timeout_s

    # ------------------------------------------------------------------ 2./3. decide

    def _evaluate(self, f: _Foot, t: float) -> FootContact:
        f.eval_s = t
        f.kin_seen = self._kin_n
        # _implausible_reason, with its common outcomes first
        if f.value_s == -math.inf or f.stuck or not t - f.frozen_since_s < self.frozen_s:
            reason = self._implausible_reason(f, t)
        else:
            reason = "missing" if t - f.value_s > self.sensor_timeout_s else None
        if reason != f.reason:
            if reason is not None:
                self._implausible[f.name][reason] += 1
            f.reason = reason
        plan_ok = f.plan_stance is not None and t - f.plan_s <= self.plan_timeout_s
        fallback: str | None = None
        if reason is None and f.value_s > -math.inf:
            if plan_ok:
                in_contact, mode, confidence = self._merge(f)
                source = "sensor+plan"
            else:
                in_contact, mode, confidence, source = f.debounced, None, self._sensor_confidence(f), "sensor"
        elif reason is None:  # no reading yet, and not for long
            if plan_ok:
                in_contact, mode, confidence, source = bool(f.plan_stance), None, CONFIDENCE_PLAN_ONLY, "plan"
            else:
                in_contact, mode, confidence, source = False, None, 0.0, "sensor"
        elif plan_ok:
            fallback = "plan"
            in_contact, mode, confidence, source = bool(f.plan_stance), None, CONFIDENCE_PLAN_ONLY, "plan"
        elif self._kinematics_fresh(t):
            fallback = "kinematics"
            in_contact, mode, confidence, source = bool(self._kin[f.index, K_CONTACT]), None, CONFIDENCE_KINEMATICS, "kinematics"
        else:
            fallback = "none"
            in_contact, mode, confidence, source = f.raw, None, CONFIDENCE_UNAVAILABLE, "sensor"
        if mode is None:  # decided by one source
            mode = ContactMode.STANCE if in_contact else ContactMode.SWING
        prev = f.out
        if fallback != f.fallback:
            self._switch_fallback(f, fallback, t)
        if prev is not None and prev.in_contact == in_contact and prev.mode is mode and prev.confidence == confidence and prev.source == source:
            return prev
        out = FootContact(f.name, in_contact, mode, confidence, source)
        self._replace(f, prev, out)
        return out

    def _merge(self, f: _Foot) -> tuple[bool, ContactMode, float]:
        """Sensor and plan: the contact the estimators should use, the Fig. 6 mode and the confidence."""
        plan_stance = bool(f.plan_stance)
        mode = classify(f.raw, plan_stance, f.plan_phase, self.edge_fraction)
        if f.raw == plan_stance:
            return f.raw, mode, CONFIDENCE_AGREE
        if mode in EDGE_MODES:
            return f.raw, mode, CONFIDENCE_EDGE
        since = f.disagree_since_s
        persisted = since is not None and f.value_s - since >= self.mid_phase_persistence_s - _EPS_S
        return (f.raw if persisted else plan_stance), mode, CONFIDENCE_MID_PHASE

    def _sensor_confidence(self, f: _Foot) -> float:
        """0.5 at the middle of the hysteresis band, 1 half a band width beyond its edge on the reported side."""
        on, off = f.on, f.off
        width, floor = on - off, 1e-9 * (abs(on) if abs(on) > 1.0 else 1.0)  # max(on - off, 1e-9 * max(|on|, 1))
        if floor > width:
            width = floor
        d = (f.value - 0.5 * (on + off)) / width
        c = 0.5 + 0.5 * (d if f.debounced else -d)
        return 1.0 if c >= 1.0 else (c if c > 0.0 else 0.0)

    def _publish(self, f: _Foot, out: FootContact, fallback: str | None, t: float) -> None:
        prev = f.out
        if fallback != f.fallback:
            self._switch_fallback(f, fallback, t)
        if prev is not None and prev == out:
            return
        self._replace(f, prev, out)

    def _switch_fallback(self, f: _Foot, fallback: str | None, t: float) -> None:
        if f.fallback is not None:
            self._fallback_s[f.name][f.fallback] += max(0.0, t - f.fallback_since_s)
        if fallback is not None:
            self._fallbacks[f.name][fallback] += 1
            f.fallback_since_s = t
        f.fallback = fallback

    def _replace(self, f: _Foot, prev: FootContact | None, out: FootContact) -> None:
        f.out = out
        self._contacts[f.name] = out
        self._support[f.index] = out.in_contact and out.source != "kinematics"  # the kinematic references
        if prev is None:
            return
        if prev.in_contact != out.in_contact:
            self._changed = True
            if out.in_contact:
                self._touchdowns += 1
            else:
                self._liftoffs += 1
        if prev.mode != out.mode:
            self._mode_entries[out.mode.value] += 1


def _agreeing(foot: str, in_contact: bool, confidence: float, source: str) -> FootContact:
    """A contact decided by one source: STANCE or SWING."""
    return FootContact(foot, in_contact, ContactMode.STANCE if in_contact else ContactMode.SWING, confidence, source)
