"""Contact state machine: Fig. 6 modes, sensor-only debouncing, auto thresholds, implausible sensors.

Simulated logs (18 s of the default scenario: per-foot sensor offsets/gains, 20 ms
early/late contact jitter) are scored against /ground_truth/contact (F1) and the
simulator's exact touchdown/lift-off times; the real Go1 log checks the auto-calibrated
thresholds and that sensor-only detection gives a plausible trot. The replay and scoring
helpers are the benchmark's (benchmarks/contact_accuracy.py).
"""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fgquad.config import load_config
from fgquad.errors import ConfigError, LogError
from fgquad.frontend.contact import ContactDetector, ContactMode, make_contact_detector
from fgquad.frontend.contact_calibration import ThresholdCalibrator, otsu_split
from fgquad.frontend.contact_modes import classify
from fgquad.io.reader import LogReader, read_summary
from fgquad.measurements import FootForce, GaitPlan, JointState
from fgquad.sim import simulate
from fgquad.sim.faults import frozen_encoders, stuck_foot_sensor

ROOT = Path(__file__).resolve().parents[1]
SCENARIO = ROOT / "configs" / "scenarios" / "default.yaml"
GO1_CONFIG = ROOT / "configs" / "go1_square.yaml"
SIM_S = 18.0


def _load_benchmark() -> Any:
    spec = importlib.util.spec_from_file_location("contact_accuracy", ROOT / "benchmarks" / "contact_accuracy.py")
    module = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    sys.modules["contact_accuracy"] = module
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    return module


bench = _load_benchmark()


def _sim_config(contact: dict[str, Any] | None = None, sim: dict[str, Any] | None = None):
    return load_config(SCENARIO, overrides={"sim": {"duration_s": SIM_S, **(sim or {})}, "contact": contact or {}})


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("contact") / "default_18s.mcap"
    simulate(_sim_config(), path)
    return path


def _detector(feet: tuple[str, ...] = ("A",), **kwargs: Any) -> ContactDetector:
    return ContactDetector(list(feet), [50.0] * len(feet), [25.0] * len(feet), **kwargs)


def _force(det: ContactDetector, t: float, value: float, foot: str = "A") -> None:
    det.on_force(FootForce(t, foot, value))


def _plan(det: ContactDetector, t: float, stance: bool, phase: float, foot: str = "A") -> None:
    det.on_plan(GaitPlan(t, (foot,), np.array([stance]), np.array([phase])))


# ----------------------------------------------------------------------------- modes, constructed


@pytest.mark.parametrize(
    ("sensor", "stance", "phase", "mode"),
    [
        (True, True, 0.5, ContactMode.STANCE),
        (False, False, 0.5, ContactMode.SWING),
        (True, False, 0.1, ContactMode.CONTACT_EARLY_SWING),
        (True, False, 0.5, ContactMode.CONTACT_SWING),
        (True, False, 0.9, ContactMode.CONTACT_LATE_SWING),
        (False, True, 0.1, ContactMode.SWING_EARLY_CONTACT),
        (False, True, 0.5, ContactMode.SWING_CONTACT),
        (False, True, 0.9, ContactMode.SWING_LATE_CONTACT),
        (True, False, 0.75, ContactMode.CONTACT_LATE_SWING),  # the late window starts at 1 - edge
        (True, False, 0.2499, ContactMode.CONTACT_EARLY_SWING),
        (True, False, 0.25, ContactMode.CONTACT_SWING),
    ],
)
def test_classify_gives_the_fig6_mode(sensor: bool, stance: bool, phase: float, mode: ContactMode) -> None:
    assert classify(sensor, stance, phase, 0.25) is mode


def test_constructed_sequence_walks_through_all_modes_with_the_right_contact() -> None:
    """One foot, a plan and readings built by hand: each mode, its in_contact and confidence."""
    det = _detector(mid_phase_persistence_s=0.04)
    dt = 0.01

    def step(t: float, value: float, stance: bool, phase: float):
        _plan(det, t, stance, phase)
        _force(det, t, value)
        return det.contacts(t)["A"]

    # planned stance, loaded: STANCE
    c = step(0.00, 300.0, True, 0.5)
    assert (c.mode, c.in_contact, c.confidence, c.source) == (ContactMode.STANCE, True, 1.0, "sensor+plan")
    det.changed()
    # late lift-off: planned swing began, still loaded -> still in contact, lower confidence
    c = step(0.01, 300.0, False, 0.05)
    assert (c.mode, c.in_contact) == (ContactMode.CONTACT_EARLY_SWING, True) and 0.5 <= c.confidence < 1.0
    assert not det.changed()
    # unloaded in swing: SWING, out of contact
    c = step(0.02, 0.0, False, 0.1)
    assert (c.mode, c.in_contact, c.confidence) == (ContactMode.SWING, False, 1.0)
    assert det.changed() and not det.changed()
    # unexpected contact mid-swing: the plan holds until the disagreement persists 40 ms
    t = 0.10
    for k in range(6):
        c = step(t + k * dt, 300.0, False, 0.5)
        assert c.mode is ContactMode.CONTACT_SWING and c.confidence < 0.5
        assert c.in_contact == (k * dt >= 0.04 - 1e-9), k
    # a single-sample unloaded glitch mid-stance does not end the contact
    step(0.20, 300.0, True, 0.5)
    c = step(0.21, 0.0, True, 0.5)
    assert (c.mode, c.in_contact) == (ContactMode.SWING_CONTACT, True)
    c = step(0.22, 300.0, True, 0.5)
    assert (c.mode, c.in_contact) == (ContactMode.STANCE, True)
    # early lift-off: unloaded at the end of the planned stance -> out of contact at once
    c = step(0.30, 0.0, True, 0.9)
    assert (c.mode, c.in_contact) == (ContactMode.SWING_LATE_CONTACT, False)
    # early touchdown: loaded at the end of the planned swing -> in contact at once
    step(0.40, 0.0, False, 0.5)
    c = step(0.50, 300.0, False, 0.9)
    assert (c.mode, c.in_contact) == (ContactMode.CONTACT_LATE_SWING, True)
    # late touchdown: unloaded at the start of the planned stance -> not yet in contact
    step(0.60, 0.0, False, 0.5)
    c = step(0.70, 0.0, True, 0.05)
    assert (c.mode, c.in_contact) == (ContactMode.SWING_EARLY_CONTACT, False)
    # ... and a touchdown so late it runs past the early window keeps following the sensor
    c = step(0.80, 0.0, True, 0.3)
    assert (c.mode, c.in_contact) == (ContactMode.SWING_CONTACT, False)
    # lost contact mid-stance for longer than the persistence: out of contact
    step(0.90, 300.0, True, 0.4)
    for k in range(6):
        c = step(1.00 + k * dt, 0.0, True, 0.5)
        assert c.mode is ContactMode.SWING_CONTACT and c.in_contact == (k * dt < 0.04 - 1e-9), k
    entries = det.summary()["mode_entries"]
    assert {m.value for m in ContactMode} <= set(entries) | {"stance"}, entries


def test_sensor_only_hysteresis_debounce_and_impact_bounce() -> None:
    det = _detector(debounce_s=0.005, min_episode_s=0.08)
    t = 0.0
    for v in (0.0, 0.0, 40.0, 0.0):  # below on: nothing
        _force(det, t, v)
        t += 0.0025
    assert not det.contacts(t)["A"].in_contact
    _force(det, t, 60.0)  # one reading above on: not yet (debounce)
    assert not det.contacts(t)["A"].in_contact
    _force(det, t + 0.0025, 0.0)  # spike over
    _force(det, t + 0.005, 0.0)
    assert not det.contacts(t + 0.005)["A"].in_contact and not det.changed()
    # touchdown: readings above on for >= 5 ms
    t = 1.0
    for k in range(3):
        _force(det, t + 0.0025 * k, 200.0)
    assert det.contacts(t + 0.005)["A"].in_contact and det.changed()
    c = det.contacts(t + 0.005)["A"]
    assert (c.mode, c.source) == (ContactMode.STANCE, "sensor") and c.confidence == 1.0
    # impact bounce 40 ms after touchdown: readings between off and 0 for 40 ms, then load
    for k in range(16):
        _force(det, t + 0.01 + 0.0025 * k, 10.0)
    assert det.contacts(t + 0.05)["A"].in_contact
    for k in range(40):
        _force(det, t + 0.05 + 0.0025 * k, 300.0)
    # hysteresis: a reading between off and on keeps the contact
    _force(det, t + 0.2, 30.0)
    _force(det, t + 0.21, 30.0)
    assert det.contacts(t + 0.21)["A"].in_contact
    # real lift-off: below off for >= 5 ms -> out of contact
    _force(det, t + 0.22, 5.0)
    _force(det, t + 0.2225, 5.0)
    assert det.contacts(t + 0.2225)["A"].in_contact
    _force(det, t + 0.225, 5.0)
    assert not det.contacts(t + 0.225)["A"].in_contact
    assert det.summary()["touchdowns"] == 1 and det.summary()["liftoffs"] == 1


def test_bad_readings_and_unknown_feet_are_counted_not_used() -> None:
    det = _detector()
    _force(det, 0.0, 300.0)
    _force(det, 0.01, 300.0)
    _force(det, 0.02, float("nan"))
    _force(det, 0.03, float("inf"), foot="A")
    _force(det, 0.03, 300.0, foot="B")
    s = det.summary()
    assert s["rejected_nonfinite_force"] == 2 and s["unknown_feet"] == 1
    assert det.contacts(0.03)["A"].in_contact


def test_missing_sensor_falls_back_to_the_plan_and_recovers() -> None:
    det = _detector(("A", "B"), sensor_timeout_s=0.5)
    for k in range(100):
        t = 0.01 * k
        det.on_plan(GaitPlan(t, ("A", "B"), np.array([True, k % 60 < 30]), np.array([0.5, 0.5])))
        _force(det, t, 300.0, "A")
        if k < 20:
            _force(det, t, 300.0, "B")
    c = det.contacts(0.99)
    assert c["B"].source == "plan" and c["B"].in_contact == (99 % 60 < 30)
    assert c["A"].source == "sensor+plan"
    _force(det, 1.0, 0.0, "B")
    assert det.contacts(1.0)["B"].source == "sensor+plan"
    s = det.summary()
    assert s["implausible"]["B"] == {"missing": 1} and s["fallbacks"]["B"] == {"plan": 1} and s["fallbacks"]["A"] == {}
    assert s["fallback_s"]["B"]["plan"] == pytest.approx(0.3, abs=0.015)  # missing from 0.70 s (0.5 s after the last reading) to 1.0 s


def test_kinematic_contact_from_foot_heights() -> None:
    """No plan, no sensor for foot C: C is in contact when level with the stance feet and still."""
    feet = ("A", "B", "C")
    det = _detector(
        feet, sensor_timeout_s=0.1, joints_timeout_s=0.2, kin_height_tol_m=0.02, kin_height_off_m=0.03,
        kin_velocity_tol_mps=0.3, kin_rise_off_mps=0.3, kin_velocity_window_s=0.02,
    )
    base_p = np.array([[0.2, 0.1, -0.3], [-0.2, -0.1, -0.3], [0.2, -0.1, -0.3]])
    dt = 0.01
    for k in range(60):
        t = k * dt
        _force(det, t, 300.0, "A")
        _force(det, t, 300.0, "B")
        p = base_p.copy()
        if 20 <= k < 40:  # C swings: up and down 5 cm
            p[2, 2] += 0.05 * np.sin(np.pi * (k - 20) / 20.0)
        det.on_joints(t, p)
        c = det.contacts(t)["C"]
        if k > 12:  # sensor missing for > 0.1 s: kinematics
            assert c.source == "kinematics"
            # out on the first rise (0.39 m/s > 0.3); back once z and its 20 ms difference are level again
            swinging = 21 <= k <= 41
            assert c.in_contact == (not swinging), (k, c)
    assert det.summary()["fallbacks"]["C"] == {"kinematics": 1}


def test_a_kinematic_contact_is_referred_to_the_feet_the_sensors_put_in_contact() -> None:
    """Two feet without sensors: D, 3 cm below the sensed stance feet A and B, is in contact by kinematics; C,
    5 mm below A and B, is too. Were D a reference (it is in contact, but by kinematics), C would sit 2.5 cm
    above it, beyond the 2 cm tolerance; were there no sensed reference, the lowest other foot would be D too."""
    feet = ("A", "B", "C", "D")
    det = _detector(feet, sensor_timeout_s=0.1, kin_height_tol_m=0.02, kin_height_off_m=0.02, kin_velocity_window_s=0.02)
    base_p = np.array([[0.2, 0.1, -0.300], [-0.2, -0.1, -0.300], [0.2, -0.1, -0.305], [-0.2, 0.1, -0.330]])
    for k in range(40):
        t = k * 0.01
        _force(det, t, 300.0, "A")
        _force(det, t, 300.0, "B")
        det.on_joints(t, base_p)
        c = det.contacts(t)  # as the front end asks, once per joint sample
    assert c["D"].source == c["C"].source == "kinematics"
    assert c["A"].in_contact and c["B"].in_contact and c["D"].in_contact
    assert c["C"].in_contact


# ----------------------------------------------------------------------------- calibration


def test_otsu_split_needs_the_log_scale_for_a_wide_loaded_cluster(rng: np.random.Generator) -> None:
    narrow = np.concatenate([rng.normal(0.0, 2.0, 400), rng.normal(300.0, 20.0, 600)])
    split, n_low = otsu_split(narrow)
    assert 10.0 < split < 200.0 and n_low == 400
    # swing ~0 and a stance spread over 150..1000 (as on the Go1): the raw split falls inside the stance ...
    wide = np.concatenate([rng.normal(0.0, 2.0, 400), rng.uniform(150.0, 1000.0, 600)])
    split, n_low = otsu_split(wide)
    assert split > 150.0 and n_low > 400
    # ... the calibrator's log scale splits swing from stance
    _, n_low = otsu_split(np.log1p(np.maximum(wide - np.quantile(wide, 0.01), 0.0)))
    assert n_low == 400


def test_calibrator_refuses_one_cluster_and_learns_two(rng: np.random.Generator) -> None:
    cal = ThresholdCalibrator(window_s=4.0, update_every_s=0.5)
    t = np.arange(0.0, 6.0, 0.0025)
    for ti in t:  # standing: quantised readings around 93
        cal.add(float(ti), float(np.round(93.0 + rng.normal(0.0, 1.0))))
    assert cal.thresholds is None and cal.rejected > 0
    cal.set_standing_level(93.0)
    for ti in t + 6.0:  # trot at 2 Hz: swing ~0, stance 200..800
        stance = (ti % 0.5) < 0.3
        cal.add(float(ti), float(rng.uniform(200.0, 800.0) if stance else abs(rng.normal(0.0, 1.0))))
    on, off = cal.thresholds
    assert 10.0 < off < on < 93.0 * 0.6, (on, off)


@pytest.mark.slow
def test_auto_thresholds_on_the_real_go1_log_sit_between_swing_and_standing(go1_real_trace) -> None:
    trace, forces_t, forces = go1_real_trace["auto"]
    t = forces_t - forces_t[0]
    standing = (t > 0.7) & (t < 1.9)
    walking = (t > 3.0) & (t < 20.0)
    summary = trace.summary
    for k, foot in enumerate(trace.feet):
        stand = float(np.median(forces[k][standing]))
        walk = np.sort(forces[k][walking])
        swing = walk[: int(0.3 * len(walk))]  # the lowest 30 % of the walking readings: swing (~40 % of the time)
        th = summary["thresholds"][foot]
        assert th["calibrated"], foot
        assert np.percentile(swing, 99) < th["off"] < th["on"] < 0.6 * stand, (foot, np.percentile(swing, 99), stand, th)
        assert summary["calibrated_at_s"][foot] - forces_t[0] < 8.0
    # FR stands much lower than the others: per-foot thresholds, not one global one
    on = {f: summary["thresholds"][f]["on"] for f in trace.feet}
    assert on["FR"] < 0.5 * min(on[f] for f in trace.feet if f != "FR")
    assert summary["fallbacks_total"] == 0


@pytest.fixture(scope="module")
def go1_real_trace(go1_log: Path) -> dict[str, Any]:
    out = {}
    feet = None
    for mode in ("configured", "auto"):
        config = load_config(GO1_CONFIG, overrides={"contact": {"threshold_mode": mode}})
        trace = bench.replay(go1_log, config)
        out[mode] = trace
        feet = trace.feet
    config = load_config(GO1_CONFIG)
    readings: dict[str, list[tuple[float, float]]] = {f: [] for f in feet}
    for m in LogReader(go1_log, config.topics, feet, required=(), ground_truth=False):
        if isinstance(m, FootForce):
            readings[m.foot].append((m.stamp_s, m.value))
    forces_t = np.array([s for s, _ in readings[feet[0]]])
    n = min(len(v) for v in readings.values())
    forces = [np.array([v for _, v in readings[f][:n]]) for f in feet]
    return {mode: (out[mode], forces_t[:n], forces) for mode in out}


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["configured", "auto"])
def test_sensor_only_detection_on_the_real_go1_log_is_a_trot(go1_real_trace, mode: str) -> None:
    trace, forces_t, _ = go1_real_trace[mode]
    t = trace.stamps_s - forces_t[0]
    walking = (t > 3.0) & (t < 20.0)
    duty = trace.detected[walking].mean(axis=0)
    assert np.all((duty > 0.45) & (duty < 0.72)), dict(zip(trace.feet, duty))
    # touchdowns per foot: ~2 steps/s for 17 s, no impact-bounce doubles
    touchdowns = {f: bench.edges(t, trace.detected[:, k], True) for k, f in enumerate(trace.feet)}
    touchdowns = {f: e[(e > 3.0) & (e < 20.0)] for f, e in touchdowns.items()}
    assert all(28 <= len(e) <= 40 for e in touchdowns.values()), {f: len(e) for f, e in touchdowns.items()}
    # diagonal pairs land together and the pairs alternate
    partner = {"FL": "RR", "RR": "FL", "FR": "RL", "RL": "FR"}
    near = [np.min(np.abs(touchdowns[partner[f]] - e)) < 0.1 for f, es in touchdowns.items() for e in es]
    assert np.mean(near) > 0.9
    pair = {"FL": 0, "RR": 0, "FR": 1, "RL": 1}
    events = sorted((e, pair[f]) for f, es in touchdowns.items() for e in es)
    groups: list[list[Any]] = []
    for e, p in events:
        if groups and e - groups[-1][0] < 0.08:
            groups[-1][1].add(p)
        else:
            groups.append([e, {p}])
    alternating = [a[1] != b[1] and len(a[1]) == len(b[1]) == 1 for a, b in zip(groups, groups[1:])]
    assert np.mean(alternating) > 0.9
    assert all(src == "sensor" for row in trace.sources for src in row)


# ----------------------------------------------------------------------------- simulated accuracy


@pytest.mark.parametrize(
    ("use_plan", "mode", "f1_min", "td_median_ms", "td_p95_ms", "lo_median_ms", "lo_p95_ms"),
    [
        # measured (18 s, seed 0): F1 >= 0.972/0.974/0.968/0.969; touchdown |err| median 13.5/15.0/23.5/25.0 ms,
        # p95 19.5/19.8/29.5/29.8 ms; lift-off median 2.4/2.7/8.2/7.4 ms, p95 7.2/8.1/13.3/11.4 ms
        (True, "configured", 0.96, 18.0, 25.0, 5.0, 12.0),
        (True, "auto", 0.96, 18.0, 25.0, 5.0, 12.0),
        (False, "configured", 0.955, 28.0, 35.0, 12.0, 18.0),
        (False, "auto", 0.955, 28.0, 35.0, 12.0, 18.0),
    ],
)
def test_contact_f1_and_timing_on_simulation(
    sim_log: Path, use_plan: bool, mode: str, f1_min: float, td_median_ms: float, td_p95_ms: float, lo_median_ms: float, lo_p95_ms: float
) -> None:
    config = _sim_config({"threshold_mode": mode})
    trace = bench.replay(sim_log, config, use_plan=use_plan)
    score = bench.score(trace, config)
    assert min(score.f1.values()) >= f1_min, score.f1
    assert sum(score.misses.values()) == 0
    td = np.abs(score.all_touchdowns_ms())
    lo = np.abs(score.all_liftoffs_ms())
    assert len(td) >= 90 and len(lo) >= 90
    assert np.median(td) <= td_median_ms and np.percentile(td, 95) <= td_p95_ms
    assert np.median(lo) <= lo_median_ms and np.percentile(lo, 95) <= lo_p95_ms
    sources = {src for row in trace.sources for src in row}
    assert sources == ({"sensor+plan"} if use_plan else {"sensor"})
    assert trace.summary["fallbacks_total"] == 0
    if mode == "auto":  # FR's gain is 0.35: its thresholds must come out far below the others'
        th = trace.summary["thresholds"]
        assert all(v["calibrated"] for v in th.values())
        assert th["FR"]["on"] < 0.5 * min(v["on"] for f, v in th.items() if f != "FR")


def test_all_six_modes_occur_with_large_jitter_and_mean_what_they_say(tmp_path: Path) -> None:
    config = _sim_config(sim={"duration_s": 15.0, "foot_sensors": {"touchdown_jitter_s": 0.05, "liftoff_jitter_s": 0.05}})
    path = tmp_path / "jitter.mcap"
    simulate(config, path)
    trace = bench.replay(path, config)
    entries = trace.summary["mode_entries"]
    assert all(entries.get(m.value, 0) > 0 for m in ContactMode), entries
    modes = np.array([[m.value for m in row] for row in trace.modes])
    # loaded while the plan swings: the foot really is on the ground (late lift-off, early touchdown)
    for mode in (ContactMode.CONTACT_EARLY_SWING, ContactMode.CONTACT_LATE_SWING):
        sel = modes == mode.value
        assert trace.truth[sel].mean() > 0.95 and trace.detected[sel].all(), mode
    # unloaded at a planned stance edge: mostly in the air (late touchdown, early lift-off)
    for mode in (ContactMode.SWING_EARLY_CONTACT, ContactMode.SWING_LATE_CONTACT):
        sel = modes == mode.value
        assert (~trace.truth[sel]).mean() > 0.7 and not trace.detected[sel].any(), mode
    assert min(bench.score(trace, config).f1.values()) > 0.96


# ----------------------------------------------------------------------------- faults and fallbacks


@pytest.mark.parametrize(("foot", "value"), [("FL", 600.0), ("RR", 0.0)], ids=["stuck_on", "stuck_off"])
@pytest.mark.parametrize("use_plan", [True, False], ids=["plan_fallback", "kinematic_fallback"])
def test_stuck_sensor_falls_back_and_keeps_f1(sim_log: Path, tmp_path: Path, foot: str, value: float, use_plan: bool) -> None:
    start, duration = 6.0, 6.0
    faulty = tmp_path / "stuck.mcap"
    assert stuck_foot_sensor(sim_log, faulty, foot, start, duration, value) == 600
    config = _sim_config()
    trace = bench.replay(faulty, config, use_plan=use_plan, kinematics=not use_plan)
    k = trace.feet.index(foot)
    kind = "plan" if use_plan else "kinematics"
    s = trace.summary
    assert s["fallbacks"][foot] == {kind: 1}, s["fallbacks"]
    assert sum(s["implausible"][foot].values()) >= 1
    assert all(s["fallbacks"][f] == {} for f in trace.feet if f != foot)
    assert 4.0 < s["fallback_s"][foot][kind] < duration + 1.0
    # detected within ~1 s, trusted again within ~1 s after the fault
    src = np.array([row[k] for row in trace.sources])
    fb = trace.stamps_s[src == kind]
    assert start < fb[0] < start + 1.2 and start + duration < fb[-1] < start + duration + 1.0
    f1 = bench.f1_scores(trace.detected, trace.truth)
    assert f1[k] > 0.93, f1  # measured 0.94-0.96
    assert np.all(np.delete(f1, k) > 0.96)
    # without the plausibility check the stuck sensor costs far more
    blind = _sim_config({"plausibility": {"frozen_s": 1e3, "stuck_min_s": 1e3}})
    blind_trace = bench.replay(faulty, blind, use_plan=use_plan)
    assert bench.f1_scores(blind_trace.detected, blind_trace.truth)[k] < f1[k] - 0.05  # measured 0.79-0.86


def test_fault_helpers_rewrite_only_the_faulty_stream(sim_log: Path, tmp_path: Path) -> None:
    config = _sim_config()
    feet = tuple(f.name for f in config.robot.feet)
    stuck = tmp_path / "stuck.mcap"
    frozen = tmp_path / "frozen.mcap"
    assert stuck_foot_sensor(sim_log, stuck, "FR", 5.0, 1.0, 777.0) == 100
    assert frozen_encoders(sim_log, frozen, 5.0, 0.5) == 50
    counts = {tp: info.count for tp, info in read_summary(sim_log).topics.items()}
    for path in (stuck, frozen):
        assert {tp: info.count for tp, info in read_summary(path).topics.items()} == counts
    original = list(LogReader(sim_log, config.topics, feet, required=()))
    for path, changed_type in ((stuck, FootForce), (frozen, JointState)):
        rewritten = list(LogReader(path, config.topics, feet, required=()))
        assert len(rewritten) == len(original)
        for a, b in zip(original, rewritten):
            assert type(a) is type(b) and a.stamp_s == b.stamp_s
            if isinstance(a, FootForce) and changed_type is FootForce:
                in_fault = a.foot == "FR" and 5.0 <= a.stamp_s < 6.0
                assert b.value == (777.0 if in_fault else a.value)
            elif isinstance(a, JointState) and changed_type is JointState:
                if 5.0 <= a.stamp_s < 5.5:
                    held = next(m for m in reversed(original) if isinstance(m, JointState) and m.stamp_s < 5.0)
                    assert np.array_equal(b.positions, held.positions) and b.names == held.names
                else:
                    assert np.array_equal(b.positions, a.positions)
    with pytest.raises(LogError, match="no foot sensor topic"):
        stuck_foot_sensor(sim_log, tmp_path / "x.mcap", "XX", 1.0, 1.0, 0.0)
    with pytest.raises(LogError, match="another file"):
        frozen_encoders(sim_log, sim_log, 1.0, 1.0)


# ----------------------------------------------------------------------------- config


def test_contact_config_defaults_overrides_and_errors() -> None:
    config = load_config(GO1_CONFIG, overrides={"contact": {"threshold_mode": "auto", "auto": {"window_s": 5.0}}})
    det = make_contact_detector(config, ["FR", "FL"])
    assert det.auto_thresholds and det.feet == ("FR", "FL")
    assert det.thresholds() == {"FR": (45.0, 20.0), "FL": (80.0, 40.0)}  # configured until calibrated
    assert load_config().contact.threshold_mode == "configured"
    with pytest.raises(ConfigError, match="unknown config key 'contact.auto.windw_s'"):
        load_config(overrides={"contact": {"auto": {"windw_s": 1.0}}})
    with pytest.raises(ConfigError, match="threshold_mode"):
        load_config(overrides={"contact": {"threshold_mode": "magic"}})
    with pytest.raises(ConfigError, match="off_fraction"):
        load_config(overrides={"contact": {"auto": {"on_fraction": 0.1, "off_fraction": 0.2}}})
    with pytest.raises(ConfigError, match="foot 'XX'"):
        make_contact_detector(config, ["FR", "XX"])


# ----------------------------------------------------------------------------- the compiled kinematic fallback


class _PythonKinematics:
    """The kinematic fallback as plain Python, the code ``contact_kernels.kinematic_contacts`` replaced: a height
    history per foot, the reference foot picked from the supporting feet (or all), the two hystereses."""

    def __init__(self, n_feet: int, window_s: float, tol: tuple[float, float, float, float]) -> None:
        from collections import deque

        self.hist = [deque() for _ in range(n_feet)]
        self.x, self.y, self.z, self.vz = [0.0] * n_feet, [0.0] * n_feet, [0.0] * n_feet, [0.0] * n_feet
        self.contact = [False] * n_feet
        self.window_s = window_s
        self.height_tol, self.height_off, self.velocity_tol, self.rise_off = tol

    def step(self, t: float, p: np.ndarray, support: list[bool], wx: float, wy: float) -> bool:
        if not np.all(np.isfinite(p)):
            return False
        since = t - self.window_s
        for i, (x, y, z) in enumerate(p.tolist()):
            hist = self.hist[i]
            hist.append((t, z))
            while len(hist) > 2 and hist[1][0] <= since:
                hist.popleft()
            t0, z0 = hist[0]
            self.vz[i] = (z - z0) / (t - t0) if t > t0 else 0.0
            self.x[i], self.y[i], self.z[i] = x, y, z
        feet = list(range(len(p)))
        if len(feet) < 2:
            return True
        on = [g for g in feet if support[g]]
        for f in feet:
            others = on if (len(on) > 1 or (on and on[0] != f)) else feet
            ref = None
            for g in others:
                if g != f and (ref is None or self.z[g] < self.z[ref]):
                    ref = g
            dz = self.z[f] - self.z[ref]
            dv = self.vz[f] - self.vz[ref] + (wx * (self.y[f] - self.y[ref]) - wy * (self.x[f] - self.x[ref]))
            if self.contact[f]:
                self.contact[f] = dz <= self.height_off and dv <= self.rise_off
            else:
                self.contact[f] = dz <= self.height_tol and abs(dv) <= self.velocity_tol
        return True


@pytest.mark.parametrize(("n_feet", "rate_hz", "jitter"), [(4, 400.0, 0.3), (2, 100.0, 0.3), (6, 5000.0, 0.3), (1, 400.0, 0.3),
                                                     (4, 512.0, 0.0)])
def test_the_compiled_kinematic_fallback_gives_what_the_python_gave_to_the_bit(n_feet: int, rate_hz: float, jitter: float) -> None:
    """Feet stepping up and down with jittered stamps, random supports and base rates, a non-finite row now and then,
    feet level to the bit now and then, and the rate raised tenfold halfway (more samples in the velocity window
    than the ring holds, the ring grown with its head mid-buffer); without jitter the stamps are exact binary
    fractions, so a sample falls exactly on the window's edge: every state equal with ``==``."""
    from fgquad.frontend.contact_kernels import K_CONTACT, K_SIZE, K_VZ, K_X, K_Y, K_Z, kinematic_contacts
    from fgquad.kernels import grown_rings

    rng = np.random.default_rng(n_feet)
    tol = (0.02, 0.03, 0.3, 0.3)
    window_s = 0.02 if jitter else 10.0 / 512.0  # exactly ten samples
    twin = _PythonKinematics(n_feet, window_s, tol)
    kin = np.zeros((n_feet, K_SIZE))
    ring_t, ring_z, ring_at = np.zeros(16), np.zeros((16, n_feet)), np.zeros(2, dtype=np.int64)
    base = np.column_stack([rng.uniform(-0.3, 0.3, n_feet), rng.uniform(-0.2, 0.2, n_feet), np.full(n_feet, -0.3)])
    phase = rng.uniform(0.0, 2.0 * np.pi, n_feet)
    t, n_in_contact, n_rejected = 0.0, 0, 0
    sizes = set()
    for k in range(3000):
        rate = rate_hz * (10.0 if k >= 1500 else 1.0)
        t += (1.0 + rng.uniform(-jitter, jitter)) / rate if jitter else 1.0 / rate
        p = base + rng.normal(0.0, 0.002, base.shape)
        p[:, 2] += np.maximum(0.0, 0.06 * np.sin(2.0 * np.pi * 2.0 * t + phase))  # the feet swing half the time
        if k % 7 == 3 and n_feet > 1:  # two feet level to the bit: the first lowest is the reference
            p[1, 2] = p[0, 2]
        if k % 397 == 5:
            p[rng.integers(n_feet), rng.integers(3)] = np.nan
        support = rng.random(n_feet) < 0.6
        wx, wy = rng.normal(0.0, 0.5, 2)
        if ring_at[1] == len(ring_t):
            assert k < 1500 or ring_at[0] != 0 or len(ring_t) > 16  # grown with its head mid-buffer at the rate switch
            ring_t, ring_z = grown_rings(ring_at, ring_t, ring_z)
        sizes.add(len(ring_t))
        ok = kinematic_contacts(kin, ring_t, ring_z, ring_at, t, p, support, wx, wy, window_s, *tol)
        assert ok == twin.step(t, p, support.tolist(), wx, wy)
        n_rejected += not ok
        for i in range(n_feet):
            assert (kin[i, K_X], kin[i, K_Y], kin[i, K_Z], kin[i, K_VZ]) == (twin.x[i], twin.y[i], twin.z[i], twin.vz[i])
            assert (kin[i, K_CONTACT] != 0.0) == twin.contact[i]
        n_in_contact += int(np.count_nonzero(kin[:, K_CONTACT]))
    assert n_rejected >= 7
    if n_feet > 1:  # both hystereses exercised
        assert 0.2 * 3000 * n_feet < n_in_contact < 0.9 * 3000 * n_feet
    assert len(sizes) > 1  # the ring grew


# ----------------------------------------------------------------------------- the compiled machine against its twin


def _twin_stream(rng: np.random.Generator, feet: tuple[str, ...], duration_s: float, plan: str, faults: dict[str, str],
                 exact: bool = False):
    """A trot-like stream for ``feet``, standing for its first 1.5 s: force readings at 200 Hz per foot (256 Hz, on exact binary fractions, when
    ``exact``) (with noise, bounces after touchdown, NaN
    and unknown-foot readings now and then), a gait plan at 100 Hz (``plan``: "none", "always", or "gappy": absent
    for 0.5 s every 2 s, past its timeout), joint samples at 100 Hz (the swing feet raised; a non-finite row, a
    wrong shape and a missing or NaN rate now and then; neither for 0.6 s from 8 s), and queries at the joint
    samples and between them.
    With ``exact``, the plan and the joints come at 128 Hz on exact binary fractions too.
    ``faults``: foot -> "dead" (never reads), "stuck" (loaded throughout from 3 s), "stuck0" (loaded throughout), "frozen" (one
    exact value from 6.5 s to 9 s), "dropout" (no reading from 7.5 s to 8.5 s) or "offset" (every reading shifted by 40 units)."""
    n = len(feet)
    phase = rng.integers(0, 8, n) / 8.0 if exact else rng.uniform(0.0, 1.0, n)
    period = 0.5 if exact else rng.uniform(0.3, 0.6)  # exact: the plan's phases on multiples of 1/32, its edges too
    base = np.column_stack([rng.uniform(-0.3, 0.3, n), rng.uniform(-0.2, 0.2, n), np.full(n, -0.3)])
    events: list[tuple[float, int, Any]] = []  # (stamp, order, item)

    def stance_and_phase(t: float, i: int) -> tuple[bool, float]:
        if t < 1.5:  # standing at first
            return True, 0.5
        x = (t / period + phase[i]) % 1.0
        return x < 0.5, (x / 0.5) % 1.0

    rate = 256.0 if exact else 200.0
    for k in range(int(duration_s * rate)):
        t = k / rate + (0.0 if exact else rng.uniform(0.0, 1e-4))
        for i, foot in enumerate(feet):
            fault = faults.get(foot)
            if fault == "dead" or (fault == "dropout" and 7.5 <= t < 8.5):
                continue
            stance, ph = stance_and_phase(t + rng.normal(0.0, 0.01), i)  # the sensor leads or lags the plan
            value = (200.0 if stance else 5.0) + rng.normal(0.0, 8.0)
            if stance and ph < 0.08 and rng.random() < 0.3:
                value = 30.0  # a bounce after touchdown, inside the hysteresis band
            if fault == "stuck" and t >= 3.0:
                value = 210.0 + rng.normal(0.0, 3.0)
            if fault == "stuck0":
                value = 210.0 + rng.normal(0.0, 3.0)
            if fault == "frozen" and 6.5 <= t < 9.0:
                value = 123.25
            if fault == "offset":
                value += 40.0
            if rng.random() < 0.002:
                value = math.nan
            events.append((t, 0, FootForce(t, foot, value)))
        if rng.random() < 0.001:
            events.append((t, 0, FootForce(t, "nobody", 100.0)))
    rate /= 2.0
    for k in range(int(duration_s * rate)):
        t = k / rate + (0.0 if exact else 0.003)
        events.append((t + (0.0 if exact else rng.uniform(0.0, 0.01)), 3, ("query", None, None, None)))
        if 8.0 <= t < 8.6:
            continue  # no plan, no joints: the kinematics too old to fall back on
        if plan == "always" or (plan == "gappy" and t % 2.0 < 1.5):
            s_p = [stance_and_phase(t, i) for i in range(n)]
            order = rng.permutation(n)
            events.append((t, 1, GaitPlan(t, tuple(feet[i] for i in order), np.array([s_p[i][0] for i in order]),
                                          np.array([s_p[i][1] for i in order]))))  # fmt: skip
        p = base + rng.normal(0.0, 0.002, base.shape)
        for i in range(n):
            stance, ph = stance_and_phase(t, i)
            if not stance:
                p[i, 2] += 0.06 * math.sin(math.pi * ph)
        if rng.random() < 0.01:
            p[rng.integers(n), rng.integers(3)] = math.nan
        if rng.random() < 0.005:
            p = p[:, :2]
        omega = None if rng.random() < 0.05 else rng.normal(0.0, 0.5, 3)
        if omega is not None and rng.random() < 0.02:
            omega[0] = math.nan
        events.append((t, 2, ("joints", t, p, omega)))
    events.sort(key=lambda e: (e[0], e[1]))
    return events


def test_the_compiled_machine_gives_what_the_python_gave_to_the_bit() -> None:
    """Random trot-like streams through the compiled detector and its plain-Python twin (``tests/contact_twin.py``,
    the machine before it ran compiled): 1-4 feet; no plan, a plan, a plan with gaps past its timeout; configured and
    learnt thresholds; dead, stuck, frozen, dropping-out and offset sensors; NaN readings, unknown feet, bad joint
    rows. Every query's contacts and ``changed()``, and at the end every counter, are equal with ``==``; over all the
    streams every mode, every implausibility reason and every fallback kind occurs."""
    from contact_twin import PythonContactDetector

    names = ("FL", "FR", "RL", "RR")
    cases = [
        (1, "none", {}, False), (1, "always", {}, False), (2, "none", {"FR": "dead"}, False),
        (2, "gappy", {"FL": "dropout"}, True), (3, "none", {"FR": "stuck"}, False), (3, "always", {"RL": "frozen"}, False),
        (4, "gappy", {"FL": "frozen", "RR": "dead"}, False), (4, "none", {"FL": "dropout", "FR": "frozen"}, True),
        (4, "always", {"RL": "stuck", "RR": "offset"}, True), (4, "none", {"FR": "dead", "RL": "stuck"}, False),
        (4, "gappy", {}, True), (4, "none", {"RR": "offset"}, True), (1, "always", {"FL": "frozen"}, False),
        (3, "none", {"RL": "stuck"}, False), (4, "none", {"FR": "stuck", "RR": "dropout"}, True),
        (2, "always", {"FR": "stuck0"}, False), (3, "gappy", {"FL": "stuck0"}, False),
        (4, "none", {"FL": "frozen", "RL": "dropout"}, False),
    ]  # fmt: skip
    modes, reasons, fallbacks, calibrated, standing = set(), set(), set(), 0, 0
    for seed, (n, plan, faults, auto) in enumerate(cases):
        rng = np.random.default_rng(seed)
        feet = names[:n]
        exact = seed % 2 == 1  # ties on the persistence, debounce, episode and timeout edges
        kwargs: dict[str, Any] = {
            "auto_thresholds": auto, "sensor_timeout_s": 39 / 128 if exact else 0.25,
            "joints_timeout_s": 26 / 128 if exact else 0.2, "plan_timeout_s": 26 / 128 if exact else 0.2, "stuck_min_s": (0.3, 1.0, 2.5)[seed % 3],
            "frozen_s": (1.0, 0.5)[seed % 4 == 0], "calibration": {"window_s": 2.0, "update_every_s": 0.5},
            "mid_phase_persistence_s": 10 / 256 if exact else 0.04, "debounce_s": 2 / 256 if exact else 0.005,
            "min_episode_s": 20 / 256 if exact else 0.08, "edge_fraction": 0.25 if exact else 0.2,
        }  # fmt: skip
        new = ContactDetector(list(feet), [50.0] * n, [25.0] * n, **kwargs)
        twin = PythonContactDetector(list(feet), [50.0] * n, [25.0] * n, **kwargs)
        n_queries = 0
        for t, _, item in _twin_stream(rng, feet, 12.0, plan, faults, exact):
            if isinstance(item, FootForce):
                new.on_force(item)
                twin.on_force(item)
            elif isinstance(item, GaitPlan):
                new.on_plan(item)
                twin.on_plan(item)
            elif item[0] == "joints":
                new.on_joints(item[1], item[2], item[3])
                twin.on_joints(item[1], item[2], item[3])
            else:
                assert new.contacts(t) == twin.contacts(t), (seed, t)
                assert new.changed() == twin.changed()
                n_queries += 1
        assert n_queries > 1000
        s = new.summary()
        assert s["mode_samples"] == dict(twin._mode_samples) and s["mode_entries"] == dict(twin._mode_entries)
        assert s["implausible"] == {k: dict(c) for k, c in twin._implausible.items()}
        assert s["fallbacks"] == {k: dict(c) for k, c in twin._fallbacks.items()}
        assert new._fallback_s == twin._fallback_s
        assert (s["touchdowns"], s["liftoffs"], s["standing_levels"]) == (twin._touchdowns, twin._liftoffs, twin._standing_levels)
        assert (s["rejected_nonfinite_force"], s["unknown_feet"]) == (twin.rejected_nonfinite, twin.unknown_feet) != (0, 0)
        assert new.thresholds() == {f.name: (f.on, f.off) for f in twin._feet}
        assert s["calibrated_at_s"] == {f.name: f.calibrated_at_s for f in twin._feet}
        modes |= set(s["mode_samples"])
        reasons |= {r for c in s["implausible"].values() for r in c}
        fallbacks |= {k for c in s["fallbacks"].values() for k in c}
        calibrated += sum(v is not None for v in s["calibrated_at_s"].values())
        standing += s["standing_levels"]
    assert modes == {m.value for m in ContactMode}
    assert reasons == {"missing", "stuck", "frozen"}
    assert fallbacks == {"plan", "kinematics", "none"}
    assert calibrated > 0 and standing > 0


def test_the_compiled_machine_follows_the_twin_on_odd_inputs_and_leaves_out_malformed_plans() -> None:
    """Inputs the random streams do not make, against the twin: a foot named twice in one plan (each entry counted,
    as it comes), a NaN stamp first (kept as the start, so a silent foot is never "missing"), an infinite threshold
    (confidence 0, not NaN). A plan without one stance and one phase per foot is left out and counted (the twin
    raised IndexError, reading past its arrays in the compiled machine)."""
    from contact_twin import PythonContactDetector

    def both(feet, on=None, **kwargs):
        on = on or [50.0] * len(feet)
        return ContactDetector(list(feet), on, [25.0] * len(feet), **kwargs), PythonContactDetector(list(feet), on, [25.0] * len(feet), **kwargs)

    new, twin = both(("FL", "FR"))
    for d in (new, twin):
        d.on_force(FootForce(0.0, "FL", 100.0))
        d.on_force(FootForce(0.0, "FR", 0.0))
        d.on_plan(GaitPlan(0.01, ("FL", "FL", "FR"), np.array([False, True, True]), np.array([0.5, 0.5, 0.1])))
    assert new.contacts(0.01) == twin.contacts(0.01) and new.changed() == twin.changed() is True
    assert (new._touchdowns, new._liftoffs, new._mode_entries) == (twin._touchdowns, twin._liftoffs, twin._mode_entries)
    assert (twin._touchdowns, twin._liftoffs) == (2, 1)  # FL loaded at 0 s; planned swing mid-phase, then stance again

    new, twin = both(("FL", "FR"))
    for d in (new, twin):
        d.on_joints(math.nan, np.zeros((2, 3)))
        d.on_force(FootForce(0.0, "FL", 100.0))
        d.on_force(FootForce(0.6, "FL", 100.0))
    assert new.contacts(0.6) == twin.contacts(0.6)
    assert new.summary()["implausible"] == {k: dict(c) for k, c in twin._implausible.items()} == {"FL": {}, "FR": {}}

    new, twin = both(("FL",), on=[math.inf])
    for d in (new, twin):
        d.on_force(FootForce(0.0, "FL", 100.0))
    assert new.contacts(0.0) == twin.contacts(0.0) and new.contacts(0.0)["FL"].confidence == 0.0

    new = ContactDetector(["FL", "FR"], [50.0, 50.0], [25.0, 25.0])
    new.on_force(FootForce(0.0, "FL", 100.0))
    before = new.contacts(0.01)
    new.on_plan(GaitPlan(0.01, ("FL", "FR"), np.array([False, False]), np.array([])))
    new.on_plan(GaitPlan(0.01, ("FL", "FR"), np.array([False]), np.array([0.5, 0.5])))
    assert new.contacts(0.01) == before and new.summary()["rejected_plans"] == 2
