"""Contact detection accuracy on a simulated log: per-foot F1 and touchdown/lift-off timing.

    python benchmarks/contact_accuracy.py [--scenario configs/scenarios/default.yaml]
        [--duration S] [--seed N]

Simulates the scenario (default: the default scenario, 55 s, with its per-foot sensor
offsets/gains and its early/late contact jitter), then streams the log through the
contact detector four ways: with and without the gait plan, configured and
auto-calibrated thresholds. Prints per foot:

* F1 of ``in_contact`` against ``/ground_truth/contact`` (sampled at its 100 Hz stamps);
* touchdown and lift-off timing error = detected - true event time, against the
  simulator's exact (un-sampled) event times: median of the signed error and median and
  p95 of its magnitude [ms]. An event is matched to the nearest detection of the same
  kind within 150 ms; unmatched true events are counted as misses.

The replay and scoring functions are also used by tests/test_contact.py.
"""

from __future__ import annotations

import argparse
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fgquad.config import FgquadConfig, load_config
from fgquad.frontend.contact import ContactDetector, make_contact_detector
from fgquad.frontend.contact_modes import ContactMode
from fgquad.io.reader import LogReader
from fgquad.measurements import FootForce, GaitPlan, GroundTruthContact, ImuSample, JointState

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SCENARIO = ROOT / "configs" / "scenarios" / "default.yaml"
MATCH_S = 0.15


@dataclass
class ContactTrace:
    """The detector's output sampled at the truth's stamps (or at the first foot's readings without truth)."""

    feet: tuple[str, ...]
    stamps_s: np.ndarray
    detected: np.ndarray  # (N, F) bool
    truth: np.ndarray | None  # (N, F) bool
    modes: list[list[ContactMode]]
    sources: list[list[str]]
    summary: dict[str, Any] = field(default_factory=dict)
    detector: ContactDetector | None = None


def replay(path: Path, config: FgquadConfig, use_plan: bool = True, kinematics: bool = False, detector: ContactDetector | None = None) -> ContactTrace:
    """Stream a log through a contact detector, causally, and sample its output.

    Args:
        path: the log.
        config: root config (topics, robot feet, contact).
        use_plan: feed ``/gait/plan`` (if the log has it).
        kinematics: feed foot positions from the joint encoders (pinocchio) and the gyro's
            angular velocity for the kinematic fallback.
        detector: a detector to use instead of ``make_contact_detector(config, feet)``.
    """
    feet = [f.name for f in config.robot.feet]
    det = detector or make_contact_detector(config, feet)
    robot = None
    if kinematics:
        from fgquad.robot import load_robot

        robot = load_robot(config.robot)
        order = [robot.foot_names.index(name) for name in feet]
    reader = LogReader(path, config.topics, tuple(feet), required=(), ground_truth=True)
    has_truth = reader.has("ground_truth_contact")
    stamps, detected, truth, modes, sources = [], [], [], [], []
    base_omega = None

    def sample(t: float) -> None:
        c = det.contacts(t)
        stamps.append(t)
        detected.append([c[name].in_contact for name in feet])
        modes.append([c[name].mode for name in feet])
        sources.append([c[name].source for name in feet])

    for m in reader:
        if isinstance(m, FootForce):
            det.on_force(m)
            if not has_truth and m.foot == feet[0]:
                sample(m.stamp_s)
        elif isinstance(m, GaitPlan):
            if use_plan:
                det.on_plan(m)
        elif isinstance(m, ImuSample):
            if robot is not None:
                base_omega = robot.base_R_imu @ m.imu_omega
        elif isinstance(m, JointState):
            if robot is not None:
                base_p_feet = robot.base_p_feet(robot.q_from_named(m.names, m.positions))
                det.on_joints(m.stamp_s, base_p_feet[order], base_omega)
        elif isinstance(m, GroundTruthContact):
            sample(m.stamp_s)
            index = {name: k for k, name in enumerate(m.feet)}
            truth.append([bool(m.in_contact[index[name]]) for name in feet])
    return ContactTrace(
        tuple(feet),
        np.asarray(stamps),
        np.asarray(detected, dtype=bool).reshape(len(stamps), len(feet)),
        np.asarray(truth, dtype=bool) if has_truth else None,
        modes,
        sources,
        det.summary(),
        det,
    )


def f1_scores(detected: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Per-column F1 of boolean detections against truth, (N, F) -> (F,)."""
    tp = np.sum(detected & truth, axis=0)
    fp = np.sum(detected & ~truth, axis=0)
    fn = np.sum(~detected & truth, axis=0)
    return 2.0 * tp / np.maximum(2.0 * tp + fp + fn, 1)


def edges(stamps_s: np.ndarray, state: np.ndarray, rising: bool) -> np.ndarray:
    """Stamps of the first sample after each rising (or falling) edge of a boolean series."""
    s = np.asarray(state, dtype=bool)
    flips = np.flatnonzero(s[1:] & ~s[:-1] if rising else ~s[1:] & s[:-1]) + 1
    return stamps_s[flips]


def timing_errors(true_s: np.ndarray, detected_s: np.ndarray, match_s: float = MATCH_S) -> tuple[np.ndarray, int]:
    """Detected minus true time for each true event matched within ``match_s`` [s], and the misses."""
    if len(detected_s) == 0:
        return np.empty(0), len(true_s)
    j = np.clip(np.searchsorted(detected_s, true_s), 1, len(detected_s) - 1) if len(detected_s) > 1 else np.zeros(len(true_s), int)
    if len(detected_s) > 1:
        prev = detected_s[j - 1]
        nxt = detected_s[j]
        nearest = np.where(np.abs(prev - true_s) <= np.abs(nxt - true_s), prev, nxt)
    else:
        nearest = np.full(len(true_s), detected_s[0])
    err = nearest - true_s
    ok = np.abs(err) <= match_s
    return err[ok], int(np.sum(~ok))


def true_events(config: FgquadConfig, window_s: tuple[float, float]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """The simulator's exact (touchdown, lift-off) times per foot inside ``window_s``."""
    from fgquad.sim import Simulator

    sim = Simulator(config)
    schedule = sim.build_scenario().schedule
    lo, hi = window_s
    out = {}
    for name, sch in zip(schedule.feet, schedule.schedules):
        td = sch.touchdown_s[(sch.touchdown_s > lo) & (sch.touchdown_s < hi)]
        lf = sch.liftoff_s[(sch.liftoff_s > lo) & (sch.liftoff_s < hi)]
        out[name] = (td, lf)
    return out


@dataclass
class Score:
    f1: dict[str, float]
    touchdown_ms: dict[str, np.ndarray]  # signed errors per foot [ms]
    liftoff_ms: dict[str, np.ndarray]
    misses: dict[str, int]

    def all_touchdowns_ms(self) -> np.ndarray:
        return np.concatenate(list(self.touchdown_ms.values()))

    def all_liftoffs_ms(self) -> np.ndarray:
        return np.concatenate(list(self.liftoff_ms.values()))


def score(trace: ContactTrace, config: FgquadConfig) -> Score:
    """F1 against the log's truth and edge timing against the simulator's exact events."""
    assert trace.truth is not None, "the log has no /ground_truth/contact"
    f1 = f1_scores(trace.detected, trace.truth)
    events = true_events(config, (trace.stamps_s[0] + MATCH_S, trace.stamps_s[-1] - MATCH_S))
    td_ms, lo_ms, misses = {}, {}, {}
    for k, name in enumerate(trace.feet):
        td, lf = events[name]
        e_td, m_td = timing_errors(td, edges(trace.stamps_s, trace.detected[:, k], True))
        e_lo, m_lo = timing_errors(lf, edges(trace.stamps_s, trace.detected[:, k], False))
        td_ms[name], lo_ms[name], misses[name] = 1e3 * e_td, 1e3 * e_lo, m_td + m_lo
    return Score({n: float(v) for n, v in zip(trace.feet, f1)}, td_ms, lo_ms, misses)


def _stats(e_ms: np.ndarray) -> str:
    if len(e_ms) == 0:
        return "        -                "
    a = np.abs(e_ms)
    return f"{np.median(e_ms):+6.1f} {np.median(a):6.1f} {np.percentile(a, 95):6.1f}"


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenario", type=Path, default=DEFAULT_SCENARIO)
    parser.add_argument("--duration", type=float, default=None, help="override sim.duration_s [s]")
    parser.add_argument("--seed", type=int, default=None)
    args = parser.parse_args(argv)
    sim_over: dict[str, Any] = {}
    if args.duration is not None:
        sim_over["duration_s"] = args.duration
    if args.seed is not None:
        sim_over["seed"] = args.seed
    base = load_config(args.scenario, overrides={"sim": sim_over} if sim_over else None)
    from fgquad.sim import simulate

    with tempfile.TemporaryDirectory() as tmp:
        log_path = Path(tmp) / "sim.mcap"
        summary = simulate(base, log_path)
        print(f"{args.scenario.name}: {summary.duration_s:.0f} s, {summary.n_steps} steps, seed {summary.seed}, "
              f"touchdown jitter {1e3 * np.std(summary.touchdown_offsets_s):.0f} ms, lift-off jitter {1e3 * np.std(summary.liftoff_offsets_s):.0f} ms")
        print("timing columns: median signed, median |err|, p95 |err| [ms]\n")
        print(f"{'plan':<5} {'thresholds':<11} {'foot':<5} {'F1':>6}   {'touchdown':^22}   {'lift-off':^22}  miss")
        for use_plan in (True, False):
            for mode in ("configured", "auto"):
                config = load_config(args.scenario, overrides={"sim": sim_over, "contact": {"threshold_mode": mode}})
                trace = replay(log_path, config, use_plan=use_plan)
                s = score(trace, config)
                for name in trace.feet:
                    print(f"{'yes' if use_plan else 'no':<5} {mode:<11} {name:<5} {s.f1[name]:6.4f}   {_stats(s.touchdown_ms[name])}   {_stats(s.liftoff_ms[name])}  {s.misses[name]:4d}")
                f1_mean = np.mean(list(s.f1.values()))
                print(f"{'':<5} {'':<11} {'all':<5} {f1_mean:6.4f}   {_stats(s.all_touchdowns_ms())}   {_stats(s.all_liftoffs_ms())}")
                if mode == "auto":
                    th = trace.summary["thresholds"]
                    print("      thresholds (on/off): " + ", ".join(f"{n} {v['on']:.0f}/{v['off']:.0f}" for n, v in th.items()))
                print()


if __name__ == "__main__":
    main()
