"""Gaits beyond the trot in the simulator: walk, pace and bound schedules, their sway, the
foot loads they share, the IK error that names the limit hit, and the ekf and the graph on
each (``configs/scenarios/{walk,pace,bound}.yaml``).

The trot must stay byte for byte what it was: its schedule and sway are held to the
pre-gait formulas, and the default scenario's log to its recorded hash.
"""

from __future__ import annotations

import hashlib
import re

import numpy as np
import pytest
from conftest import CONFIGS, simulate_and_score

from fgquad.config import FgquadConfig, load_config
from fgquad.errors import ConfigError
from fgquad.geometry import so3_log
from fgquad.robot import ReachError, RobotModel
from fgquad.sim import Simulator, simulate
from fgquad.sim.gait import GaitSchedule, phase_offsets, trot_pairs
from fgquad.sim.motion import SWAYS, BaseTrajectory, TrotSway
from fgquad.sim.path import TimeLaw, make_path
from fgquad.sim.sensors import foot_loads

PATTERNS = ("trot", "walk", "pace", "bound")
GAITS = {  # swing / stance per pattern: the shipped scenarios' (trot: default.yaml's)
    "trot": {"pattern": "trot", "swing_s": 0.3, "stance_s": 0.3},
    "walk": {"pattern": "walk", "swing_s": 0.25, "stance_s": 0.75},
    "pace": {"pattern": "pace", "swing_s": 0.3, "stance_s": 0.3},
    "bound": {"pattern": "bound", "swing_s": 0.3, "stance_s": 0.3},
}
# The Go1's nominal feet FL, FR, RL, RR, and the same feet listed in another order
GO1_FEET = np.array([[0.19, 0.13, -0.3], [0.19, -0.13, -0.3], [-0.19, 0.13, -0.3], [-0.19, -0.13, -0.3]])
SHUFFLED = np.array([2, 0, 3, 1])


def _schedule(pattern: str, nominal: np.ndarray = GO1_FEET, jitter_s: float = 0.0, seed: int = 0) -> GaitSchedule:
    g = GAITS[pattern]
    return GaitSchedule.periodic(
        tuple(f"foot{i}" for i in range(len(nominal))), phase_offsets(pattern, nominal), start_s=2.0, stop_s=12.0,
        swing_s=g["swing_s"], stance_s=g["stance_s"], touchdown_jitter_s=jitter_s, liftoff_jitter_s=jitter_s,
        duration_s=15.0, rng=np.random.default_rng(seed),
    )


def _in_swing(schedule: GaitSchedule, planned: bool = True) -> np.ndarray:
    t = np.arange(0.0, 15.0, 0.001)
    if planned:
        return ~schedule.planned(t)[0]
    return ~schedule.contact(t)


# ----------------------------------------------------------------------------- schedules


def test_phase_offsets_follow_the_signs_of_the_feet_not_their_names():
    expected = {  # FL, FR, RL, RR
        "trot": [0.0, 0.5, 0.5, 0.0],
        "pace": [0.0, 0.5, 0.0, 0.5],  # left pair first
        "bound": [0.0, 0.0, 0.5, 0.5],  # front pair first
        "walk": [0.25, 0.75, 0.0, 0.5],  # LH, LF, RH, RF
    }
    for pattern, offsets in expected.items():
        np.testing.assert_array_equal(phase_offsets(pattern, GO1_FEET), offsets, err_msg=pattern)
        np.testing.assert_array_equal(phase_offsets(pattern, GO1_FEET[SHUFFLED]), np.array(offsets)[SHUFFLED], err_msg=pattern)


def test_phase_offsets_reject_feet_they_cannot_group():
    with pytest.raises(Exception, match="off the body axes"):
        phase_offsets("pace", GO1_FEET * [1.0, 0.0, 1.0])
    with pytest.raises(Exception, match="both sides"):
        phase_offsets("pace", GO1_FEET * [1.0, 0.0, 1.0] + [0.0, 0.1, 0.0])  # every foot on the left
    with pytest.raises(Exception, match="one in each quadrant"):
        phase_offsets("walk", GO1_FEET[[0, 0, 2, 3]])
    with pytest.raises(Exception, match="unknown gait pattern 'gallop'"):
        phase_offsets("gallop", GO1_FEET)


@pytest.mark.parametrize("pattern", PATTERNS)
def test_each_foot_lifts_off_at_its_phase_offset(pattern):
    schedule = _schedule(pattern)
    cycle = schedule.swing_s + schedule.stance_s
    for offset, sch in zip(phase_offsets(pattern, GO1_FEET), schedule.schedules):
        np.testing.assert_allclose(sch.planned_liftoff_s, 2.0 + (offset + np.arange(sch.n_swings)) * cycle, atol=1e-12)
        np.testing.assert_allclose(sch.planned_touchdown_s - sch.planned_liftoff_s, schedule.swing_s, atol=1e-12)
        assert sch.n_swings == schedule.schedules[0].n_swings  # every foot makes the same number of steps


@pytest.mark.parametrize("pattern", PATTERNS)
def test_each_foot_ends_on_a_stance_whose_middle_is_after_the_stop(pattern):
    schedule = _schedule(pattern)
    for sch in schedule.schedules:
        assert sch.planned_touchdown_s[-1] + schedule.stance_s / 2 >= 12.0
        assert sch.planned_touchdown_s[-1] + schedule.stance_s / 2 - (schedule.swing_s + schedule.stance_s) < 12.0 + 1.0


def test_a_walk_never_has_more_than_one_foot_in_swing():
    for jitter_s, planned in ((0.0, True), (0.0, False), (0.02, True)):
        swings = _in_swing(_schedule("walk", jitter_s=jitter_s), planned).sum(axis=1)
        assert swings.max() == 1, (jitter_s, planned)
        assert np.mean(swings == 1) > 0.5  # and mostly one: the robot walks
    # the true timing jitters: two feet overlap now and then, briefly (at most 2 x 0.4 swing)
    swings = _in_swing(_schedule("walk", jitter_s=0.02), planned=False).sum(axis=1)
    assert swings.max() <= 2 and np.mean(swings == 2) < 0.05


@pytest.mark.parametrize(("pattern", "axis"), [("trot", None), ("pace", 1), ("bound", 0)])
def test_pairs_swing_together_half_a_cycle_apart(pattern, axis):
    schedule = _schedule(pattern)
    group = trot_pairs(GO1_FEET) if axis is None else (GO1_FEET[:, axis] < 0.0).astype(int)
    lo = np.array([s.planned_liftoff_s for s in schedule.schedules])
    cycle = schedule.swing_s + schedule.stance_s
    for g in (0, 1):
        mine = lo[group == g]
        assert len(mine) == 2
        np.testing.assert_array_equal(mine[0], mine[1])
    np.testing.assert_allclose(lo[group == 1][0] - lo[group == 0][0], cycle / 2, atol=1e-12)
    swing = _in_swing(schedule)
    np.testing.assert_array_equal(swing[:, group == 0][:, 0], swing[:, group == 0][:, 1])
    assert not np.any(swing[:, group == 0].any(axis=1) & swing[:, group == 1].any(axis=1))  # the pairs never swing at once


def test_a_walk_needs_three_stances_per_swing():
    with pytest.raises(ConfigError, match=r"stance_s must be at least 3 \* swing_s \(got swing_s 0.3 s, stance_s 0.6 s"):
        load_config(CONFIGS / "scenarios" / "walk.yaml", {"sim": {"gait": {"swing_s": 0.3, "stance_s": 0.6}}})
    assert load_config(CONFIGS / "scenarios" / "walk.yaml", {"sim": {"gait": {"swing_s": 0.2, "stance_s": 0.6}}})
    with pytest.raises(ConfigError, match="pattern"):
        load_config(overrides={"sim": {"gait": {"pattern": "gallop"}}})


# ----------------------------------------------------------------------------- the trot is what it was


def _trot_before_gaits(
    pairs: np.ndarray, start_s: float, stop_s: float, swing_s: float, stance_s: float, td_jitter_s: float, lo_jitter_s: float,
    rng: np.random.Generator,
) -> list[tuple[np.ndarray, ...]]:
    """GaitSchedule.trot as it was before the gaits (at 4180ba8): (planned lo, td, true lo, td) per foot."""
    cycle = swing_s + stance_s
    first_mid_stance = start_s + swing_s + stance_s / 2
    n = max(1, int(np.ceil((stop_s - first_mid_stance) / cycle)) + 1)
    limit = 0.4 * min(swing_s, stance_s)
    out = []
    for pair in pairs:
        lo = start_s + pair * cycle / 2 + cycle * np.arange(n)
        td = lo + swing_s
        d_lo = np.clip(rng.normal(0.0, 1.0, n) * lo_jitter_s, -limit, limit)
        d_td = np.clip(rng.normal(0.0, 1.0, n) * td_jitter_s, -limit, limit)
        out.append((lo, td, lo + d_lo, td + d_td))
    return out


def test_the_trot_schedule_and_sway_are_the_pre_gait_ones_exactly():
    pairs = trot_pairs(GO1_FEET)
    args = (2.0, 49.7, 0.3, 0.3, 0.02, 0.02)
    new = GaitSchedule.periodic(("a", "b", "c", "d"), phase_offsets("trot", GO1_FEET), *args, duration_s=55.0, rng=np.random.default_rng(7))
    for sch, (lo, td, true_lo, true_td) in zip(new.schedules, _trot_before_gaits(pairs, *args, np.random.default_rng(7))):
        for a, b in ((sch.planned_liftoff_s, lo), (sch.planned_touchdown_s, td), (sch.liftoff_s, true_lo), (sch.touchdown_s, true_td)):
            np.testing.assert_array_equal(a, b)
    sway = TrotSway(0.6, 2.0, 50.0)
    t = np.linspace(0.0, 52.0, 5001)
    env, phase = sway.envelope(t), sway.phase(t)
    off = sway.offsets(t)
    for jet, old in ((off.lateral, env * phase.sin() * 0.01), (off.down, env * (phase * 2.0).cos() * 0.005),
                     (off.roll, env * phase.sin() * 0.02), (off.pitch, env * (phase * 2.0).sin() * 0.01)):
        for a, b in ((jet.v, old.v), (jet.d1, old.d1), (jet.d2, old.d2)):
            np.testing.assert_array_equal(a, b)


# sha256 of default.yaml's first 8 s: every message's topic, schema, log and publish time and data
# bytes, in log order. A deliberate change of what the simulator writes re-records it. It was the
# file's sha256 (recorded at 4180ba8, re-recorded twice for library and header changes) until a fresh
# install of this stop's day wrote other bytes from the same code (ef719cf, whose CI had matched):
# the chunks' compressed bytes follow the compression library's build, the messages do not. Recorded
# from the messages at this stop, on the code of ef719cf and of this stop alike.
DEFAULT_8S_MESSAGES_SHA256 = "dff2d8cc23423ae6cba84b5df3526e5588ee6f80cfeb4a4782c97f962659ba33"


def _messages_sha256(path) -> str:
    from mcap.reader import make_reader

    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            for part in (channel.topic.encode(), (schema.name if schema else "").encode(),
                         message.log_time.to_bytes(8, "little"), message.publish_time.to_bytes(8, "little"), message.data):
                digest.update(len(part).to_bytes(8, "little"))
                digest.update(part)
    return digest.hexdigest()


def test_the_default_scenario_log_is_unchanged(tmp_path):
    config = load_config(CONFIGS / "scenarios" / "default.yaml", {"sim": {"duration_s": 8.0}})
    assert config.sim.gait.pattern == "trot"
    simulate(config, tmp_path / "default.mcap")
    assert _messages_sha256(tmp_path / "default.mcap") == DEFAULT_8S_MESSAGES_SHA256


# ----------------------------------------------------------------------------- sway and loads


def _base(pattern: str) -> BaseTrajectory:
    config = load_config(CONFIGS / "scenarios" / "default.yaml", {"sim": {"gait": GAITS[pattern]}})
    path, rate = make_path(config.sim.path)
    cycle = GAITS[pattern]["swing_s"] + GAITS[pattern]["stance_s"]
    return BaseTrajectory(path, TimeLaw(2.0, path.length, rate, 1.0), 0.3, SWAYS[pattern](cycle, 2.0, 40.0))


@pytest.mark.parametrize("pattern", PATTERNS)
def test_the_sway_of_every_gait_is_an_exact_jet(pattern):
    """Velocity and angular velocity against central differences of the pose (the IMU's derivatives are exact)."""
    base = _base(pattern)
    t = np.linspace(2.5, 12.0, 400)
    h = 1e-5
    m, before, after = base.evaluate(t), base.evaluate(t - h), base.evaluate(t + h)
    np.testing.assert_allclose((after.world_p_base - before.world_p_base) / (2 * h), m.world_v_base, atol=1e-6)
    np.testing.assert_allclose((after.world_v_base - before.world_v_base) / (2 * h), m.world_a_base, atol=1e-4)
    omega = np.array([so3_log(a @ b.T) / (2 * h) for a, b in zip(after.world_R_base, before.world_R_base)])
    np.testing.assert_allclose(omega, m.world_omega_base, atol=1e-6)
    np.testing.assert_allclose((after.world_omega_base - before.world_omega_base) / (2 * h), m.world_alpha_base, atol=1e-4)


def test_pace_rolls_bound_pitches_walk_shifts_over_its_support():
    t = np.linspace(5.0, 20.0, 3001)  # the envelope is 1 there
    off = {p: SWAYS[p](GAITS[p]["swing_s"] + GAITS[p]["stance_s"], 2.0, 40.0).offsets(t) for p in PATTERNS}
    amp = {p: {k: np.max(np.abs(getattr(o, k).v)) for k in ("lateral", "roll", "pitch")} for p, o in off.items()}
    assert amp["pace"]["roll"] > 2.5 * amp["trot"]["roll"] and amp["pace"]["lateral"] > 1.5 * amp["trot"]["lateral"]
    assert amp["bound"]["pitch"] > 4.0 * amp["trot"]["pitch"] and amp["bound"]["roll"] == 0.0
    # while a pace's or a walk's left feet swing (the first half cycle), the body is right of its path
    for p in ("pace", "walk"):
        cycle = GAITS[p]["swing_s"] + GAITS[p]["stance_s"]
        u = ((t - 2.0) / cycle) % 1.0
        assert np.all(off[p].lateral.v[(u > 0.05) & (u < 0.45)] < 0.0)
        assert np.all(off[p].lateral.v[(u > 0.55) & (u < 0.95)] > 0.0)
    # a bound's nose is up (pitch < 0) while the front pair swings
    u = ((t - 2.0) / 0.6) % 1.0
    assert np.all(off["bound"].pitch.v[(u > 0.05) & (u < 0.45)] < 0.0)


def test_the_weight_is_shared_by_the_feet_in_stance():
    """foot_loads: full_scale is about one foot of a trot's two in stance; a walk's three carry 2/3 of it each."""
    t = np.arange(3.0, 10.0, 0.01)
    for pattern, n_stance, load in (("walk", 3, 400.0), ("trot", 2, 600.0)):
        schedule = _schedule(pattern)
        loads, stance = foot_loads(schedule, t, 600.0, 0.03), schedule.contact(t)
        assert np.all(loads[~stance] == 0.0)
        settled = (stance.sum(axis=1) == n_stance) & (np.abs(np.gradient(loads, axis=0)).max(axis=1) < 1e-6)  # no foot ramping
        assert np.mean(settled) > 0.3, pattern
        # smax(total, F / 2) smooths the sharing: 2 / 2.05 of full_scale in a trot, 2 / 3.0025 in a walk
        np.testing.assert_allclose(loads[settled][stance[settled]], load, rtol=0.03, err_msg=pattern)
        np.testing.assert_allclose(loads[settled].sum(axis=1), 1200.0, rtol=0.03, err_msg=pattern)  # the whole weight


# ----------------------------------------------------------------------------- the IK says what stops it


def test_inverse_kinematics_names_the_foot_the_joint_and_the_limit(go1_robot: RobotModel):
    q0 = go1_robot.q_neutral.copy()
    for foot in go1_robot.feet:  # a bent-knee stance
        q0[foot.v_indices[1:]] = [0.75, -1.5]
    target = go1_robot.base_p_feet(q0)
    target[2, 2] = -0.5  # RL: 0.5 m below its hip, beyond the stretched leg (0.43 m)
    with pytest.raises(ReachError) as info:
        go1_robot.inverse_kinematics(target, q0)
    message = str(info.value)
    assert message.startswith("inverse kinematics: RL off its target by ")
    assert re.search(r"RL_calf_joint at its -0.888 rad upper limit; target 0\.50\d m from RL_hip_joint, 0\.433 m at the neutral pose", message)
    assert "FL" not in message and "RR" not in message  # the feet that reach are not blamed
    assert info.value.limits == [("RL", "RL_calf_joint", "upper", pytest.approx(-0.888, abs=1e-3))]


def test_too_fast_a_trot_names_when_and_what_it_hits(tmp_path):
    config = load_config(CONFIGS / "scenarios" / "default.yaml", {"sim": {"duration_s": 6.0, "path": {"speed_mps": 1.2}}})
    with pytest.raises(ReachError) as info:
        simulate(config, tmp_path / "fast.mcap")
    message = str(info.value)
    assert re.match(r"sim: the legs cannot follow the feet at t = \d+\.\d\d s \(inverse kinematics: (FL|FR|RL|RR) off its target", message)
    assert re.search(r"(FL|FR|RL|RR)_calf_joint at its -0\.888 rad upper limit", message)  # the knee stretched out
    assert "lower the speed" in message
    assert info.value.limits and all(side == "upper" for _, _, side, _ in info.value.limits)


# ----------------------------------------------------------------------------- turning in place


@pytest.mark.parametrize("pattern", PATTERNS)
def test_every_gait_turns_in_place(tmp_path, pattern):
    config = load_config(CONFIGS / "scenarios" / "turn_in_place.yaml",
                         {"sim": {"duration_s": 18.0, "path": {"laps": 1.0}, "gait": GAITS[pattern]}})
    sim = Simulator(config)
    scenario = sim.build_scenario()
    t = np.arange(0.0, 18.0, 0.01)
    motion = scenario.base.evaluate(t)
    assert motion.yaw[-1] - motion.yaw[0] == pytest.approx(2.0 * np.pi, abs=1e-6)
    xy = motion.world_p_base[:, :2] - motion.world_p_base[0, :2]
    assert np.max(np.linalg.norm(xy, axis=1)) < 0.03  # sway only
    # ... which draws a rosette, not a line: the SE(3) alignment of the evaluation needs it
    assert np.linalg.svd(xy - xy.mean(axis=0), compute_uv=False)[1] / np.sqrt(len(t)) > 0.002
    q = sim.joint_positions(scenario, t)  # the legs follow the feet all the way round
    assert np.all(np.isfinite(q))
    assert scenario.schedule.n_steps > 4 * 10


# ----------------------------------------------------------------------------- ekf and graph on each gait


def _scenario(pattern: str, duration_s: float) -> FgquadConfig:
    return load_config(CONFIGS / "scenarios" / f"{pattern}.yaml", {"sim": {"duration_s": duration_s}})


# each log ends on a straight (the end yaw mid-corner says more about the timing than the gait)
DURATION_S = {"walk": 13.0, "pace": 14.0, "bound": 14.0}


@pytest.fixture(scope="module", params=("walk", "pace", "bound"))
def scored(request, tmp_path_factory) -> tuple[str, dict]:
    """The start of each gait's scenario (2 s standing, then the square: the walk 3.2 m at 0.3 m/s
    with its first corner, pace and bound 5.8 m at 0.5 m/s with two), run through ekf and graph and scored."""
    pattern = request.param
    metrics = simulate_and_score(_scenario(pattern, DURATION_S[pattern]), tmp_path_factory.mktemp(pattern) / f"{pattern}.mcap", label=pattern)
    return pattern, metrics


# measured on these logs (ATE RMSE [cm], end yaw error [deg]):
#   walk:  ekf 0.19 / 0.28, graph 0.25 / 0.30
#   pace:  ekf 0.32 / 0.31, graph 0.73 / 0.13
#   bound: ekf 0.33 / 0.29, graph 0.77 / 0.12
#   (the trot, default.yaml's first 14 s: ekf 0.34 / 0.22, graph 0.56 / 0.11)
# bounds: about 2x each (the logs are deterministic: only a change of the estimators moves them)
ATE_BOUND_M = {
    "walk": {"ekf": 0.004, "graph": 0.005},
    "pace": {"ekf": 0.007, "graph": 0.015},
    "bound": {"ekf": 0.007, "graph": 0.015},
}
END_YAW_BOUND_DEG = {
    "walk": {"ekf": 0.55, "graph": 0.6},
    "pace": {"ekf": 0.6, "graph": 0.25},
    "bound": {"ekf": 0.6, "graph": 0.25},
}


def test_ekf_and_graph_track_each_gait(scored):
    pattern, metrics = scored
    assert not metrics["failed"]
    assert metrics["path_length_m"] > (3.0 if pattern == "walk" else 5.5)
    for estimator in ("ekf", "graph"):
        m = metrics["estimators"][estimator]
        assert m["ate_rmse_m"] < ATE_BOUND_M[pattern][estimator], (pattern, estimator, m["ate_rmse_m"])
        assert m["end_yaw_deg"] < END_YAW_BOUND_DEG[pattern][estimator], (pattern, estimator, m["end_yaw_deg"])
