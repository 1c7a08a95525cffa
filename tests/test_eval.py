"""fgquad.eval: association and ATE/RPE against evo, the paper's metrics, evaluate(), plots, report."""

from __future__ import annotations

import copy
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fgquad.config import EvalConfig, load_config
from fgquad.errors import EvalError
from fgquad.eval import metrics
from fgquad.eval.association import matching_time_indices, subset
from fgquad.eval.error_series import pose_errors
from fgquad.eval.plots import error_axis_limit, plot_all
from fgquad.eval.report import format_table, metrics_table, write_report
from fgquad.io.tum import read_tum, write_tum
from fgquad.trajectory import Trajectory

from conftest import DATA  # noqa: E402


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(7)


# ----------------------------------------------------------------------------- fabricators


def lissajous(t: np.ndarray, with_velocity: bool = True) -> Trajectory:
    """A smooth 3-D path with turning yaw and small roll/pitch, and its exact world velocity."""
    p = np.column_stack([2.0 * np.sin(0.3 * t), 1.5 * np.sin(0.6 * t), 0.3 + 0.05 * np.sin(3.0 * t)])
    v = np.column_stack([0.6 * np.cos(0.3 * t), 0.9 * np.cos(0.6 * t), 0.15 * np.cos(3.0 * t)])
    rpy = np.column_stack([0.05 * np.sin(2.0 * t), 0.03 * np.cos(1.3 * t), 0.3 * t])
    q = Rotation.from_euler("xyz", rpy).as_quat()
    return Trajectory(t, p, q, v if with_velocity else None)


def rot_z(yaw_rad: np.ndarray) -> Rotation:
    """One rotation about z per angle [rad]."""
    return Rotation.from_rotvec(np.outer(yaw_rad, [0.0, 0.0, 1.0]))


def rigidly_moved(traj: Trajectory, rot: Rotation, trans: np.ndarray) -> Trajectory:
    """world'_T_base = T world_T_base for every pose (velocities rotated too)."""
    vel = None if traj.velocities_xyz is None else rot.apply(traj.velocities_xyz)
    return Trajectory(
        traj.timestamps_s.copy(),
        rot.apply(traj.positions_xyz) + trans,
        (rot * Rotation.from_quat(traj.orientations_quat_xyzw)).as_quat(),
        vel,
    )


def jittered_stamps(rng: np.random.Generator, t0: float, t1: float, mean_dt: float) -> np.ndarray:
    t = t0 + np.cumsum(rng.uniform(0.5 * mean_dt, 1.5 * mean_dt, int((t1 - t0) / mean_dt * 1.2)))
    return t[t < t1]


def noisy_estimate(rng: np.random.Generator, stamps: np.ndarray) -> Trajectory:
    """The Lissajous path in another frame, with noise and a slow drift."""
    truth = lissajous(stamps)
    p = truth.positions_xyz + rng.normal(0.0, 0.02, truth.positions_xyz.shape) + np.outer(stamps - stamps[0], [0.004, -0.002, 0.001])
    q = (Rotation.from_quat(truth.orientations_quat_xyzw) * Rotation.from_rotvec(rng.normal(0.0, 0.01, (len(stamps), 3)))).as_quat()
    return rigidly_moved(Trajectory(stamps, p, q), Rotation.from_euler("xyz", [0.1, -0.05, 1.0]), np.array([1.0, 2.0, 3.0]))


# ----------------------------------------------------------------------------- association


@pytest.mark.parametrize("offset", [0.0, 0.3])
def test_matching_indices_equal_evo_including_ties(rng, offset):
    from evo.core.sync import matching_time_indices as evo_matching

    # Quarter-unit grids make exact ties; max_diff = 0.5 admits them.
    s1 = np.sort(rng.integers(0, 400, 150)) * 0.25
    s2 = np.unique(rng.integers(20, 380, 120)) * 0.25
    ours = matching_time_indices(s1, s2, 0.5, offset)
    theirs = evo_matching(s1, s2, 0.5, offset)
    np.testing.assert_array_equal(ours[0], theirs[0])
    np.testing.assert_array_equal(ours[1], theirs[1])


def test_no_overlap_and_too_few_pairs_are_eval_errors():
    ref = lissajous(np.arange(0.0, 10.0, 0.01))
    with pytest.raises(EvalError, match="no pose within"):
        metrics.ate(ref, lissajous(np.arange(20.0, 30.0, 0.01)), name="late")
    with pytest.raises(EvalError, match="only 5 poses"):
        metrics.ate(ref, lissajous(np.arange(9.955, 10.2, 0.01)))


def test_nan_poses_are_dropped_and_counted_until_the_estimate_diverged(rng):
    ref = lissajous(np.arange(0.0, 30.0, 0.01))
    est = noisy_estimate(rng, np.arange(0.0, 30.0, 0.005))
    bad = est.positions_xyz.copy()
    bad[[10, 500, 4000]] = np.nan
    with_nan = Trajectory(est.timestamps_s, bad, est.orientations_quat_xyzw)
    keep = np.setdiff1d(np.arange(len(est)), [10, 500, 4000])
    clean = Trajectory(est.timestamps_s[keep], est.positions_xyz[keep], est.orientations_quat_xyzw[keep])
    res = metrics.ate(ref, with_nan)
    assert res.n_dropped_nonfinite == 3
    assert res.rmse == pytest.approx(metrics.ate(ref, clean).rmse, rel=1e-12)
    bad[len(bad) // 2 :] = np.nan
    with pytest.raises(EvalError, match="diverged"):
        metrics.ate(ref, Trajectory(est.timestamps_s, bad, est.orientations_quat_xyzw))


# ----------------------------------------------------------------------------- ATE


def test_ate_of_identical_trajectories_is_zero():
    ref = lissajous(np.arange(0.0, 20.0, 0.01))
    res = metrics.ate(ref, ref)
    assert res.rmse < 1e-12 and res.max < 1e-12
    assert res.n_pairs == len(ref)


def test_ate_of_a_rigidly_moved_copy_is_zero_and_the_alignment_is_recovered():
    ref = lissajous(np.arange(0.0, 20.0, 0.01))
    rot = Rotation.from_euler("xyz", [0.3, -0.2, 2.5])
    est = rigidly_moved(ref, rot, np.array([10.0, -4.0, 2.0]))
    res = metrics.ate(ref, est)
    assert res.rmse < 1e-9 and res.max < 1e-9
    np.testing.assert_allclose(res.alignment.rotation, rot.inv().as_matrix(), atol=1e-9)


def test_ate_of_a_wider_circle_is_the_radius_difference():
    # Concentric circles are optimally aligned by the identity (symmetry), so every
    # error is the radius difference, also after moving the estimate rigidly.
    t = np.linspace(0.0, 2 * np.pi, 2000, endpoint=False)
    q = rot_z(t).as_quat()
    ref = Trajectory(t, np.column_stack([2.0 * np.cos(t), 2.0 * np.sin(t), np.zeros_like(t)]), q)
    wider = Trajectory(t, np.column_stack([2.3 * np.cos(t), 2.3 * np.sin(t), np.zeros_like(t)]), q)
    est = rigidly_moved(wider, Rotation.from_euler("xyz", [0.4, 0.1, -1.0]), np.array([3.0, 1.0, -2.0]))
    res = metrics.ate(ref, est)
    assert res.rmse == pytest.approx(0.3, abs=1e-9)
    assert res.max == pytest.approx(0.3, abs=1e-9)


# ----------------------------------------------------------------------------- agreement with evo


def _evo_ape_rpe(ref_file: Path, est_file: Path, max_diff: float) -> tuple[dict, dict, int]:
    """evo's Python API, step for step what evo_ape -a / evo_rpe --delta 1 --delta_unit m do."""
    from evo.core import metrics as evo_metrics
    from evo.core import sync
    from evo.main_ape import ape
    from evo.main_rpe import rpe
    from evo.tools import file_interface

    ref = file_interface.read_tum_trajectory_file(str(ref_file))
    est = file_interface.read_tum_trajectory_file(str(est_file))
    ref, est = sync.associate_trajectories(ref, est, max_diff=max_diff)
    rel = evo_metrics.PoseRelation.translation_part
    ape_res = ape(copy.deepcopy(ref), copy.deepcopy(est), rel, align=True)
    rpe_res = rpe(copy.deepcopy(ref), copy.deepcopy(est), rel, delta=1.0, delta_unit=evo_metrics.Unit.meters)
    return ape_res.stats, rpe_res.stats, len(rpe_res.np_arrays["error_array"])


@pytest.mark.parametrize(
    ("ref_dt", "est_stamps", "max_diff"),
    [
        (0.016, lambda: np.arange(1.0, 38.0, 1 / 400) + 0.0033, 0.01),  # denser estimate, offset clock, shorter span
        (0.01, lambda: np.arange(-2.0, 45.0, 1 / 30) + 0.004, 0.01),  # sparser estimate, longer span than the reference
        (0.01, lambda: np.arange(0.0, 40.0, 0.01) + 0.006, 0.005),  # equal rates; half the stamps miss a tight tolerance
    ],
)
def test_ate_and_rpe_agree_with_evo(tmp_path, rng, ref_dt, est_stamps, max_diff):
    ref_t = jittered_stamps(rng, 0.0, 40.0, ref_dt)
    truth = lissajous(ref_t)
    mocap_noise = rng.normal(0, 0.002, truth.positions_xyz.shape)
    ref_traj = Trajectory(ref_t, truth.positions_xyz + mocap_noise, truth.orientations_quat_xyzw)
    ref_file = write_tum(tmp_path / "ref.tum", ref_traj)
    est_file = write_tum(tmp_path / "est.tum", noisy_estimate(rng, est_stamps()))
    ref, est = read_tum(ref_file), read_tum(est_file)

    ours_ate = metrics.ate(ref, est, max_diff_s=max_diff)
    ours_rpe = metrics.rpe(ref, est, delta_m=1.0, max_diff_s=max_diff)
    evo_ape_stats, evo_rpe_stats, evo_rpe_n = _evo_ape_rpe(ref_file, est_file, max_diff)

    assert ours_ate.rmse == pytest.approx(evo_ape_stats["rmse"], rel=1e-6)
    assert ours_ate.max == pytest.approx(evo_ape_stats["max"], rel=1e-6)
    assert ours_ate.mean == pytest.approx(evo_ape_stats["mean"], rel=1e-6)
    assert len(ours_rpe.errors) == evo_rpe_n
    assert ours_rpe.rmse == pytest.approx(evo_rpe_stats["rmse"], rel=1e-6)
    assert ours_rpe.max == pytest.approx(evo_rpe_stats["max"], rel=1e-6)


def test_ate_and_rpe_agree_with_the_evo_command_line(tmp_path, rng):
    from evo.tools import file_interface

    ref_file = write_tum(tmp_path / "ref.tum", lissajous(jittered_stamps(rng, 0.0, 30.0, 0.016)))
    est_file = write_tum(tmp_path / "est.tum", noisy_estimate(rng, np.arange(0.5, 29.0, 1 / 200) + 0.002))
    bin_dir = Path(sys.executable).parent
    env = {**os.environ, "HOME": str(tmp_path), "MPLBACKEND": "Agg"}  # evo writes ~/.evo on first use
    runs = {
        "ape": [str(bin_dir / "evo_ape"), "tum", str(ref_file), str(est_file), "-a"],
        "rpe": [str(bin_dir / "evo_rpe"), "tum", str(ref_file), str(est_file), "--delta", "1", "--delta_unit", "m"],
    }
    stats = {}
    for name, cmd in runs.items():
        zip_path = tmp_path / f"{name}.zip"
        subprocess.run([*cmd, "--save_results", str(zip_path), "--no_warnings"], check=True, env=env, capture_output=True, timeout=120)
        stats[name] = file_interface.load_res_file(str(zip_path)).stats

    ref, est = read_tum(ref_file), read_tum(est_file)
    ours_ate, ours_rpe = metrics.ate(ref, est), metrics.rpe(ref, est)
    assert ours_ate.rmse == pytest.approx(stats["ape"]["rmse"], rel=1e-6)
    assert ours_ate.max == pytest.approx(stats["ape"]["max"], rel=1e-6)
    assert ours_rpe.rmse == pytest.approx(stats["rpe"]["rmse"], rel=1e-6)
    assert ours_rpe.max == pytest.approx(stats["rpe"]["max"], rel=1e-6)


# ----------------------------------------------------------------------------- paper metrics and drift


def _straight_run() -> Trajectory:
    """Stand 2 s, walk 10 m along (0.6, 0.8) with a smooth speed profile, stand 2 s; yaw wobbles."""
    t = np.arange(0.0, 14.0, 0.01)
    u = np.clip((t - 2.0) / 10.0, 0.0, 1.0)
    s = 10.0 * (3 * u**2 - 2 * u**3)  # monotone 0 -> 10 m
    p = np.column_stack([0.6 * s, 0.8 * s, np.full_like(t, 0.3)])
    q = rot_z(0.93 + 0.4 * np.sin(t)).as_quat()
    return Trajectory(t, p, q)


def test_ddt_and_end_drift_of_a_known_drift():
    ref = _straight_run()
    ramp = ref.positions_xyz[:, 0] / ref.positions_xyz[-1, 0]  # 0 at the start, 1 at the end
    drift = np.outer(ramp, [0.3, -0.4, 0.1])
    yaw_drift = np.deg2rad(5.0) * ramp
    frame = Rotation.from_euler("z", 1.2)
    est = Trajectory(
        ref.timestamps_s,
        frame.apply(ref.positions_xyz + drift) + [5.0, -3.0, 0.5],
        (rot_z(1.2 + yaw_drift) * Rotation.from_quat(ref.orientations_quat_xyzw)).as_quat(),
    )
    res = metrics.end_drift(ref, est)
    assert res.distance_m == pytest.approx(10.0, abs=1e-9)
    np.testing.assert_allclose(res.error_xyz_m, [0.3, -0.4, 0.1], atol=1e-9)
    assert res.xy_m == pytest.approx(0.5, abs=1e-9)
    assert res.xy_pct == pytest.approx(5.0, abs=1e-8)
    assert res.yaw_error_deg == pytest.approx(5.0, abs=1e-8)
    ddt = metrics.ddt(ref, est)
    assert ddt == pytest.approx({"x": 3.0, "y": 4.0, "z": 1.0}, abs=1e-8)

    # A constant marker-to-base yaw offset on the estimate does not change the yaw drift.
    marker_q = (Rotation.from_quat(est.orientations_quat_xyzw) * Rotation.from_euler("z", 0.35)).as_quat()
    offset = Trajectory(est.timestamps_s, est.positions_xyz, marker_q)
    assert metrics.end_drift(ref, offset).yaw_error_deg == pytest.approx(5.0, abs=1e-8)


def _dead_reckoned(ref: Trajectory, yaw_error_rad: np.ndarray, speed_scale: float) -> Trajectory:
    """The reference's path walked step by step with a heading off by ``yaw_error_rad`` and a speed scale."""
    step = np.diff(ref.positions_xyz, axis=0) * speed_scale
    mid = 0.5 * (yaw_error_rad[1:] + yaw_error_rad[:-1])
    p = ref.positions_xyz[0] + np.vstack([np.zeros(3), np.cumsum(rot_z(mid).apply(step), axis=0)])
    q = (rot_z(yaw_error_rad) * Rotation.from_quat(ref.orientations_quat_xyzw)).as_quat()
    return Trajectory(ref.timestamps_s, p, q)


def test_heading_corrected_end_error_separates_heading_from_translation():
    ref = lissajous(np.arange(0.0, 30.0, 0.01))  # ~22 m of turning path
    frame, shift = Rotation.from_euler("z", -0.7), np.array([2.0, 1.0, 0.0])
    gyro_drift = np.deg2rad(6.0) * ref.timestamps_s / 30.0

    heading_only = metrics.end_drift(ref, rigidly_moved(_dead_reckoned(ref, gyro_drift, 1.0), frame, shift))
    assert heading_only.xy_m > 0.1 and heading_only.yaw_error_deg == pytest.approx(6.0, abs=0.01)
    assert heading_only.xy_heading_corrected_m < 1e-6

    legs_only = metrics.end_drift(ref, rigidly_moved(_dead_reckoned(ref, 0.0 * gyro_drift, 1.02), frame, shift))
    assert legs_only.xy_m > 0.01
    np.testing.assert_allclose(legs_only.heading_corrected_error_xy_m, legs_only.error_xyz_m[:2], atol=1e-9)

    both = metrics.end_drift(ref, rigidly_moved(_dead_reckoned(ref, gyro_drift, 1.02), frame, shift))
    np.testing.assert_allclose(both.heading_corrected_error_xy_m, legs_only.error_xyz_m[:2], atol=1e-9)
    assert both.xy_m != pytest.approx(legs_only.xy_m, abs=0.01)


def test_path_length_ignores_smoothing_on_a_straight_run_and_is_horizontal():
    ref = _straight_run()
    bob = np.outer(np.sin(20 * ref.timestamps_s), [0, 0, 0.05])
    bumpy = Trajectory(ref.timestamps_s, ref.positions_xyz + bob, ref.orientations_quat_xyzw)
    assert metrics.path_length(ref) == pytest.approx(10.0, abs=1e-9)
    assert metrics.path_length(bumpy) == pytest.approx(10.0, abs=1e-9)
    assert metrics.path_length(bumpy, planar=False) > 10.5


def test_velocity_rmse_of_a_known_offset_and_of_a_differentiated_reference():
    t = np.arange(0.0, 30.0, 0.01)
    ref = lissajous(t)
    # estimator world frames differ from the reference's by yaw only (gravity fixes roll/pitch)
    rot, offset = Rotation.from_euler("z", -0.7), np.array([0.03, -0.04, 0.0])
    moved = rigidly_moved(ref, rot, np.array([1.0, 2.0, 0.0]))
    est = Trajectory(t, moved.positions_xyz, moved.orientations_quat_xyzw, rot.apply(ref.velocities_xyz + offset))
    assert metrics.velocity_errors(ref, est).rmse == pytest.approx(0.05, abs=1e-9)
    exact = Trajectory(t, moved.positions_xyz, moved.orientations_quat_xyzw, moved.velocities_xyz)
    no_vel_ref = lissajous(t, with_velocity=False)
    assert metrics.velocity_errors(no_vel_ref, exact).rmse < 2e-3  # differentiated + smoothed reference
    assert metrics.velocity_errors(no_vel_ref, exact).rmse > 1e-9  # ... and it was differentiated


def test_rpy_rmse_of_a_known_roll_offset_and_yaw_wrapping():
    t = np.arange(0.0, 20.0, 0.01)
    ref = lissajous(t)
    yaw = np.pi - 0.2 + 0.4 * t / t[-1]  # crosses +-180 deg
    planar = Trajectory(t, ref.positions_xyz, rot_z(yaw).as_quat())
    ramp = t / t[-1]
    est_q = rot_z(yaw + np.deg2rad(1.0) * ramp) * Rotation.from_euler("x", np.deg2rad(2.0))  # yaw drifts 0 -> 1 deg
    est = rigidly_moved(Trajectory(t, ref.positions_xyz, est_q.as_quat()), Rotation.from_euler("z", 2.0), np.array([1.0, 0.0, 0.0]))
    rpy = metrics.rpy_errors(planar, est)
    assert rpy["roll"].rmse == pytest.approx(2.0, abs=1e-6)
    assert rpy["pitch"].rmse == pytest.approx(0.0, abs=1e-6)
    assert rpy["yaw"].rmse == pytest.approx(np.sqrt(np.mean(ramp**2)), abs=1e-6)  # the constant 2 rad offset is aligned away


def test_rpy_rmse_is_not_tilted_by_a_drifting_position_track():
    """Exact orientation with a badly drifting position: roll/pitch errors stay zero."""
    t = np.arange(0.0, 20.0, 0.01)
    ref = lissajous(t)
    drift = np.c_[0.5 * t**2, 0.02 * t**3, 0.3 * t**2]
    est = Trajectory(t, ref.positions_xyz + drift, ref.orientations_quat_xyzw)
    rpy = metrics.rpy_errors(ref, est)
    assert max(r.rmse for r in rpy.values()) < 1e-9
    assert metrics.ate(ref, est).rmse > 1.0


@pytest.mark.skipif(not (DATA / "go1_square" / "go1_square.mcap").exists(), reason="../shared/data not available")
def test_go1_ground_truth_path_length_is_the_documented_lap():
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    rows = []
    with open(DATA / "go1_square" / "go1_square.mcap", "rb") as f:
        messages = list(make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(topics=["/ground_truth/pose"]))
    for _, _, _, msg in messages:
        s, pose = msg.header.stamp, msg.pose
        p, q = pose.position, pose.orientation
        rows.append([s.sec + 1e-9 * s.nanosec, p.x, p.y, p.z, q.x, q.y, q.z, q.w])
    mat = np.array(rows)
    gt = Trajectory(mat[:, 0], mat[:, 1:4], mat[:, 4:8])
    documented = json.loads((DATA / "go1_square" / "alignment.json").read_text())["gt_smoothed_path_length_m"]
    assert metrics.path_length(gt) == pytest.approx(documented, abs=0.02)


# ----------------------------------------------------------------------------- evaluate, plots, report

ESTIMATOR_KEYS = {
    "ate_rmse_m", "ate_max_m", "rpe_trans_pct", "ddt_pct", "rmse_rpy_deg", "rmse_velocity_mps",
    "end_xy_m", "end_yaw_deg", "end_xy_pct", "end_xy_heading_corrected_m", "nees", "output_rate_hz", "update_ms_p50", "update_ms_p99",
    "realtime_factor",
}  # fmt: skip


@pytest.fixture
def scored(rng) -> tuple[Trajectory, dict[str, Trajectory], dict]:
    ref = lissajous(jittered_stamps(rng, 0.0, 30.0, 0.01), with_velocity=False)
    moved = rigidly_moved(lissajous(ref.timestamps_s), Rotation.from_euler("z", 0.5), np.array([1.0, 0.0, 0.0]))
    estimates = {"ekf": noisy_estimate(rng, np.arange(0.0, 30.0, 1 / 400)), "exact": moved}
    timings = {"ekf": {"output_rate_hz": 400.0, "update_ms_p50": 0.05, "update_ms_p99": 0.2, "realtime_factor": 80.0}}
    return ref, estimates, metrics.evaluate(ref, estimates, timings, EvalConfig(), "synthetic.mcap")


def test_evaluate_returns_exactly_the_metrics_schema(scored):
    ref, estimates, out = scored
    assert set(out) == {"log", "duration_s", "path_length_m", "estimators", "failed"}
    assert out["log"] == "synthetic.mcap" and out["failed"] == {}
    assert out["path_length_m"] == pytest.approx(metrics.path_length(ref))
    assert set(out["estimators"]) == {"ekf", "exact"}
    for entry in out["estimators"].values():
        assert set(entry) == ESTIMATOR_KEYS
        assert set(entry["ddt_pct"]) == {"x", "y", "z"}
        assert set(entry["rmse_rpy_deg"]) == {"roll", "pitch", "yaw"}
    json.dumps(out, allow_nan=False)  # plain JSON: no numpy types, no NaN
    ekf, exact = out["estimators"]["ekf"], out["estimators"]["exact"]
    assert ekf["output_rate_hz"] == 400.0 and exact["output_rate_hz"] is None
    assert ekf["ate_rmse_m"] == pytest.approx(metrics.ate(ref, estimates["ekf"]).rmse)
    assert ekf["rpe_trans_pct"] == pytest.approx(metrics.rpe(ref, estimates["ekf"]).rmse * 100.0)
    assert ekf["rmse_velocity_mps"] is None  # the noisy estimate has no velocity output
    assert exact["ate_rmse_m"] < 1e-9 and exact["end_xy_m"] < 1e-9 and exact["rmse_velocity_mps"] < 0.01
    assert ekf["end_xy_pct"] == pytest.approx(100.0 * ekf["end_xy_m"] / out["path_length_m"], rel=0.05)


@pytest.mark.parametrize("scale", [1.0, 4.0])
def test_nees_is_3_for_an_honest_covariance_and_shows_a_too_wide_one(rng, scale):
    """Errors drawn from a known covariance (position in the world frame, orientation in the body
    frame, R_true = R_est Exp(dθ)), the estimate in another frame (the first-pose alignment takes it
    out): NEES ~3 each; the same errors under a covariance 4x too wide: ~3/4."""
    t = np.arange(0.0, 60.0, 0.05)
    truth = lissajous(t, with_velocity=False)
    n = len(t)
    L = np.array([[0.02, 0, 0, 0, 0, 0], [0.005, 0.01, 0, 0, 0, 0], [0, 0, 0.03, 0, 0, 0],
                  [0, 0, 0, 0.004, 0, 0], [0, 0, 0, 0.001, 0.002, 0], [0, 0, 0, 0, 0, 0.006]])
    C = L @ L.T
    err = rng.normal(size=(n, 6)) @ L.T
    err[0] = 0.0  # the first pose is where the alignment is made
    p_est = truth.positions_xyz - err[:, :3]
    q_est = (Rotation.from_quat(truth.orientations_quat_xyzw) * Rotation.from_rotvec(err[:, 3:]).inv()).as_quat()
    covs = np.repeat((C * scale)[None], n, axis=0)
    covs[0] = C * scale
    est = Trajectory(t, p_est, q_est, None, covs)
    yaw = Rotation.from_euler("z", 0.7)
    moved = rigidly_moved(est, yaw, np.array([3.0, -1.0, 0.5]))
    moved = Trajectory(moved.timestamps_s, moved.positions_xyz, moved.orientations_quat_xyzw, None,
                       np.einsum("ij,njk,lk->nil", np.block([[yaw.as_matrix(), np.zeros((3, 3))], [np.zeros((3, 3)), np.eye(3)]]),
                                 covs, np.block([[yaw.as_matrix(), np.zeros((3, 3))], [np.zeros((3, 3)), np.eye(3)]])))
    out = metrics.evaluate(truth, {"est": moved}, None, EvalConfig(), "nees.mcap")["estimators"]["est"]["nees"]
    for key in ("position", "orientation"):
        assert out[key] == pytest.approx(3.0 / scale, rel=0.12), (key, out)


def test_nees_is_none_without_covariances(scored):
    assert scored[2]["estimators"]["exact"]["nees"] is None


def test_plots_and_report_are_written(tmp_path, scored):
    ref, estimates, out = scored
    pngs = plot_all(ref, estimates, out, tmp_path / "plots")
    assert [p.name for p in pngs] == ["xy_path.png", "errors.png", "metrics_bars.png"]
    for png in pngs:
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000
    report = write_report(tmp_path, out, pngs, {"Notes": "synthetic run"})
    text = report.read_text()
    assert "| ekf |" in text and "| exact |" in text and "## Notes" in text
    for png in pngs:
        link = f"(plots/{png.name})"
        assert link in text and (tmp_path / "plots" / png.name).exists()
    table = format_table(out)
    assert "ATE RMSE [m]" in table and f"{out['estimators']['ekf']['ate_rmse_m']:.3f}" in table


def test_rich_table_has_a_row_per_estimator(scored):
    from rich.console import Console

    console = Console(record=True, width=250)
    console.print(metrics_table(scored[2]))
    text = console.export_text()
    assert "ekf" in text and "exact" in text and f"{scored[2]['estimators']['ekf']['ate_rmse_m']:.3f}" in text
    assert "ATE RMSE [m]" in text and "RMSE v [m/s]" in text  # units survive rich markup


# ----------------------------------------------------------------------------- error plots


def test_pose_errors_of_a_known_drift_roll_offset_and_yaw_drift():
    t = np.arange(0.0, 30.0, 0.01)
    ref = lissajous(t)
    drift_mps = np.array([0.004, -0.002, 0.001])
    rpy_ref = metrics.euler_rpy_deg(ref.orientations_quat_xyzw)
    yaw_rate_dps = 15.0  # 450 deg over the run: the error must come out wrapped
    rpy_est = rpy_ref + np.column_stack([np.full_like(t, 1.0), np.zeros_like(t), yaw_rate_dps * t])
    est = Trajectory(t, ref.positions_xyz + np.outer(t, drift_mps), Rotation.from_euler("xyz", rpy_est, degrees=True).as_quat())
    est = rigidly_moved(est, Rotation.from_euler("z", 0.5), np.array([1.0, -2.0, 0.3]))  # undone by the first-pose alignment

    err = pose_errors(ref, est)
    np.testing.assert_allclose(err.timestamps_s, t)
    np.testing.assert_allclose(err.position_xyz_m, np.outer(t, drift_mps), atol=1e-9)
    np.testing.assert_allclose(err.rpy_deg[:, :2], np.tile([1.0, 0.0], (len(t), 1)), atol=1e-6)
    assert np.abs(metrics.wrap_deg(err.rpy_deg[:, 2] - yaw_rate_dps * t)).max() < 1e-6
    assert err.rpy_deg[:, 2].min() >= -180.0 and err.rpy_deg[:, 2].max() < 180.0
    assert err.rpy_deg[:, 2].max() > 170.0 and err.rpy_deg[-1, 2] == pytest.approx(metrics.wrap_deg(yaw_rate_dps * t[-1]), abs=1e-6)


def test_pose_errors_are_the_errors_the_metrics_score(rng):
    ref = lissajous(jittered_stamps(rng, 0.0, 30.0, 0.01))
    est = noisy_estimate(rng, np.arange(0.0, 30.0, 1 / 400))
    first = pose_errors(ref, est)
    se3 = pose_errors(ref, est, alignment="se3")
    np.testing.assert_allclose(np.linalg.norm(se3.position_xyz_m, axis=1), metrics.ate(ref, est).errors, atol=1e-12)
    for k, r in enumerate(metrics.rpy_errors(ref, est).values()):
        np.testing.assert_allclose(np.abs(first.rpy_deg[:, k]), r.errors, atol=1e-9)
    np.testing.assert_allclose(first.position_xyz_m[-1], metrics.end_drift(ref, est).error_xyz_m, atol=1e-12)
    assert np.abs(first.position_xyz_m[0]).max() < 1e-12  # the first pose is put on the truth


def test_error_axis_limit_leaves_a_diverging_estimate_off_scale():
    small, medium, diverged = np.full(100, 0.01), np.full(100, -0.05), np.linspace(0.0, 20.0, 100)
    limit, off = error_axis_limit([small, medium, diverged])
    assert limit == pytest.approx(1.2 * 0.05) and off == [2]
    assert error_axis_limit([small, medium]) == (pytest.approx(1.2 * 0.05), [])
    assert error_axis_limit([np.zeros(10)]) == (None, [])


# ----------------------------------------------------------------------------- estimators that cannot be scored


def _still(t: np.ndarray) -> Trajectory:
    """Every position the same: no SE(3) alignment is determined."""
    truth = lissajous(t)
    return Trajectory(t, np.ones_like(truth.positions_xyz), truth.orientations_quat_xyzw)


@pytest.mark.parametrize(
    ("make", "reason"),
    [
        (_still, "degenerate trajectory"),
        (lambda t: subset(lissajous(t), np.arange(2)), "only 2 poses matched"),
        (lambda t: Trajectory(t, np.full((len(t), 3), np.nan), lissajous(t).orientations_quat_xyzw), "NaN/Inf"),
        (lambda t: Trajectory(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 4))), "produced no output"),
    ],
    ids=["identical_positions", "two_poses", "all_nan", "empty"],
)
def test_an_estimate_that_cannot_be_scored_is_named_and_the_others_scored(rng, make, reason):
    t = np.arange(0.0, 30.0, 0.01)
    ref = lissajous(t)
    out = metrics.evaluate(ref, {"good": noisy_estimate(rng, t), "bad": make(t)}, None, EvalConfig(), "x.mcap")
    assert list(out["estimators"]) == ["good"] and set(out["estimators"]["good"]) == ESTIMATOR_KEYS
    assert list(out["failed"]) == ["bad"] and reason in out["failed"]["bad"]
    assert not out["failed"]["bad"].startswith("bad:")  # the name is the key, not repeated
    json.dumps(out, allow_nan=False)


def test_score_writes_every_file_with_one_estimator_failed(tmp_path, rng):
    from fgquad.pipeline import score

    t = np.arange(0.0, 30.0, 0.01)
    ref = lissajous(t, with_velocity=False)
    estimates = {"good": noisy_estimate(rng, t), "still": _still(t)}
    out = score(ref, estimates, {}, load_config(), tmp_path, "x.mcap", {"Notes": "one fails"})
    on_disk = json.loads((tmp_path / "metrics.json").read_text())
    assert on_disk == out
    assert list(on_disk["estimators"]) == ["good"] and on_disk["estimators"]["good"]["ate_rmse_m"] < 0.1
    assert on_disk["failed"] == {"still": "degenerate trajectory: the positions do not determine an SE(3) alignment"}
    for png in ("xy_path.png", "errors.png", "metrics_bars.png"):
        assert (tmp_path / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    report = (tmp_path / "report.md").read_text()
    assert "| good | " in report and "| still | failed | – |" in report
    assert "- **still** failed, not scored: degenerate trajectory" in report and "## Notes" in report
    table = format_table(out).splitlines()
    assert table[2].split() == ["metric", "good", "still"]
    assert table[4].split()[-1] == "failed"  # the ATE RMSE row
    assert table[-1].startswith("still failed, not scored: degenerate trajectory")


def test_rich_table_names_a_failed_estimator(rng):
    from rich.console import Console

    t = np.arange(0.0, 30.0, 0.01)
    out = metrics.evaluate(lissajous(t), {"good": noisy_estimate(rng, t), "still": _still(t)})
    console = Console(record=True, width=250)
    console.print(metrics_table(out))
    text = console.export_text()
    assert "still" in text and "failed" in text and "degenerate trajectory" in text


def test_no_estimate_scorable_is_an_error_naming_each(tmp_path):
    from fgquad.pipeline import score

    t = np.arange(0.0, 30.0, 0.01)
    estimates = {"still": _still(t), "empty": Trajectory(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 4)))}
    with pytest.raises(EvalError, match=r"no estimator could be scored \(still: degenerate trajectory.*; empty: produced no output\)"):
        score(lissajous(t), estimates, {}, load_config(), tmp_path, "x.mcap")
