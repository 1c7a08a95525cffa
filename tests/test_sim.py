"""Simulator tests: exact IMU, kinematic consistency, contact timing, determinism, paths, slips.

Every check reads the written log back with the LogReader, so each is also a log round trip.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fgquad.config import FgquadConfig, deep_merge, load_config
from fgquad.geometry import so3_log
from fgquad.io.reader import LogReader
from fgquad.measurements import FootForce, GaitPlan, GroundTruthContact, GroundTruthPose, GroundTruthTwist, ImuSample, JointState
from fgquad.robot import RobotModel
from fgquad.sim import SimSummary, Simulator, simulate
from fgquad.sim.sensors import GRAVITY_MPS2

SCENARIOS = Path(__file__).resolve().parents[1] / "configs" / "scenarios"

NOISE_FREE: dict[str, Any] = {
    "imu": {
        "gyro_noise": 0.0,
        "accel_noise": 0.0,
        "gyro_bias_rw": 0.0,
        "accel_bias_rw": 0.0,
        "gyro_bias0": [0.0] * 3,
        "accel_bias0": [0.0] * 3,
    },
    "encoders": {"noise_rad": 0.0, "resolution_rad": 0.0},
}


def _config(sim: dict[str, Any], noise_free: bool = True) -> FgquadConfig:
    return load_config(overrides={"sim": deep_merge(NOISE_FREE, sim) if noise_free else sim})


class Log:
    """The streams of a simulated log, as arrays."""

    def __init__(self, path: Path, config: FgquadConfig) -> None:
        feet = tuple(f.name for f in config.robot.feet)
        by_type: dict[type, list[Any]] = {}
        for m in LogReader(path, config.topics, feet):
            by_type.setdefault(type(m), []).append(m)
        self.feet = feet
        imu: list[ImuSample] = by_type[ImuSample]
        self.imu_t = np.array([m.stamp_s for m in imu])
        self.imu_omega = np.array([m.imu_omega for m in imu])
        self.imu_f = np.array([m.imu_f for m in imu])
        poses: list[GroundTruthPose] = by_type[GroundTruthPose]
        self.gt_t = np.array([m.stamp_s for m in poses])
        self.gt_p = np.array([m.world_p_body for m in poses])
        self.gt_R = Rotation.from_quat(np.array([m.world_q_body_xyzw for m in poses])).as_matrix()
        twists: list[GroundTruthTwist] = by_type[GroundTruthTwist]
        assert np.array_equal([m.stamp_s for m in twists], self.gt_t)
        assert all(m.frame_id == "world" for m in twists)
        self.gt_v = np.array([m.linear for m in twists])
        self.gt_w = np.array([m.angular for m in twists])
        contact: list[GroundTruthContact] = by_type[GroundTruthContact]
        self.contact_t = np.array([m.stamp_s for m in contact])
        self.contact = np.array([m.in_contact for m in contact])
        plans: list[GaitPlan] = by_type[GaitPlan]
        self.plan_t = np.array([m.stamp_s for m in plans])
        self.plan = np.array([m.stance for m in plans])
        self.phase = np.array([m.phase for m in plans])
        joints: list[JointState] = by_type[JointState]
        self.joint_t = np.array([m.stamp_s for m in joints])
        self.joints = joints
        forces: list[FootForce] = by_type[FootForce]
        self.force_t = np.array([m.stamp_s for m in forces if m.foot == feet[0]])
        self.force = np.stack([[m.value for m in forces if m.foot == f] for f in feet], axis=1)

    def world_p_feet(self, robot: RobotModel) -> np.ndarray:
        """Forward kinematics of the logged joints placed at the true base pose, (N, F, 3)."""
        assert np.array_equal(self.joint_t, self.gt_t)
        base_p = np.array([robot.base_p_feet(robot.q_from_named(m.names, m.positions)) for m in self.joints])
        return self.gt_p[:, None, :] + np.einsum("nij,nfj->nfi", self.gt_R, base_p)


def _simulate(tmp_path: Path, config: FgquadConfig, name: str = "sim.mcap", seed: int | None = None) -> tuple[SimSummary, Log]:
    summary = simulate(config, tmp_path / name, seed=seed)
    return summary, Log(summary.path, config)


def _episodes(flags: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) index ranges where ``flags`` is True."""
    padded = np.concatenate([[False], flags, [False]]).astype(int)
    edges = np.flatnonzero(np.diff(padded))
    return list(zip(edges[::2], edges[1::2]))


# ----------------------------------------------------------------------------- 1. IMU


def _skew(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _integrate_imu(
    t: np.ndarray, omega: np.ndarray, f: np.ndarray, R0: np.ndarray, v0: np.ndarray, p0: np.ndarray
) -> tuple[np.ndarray, ...]:
    """RK4 over pairs of IMU intervals (samples k, k+1, k+2 as start, middle, end)."""
    g = np.array([0.0, 0.0, -GRAVITY_MPS2])

    def deriv(R: np.ndarray, v: np.ndarray, w: np.ndarray, a: np.ndarray) -> tuple[np.ndarray, ...]:
        return R @ _skew(w), R @ a + g, v

    R, v, p = R0.copy(), v0.copy(), p0.copy()
    out_t, out_R, out_p = [t[0]], [R.copy()], [p.copy()]
    for k in range(0, len(t) - 2, 2):
        h = t[k + 2] - t[k]
        k1 = deriv(R, v, omega[k], f[k])
        k2 = deriv(R + 0.5 * h * k1[0], v + 0.5 * h * k1[1], omega[k + 1], f[k + 1])
        k3 = deriv(R + 0.5 * h * k2[0], v + 0.5 * h * k2[1], omega[k + 1], f[k + 1])
        k4 = deriv(R + h * k3[0], v + h * k3[1], omega[k + 2], f[k + 2])
        p = p + h / 6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
        v = v + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        R = R + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        u, _, vt = np.linalg.svd(R)
        R = u @ vt
        out_t.append(t[k + 2])
        out_R.append(R.copy())
        out_p.append(p.copy())
    return np.array(out_t), np.array(out_R), np.array(out_p)


def test_noise_free_imu_integrates_to_the_true_imu_trajectory(tmp_path: Path, go1_robot: RobotModel) -> None:
    robot = go1_robot
    config = _config({"duration_s": 10.0, "standing_s": 1.0})
    _, log = _simulate(tmp_path, config)
    r, base_R_imu = robot.base_p_imu, robot.base_R_imu
    assert np.linalg.norm(r) > 0.05  # the lever arm is part of the test
    world_p_imu = log.gt_p + np.einsum("nij,j->ni", log.gt_R, r)
    v0 = log.gt_v[0] + np.cross(log.gt_w[0], log.gt_R[0] @ r)
    assert log.imu_t[0] == log.gt_t[0]
    t, R, p = _integrate_imu(log.imu_t, log.imu_omega, log.imu_f, log.gt_R[0] @ base_R_imu, v0, world_p_imu[0])
    stamps = {round(x, 6): i for i, x in enumerate(t)}
    idx = np.array([stamps[round(x, 6)] for x in log.gt_t])
    position_error = np.linalg.norm(p[idx] - world_p_imu, axis=1)
    rot_error = Rotation.from_matrix(np.einsum("nji,njk->nik", R[idx], log.gt_R @ base_R_imu)).magnitude()
    travelled = np.sum(np.linalg.norm(np.diff(log.gt_p, axis=0), axis=1))
    turned = np.abs(Rotation.from_matrix(log.gt_R).as_euler("ZYX")[:, 0]).max()
    assert travelled > 3.0 and turned > 0.5  # the base really walked and turned
    assert position_error.max() < 1e-3, position_error.max()
    assert rot_error.max() < 1e-5, rot_error.max()
    # at rest the accelerometer reads +g up and the gyro zero
    still = log.imu_t < 0.9
    np.testing.assert_allclose(log.imu_f[still], np.tile(base_R_imu.T @ [0, 0, GRAVITY_MPS2], (still.sum(), 1)), atol=1e-12)
    np.testing.assert_allclose(log.imu_omega[still], 0.0, atol=1e-12)


def test_imu_noise_and_bias_follow_the_config(tmp_path: Path) -> None:
    exact_cfg = _config({"duration_s": 4.0})
    noisy_sim = {"duration_s": 4.0, "imu": {"gyro_bias_rw": 0.0, "accel_bias_rw": 0.0}}
    _, exact = _simulate(tmp_path, exact_cfg, "exact.mcap")
    noisy_cfg = _config(noisy_sim, noise_free=False)
    _, noisy = _simulate(tmp_path, noisy_cfg, "noisy.mcap")
    imu = noisy_cfg.sim.imu
    rate = noisy_cfg.sim.rates.imu_hz
    d_gyro, d_acc = noisy.imu_omega - exact.imu_omega, noisy.imu_f - exact.imu_f
    np.testing.assert_allclose(d_gyro.mean(axis=0), imu.gyro_bias0, atol=4 * imu.gyro_noise * np.sqrt(rate / len(d_gyro)))
    np.testing.assert_allclose(d_acc.mean(axis=0), imu.accel_bias0, atol=4 * imu.accel_noise * np.sqrt(rate / len(d_acc)))
    np.testing.assert_allclose(d_gyro.std(axis=0), imu.gyro_noise * np.sqrt(rate), rtol=0.1)
    np.testing.assert_allclose(d_acc.std(axis=0), imu.accel_noise * np.sqrt(rate), rtol=0.1)


# ----------------------------------------------------------------------------- 2. kinematics


def test_stance_feet_stay_still_in_the_world(tmp_path: Path, go1_robot: RobotModel) -> None:
    robot = go1_robot
    config = _config({"duration_s": 12.0, "standing_s": 1.0, "rolling_feet": False})  # point feet: the foot frame stays put
    _, log = _simulate(tmp_path, config)
    assert np.array_equal(log.contact_t, log.joint_t)
    world_p_feet = log.world_p_feet(robot)
    spreads, strides, heights = [], [], []
    for i in range(len(log.feet)):
        episodes = _episodes(log.contact[:, i])
        assert len(episodes) > 10
        for a, b in episodes:
            p = world_p_feet[a:b, i]
            spreads.append(np.max(np.linalg.norm(p - p[0], axis=1)))
        for (_, b), (a, _) in zip(episodes[:-1], episodes[1:]):
            strides.append(np.linalg.norm(world_p_feet[a, i] - world_p_feet[b - 1, i]))
            heights.append(world_p_feet[b:a, i, 2].max() - world_p_feet[b - 1, i, 2])
    assert max(spreads) < 1e-3, max(spreads)
    assert np.median(strides) > 0.1  # feet really step forward...
    assert np.median(heights) > 0.5 * config.sim.gait.step_height_m  # ...and lift off
    # during the standing phase all feet are in contact
    assert log.contact[log.contact_t < 0.9].all() and log.plan[log.plan_t < 0.9].all()


# ----------------------------------------------------------------------------- 3. contact timing


def _transitions(t: np.ndarray, flags: np.ndarray, rising: bool) -> np.ndarray:
    """Stamps of the first sample after each False->True (rising) or True->False change."""
    d = np.diff(flags.astype(int))
    return t[1:][d == (1 if rising else -1)]


def _matched_offsets(planned: np.ndarray, true: np.ndarray, max_s: float = 0.15) -> np.ndarray:
    j = np.clip(np.searchsorted(true, planned), 1, len(true) - 1)
    nearest = np.where(np.abs(true[j] - planned) < np.abs(true[j - 1] - planned), true[j], true[j - 1])
    ok = np.abs(nearest - planned) < max_s
    assert ok.mean() > 0.95
    return (nearest - planned)[ok]


def test_contact_timing_jitter_matches_the_config(tmp_path: Path) -> None:
    config = _config({"duration_s": 15.0, "standing_s": 1.0, "foot_sensors": {"touchdown_jitter_s": 0.025, "liftoff_jitter_s": 0.015}})
    summary, log = _simulate(tmp_path, config)
    dt = log.plan_t[1] - log.plan_t[0]
    fs = config.sim.foot_sensors
    cases = ((True, fs.touchdown_jitter_s, summary.touchdown_offsets_s), (False, fs.liftoff_jitter_s, summary.liftoff_offsets_s))
    for rising, jitter, from_summary in cases:
        offsets = []
        for i in range(len(log.feet)):
            planned = _transitions(log.plan_t, log.plan[:, i], rising)
            true = _transitions(log.contact_t, log.contact[:, i], rising)
            offsets.append(_matched_offsets(planned, true) - dt / 2)  # a change lies half a sample before it shows
        offsets = np.concatenate(offsets)
        assert len(offsets) > 80
        assert abs(np.std(offsets) / jitter - 1.0) < 0.2, (np.std(offsets), jitter)
        assert abs(np.mean(offsets)) < 3 * jitter / np.sqrt(len(offsets))
        assert abs(np.std(from_summary) - np.std(offsets)) < 0.2 * jitter
    # the foot sensors follow the true contact, not the plan
    loaded = log.force > np.asarray(fs.offsets) + 0.25 * np.asarray(fs.gains) * fs.full_scale
    assert np.array_equal(log.force_t, log.contact_t)
    vs_true, vs_plan = [], []
    for i in range(len(log.feet)):
        sensed = _transitions(log.force_t, loaded[:, i], rising=True)
        vs_true.append(_matched_offsets(_transitions(log.contact_t, log.contact[:, i], True), sensed))
        vs_plan.append(_matched_offsets(_transitions(log.plan_t, log.plan[:, i], True), sensed))
    assert np.std(np.concatenate(vs_true)) < 0.3 * fs.touchdown_jitter_s
    assert np.std(np.concatenate(vs_plan)) > 0.7 * fs.touchdown_jitter_s
    # the plan's phase runs from 0 to 1 in every swing
    assert np.all((log.phase >= 0.0) & (log.phase < 1.0))


# ----------------------------------------------------------------------------- 4. determinism


def test_same_seed_same_bytes_different_seed_different_bytes(tmp_path: Path) -> None:
    config = load_config(overrides={"sim": {"duration_s": 3.0, "standing_s": 1.0}})
    a = simulate(config, tmp_path / "a.mcap").path.read_bytes()
    b = simulate(config, tmp_path / "b.mcap").path.read_bytes()
    c = simulate(config, tmp_path / "c.mcap", seed=config.sim.seed + 1).path.read_bytes()
    assert a == b
    assert a != c


# ----------------------------------------------------------------------------- 5. paths and slips


@pytest.mark.parametrize("kind", ["straight", "square", "figure_eight", "turn_in_place"])
def test_every_path_kind_walks(tmp_path: Path, kind: str) -> None:
    config = _config({"duration_s": 6.0, "standing_s": 1.0, "path": {"kind": kind}})
    summary, log = _simulate(tmp_path, config)
    assert summary.message_counts[config.topics.imu] == len(log.imu_t) == 2401
    assert summary.n_steps > 0
    yaw = np.unwrap(Rotation.from_matrix(log.gt_R).as_euler("ZYX")[:, 0])
    moving = log.gt_t > 1.5
    if kind == "turn_in_place":
        assert np.abs(log.gt_p[:, :2] - log.gt_p[0, :2]).max() < 0.03  # only sway
        assert yaw[-1] - yaw[0] > 1.0
        np.testing.assert_allclose(log.gt_w[moving, 2].max(), config.sim.path.yaw_rate_radps, rtol=0.1)
    else:
        assert summary.path_length_m > 1.5
        speed = np.linalg.norm(log.gt_v[moving, :2], axis=1)
        assert 0.8 * config.sim.path.speed_mps < np.median(speed) < 1.2 * config.sim.path.speed_mps
        # heading follows the path tangent: the chord over one gait cycle (no sway) vs the mid yaw
        n = round((config.sim.gait.swing_s + config.sim.gait.stance_s) / (log.gt_t[1] - log.gt_t[0]))
        start = np.flatnonzero(moving)[: -n - 1]
        chord = log.gt_p[start + n, :2] - log.gt_p[start, :2]
        heading = np.arctan2(chord[:, 1], chord[:, 0])
        error = np.abs(np.angle(np.exp(1j * (heading - yaw[start + n // 2]))))
        assert np.median(error) < 0.01 and np.max(error) < 0.15  # chords differ from tangents in the corners


def test_a_slip_moves_one_stance_foot_by_its_distance(tmp_path: Path, go1_robot: RobotModel) -> None:
    robot = go1_robot
    slip = {"start_s": 4.0, "foot": "FL", "distance_m": 0.04, "duration_s": 0.1, "direction_xy": [0.0, 1.0]}
    config = _config({"duration_s": 8.0, "standing_s": 1.0, "slips": [slip], "rolling_feet": False})  # point feet
    summary, log = _simulate(tmp_path, config)
    (applied,) = summary.slips
    world_p_feet = log.world_p_feet(robot)
    i = log.feet.index("FL")
    dt = log.contact_t[1] - log.contact_t[0]
    ((a, b),) = [(a, b) for a, b in _episodes(log.contact[:, i]) if log.contact_t[a] - dt < applied.start_s < log.contact_t[b - 1]]
    assert log.contact_t[b - 1] > applied.end_s  # the slip ends within the stance
    moved = world_p_feet[b - 1, i] - world_p_feet[a, i]
    np.testing.assert_allclose(moved, [0.0, 0.04, 0.0], atol=1e-3)
    during = (log.contact_t >= applied.start_s) & (log.contact_t <= applied.end_s + 0.05)
    for j in range(len(log.feet)):
        if j == i:
            continue
        for a, b in _episodes(log.contact[:, j]):
            if during[a:b].any():
                p = world_p_feet[a:b, j]
                assert np.max(np.linalg.norm(p - p[0], axis=1)) < 1e-3


def test_rolling_feet_roll_the_sphere_centre_by_its_rotation(tmp_path: Path, go1_robot: RobotModel) -> None:
    """A rolling foot sphere (the default) moves its centre, the foot frame, by r dφ × e_z in
    stance: over a stance the centre's horizontal travel is r times the foot's rotation about
    the horizontal axes, and it lands on its planned foothold again after the swing."""
    robot = go1_robot
    config = _config({"duration_s": 8.0, "standing_s": 1.0})
    assert config.sim.rolling_feet
    _, log = _simulate(tmp_path, config)
    world_p_feet = log.world_p_feet(robot)
    q = [robot.q_from_named(m.names, m.positions) for m in log.joints]
    travels, predicted = [], []
    for i, foot in enumerate(robot.feet):
        for a, b in _episodes(log.contact[:, i])[1:-1]:
            R = [log.gt_R[k] @ robot.base_R_feet(q[k])[i] for k in range(a, b)]
            phi = np.zeros(3)
            for k in range(1, len(R)):
                phi += so3_log(R[k] @ R[k - 1].T)
            travels.append(world_p_feet[b - 1, i, :2] - world_p_feet[a, i, :2])
            predicted.append(foot.radius_m * np.array([phi[1], -phi[0]]))
    travels, predicted = np.array(travels), np.array(predicted)
    assert np.median(np.linalg.norm(predicted, axis=1)) > 3e-3  # the feet really roll (a few mm per stance)
    np.testing.assert_allclose(travels, predicted, atol=5e-4)


def test_a_slip_in_swing_waits_for_the_next_touchdown(tmp_path: Path) -> None:
    schedule = Simulator(_config({"duration_s": 6.0, "standing_s": 1.0})).build_scenario().schedule
    i = 0
    lo, td = schedule.schedules[i].liftoff_s[3], schedule.schedules[i].touchdown_s[3]
    slip = {"start_s": float(0.5 * (lo + td)), "foot": schedule.feet[i], "distance_m": 0.03}
    summary = simulate(_config({"duration_s": 6.0, "standing_s": 1.0, "slips": [slip]}), tmp_path / "s.mcap")
    (applied,) = summary.slips
    assert applied.start_s == pytest.approx(td)


# ----------------------------------------------------------------------------- scenario files


@pytest.mark.parametrize("name", ["default", "figure_eight", "straight", "turn_in_place", "slip"])
def test_scenario_files_load_and_run(tmp_path: Path, name: str) -> None:
    config = load_config(SCENARIOS / f"{name}.yaml", overrides={"sim": {"duration_s": 3.0}})
    summary = simulate(config, tmp_path / f"{name}.mcap")
    assert summary.message_counts[config.topics.imu] == 1201


def test_default_scenario_closes_its_lap_and_stands_at_both_ends() -> None:
    config = load_config(SCENARIOS / "default.yaml")
    assert config.sim.path.kind == "square" and config.robot.name == "go1"
    scenario = Simulator(config).build_scenario()
    gait_end = scenario.schedule.end_s + 0.2  # the last true touchdown, or the planned one (jitter)
    assert config.sim.standing_s >= 1.0 and gait_end + 2.0 < config.sim.duration_s
    t = np.concatenate([np.linspace(0.0, config.sim.standing_s, 50), np.linspace(gait_end, config.sim.duration_s, 50)])
    motion = scenario.base.evaluate(t)
    np.testing.assert_allclose(motion.world_p_base[:, :2], 0.0, atol=1e-9)  # back where it started
    np.testing.assert_allclose(motion.world_v_base, 0.0, atol=1e-9)
    np.testing.assert_allclose(motion.world_omega_base, 0.0, atol=1e-9)
    assert scenario.schedule.contact(t).all()
    yaw_end = float(scenario.base.evaluate(np.array([config.sim.duration_s])).yaw[0])
    assert yaw_end == pytest.approx(2 * np.pi * config.sim.path.laps)


@pytest.mark.slow
def test_default_scenario_is_fast_and_its_log_is_complete(tmp_path: Path) -> None:
    import time

    config = load_config(SCENARIOS / "default.yaml")
    start = time.perf_counter()
    summary = simulate(config, tmp_path / "default.mcap")
    elapsed = time.perf_counter() - start
    assert elapsed < 30.0, elapsed
    log = Log(summary.path, config)
    rates = config.sim.rates
    assert len(log.imu_t) == round(config.sim.duration_s * rates.imu_hz) + 1
    assert len(log.joint_t) == len(log.gt_t) == len(log.plan_t) == round(config.sim.duration_s * rates.joints_hz) + 1
    assert summary.path_length_m == pytest.approx(2 * 11.47, rel=0.03)  # two laps of the rounded 3 m square
    np.testing.assert_allclose(log.gt_p[-1], log.gt_p[0], atol=1e-6)
