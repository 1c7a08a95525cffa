"""Per-foot contact state machine: the foot sensor merged with the planned gait (paper Fig. 6).

Every foot runs the same machine, fed causally one measurement at a time:

1. **Sensor state.** A hysteresis on the foot's reading (loaded at ``on`` or above,
   unloaded at ``off`` or below), per foot. The thresholds are the robot config's
   (``threshold_mode="configured"``) or learnt online from the two clusters of the
   foot's readings (``"auto"``, see :mod:`fgquad.frontend.contact_calibration`), with
   the configured ones in use until the first calibration is accepted.
2. **Mode.** With a plan, the sensor state against the plan phase gives one of the
   eight modes of :mod:`fgquad.frontend.contact_modes` (the six disagreements of Fig. 6
   and the two agreements). Reading: contact & early swing = late lift-off, contact &
   swing = unexpected contact (stumble), contact & late swing = early touchdown, swing &
   early contact = late touchdown, swing & contact = lost contact (slip or sensor fault),
   swing & late contact = early lift-off. The early/late windows are the first/last
   ``edge_fraction`` of each planned phase.
3. **In contact, for the estimators.**

   * agreement: the common state, confidence 1;
   * a disagreement at an edge (early/late window): the sensor decides at once (early
     touchdown -> contact, late touchdown -> not yet, late lift-off -> still in contact,
     early lift-off -> not), confidence 0.7;
   * a mid-phase disagreement: the plan decides until the disagreement has lasted
     ``mid_phase_persistence_s`` (measured from when it began, so a late touchdown that
     runs past the window keeps following the sensor), then the sensor; confidence 0.3;
   * without a plan (none received, or none for ``plan_timeout_s``): the sensor state,
     debounced: a flip must hold over readings spanning ``debounce_s`` and cannot end an
     episode (contact or swing) younger than ``min_episode_s`` - on the real Go1 the foot
     bounces for ~40 ms after impact, reading light load, which would otherwise count as
     a lift-off and a second touchdown. The confidence grows with the reading's distance
     from the hysteresis band.

4. **Implausible sensor.** A foot sensor is *frozen* when its reading has not changed
   for ``frozen_s`` while the plan or the other feet changed contact, *stuck* when it
   made no transition while its plan (or, without a plan, the median other foot) made
   ``2 * stuck_cycles`` of them (and for at least ``stuck_min_s``), *missing* when no
   reading came for ``sensor_timeout_s``. Such a foot falls back to the plan if there
   is one, else to kinematics (:meth:`ContactDetector.on_joints`: a foot whose base-frame
   z is near the lowest other feet in contact and that does not move vertically
   relative to them - after removing the omega x p motion the base's rotation gives
   fixed feet, when the caller passes the gyro - is in contact), else keeps its sensor with confidence 0.1
   (fallback kind ``none``). A frozen sensor is trusted again once its reading changes, a
   stuck one after ``recover_transitions`` transitions of its own, a missing one with
   its next reading. Every fallback episode is counted per foot and kind in
   :meth:`ContactDetector.summary`.

Every foot starts unloaded until its first reading. Non-finite readings are ignored and
counted.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from dataclasses import dataclass
from typing import Any

import numpy as np

from fgquad.config import FgquadConfig
from fgquad.errors import ConfigError
from fgquad.frontend.contact_calibration import ThresholdCalibrator
from fgquad.frontend.contact_kernels import (
    FALLBACK_CHANGED,
    FALLBACKS,
    G_FIRST_S,
    G_SIZE,
    G_STARTED,
    K_SIZE,
    K_X,
    K_Z,
    N_MODES,
    OUT_CHANGED,
    P_SIZE,
    REASON_CHANGED,
    REASONS,
    S_CONFIDENCE,
    S_DEBOUNCED_SINCE,
    S_DISAGREE_SINCE,
    S_EVAL_S,
    S_FALLBACK,
    S_FROZEN_SINCE,
    S_FROZEN_VALUE,
    S_IN_CONTACT,
    S_LAST_TRANSITION,
    S_LOADED_SINCE,
    S_MODE,
    S_OFF,
    S_ON,
    S_PLAN,
    S_PLAN_S,
    S_RAW_SINCE,
    S_REASON,
    S_SIZE,
    S_SOURCE,
    S_VALUE,
    S_VALUE_S,
    SOURCES,
    evaluate,
    force_reading,
    joint_sample,
    plan_sample,
    sensor_reading,
    stale_feet,
)
from fgquad.frontend.contact_modes import ContactMode, FootContact
from fgquad.kernels import grown_rings
from fgquad.measurements import FootForce, GaitPlan

__all__ = ["ContactDetector", "ContactMode", "FootContact", "make_contact_detector"]

log = logging.getLogger(__name__)

_MODES = tuple(ContactMode)  # by the kernels' mode code
assert len(_MODES) == N_MODES


@dataclass(slots=True)
class _Foot:
    """What one foot's machine keeps in Python; its numbers are the detector's state row ``index``
    (:mod:`fgquad.frontend.contact_kernels`)."""

    name: str
    index: int
    calibrator: ThresholdCalibrator | None
    calibrated_at_s: float | None = None
    reason: str | None = None  # why the sensor is implausible now (the state's reason code, by name)
    fallback: str | None = None  # what replaces it (the state's fallback code, by name)
    fallback_since_s: float = 0.0
    out: FootContact | None = None  # the state's output columns, as the estimators read them


class ContactDetector:
    """Contact per foot from foot sensors, the gait plan and (as a fallback) kinematics.

    Construct it with plain values (use :func:`make_contact_detector` for a config);
    feed it measurements in time order; read :meth:`contacts`. The machine runs compiled
    (:mod:`fgquad.frontend.contact_kernels`): every foot's state is a row of arrays, and
    what changes by name (the output's ``FootContact``, the log, the counters) is made here
    from the flags a step returns.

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
        self._params = np.array([  # contact_kernels.P_*, in order
            self.edge_fraction, self.mid_phase_persistence_s, self.debounce_s, self.min_episode_s, self.plan_timeout_s,
            self.frozen_s, self.frozen_tolerance, self.stuck_transitions, self.stuck_min_s, self.recover_transitions,
            self.sensor_timeout_s, self.joints_timeout_s,
        ])
        assert self._params.shape == (P_SIZE,)
        cal = dict(calibration or {})
        self._feet = [
            _Foot(name, i, ThresholdCalibrator(**cal) if self.auto_thresholds else None)
            for i, name in enumerate(self.feet)
        ]
        n_feet = len(self._feet)
        s = self._s = np.zeros((n_feet, S_SIZE))  # every foot's sensor machine (contact_kernels)
        s[:, S_ON], s[:, S_OFF] = thresholds_on, thresholds_off
        s[:, S_VALUE], s[:, S_FROZEN_VALUE] = math.nan, math.nan
        never = [S_VALUE_S, S_RAW_SINCE, S_DEBOUNCED_SINCE, S_LAST_TRANSITION, S_FROZEN_SINCE, S_PLAN_S, S_EVAL_S]
        s[:, never] = -math.inf
        s[:, [S_LOADED_SINCE, S_PLAN, S_DISAGREE_SINCE]] = math.nan
        s[:, S_MODE], s[:, S_SOURCE] = _MODES.index(ContactMode.SWING), SOURCES.index("sensor")  # unloaded until read
        self._snap = np.zeros((n_feet, n_feet))  # every foot's transitions at each foot's last own transition
        self._shared = np.array([0.0, math.nan, -math.inf, 0.0])  # contact_kernels.G_*: started, first stamp, joints' stamp and count
        assert self._shared.shape == (G_SIZE,)
        self._flags = np.zeros(n_feet, dtype=np.int64)
        self._kin = np.zeros((n_feet, K_SIZE))  # every foot's kinematic state (contact_kernels)
        self._kin[:, K_X:K_Z + 1] = math.nan
        self._ring_t, self._ring_z, self._ring_at = np.zeros(16), np.zeros((16, n_feet)), np.zeros(2, dtype=np.int64)
        self._support = np.zeros(n_feet, dtype=np.bool_)  # in contact by a source other than kinematics
        self._stance = np.zeros(n_feet, dtype=np.bool_)  # the outputs' in_contact, in ``feet`` order
        self._warm_up()
        self._index = {name: i for i, name in enumerate(self.feet)}
        self._plan_index: dict[tuple[str, ...], np.ndarray] = {}
        self._standing_check_s = -math.inf
        self._standing_every_s = float(cal.get("update_every_s", 0.5))
        self._changed = False
        self._contacts: dict[str, FootContact] = {}
        # counters
        self._fallbacks = {name: Counter() for name in self.feet}
        self._fallback_s = {name: Counter() for name in self.feet}
        self._implausible = {name: Counter() for name in self.feet}
        self._mode_samples = np.zeros(N_MODES, dtype=np.int64)  # readings per mode code
        self._mode_entries: Counter[str] = Counter()
        self._touchdowns = 0
        self._liftoffs = 0
        self._standing_levels = 0
        self.rejected_nonfinite = 0
        self.unknown_feet = 0
        self.rejected_plans = 0
        for f in self._feet:
            f.out = self._contacts[f.name] = FootContact(f.name, False, ContactMode.SWING, 0.0, "sensor")

    def _warm_up(self) -> None:
        """Compile the kernels now, not on the first measurements, on copies of the fresh state."""
        n = len(self._feet)
        s, snap, shared, kin, flags = self._s.copy(), self._snap.copy(), self._shared.copy(), self._kin.copy(), self._flags.copy()
        force_reading(s, snap, shared, kin, 0, 1.0, 0.0, self._params, np.zeros(N_MODES, dtype=np.int64))
        sensor_reading(s, snap, shared, 0, 1.0, 0.01, self._params)
        evaluate(s, shared, kin, 0, 0.01, self._params)
        plan_sample(s, shared, kin, 0.02, np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.bool_), np.zeros(1), self._params, flags)
        joint_sample(kin, self._ring_t.copy(), self._ring_z.copy(), self._ring_at.copy(), 0.03, np.zeros((n, 3)),
                     self._support.copy(), 0.0, 0.0, 0.02, 0.02, 0.03, 0.3, 0.3, s, shared, self._params, flags)  # fmt: skip
        stale_feet(s, shared, kin, 0.04, self._params, flags)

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
        f = self._feet[i]
        if f.calibrator is None:
            flags = force_reading(self._s, self._snap, self._shared, self._kin, i, value, t, self._params, self._mode_samples)
        else:  # the thresholds learnt online: the calibrator, the steps, the standing check, the evaluation
            if f.reason is None and f.calibrator.add(t, value):
                f_on, f_off = f.calibrator.thresholds  # type: ignore[misc]
                self._s[i, S_ON], self._s[i, S_OFF] = f_on, f_off
                if f.calibrated_at_s is None:
                    f.calibrated_at_s = t
                    log.info("foot %s: thresholds calibrated at %.2f s: on %.1f, off %.1f", f.name, t, f_on, f_off)
            sensor_reading(self._s, self._snap, self._shared, i, value, t, self._params)
            if t >= self._standing_check_s:
                self._standing_check_s = t + self._standing_every_s
                self._check_standing(t)
            flags = evaluate(self._s, self._shared, self._kin, i, t, self._params)
            self._mode_samples[int(self._s[i, S_MODE])] += 1
        if flags:
            self._settle(f, flags, t)

    def on_plan(self, m: GaitPlan) -> None:
        """The planned contact (stance flag and phase in [0, 1)) of every foot it names. A plan whose stance or phase
        does not give one value per named foot is left out and counted (``rejected_plans``)."""
        t = float(m.stamp_s)
        names = tuple(m.feet)
        stance = np.array(m.stance, dtype=np.bool_)  # copies: the kernel takes writeable, contiguous arrays
        phase = np.array(m.phase, dtype=float)
        if stance.shape != (len(names),) or phase.shape != (len(names),):
            self.rejected_plans += 1
            if self.rejected_plans == 1:
                log.warning("gait plan at %.3f s: %d feet but stance %s and phase %s; left out (further ones are counted)",
                            t, len(names), stance.shape, phase.shape)  # fmt: skip
            return
        index = self._plan_index.get(names)
        if index is None:
            index = self._plan_index[names] = np.array([self._index.get(name, -1) for name in names], dtype=np.int64)
        flags = self._flags
        if len(set(names)) == len(names):
            plan_sample(self._s, self._shared, self._kin, t, index, stance, phase, self._params, flags)
            self._settle_all(flags, t)
            return
        for k in range(len(names)):  # a foot named twice: every entry in turn, each change settled, as they come
            plan_sample(self._s, self._shared, self._kin, t, index[k : k + 1], stance[k : k + 1], phase[k : k + 1],
                        self._params, flags)  # fmt: skip
            self._settle_all(flags, t)

    def on_joints(self, stamp_s: float, base_p_feet: np.ndarray, base_omega: np.ndarray | None = None) -> None:
        """Foot positions for the kinematic fallback.

        Args:
            stamp_s: time [s].
            base_p_feet: foot positions in the base frame [m], shape (F, 3), rows in ``feet`` order.
            base_omega: base angular velocity in the base frame [rad/s], optional; removes the
                relative motion of the stance feet that the base's rotation causes (omega x p).
        """
        t = float(stamp_s)
        if self._shared[G_STARTED] == 0.0:  # a foot whose sensor never reads becomes "missing" sensor_timeout_s after the joints start
            self._shared[G_STARTED], self._shared[G_FIRST_S] = 1.0, t
        p = np.asarray(base_p_feet, dtype=float)
        if p.shape != (len(self._feet), 3):
            return
        wx, wy = (0.0, 0.0) if base_omega is None else (float(base_omega[0]), float(base_omega[1]))
        if not (math.isfinite(wx) and math.isfinite(wy)):
            wx, wy = 0.0, 0.0
        if self._ring_at[1] == len(self._ring_t):
            self._ring_t, self._ring_z = grown_rings(self._ring_at, self._ring_t, self._ring_z)
        if joint_sample(self._kin, self._ring_t, self._ring_z, self._ring_at, t, p, self._support, wx, wy,
                        self.kin_velocity_window_s, self.kin_height_tol_m, self.kin_height_off_m, self.kin_velocity_tol_mps,
                        self.kin_rise_off_mps, self._s, self._shared, self._params, self._flags) > 0:  # fmt: skip
            self._settle_all(self._flags, t)

    # ------------------------------------------------------------------ outputs

    def contacts(self, stamp_s: float) -> dict[str, FootContact]:
        """Contact of every foot at ``stamp_s`` (after the measurements fed so far): a foot whose evaluation could have
        changed since it was last evaluated (an input, or a time limit crossed) is evaluated again.

        Returns a new dict; its FootContact values are replaced, never mutated, on change.
        """
        t = float(stamp_s)
        if stale_feet(self._s, self._shared, self._kin, t, self._params, self._flags):
            self._settle_all(self._flags, t)
        return dict(self._contacts)

    def stance(self) -> np.ndarray:
        """Every foot's ``in_contact`` as :meth:`contacts` last gave them, in ``feet`` order (a copy)."""
        return self._stance.copy()

    def changed(self) -> bool:
        """Whether any foot's ``in_contact`` flipped since the last call."""
        out, self._changed = self._changed, False
        return out

    def thresholds(self) -> dict[str, tuple[float, float]]:
        """The (on, off) thresholds in use per foot [raw units]."""
        return {f.name: (float(self._s[f.index, S_ON]), float(self._s[f.index, S_OFF])) for f in self._feet}

    def summary(self) -> dict[str, Any]:
        """Counters for the run summary.

        Keys: ``fallbacks`` (episodes per foot and kind: ``plan``, ``kinematics``, ``none``),
        ``fallbacks_total``, ``fallback_s`` (time per foot and kind [s]), ``implausible``
        (episodes per foot and reason: ``frozen``, ``stuck``, ``missing``), ``thresholds``
        (on/off in use per foot and whether calibrated), ``calibrations`` (accepted
        calibrations per foot), ``calibrated_at_s``, ``standing_levels`` (standing phases
        seen), ``mode_samples`` (readings per mode), ``mode_entries`` (entries per mode),
        ``touchdowns``, ``liftoffs``, ``rejected_nonfinite_force``, ``unknown_feet``, ``rejected_plans``
        (plans without one stance and one phase per foot).
        """
        now = float(np.max(self._s[:, S_VALUE_S]))  # the latest reading's stamp (−inf before any)
        fallback_s = {}
        for f in self._feet:
            c = Counter(self._fallback_s[f.name])
            if f.fallback is not None:
                c[f.fallback] += max(0.0, now - f.fallback_since_s)
            fallback_s[f.name] = {k: round(v, 3) for k, v in c.items()}
        thresholds = self.thresholds()
        return {
            "threshold_mode": "auto" if self.auto_thresholds else "configured",
            "thresholds": {
                f.name: {"on": thresholds[f.name][0], "off": thresholds[f.name][1], "calibrated": self._calibrated(f)}
                for f in self._feet
            },
            "calibrations": {f.name: (f.calibrator.accepted if f.calibrator else 0) for f in self._feet},
            "calibrated_at_s": {f.name: f.calibrated_at_s for f in self._feet},
            "standing_levels": self._standing_levels,
            "fallbacks": {name: dict(c) for name, c in self._fallbacks.items()},
            "fallbacks_total": sum(sum(c.values()) for c in self._fallbacks.values()),
            "fallback_s": fallback_s,
            "implausible": {name: dict(c) for name, c in self._implausible.items()},
            "mode_samples": {mode.value: int(n) for mode, n in zip(_MODES, self._mode_samples) if n},
            "mode_entries": dict(self._mode_entries),
            "touchdowns": self._touchdowns,
            "liftoffs": self._liftoffs,
            "rejected_nonfinite_force": self.rejected_nonfinite,
            "unknown_feet": self.unknown_feet,
            "rejected_plans": self.rejected_plans,
        }

    # ------------------------------------------------------------------ what changed, by name

    def _settle_all(self, flags: np.ndarray, t: float) -> None:
        for i in np.flatnonzero(flags).tolist():
            self._settle(self._feet[i], int(flags[i]), t)

    def _settle(self, f: _Foot, flags: int, t: float) -> None:
        """An evaluation of ``f`` at ``t`` changed its reason, its fallback or its output (``flags``): log, count,
        and make the new ``FootContact``."""
        s = self._s[f.index]
        if flags & REASON_CHANGED:
            reason = REASONS[int(s[S_REASON])]
            if reason is not None:
                self._implausible[f.name][reason] += 1
                log.info("foot %s: sensor %s at %.2f s", f.name, reason, t)
            elif f.reason is not None:
                log.info("foot %s: sensor plausible again at %.2f s", f.name, t)
            f.reason = reason
        if flags & FALLBACK_CHANGED:
            self._switch_fallback(f, FALLBACKS[int(s[S_FALLBACK])], t)
        if flags & OUT_CHANGED:
            in_contact, mode, confidence, source = s[[S_IN_CONTACT, S_MODE, S_CONFIDENCE, S_SOURCE]].tolist()
            self._replace(f, f.out, FootContact(f.name, in_contact != 0.0, _MODES[int(mode)], confidence, SOURCES[int(source)]))

    def _calibrated(self, f: _Foot) -> bool:
        return f.calibrator is not None and f.calibrator.calibration is not None

    def _check_standing(self, t: float) -> None:
        """All feet loaded for the standing window: their median readings are the standing levels (auto mode)."""
        since = t - self.standing_window_s
        for f in self._feet:
            loaded_since = self._s[f.index, S_LOADED_SINCE]
            if f.reason is not None or not loaded_since <= since:  # also when not loaded (NaN)
                return
        for f in self._feet:
            level = f.calibrator.recent_median(since) if f.calibrator is not None else None
            if level is not None:
                f.calibrator.set_standing_level(level)
        self._standing_levels += 1

    def _switch_fallback(self, f: _Foot, fallback: str | None, t: float) -> None:
        if f.fallback is not None:
            self._fallback_s[f.name][f.fallback] += max(0.0, t - f.fallback_since_s)
        if fallback is not None:
            self._fallbacks[f.name][fallback] += 1
            f.fallback_since_s = t
            log.info("foot %s: contact from %s at %.2f s", f.name, fallback, t)
        f.fallback = fallback

    def _replace(self, f: _Foot, prev: FootContact | None, out: FootContact) -> None:
        f.out = out
        self._contacts[f.name] = out
        self._support[f.index] = out.in_contact and out.source != "kinematics"  # the kinematic references
        self._stance[f.index] = out.in_contact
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


def make_contact_detector(config: FgquadConfig, feet: list[str]) -> ContactDetector:
    """Build the detector for ``feet`` from ``config.contact`` and the robot's per-foot thresholds.

    Raises:
        ConfigError: a foot the robot config does not list.
    """
    by_name = {f.name: f for f in config.robot.feet}
    missing = [name for name in feet if name not in by_name]
    if missing:
        raise ConfigError(f"contact: foot '{missing[0]}' is not in robot.feet ({', '.join(by_name)})")
    c = config.contact
    auto, plaus, kin = c.auto, c.plausibility, c.kinematics
    calibration = {
        "window_s": auto.window_s,
        "update_every_s": auto.update_every_s,
        "on_fraction": auto.on_fraction,
        "off_fraction": auto.off_fraction,
        "on_sigma": auto.on_sigma,
        "off_sigma": auto.off_sigma,
        "min_separation_sigma": auto.min_separation_sigma,
        "min_cluster_fraction": auto.min_cluster_fraction,
        "loaded_quantile": auto.loaded_quantile,
        "min_noise": auto.min_noise,
    }
    return ContactDetector(
        list(feet),
        [by_name[name].force.threshold_on for name in feet],
        [by_name[name].force.threshold_off for name in feet],
        auto_thresholds=c.threshold_mode == "auto",
        edge_fraction=c.edge_fraction,
        mid_phase_persistence_s=c.mid_phase_persistence_s,
        debounce_s=c.debounce_s,
        min_episode_s=c.min_episode_s,
        plan_timeout_s=c.plan_timeout_s,
        calibration=calibration,
        standing_window_s=auto.standing_window_s,
        frozen_s=plaus.frozen_s,
        frozen_tolerance=plaus.frozen_tolerance,
        stuck_cycles=plaus.stuck_cycles,
        stuck_min_s=plaus.stuck_min_s,
        recover_transitions=plaus.recover_transitions,
        sensor_timeout_s=plaus.sensor_timeout_s,
        kin_height_tol_m=kin.height_tol_m,
        kin_height_off_m=kin.height_off_m,
        kin_velocity_tol_mps=kin.velocity_tol_mps,
        kin_rise_off_mps=kin.rise_off_mps,
        kin_velocity_window_s=kin.velocity_window_s,
        joints_timeout_s=kin.joints_timeout_s,
    )
