"""The factor-graph back end end to end: the online fixed-lag smoother (``graph``), its EKF
fallback, the full-batch re-optimisation (``batch``), on simulated laps and the real Go1 lap."""

from __future__ import annotations

from pathlib import Path

import gtsam
import numpy as np
import pytest

from fgquad import pipeline
from fgquad.config import load_config
from fgquad.eval.metrics import evaluate
from fgquad.sim import simulate

from conftest import CONFIGS

# the ekf tests' short lap: 30 s, one lap of the square, a realistic gyro
SHORT = {"sim": {"duration_s": 30.0, "path": {"laps": 1.0}, "imu": {"gyro_noise": 2.0e-4}}}
# the fault tests inject one fault each; an update slower than max_update_s of wall time (a loaded
# 2-core machine) would add a "behind" fallback of its own, which is the timing's, not the fault's
NO_TIMING_FALLBACK = {"estimators": {"graph": {"max_update_s": 60.0}}}


@pytest.fixture(scope="module")
def short_log(tmp_path_factory) -> Path:
    log = tmp_path_factory.mktemp("graph") / "short.mcap"
    simulate(load_config(CONFIGS / "scenarios" / "default.yaml", overrides=SHORT), log)
    return log


def _run(log: Path, names: list[str], overrides: dict | None = None, config: Path | None = None):
    cfg = load_config(config or CONFIGS / "scenarios" / "default.yaml", overrides={**SHORT, **(overrides or {})})
    out = pipeline.run(log, cfg, names, require_ground_truth=True)
    metrics = evaluate(out.truth.trajectory(), {n: r.trajectory() for n, r in out.results.items()}, None, cfg.eval)
    return metrics["estimators"], out.results


@pytest.fixture(scope="module")
def slip_log(tmp_path_factory) -> Path:
    """The same lap with 13 slips of 8 cm (as tests/test_ekf.py)."""
    feet = ["FL", "FR", "RL", "RR"]
    slips = [{"start_s": 5.0 + 1.5 * k, "foot": feet[k % 4], "distance_m": 0.08, "duration_s": 0.1,
              "direction_xy": [float(np.cos(0.7 * k)), float(np.sin(0.7 * k))]} for k in range(13)]
    log = tmp_path_factory.mktemp("graph_slip") / "slip.mcap"
    simulate(load_config(CONFIGS / "scenarios" / "default.yaml", overrides={"sim": {**SHORT["sim"], "slips": slips}}), log)
    return log


@pytest.fixture(scope="module")
def short_run(short_log):
    return _run(short_log, ["ekf", "graph", "batch"])


def test_graph_on_the_simulated_lap(short_run):
    metrics, results = short_run
    m = metrics["graph"]
    assert m["ate_rmse_m"] < 0.02
    assert m["ddt_pct"]["x"] < 0.5 and m["ddt_pct"]["y"] < 0.5
    assert m["rmse_rpy_deg"]["roll"] < 0.3 and m["rmse_rpy_deg"]["pitch"] < 0.3
    res = results["graph"]
    s = res.summary
    assert s["fallbacks"] == 0 and s["healthy_at_end"]
    assert s["smoother_updates"] >= 0.95 * (s["keyframes"] - s["light_keyframes"])  # the light ones go in with the next keyframe
    assert "light_keyframes_eliminated" not in s  # states of the smoother (marginalised after light_keyframes_lag_s)
    assert s["light_keyframes"] > 2 * s["smoother_updates"]
    assert s["keyframes_without_kinematics"] <= 2
    assert s["footholds"] > 100 and s["contact_factors"] > 2 * s["footholds"]
    # every IMU sample gets an output, from the first one the ekf emits
    assert len(res.estimates) == len(results["ekf"].estimates)
    stamps = np.array([e.stamp_s for e in res.estimates])
    assert np.max(np.diff(stamps)) < 1.5 / 400
    # covariance from the smoother's marginals: finite, positive definite, yaw variance growing
    cov = np.array([e.pose_covariance for e in res.estimates if e.pose_covariance is not None])
    assert len(cov) > 0.9 * len(res.estimates)
    assert np.all(np.isfinite(cov)) and np.all(np.linalg.eigvalsh(cov[-1]) > 0)
    assert cov[-1, 5, 5] > cov[len(cov) // 10, 5, 5]
    # the keyframe-rate smoothed trajectory
    kf = results["graph_keyframes"].estimates
    assert abs(len(kf) - s["smoother_updates"]) <= 1
    assert metrics["graph_keyframes"]["ate_rmse_m"] < 0.02


def _graph_from_ekf(results) -> tuple[np.ndarray, np.ndarray]:
    """Per output, M = T_graph T_ekf⁻¹ (world frame) as (R, t), and whether it moved since the previous output."""
    from scipy.spatial.transform import Rotation

    g, e = results["graph"].estimates, results["ekf"].estimates
    assert [x.stamp_s for x in g] == [x.stamp_s for x in e]
    R_g = Rotation.from_quat([x.world_q_base_xyzw for x in g]).as_matrix()
    R_e = Rotation.from_quat([x.world_q_base_xyzw for x in e]).as_matrix()
    C = R_g @ np.transpose(R_e, (0, 2, 1))
    t = np.array([x.world_p_base for x in g]) - np.einsum("kij,kj->ki", C, np.array([x.world_p_base for x in e]))
    moved = (np.abs(np.diff(C, axis=0)).max(axis=(1, 2)) > 1e-9) | (np.abs(np.diff(t, axis=0)).max(axis=1) > 1e-9)
    return moved, np.array([x.stamp_s for x in g])


def test_the_online_graph_carries_its_newest_smoothed_keyframe_by_the_ekfs_motion(short_log, short_run):
    """``output_motion: ekf``: between smoother updates the graph's output is the ekf's, moved by one rigid transform
    (the graph's output against the ekf's state at the sample the update landed on), so T_graph T_ekf⁻¹ only changes
    when an update lands (10 Hz keyframes); carried by the IMU (``imu``, the default) it changes at every sample."""
    metrics, results = _run(short_log, ["ekf", "graph"], {"estimators": {"graph": {"output_motion": "ekf"}}})
    moved, stamps = _graph_from_ekf(results)
    duration = stamps[-1] - stamps[0]
    assert 0.5 * 10.0 * duration < moved.sum() < 1.5 * 10.0 * duration, (moved.sum(), duration)
    _, imu_results = short_run
    moved_imu, _ = _graph_from_ekf(imu_results)
    assert moved_imu.mean() > 0.8
    assert metrics["graph"]["ate_rmse_m"] < 0.02


def test_batch_reoptimises_the_graphs_factors_with_the_leg_odometry_cut_finer(short_run):
    """The batch has the graph's keyframes and factors, and (``estimators.batch.leg_odometry_substeps``, 4, as
    the graph's) three light keyframes in each keyframe interval, only the IMU and the leg odometry between
    them, as states (the graph's are states too, marginalised sooner: ``estimators.graph.light_keyframes_lag_s``)."""
    metrics, results = short_run
    s = results["batch"].summary
    assert s["error_final"] < 1e-2 * s["error_initial"]  # initialised from the ekf, LM brings the error down
    g = results["graph"].summary
    full = s["keyframes"] - s["light_keyframes"]
    assert full == pytest.approx(g["keyframes"] - g["light_keyframes"], abs=2)
    assert s["light_keyframes"] == pytest.approx(3 * full, abs=6)
    assert "light_keyframes_eliminated" not in s  # the batch's are states
    assert metrics["batch"]["ate_rmse_m"] <= 1.05 * metrics["graph"]["ate_rmse_m"]
    assert metrics["batch"]["rmse_rpy_deg"]["roll"] <= metrics["graph"]["rmse_rpy_deg"]["roll"] + 0.01
    assert metrics["batch"]["ate_rmse_m"] < 0.02
    assert len(results["batch"].estimates) == pytest.approx(len(results["ekf"].estimates), rel=0.01)  # IMU-rate output


@pytest.mark.slow
def test_the_batch_over_the_ekfs_own_leg_measurements_is_at_least_the_ekf(short_log):
    """``leg_factor: track``: every leg velocity a measurement of the velocity the IMU carries from its
    interval's first state, as the ekf takes it, instead of one displacement per interval. The full smoother
    over the ekf's measurements is then at least as accurate as the filter (measured on this lap: ekf 0.182,
    batch 0.163 cm; with the leg odometry the batch is 0.177). No leg-velocity factor: the keyframe's own
    sample is one of the track's."""
    # max_update_s: this checks accuracy and factors, not wall time; a fresh clone compiles the track's numba kernels
    # inside the first timed update (9.75 s in one CI run on a loaded machine: a "behind" fallback)
    metrics, results = _run(short_log, ["ekf", "graph", "batch"], {"estimators": {"graph": {"leg_factor": "track", "max_update_s": 60.0}}})
    g = results["graph"].summary
    assert g["leg_velocity_factors"] == 0
    assert g["leg_odometry_factors"] >= 0.9 * g["keyframes"]  # one per interval that has a leg velocity
    assert g["leg_track_samples"] >= 2 * g["leg_odometry_factors"]  # 100 Hz joints, 40 Hz states
    assert g["fallbacks"] == 0
    assert metrics["batch"]["ate_rmse_m"] <= metrics["ekf"]["ate_rmse_m"], (metrics["batch"]["ate_rmse_m"], metrics["ekf"]["ate_rmse_m"])
    assert metrics["graph"]["ate_rmse_m"] < 0.02


@pytest.mark.slow
def test_light_keyframes_eliminated_give_what_their_states_would(short_log):
    """Light keyframes (``leg_odometry_substeps`` 2) eliminated before the smoother or kept as its states (the
    default, marginalised ``light_keyframes_lag_s`` after their time): the same accuracy to first order on this
    lap, the eliminated ones with one state per keyframe interval in the smoother; both better than without them
    (measured on this lap: graph ATE 0.49 cm at 1, 0.21 with light keyframes)."""
    def graph(light: dict) -> tuple[float, dict]:
        metrics, results = _run(short_log, ["graph"], {"estimators": {"graph": {**light, **NO_TIMING_FALLBACK["estimators"]["graph"]}}})
        return metrics["graph"]["ate_rmse_m"], results["graph"].summary

    none, _ = graph({"leg_odometry_substeps": 1})
    eliminated, s_e = graph({"leg_odometry_substeps": 2, "light_keyframes": "eliminated"})
    states, s_s = graph({"leg_odometry_substeps": 2, "light_keyframes": "states"})
    assert s_e["fallbacks"] == 0 and s_s["fallbacks"] == 0
    assert s_e["light_keyframes_eliminated"] == pytest.approx(s_e["light_keyframes"], abs=2)
    assert s_e["light_keyframes"] > 100
    assert "light_keyframes_eliminated" not in s_s
    assert abs(eliminated - states) <= 0.1 * states + 2e-4, (eliminated, states)
    assert max(eliminated, states) <= 0.8 * none, (none, eliminated, states)


def _walking_gyro_bias_z(log: Path, light: dict) -> tuple[np.ndarray, int]:
    """The graph's z gyro bias [rad/s] (its newest smoothed keyframe's) at every IMU sample while the robot walks
    (5-25 s of the short lap; it stands before and after), and how many pose states its smoother holds at the end."""
    from fgquad.estimators.base import make_estimators
    from fgquad.io.reader import LogReader
    from fgquad.measurements import ImuSample
    from fgquad.robot import load_robot

    cfg = load_config(CONFIGS / "scenarios" / "default.yaml",
                      overrides={**SHORT, "estimators": {"graph": {**light, **NO_TIMING_FALLBACK["estimators"]["graph"]}}})
    robot = load_robot(cfg.robot)
    reader = LogReader(log, cfg.topics, robot.foot_names, required=("imu", "joint_states"), ground_truth=False)
    estimators, context = make_estimators(["graph"], pipeline.for_log(cfg, reader), robot)
    graph = estimators["graph"]
    out = []
    try:
        for m in reader:
            graph.process(m)
            if isinstance(m, ImuSample) and 5.0 <= m.stamp_s <= 25.0:
                out.append(graph._bias.gyroscope()[2])  # the bias the online output is carried by
        s = graph.summary()
        assert s["fallbacks"] == 0 and s["smoother_updates"] > 250, s  # every update went in (a failing one keeps the bias)
        poses = sum(chr(gtsam.Symbol(key).chr()) == "x" for key in graph.smoother.calculateEstimate().keys())
    finally:
        context.close()
    return np.array(out), poses


@pytest.mark.slow
def test_light_keyframes_as_short_lived_states_leave_the_heading_bias_where_the_standing_start_put_it(short_log):
    """While the robot walks nothing observes the gyro bias about the vertical (the legs measure no heading).
    Light keyframes eliminated before the smoother are fixed at their first linearisation point; the smoother's
    keyframes are relinearised beside them, and the mismatch gave that unobservable bias information that is not
    there: on the standard sweep's slow walks it drifted 0.24 mrad/s (a1-walk-slow-seed0; the ekf's stayed
    within 0.001) and turned the heading. As states of the smoother, marginalised by it ``light_keyframes_lag_s``
    after their time (the default), they are relinearised too and the bias stays."""
    states, poses = _walking_gyro_bias_z(short_log, {"light_keyframes": "states", "light_keyframes_lag_s": 0.2})
    eliminated, poses_eliminated = _walking_gyro_bias_z(short_log, {"light_keyframes": "eliminated"})
    assert np.ptp(states) < 4e-5, np.ptp(states)  # measured 2.6e-5 rad/s (without light keyframes: 3.0e-5)
    assert np.ptp(eliminated) > 8e-5, np.ptp(eliminated)  # measured 1.2e-4
    # the 2 s lag's 20 keyframes in the smoother, and only the light keyframes of the last 0.2 s (~6) beside them
    assert poses_eliminated <= 22 and poses <= poses_eliminated + 9, (poses, poses_eliminated)


def test_the_batch_damps_a_gauss_newton_step_it_cannot_eliminate():
    """A system GTSAM finds indeterminate at the Gauss–Newton step (here a point with only its x measured;
    on a 10-minute simulated log a keyframe near the end, every variable constrained) is solved damped
    (Levenberg), not raised: the batch failed on that log after the whole run."""
    from collections import Counter

    from fgquad.estimators.batch import BatchGraph

    key = gtsam.symbol("l", 0)

    def x_is_one(_, values, jacobians):
        if jacobians is not None:
            jacobians[0] = np.array([[1.0, 0.0, 0.0]])
        return np.array([values.atPoint3(key)[0] - 1.0])

    batch = BatchGraph.__new__(BatchGraph)  # the optimiser alone: no robot, no stream
    batch.graph, batch.initial = gtsam.NonlinearFactorGraph(), gtsam.Values()
    batch.graph.add(gtsam.CustomFactor(gtsam.noiseModel.Isotropic.Sigma(1, 0.01), [key], x_is_one))
    batch.initial.insert(key, np.array([0.0, 2.0, 3.0]))
    batch.keyframes, batch._counters, batch.max_iterations, batch.relative_error_tol = [], Counter(), 20, 1e-9
    result = batch._optimise()
    np.testing.assert_allclose(result.atPoint3(key), [1.0, 2.0, 3.0], atol=1e-4)
    assert batch._counters["indeterminate_steps"] >= 1


def test_graph_slip_handling(short_run, slip_log):
    """Slips split the foothold (and leave the leg velocity): measured 0.006 -> 0.008 m with, 0.034 m without."""
    clean = short_run[0]["graph"]["ate_rmse_m"]
    on, res_on = _run(slip_log, ["graph"])
    off, _ = _run(slip_log, ["graph"], {"estimators": {"graph": {"slip_handling": False, "contact_kernel": None}}})
    assert res_on["graph"].summary["slip_splits"] >= 3  # measured 5 (a slip right after touchdown starts a new episode anyway)
    assert on["graph"]["ate_rmse_m"] <= 1.5 * clean, (clean, on["graph"]["ate_rmse_m"])
    assert off["graph"]["ate_rmse_m"] > 3.0 * on["graph"]["ate_rmse_m"], (on["graph"]["ate_rmse_m"], off["graph"]["ate_rmse_m"])


class FlakySmoother(gtsam.IncrementalFixedLagSmoother):
    """Throws like GTSAM's false "indeterminate system" error on a chosen update."""

    fail_on = (40,)
    calls = 0

    def update(self, *args):
        FlakySmoother.calls += 1
        if FlakySmoother.calls in self.fail_on:
            raise RuntimeError("Indeterminant linear system detected while working near variable x40 (injected)")
        return super().update(*args)


def test_graph_falls_back_to_the_ekf_and_recovers(short_log, monkeypatch):
    """A smoother failure mid-run: output stays continuous (EKF), the smoother is rebuilt and trusted again."""
    monkeypatch.setattr(gtsam, "IncrementalFixedLagSmoother", FlakySmoother)
    FlakySmoother.calls = 0
    metrics, results = _run(short_log, ["ekf", "graph"], NO_TIMING_FALLBACK)
    res = results["graph"]
    s = res.summary
    assert s["fallbacks"] == 1 and s["fallbacks_by_reason"] == {"exception": 1}
    assert s["rebuilds"] == 1 and s["healthy_at_end"]
    assert s["ekf_outputs_fallback"] > 0  # the EKF filled the gap ...
    assert s["ekf_outputs_fallback"] < 400 * 1.0  # ... for well under a second
    stamps = np.array([e.stamp_s for e in res.estimates])
    assert len(stamps) == len(results["ekf"].estimates)
    assert np.max(np.diff(stamps)) < 1.5 / 400  # no gap
    p = np.array([e.world_p_base for e in res.estimates])
    assert np.all(np.isfinite(p)) and np.max(np.linalg.norm(np.diff(p, axis=0), axis=1)) < 0.03  # no jump beyond the two estimators' disagreement (both within ~2 cm here)
    assert metrics["graph"]["ate_rmse_m"] < 0.02


def _inject_velocity_prior(monkeypatch, keyframe: int, world_v: np.ndarray, sigma: float) -> None:
    """A bad factor: keyframe ``keyframe``'s velocity pulled to ``world_v`` (σ ``sigma``) when its factors are built."""
    from fgquad.estimators import graph_builder

    original = graph_builder.KeyframeBuilder._build

    def injected(self, kf):
        original(self, kf)
        if kf.index == keyframe:
            kf.factors.add(gtsam.PriorFactorVector(gtsam.symbol_shorthand.V(kf.index), world_v, gtsam.noiseModel.Isotropic.Sigma(3, sigma)))

    monkeypatch.setattr(graph_builder.KeyframeBuilder, "_build", injected)


def test_graph_falls_back_on_a_non_finite_estimate(short_log, monkeypatch):
    """A bad factor (NaN measurement) poisons the smoother: detected as non-finite, rebuilt from the EKF."""
    _inject_velocity_prior(monkeypatch, 60, np.full(3, np.nan), 0.1)
    metrics, results = _run(short_log, ["graph"], NO_TIMING_FALLBACK)
    s = results["graph"].summary
    assert s["fallbacks"] >= 1 and set(s["fallbacks_by_reason"]) <= {"nonfinite", "exception"}
    assert s["rebuilds"] >= 1 and s["healthy_at_end"]
    p = np.array([e.world_p_base for e in results["graph"].estimates])
    assert np.all(np.isfinite(p))
    assert metrics["graph"]["ate_rmse_m"] < 0.02


def test_graph_falls_back_when_it_diverges(short_log, monkeypatch):
    """A finite but wrong estimate (a bad factor drags the velocity to 3 m/s) is caught against the ekf."""
    _inject_velocity_prior(monkeypatch, 60, np.array([3.0, 0.0, 0.0]), 1e-4)
    metrics, results = _run(short_log, ["graph"], NO_TIMING_FALLBACK)
    s = results["graph"].summary
    assert s["fallbacks_by_reason"].get("diverged", 0) >= 1
    assert s["rebuilds"] >= 1 and s["healthy_at_end"]
    assert metrics["graph"]["ate_rmse_m"] < 0.02


@pytest.mark.slow
def test_graph_and_batch_on_the_real_lap(go1_log):
    cfg = load_config(CONFIGS / "go1_square.yaml")
    out = pipeline.run(go1_log, cfg, ["ekf", "graph", "batch"], require_ground_truth=True)
    m = evaluate(out.truth.trajectory(), {n: r.trajectory() for n, r in out.results.items()}, None, cfg.eval)["estimators"]
    # measured: ekf ATE 0.083 m, end 0.33 %; graph 0.070 m / 0.91 %; batch 0.065 m / 0.88 %;
    # gtsam_inekf 0.224 m / 1.05 % (see the issue note). The graph's lead over the ekf was asserted at
    # 20 % while the ekf scored 0.086 m; the ekf's static-window gyro-bias prior brought it to 0.083 m
    # (the graph unchanged), so the lead asserted is now 15 %. Since the ekf's leg updates keep the
    # heading (it feeds the graph its slip verdicts) the graph is at 0.070 m (was 0.068): a 16 % lead;
    # with the leg-velocity factor at half weight (leg_velocity_noise_scale 2) 0.067 m, batch 0.064 m.
    for name in ("graph", "batch"):
        assert m[name]["ate_rmse_m"] < 0.15, (name, m[name])
        assert m[name]["end_xy_pct"] < 2.0, (name, m[name])
        assert abs(m[name]["ddt_pct"]["z"]) < 0.3, (name, m[name])  # flat ground (the config's terrain factor)
    # The ekf's faster leg-noise adaptation (NIS cap 30 -> 100) took it from 0.082 to 0.073 m and the graph,
    # leaving out the leg velocities the ekf's gate rejects, went 0.065 -> 0.067 m: the lead is 9 % now.
    assert m["graph"]["ate_rmse_m"] <= 0.95 * m["ekf"]["ate_rmse_m"], (m["graph"], m["ekf"])
    assert m["graph"]["ate_rmse_m"] < 0.075, m["graph"]
    assert m["batch"]["ate_rmse_m"] <= m["graph"]["ate_rmse_m"], (m["batch"], m["graph"])
    assert out.results["graph"].summary["fallbacks"] == 0
    assert out.results["graph"].summary["terrain_factors"] == out.results["graph"].summary["footholds"]


@pytest.mark.slow
def test_the_terrain_factor_holds_the_real_lap_level(go1_log):
    cfg = load_config(CONFIGS / "go1_square.yaml", overrides={"estimators": {"graph": {"terrain": None}}})
    out = pipeline.run(go1_log, cfg, ["graph"], require_ground_truth=True)
    m = evaluate(out.truth.trajectory(), {"graph": out.results["graph"].trajectory()}, None, cfg.eval)["estimators"]["graph"]
    assert abs(m["ddt_pct"]["z"]) > 1.0, m  # measured 1.37 %: the legs and the IMU sink 0.13 m over the lap
    assert out.results["graph"].summary["terrain_factors"] == 0


@pytest.mark.slow
def test_the_ekf_terrain_option_holds_the_real_lap_level(go1_log):
    """``ekf.terrain: flat``, the counterpart of the graph's factor (off in go1_square.yaml: the ekf stays the paper's)."""
    cfg = load_config(CONFIGS / "go1_square.yaml", overrides={"estimators": {"ekf": {"terrain": "flat"}}})
    out = pipeline.run(go1_log, cfg, ["ekf"], require_ground_truth=True)
    m = evaluate(out.truth.trajectory(), {"ekf": out.results["ekf"].trajectory()}, None, cfg.eval)["estimators"]["ekf"]
    assert abs(m["ddt_pct"]["z"]) < 0.3, m  # measured 0.07 %; 1.57 % without it
    assert m["ate_rmse_m"] < 0.085, m  # measured 0.077 m; 0.087 m without it
    counters = out.results["ekf"].summary
    assert counters["terrain_updates"] > 100 and counters.get("terrain_updates_rejected", 0) < 0.1 * counters["terrain_updates"]


def test_standing_still_gives_standstill_factors_despite_encoder_noise(tmp_path):
    """A robot standing still (1 mrad encoders, 100 Hz): nearly every keyframe interval after the static
    initialisation gets its zero-motion factor (3 of 10 did while one noisy sample spoilt an interval).
    Keyframe intervals only: with the light keyframes (the default 4 per interval, 25 ms, 2-3 joint samples
    each) 102 of 120 intervals got it. The misses are mostly the interval's last joint sample failing the front
    end's speed test (a flicker); counting the flags over the last full keyframe period instead of the
    interval left it at 102."""
    over = {"sim": {"duration_s": 4.0, "standing_s": 10.0}, "estimators": {"graph": {"leg_odometry_substeps": 1}}}
    log = tmp_path / "standing.mcap"
    simulate(load_config(CONFIGS / "scenarios" / "default.yaml", overrides=over), log)
    cfg = load_config(CONFIGS / "scenarios" / "default.yaml", overrides=over)
    out = pipeline.run(log, cfg, ["graph"], require_ground_truth=True)
    s = out.results["graph"].summary
    assert s["keyframes"] >= 25
    assert s["standstill_factors"] >= 0.9 * (s["keyframes"] - 1), s


def test_without_the_leg_velocity_factor_the_leg_odometry_covers_every_interval(short_log):
    """The leg velocities arrive a differentiator lag late: a keyframe waits for the one that closes its
    interval even when no leg-velocity factor holds it back (it lost ~30 % of each interval before:
    55 of 176 keyframes without a leg-odometry factor, 0.19 m ATE on a 0.6 m/s lap)."""
    metrics, results = _run(short_log, ["graph"], {"estimators": {"graph": {"leg_velocity": False, **NO_TIMING_FALLBACK["estimators"]["graph"]}}})
    s = results["graph"].summary
    assert s["leg_velocity_factors"] == 0
    assert s["keyframes_without_leg_odometry"] <= 2, s
    assert metrics["graph"]["ate_rmse_m"] < 0.015  # measured 0.0085 m (0.0102 with the leg-velocity factor)


# ----------------------------------------------------------------------------- leg odometry across a gap


def test_a_gap_in_the_leg_velocities_is_bridged_with_the_accelerometers_shape():
    """Around a touchdown no foot may qualify for 20-90 ms (a pace or a trot switching pairs); the base
    falls and rises meanwhile. The bridge follows the accelerometer (gravity and a bias absorbed by its
    linear correction); a straight line between the ends misses the bump, the same way at every step."""
    from fgquad.estimators.graph_builder import _integrate_piecewise_linear, imu_shaped_bridge

    g = np.array([0.0, 0.0, -9.81])
    bias = np.array([0.05, -0.03, 0.02])  # [m/s^2], IMU frame

    def u(s):  # the IMU's velocity in the gyro-integrated frame: forward 0.3 m/s, a 3 Hz vertical bump
        return np.array([0.3, 0.0, 0.05 * np.sin(2 * np.pi * 3.0 * s)])

    def a(s):
        return np.array([0.0, 0.0, 0.05 * 2 * np.pi * 3.0 * np.cos(2 * np.pi * 3.0 * s)])

    def R(s):  # turning at 0.5 rad/s
        return gtsam.Rot3.Rz(0.5 * s).matrix()

    dt = 0.0025
    hist = []
    for k in range(1, 200):
        t = k * dt
        mid = t - 0.5 * dt  # the interval's mean specific force, at its middle
        hist.append((t, R(t), np.zeros(3), R(mid).T @ (a(mid) - g) + bias))
    t0, t1 = 0.051, 0.131  # an 80 ms gap, off the IMU stamps
    ts, us = imu_shaped_bridge(hist, t0, t1, u(t0), u(t1))
    assert ts[0] == t0 and ts[-1] == t1 and np.all(np.diff(ts) > 0) and len(ts) == 34
    np.testing.assert_allclose(us[[0, -1]], [u(t0), u(t1)], atol=1e-12)
    truth = np.array([u(s) for s in ts])
    line = u(t0) + np.outer((ts - t0) / (t1 - t0), u(t1) - u(t0))
    assert np.max(np.abs(us - truth)) < 1e-3  # [m/s]
    assert np.max(np.abs(line - truth)) > 1e-2  # 13 mm/s
    # the displacement over the gap, and over a part of it
    s = np.linspace(t0, t1, 2001)
    true_dp = np.trapezoid([u(x) for x in s], s, axis=0)
    np.testing.assert_allclose(_integrate_piecewise_linear(ts, us, t0, t1), true_dp, atol=2e-5)
    assert abs(_integrate_piecewise_linear(ts, line, t0, t1)[2] - true_dp[2]) > 5e-4
    np.testing.assert_allclose(_integrate_piecewise_linear(ts, us, t0, 0.1) + _integrate_piecewise_linear(ts, us, 0.1, t1),
                               _integrate_piecewise_linear(ts, us, t0, t1), atol=1e-15)
    assert imu_shaped_bridge(hist, 0.0, 0.1, u(0.0), u(0.1)) is None  # before the history


def _restarted_builder(robot, config=None, t0: float = 1.0):
    """The graph's keyframe builder for ``config`` (the defaults: None), restarted at ``t0`` at rest at the
    origin with a tight prior; the builder, that guess and that prior."""
    from fgquad.estimators.graph import make_keyframe_builder
    from fgquad.estimators.graph_builder import NavGuess, NavPriorCovariance

    builder = make_keyframe_builder(config or load_config(), robot)
    guess = NavGuess(gtsam.Pose3(), np.zeros(3), gtsam.imuBias.ConstantBias())
    prior = NavPriorCovariance(1e-4 * np.eye(6), 1e-4 * np.eye(3), 1e-4 * np.eye(6))
    builder.restart(t0, guess, prior, np.zeros(3))
    return builder, guess, prior


def test_a_leg_velocity_span_across_a_keyframe_is_split_by_its_own_velocities(go1_robot):
    """Joint samples off the IMU's stamps (another clock, another rate): the span between two leg
    velocities that a keyframe falls inside is split there, each part the trapezoid of the velocities
    at its own ends. With the span's end velocities on both parts, the part before the keyframe took
    some of the after's acceleration, and the one after gave it back."""
    from fgquad.frontend.leg_velocity import LegVelocity
    from fgquad.frontend.samples import LegSample

    builder, guess, _ = _restarted_builder(go1_robot)

    def v(t: float) -> np.ndarray:  # base velocity, base frame: accelerating at 2 m/s^2, sideways at -1
        return np.array([0.3 + 2.0 * (t - 1.0), -1.0 * (t - 1.0), 0.0])

    feet = np.zeros((len(go1_robot.foot_names), 3))
    cov = 1e-4 * np.eye(3)
    legs = [1.0 + (j + 0.5) / 300.0 for j in range(60)]  # 300 Hz, none on a 400 Hz IMU stamp
    imu = [1.0 + i * 0.0025 for i in range(1, 81)]
    for t, kind in sorted([(t, "leg") for t in legs] + [(t, "imu") for t in imu]):
        if kind == "imu":
            builder.integrate(t, np.zeros(3), np.array([0.0, 0.0, 9.81]), 0.0025, np.zeros(3))
            if abs(t - 1.1) < 1e-9:
                builder.close_keyframe(t, guess, np.zeros(3))
        else:
            leg = LegVelocity(t, v(t), cov, ("FL",), v(t)[None], cov[None], "jacobian")
            builder.on_leg(LegSample(t, {}, leg, None, feet, np.zeros(3), standstill=False), frozenset())
    kf = builder.pending[-1]  # after the restart's
    assert kf.prev_stamp_s == 1.0 and abs(kf.stamp_s - 1.1) < 1e-9

    def integral(a: float, b: float) -> np.ndarray:  # of the (linear) velocity, IMU frame (the Go1's: the base's axes)
        return builder.imu_R_base @ (0.5 * (v(a) + v(b)) * (b - a))

    # from the second leg velocity: the first came before any IMU sample, with no rotation to rotate it by
    np.testing.assert_allclose(kf.displacement.delta_p, integral(legs[1], kf.stamp_s), atol=1e-12)
    np.testing.assert_allclose(builder._open_displacement.delta_p, integral(kf.stamp_s, legs[-1]), atol=1e-12)


def test_a_scan_announced_inside_an_imu_gap_gets_no_keyframe(go1_robot):
    # After an IMU gap or stall the builder restarts at the IMU's return; a sweep or image that ended
    # inside the gap has no keyframe at its time and must not be tied to the restart keyframe (its
    # pose would constrain the state speed x offset away from where it was taken).
    builder, guess, prior = _restarted_builder(go1_robot)
    builder.on_scan(1.2)  # announced, then the IMU stalls until 1.5 s
    builder.on_scan(1.5)  # at the IMU's return: the restart keyframe is at its time
    builder.restart(1.5, guess, prior, np.zeros(3))
    assert builder.keyframe_index_of(1.2) is None
    assert builder.counters["keyframe_requests_dropped"] == 1
    assert builder.keyframe_index_of(1.5) == builder.next_index - 1


def _factors(keyframe) -> list:
    graph = keyframe.factors
    return [graph.at(i) for i in range(graph.size()) if graph.exists(i)]


def test_the_standstill_samples_of_a_partly_still_interval_give_a_zero_rate_factor(go1_robot):
    """An interval that misses the whole-interval standstill test still gives the gyro bias what its
    standstill joint samples saw: the mean gyro over just those samples (not over the moving ones), on
    B(k-1), with variance sigma_g^2 / T; an interval still throughout gets the zero-motion factor instead."""
    from gtsam.symbol_shorthand import B

    from fgquad.frontend.samples import LegSample

    builder, guess, _ = _restarted_builder(go1_robot)
    still_rate, moving_rate = np.array([1e-3, -2e-3, 3e-3]), np.array([0.0, 0.0, 0.5])
    feet = np.zeros((len(go1_robot.foot_names), 3))

    def run(t0: float, still_from: float) -> None:
        for i in range(1, 41):  # 400 Hz IMU, a joint sample every fourth (100 Hz)
            t = t0 + i * 0.0025
            omega = still_rate if t > still_from + 1e-9 else moving_rate
            builder.integrate(t, omega, np.array([0.0, 0.0, 9.81]), 0.0025, omega)
            if i % 4 == 0:
                builder.on_leg(LegSample(t, {}, None, None, feet, np.zeros(3), standstill=t > still_from + 1e-9), frozenset())
        builder.close_keyframe(t0 + 0.1, guess, np.zeros(3))

    run(1.0, still_from=1.05)  # moving, then still for the second half
    run(1.1, still_from=0.0)  # still throughout
    built = builder.ready(10.0)
    assert [kf.index for kf in built] == [0, 1, 2]
    zero_rate = [f for f in _factors(built[1]) if list(f.keys()) == [B(0)] and f.dim() == 3]
    assert len(zero_rate) == 1 and builder.counters["zero_rate_factors"] == 1
    values = gtsam.Values()
    values.insert(B(0), gtsam.imuBias.ConstantBias())
    np.testing.assert_allclose(-zero_rate[0].unwhitenedError(values), still_rate, atol=1e-12)  # the still half only
    sigma_g = builder.gyro_noise
    expected_sigma = np.sqrt(sigma_g**2 / 0.05 + 1e-4**2)
    np.testing.assert_allclose(zero_rate[0].unwhitenedError(values) / zero_rate[0].whitenedError(values), expected_sigma, rtol=1e-9)
    assert builder.counters["standstill_factors"] == 1  # the second interval
    assert not [f for f in _factors(built[2]) if list(f.keys()) == [B(1)] and f.dim() == 3]


def _walk_builder(robot, substeps: int):
    """A builder fed 0.3 s of a base walking forward at a constant 0.4 m/s (400 Hz IMU, a leg velocity
    with every second IMU sample, no kinematics), keyframes closed when due; its keyframes, built."""
    from fgquad.frontend.leg_velocity import LegVelocity
    from fgquad.frontend.samples import LegSample

    config = load_config(overrides={"estimators": {"graph": {"leg_odometry_substeps": substeps}}})
    builder, guess, _ = _restarted_builder(robot, config, t0=0.0)
    v, cov = np.array([0.4, 0.0, 0.0]), 1e-4 * np.eye(3)
    feet = np.zeros((len(robot.foot_names), 3))
    for i in range(1, 121):
        t = i * 0.0025
        builder.integrate(t, np.zeros(3), np.array([0.0, 0.0, 9.81]), 0.0025, np.zeros(3))
        if builder.keyframe_due(t):
            builder.close_keyframe(t, guess, np.zeros(3))
        if i % 2 == 0:
            leg = LegVelocity(t, v, cov, ("FL",), v[None], cov[None], "jacobian")
            builder.on_leg(LegSample(t, {}, leg, None, feet, np.zeros(3), standstill=False), frozenset())
    return builder, builder.ready(10.0)


def test_light_keyframes_carry_only_the_imu_and_the_leg_odometry_between_keyframes(go1_robot):
    """With ``leg_odometry_substeps`` 2 a light keyframe sits halfway between two keyframes: its interval
    has the IMU and the leg-odometry factors, no leg velocity (nor contacts); the keyframes keep theirs at
    the keyframe rate, and the two light intervals' leg odometry adds up to the full interval's."""
    full_builder, full = _walk_builder(go1_robot, 1)
    builder, built = _walk_builder(go1_robot, 2)
    assert [kf.light for kf in full] == [False] * 4
    assert [kf.light for kf in built] == [False, True, False, True, False, True, False]
    np.testing.assert_allclose([kf.stamp_s for kf in built], np.arange(7) * 0.05, atol=1e-9)
    assert builder.counters["light_keyframes"] == 3

    def kinds(kf) -> list[str]:
        return sorted(type(f).__name__ for f in _factors(kf))

    for kf in built[2:]:  # (the first interval's leg velocities start too late to cover it: no leg odometry)
        if kf.light:
            assert kinds(kf) == ["BetweenFactorPose3", "CombinedImuFactor"], kinds(kf)
        else:
            assert len(kinds(kf)) == 3 and kf.leg is not None, kinds(kf)  # and the leg velocity's
    assert builder.counters["leg_velocity_factors"] == full_builder.counters["leg_velocity_factors"] == 4  # 0, 0.1, 0.2, 0.3 s
    for k in (2, 3):  # each full interval's leg odometry: its two halves' sum
        halves = built[2 * k - 1].displacement.delta_p + built[2 * k].displacement.delta_p
        np.testing.assert_allclose(halves, full[k].displacement.delta_p, atol=1e-12)
    np.testing.assert_allclose(full[2].displacement.delta_p, full_builder.imu_R_base @ (0.1 * np.array([0.4, 0, 0])), atol=1e-9)


def test_the_leg_track_takes_each_late_leg_velocity_into_the_interval_of_its_own_time(go1_robot):
    """``leg_factor: track``: a leg velocity that comes ``delay_s`` late, after the keyframe at its time
    closed, joins the interval its own time falls in, and the interval's factor on the state at its start
    is zero at the true state. The base accelerates at 2 m/s² (the IMU reads it), so a velocity in the
    wrong interval or at the wrong time would be off by up to 5 cm/s."""
    from fgquad.frontend.leg_velocity import LegVelocity
    from fgquad.frontend.samples import LegSample

    config = load_config(overrides={"estimators": {"graph": {"leg_factor": "track"}}})
    builder, guess, _ = _restarted_builder(go1_robot, config, t0=0.0)
    a, delay, cov = 2.0, 0.03, 1e-4 * np.eye(3)

    def v(t: float) -> np.ndarray:
        return np.array([0.3 + a * t, 0.0, 0.0])

    feet = np.zeros((len(go1_robot.foot_names), 3))
    for i in range(1, 161):
        t = i * 0.0025
        builder.integrate(t, np.zeros(3), np.array([a, 0.0, 9.81]), 0.0025, np.zeros(3))
        if builder.keyframe_due(t):
            builder.close_keyframe(t, guess, np.zeros(3))
        if i % 3 == 0 and t > delay:  # 133 Hz, off the IMU's stamps after the delay
            leg = LegVelocity(t, v(t - delay), cov, ("FL",), v(t - delay)[None], cov[None], "jacobian", delay_s=delay)
            builder.on_leg(LegSample(t, {}, leg, None, feet, np.zeros(3), standstill=False), frozenset())
    built = builder.ready(10.0)
    assert builder.counters["leg_velocity_factors"] == 0  # the keyframe's own sample is one of the track's
    checked = 0
    for kf in built[1:]:
        tr = kf.track
        times = [t for t, _, _ in tr.legs]
        assert all(kf.prev_stamp_s < t <= kf.stamp_s + 1e-12 for t in times), (kf.prev_stamp_s, kf.stamp_s, times)
        if not times:
            continue
        (track,) = [f for f in _factors(kf) if isinstance(f, gtsam.CustomFactor) and len(f.keys()) == 3]
        values = gtsam.Values()
        t0 = kf.prev_stamp_s
        values.insert(gtsam.symbol("x", kf.index - 1), gtsam.Pose3(gtsam.Rot3(), np.array([0.3 * t0 + a * t0**2 / 2, 0.0, 0.0])))
        values.insert(gtsam.symbol("v", kf.index - 1), v(t0))
        values.insert(gtsam.symbol("b", kf.index - 1), gtsam.imuBias.ConstantBias())
        np.testing.assert_allclose(track.unwhitenedError(values), 0.0, atol=1e-9)
        checked += 1
    assert checked >= 10
    assert builder.counters["leg_track_samples"] == sum(len(kf.track.legs) for kf in built[1:])


@pytest.mark.parametrize("jitter", [0.0, 0.2])
def test_keyframe_intervals_are_the_period_with_a_jitter_that_never_repeats(go1_robot, jitter):
    """With ``keyframe_jitter`` j each interval is the period times 1 + j u, u spread evenly over [-1, 1)
    (never periodic, so the keyframes cannot lock onto a periodic gait); j = 0 is the fixed period."""
    config = load_config(overrides={"estimators": {"graph": {"keyframe_jitter": jitter, "leg_odometry_substeps": 1}}})
    builder, guess, _ = _restarted_builder(go1_robot, config, t0=0.0)
    stamps = [0.0]
    for i in range(1, 40001):  # 100 s at 400 Hz
        t = i * 0.0025
        if builder.keyframe_due(t):
            builder.close_keyframe(t, guess, np.zeros(3))
            stamps.append(t)
    intervals = np.diff(stamps)
    period = 1.0 / config.estimators.graph.keyframe_rate_hz
    assert intervals.min() >= (1.0 - jitter) * period - 1e-9
    assert intervals.max() <= (1.0 + jitter) * period + 0.0025 + 1e-9  # due at the first IMU sample after it
    assert np.mean(intervals) == pytest.approx(period, rel=0.02)
    if jitter == 0.0:
        np.testing.assert_allclose(intervals, period, atol=1e-9)
    else:  # the intervals' phase against a 0.3 s gait cycle covers the cycle, it does not come back to a few values
        phases = np.mod(np.array(stamps), 0.3) / 0.3
        assert np.histogram(phases, bins=12, range=(0.0, 1.0))[0].min() > 0.5 * len(phases) / 12


# ----------------------------------------------------------------------------- with a good gyro


@pytest.fixture(scope="module")
def good_gyro_laps(tmp_path_factory) -> dict[float, dict]:
    """The standard sweep's Go1 trot at 0.6 m/s (one lap of the 2 m square, seed 0) with a 10x better gyro
    (1e-4 rad/s/sqrt(Hz), the estimators told so), the walk started 0, 25, 50 and 75 ms later: the
    touchdowns then meet the 10 Hz keyframes at four phases. With the standard gyro the heading drift
    from the standing start's gyro-bias estimate (~0.8 mrad/s RMS over the sweep) dominates every
    estimator's error and hides the rest (docs/sweep.md)."""
    import dataclasses

    from conftest import simulate_and_score

    from fgquad.config import deep_merge
    from fgquad.sweep import load_grid
    from fgquad.sweep.cell import cell_config

    spec = {s.name: s for s in load_grid(CONFIGS / "sweeps" / "standard.yaml").cells}["go1-trot-fast-seed0"]
    out = {}
    for standing_s in (2.0, 2.025, 2.05, 2.075):
        extra = {"sim": {"imu": {"gyro_noise": 1.0e-4}, "standing_s": standing_s}, "imu_noise": {"gyro_noise": 1.0e-4}}
        config = cell_config(dataclasses.replace(spec, overrides=deep_merge(spec.overrides, extra)))
        out[standing_s] = simulate_and_score(config, tmp_path_factory.mktemp("gyro") / "lap.mcap", ("ekf", "graph"),
                                             label=f"standing {standing_s} s")["estimators"]
    return out


@pytest.mark.slow
def test_with_a_good_gyro_the_graph_keeps_the_ekfs_heading(good_gyro_laps):
    """The standstill factor's rotation sigma was 1e-4 rad per interval, ten times the ekf's zero-rate floor,
    so the standing intervals hardly corrected the gyro bias: the graph ended 0.10-0.15 deg off where the
    ekf ended 0.01-0.05 deg (measured: graph 0.103 / 0.132 / 0.151 / 0.122, ekf 0.008 / 0.017 / 0.045 / 0.041).
    Now 0.007 / 0.012 / 0.038 / 0.041."""
    for standing_s, m in good_gyro_laps.items():
        assert m["graph"]["end_yaw_deg"] <= m["ekf"]["end_yaw_deg"] + 0.01, (standing_s, m["graph"]["end_yaw_deg"], m["ekf"]["end_yaw_deg"])


@pytest.mark.slow
def test_with_a_good_gyro_the_graphs_leg_odometry_holds_at_every_gait_phase(good_gyro_laps):
    """A gap in the leg velocities longer than ``MAX_GAP_S`` (no foot qualified around a touchdown) that
    took 15 % of a keyframe interval left the interval's leg-odometry factor 9 mm short at 20 sigma, as long
    as 80 % was covered; and a keyframe inside such a gap got a leg velocity interpolated straight across
    it. Which intervals meet the gaps depends on the gait's phase against the keyframes. Graph ATE [cm]
    at the four phases, ekf 0.11 / 0.13 / 0.17 / 0.19: before 0.35 / 0.84 / 0.49 / 0.39, now 0.30 /
    0.28 / 0.19 / 0.36. The graph is still behind the ekf here (docs/sweep.md)."""
    ate = {s: m["graph"]["ate_rmse_m"] for s, m in good_gyro_laps.items()}
    assert max(ate.values()) < 0.0045, ate
    assert sum(ate.values()) / len(ate) < 0.0035, ate
