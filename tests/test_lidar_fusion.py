"""LiDAR fusion in the estimators: the ekf's late pose updates (retrodiction), the pose update's
frame conventions, causality of the LiDAR stage's results, variants without the LiDAR, keyframes
at sweep ends, and the end-to-end gain on a simulated room with a map sampled from its surfaces."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import CONFIGS
from scipy.spatial.transform import Rotation

from fgquad.config import FgquadConfig, load_config
from fgquad.estimators.context import BuildContext, SharedFrontEnd
from fgquad.estimators.ekf import LegOdometryEkf, make_ekf_filter
from fgquad.frontend.frontend import make_frontend
from fgquad.frontend.samples import LidarPose, LidarScan
from fgquad.io.reader import LogReader
from fgquad.io.tum import read_tum
from fgquad.measurements import GroundTruthPose, PointCloud
from fgquad.robot import load_robot
from fgquad.sim import simulate
from fgquad.sim.world import build_world

ROOM = CONFIGS / "scenarios" / "lidar_room.yaml"
ROOM_START_XY = np.array([0.0, -0.9])  # lidar_room's start in the sim world, heading +x: the estimators' world origin


# ----------------------------------------------------------------------------- fabricators


def _pose(xyz: np.ndarray, rotvec: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = xyz
    return T


def _exp_right(T: np.ndarray, xi: np.ndarray) -> np.ndarray:
    """T · Exp(ξ) with ξ = [δθ, δt] (GTSAM's Pose3 order, right perturbation, first order in the coupling)."""
    return T @ _pose(xi[3:], xi[:3])


def _base_pose(ekf: LegOdometryEkf) -> np.ndarray:
    """The ekf's base pose now, from its IMU state and the mount."""
    f = ekf.filter
    T = np.eye(4)
    T[:3, :3] = f.R @ ekf.imu_R_base
    T[:3, 3] = f.p - T[:3, :3] @ ekf.base_p_imu
    return T


def _front_end_samples(config: FgquadConfig, log: Path) -> list:
    """The front end's samples of a log (with the ekf it feeds back from), as the shared front end makes them."""
    robot = load_robot(config.robot)
    shared = SharedFrontEnd(make_frontend(config, robot), make_ekf_filter(config, robot))
    samples = []
    for m in LogReader(log, config.topics, robot.foot_names, ground_truth=False):
        step = shared.step(m)
        if step.sample is not None and not isinstance(step.sample, LidarScan):
            samples.append(step.sample)
    return samples


def _state(ekf: LegOdometryEkf) -> np.ndarray:
    s = ekf.nav_state()
    return np.r_[s.world_p_imu, s.world_v_imu, s.world_R_imu.ravel(), s.imu_accel_bias, s.imu_gyro_bias, s.covariance.ravel()]


def _truth(log: Path) -> tuple[np.ndarray, np.ndarray, Rotation]:
    """Ground truth of a simulated log: stamps, positions and rotations, in the sim world."""
    t, p, q = [], [], []
    for m in LogReader(log, ground_truth=True):
        if isinstance(m, GroundTruthPose):
            t.append(m.stamp_s)
            p.append(m.world_p_body)
            q.append(m.world_q_body_xyzw)
    return np.array(t), np.array(p), Rotation.from_quat(np.array(q))


def _errors(tum: Path, truth: tuple[np.ndarray, np.ndarray, Rotation], world_to_sim: np.ndarray) -> tuple[float, float]:
    """Max position error [m] and max |yaw| error [deg] of an estimate (estimators' world) against the truth, unaligned."""
    traj = read_tum(tum)
    t, p, rot = truth
    stamps = np.asarray(traj.timestamps_s)
    keep = (stamps >= t[0]) & (stamps <= t[-1])
    k = np.clip(np.searchsorted(t, stamps[keep]), 0, len(t) - 1)  # the simulator's 100 Hz truth at the estimate's stamps
    close = np.abs(t[k] - stamps[keep]) < 1e-6
    p_est = np.asarray(traj.positions_xyz)[keep][close] + world_to_sim
    d_pos = np.linalg.norm(p_est - p[k][close], axis=1)
    r_est = Rotation.from_quat(np.asarray(traj.orientations_quat_xyzw)[keep][close])
    d_yaw = (rot[k[close]].inv() * r_est).as_euler("ZYX")[:, 0]
    return float(d_pos.max()), float(np.degrees(np.abs(d_yaw)).max())


@pytest.fixture(scope="module")
def lap_log(tmp_path_factory) -> Path:
    """6 s of the default scenario (no LiDAR): standing 2 s, then trotting."""
    log = tmp_path_factory.mktemp("lap") / "lap.mcap"
    simulate(load_config(CONFIGS / "scenarios" / "default.yaml", {"sim": {"duration_s": 6.0}}), log)
    return log


@pytest.fixture(scope="module")
def lap_samples(lap_log) -> tuple[FgquadConfig, list]:
    config = load_config(CONFIGS / "scenarios" / "default.yaml")
    return config, _front_end_samples(config, lap_log)


# ----------------------------------------------------------------------------- 1. retrodiction


def _replay(config: FgquadConfig, samples: list, stamp_s: float, apply_at_s: float, pose_of, cov: np.ndarray,
            history_s: float = 1.0) -> LegOdometryEkf:
    """An ekf fed ``samples``; the pose of ``stamp_s`` (``pose_of(ekf)`` evaluated at that time) applied
    once the samples up to ``apply_at_s`` are in."""
    robot = load_robot(config.robot)
    ekf = make_ekf_filter(config, robot, replay_history_s=history_s)
    measured = None
    applied = False
    for s in samples:
        if measured is None and s.stamp_s > stamp_s:
            measured = pose_of(ekf)
        if measured is not None and not applied and s.stamp_s > apply_at_s:
            ekf.apply_pose(stamp_s, measured, cov)
            applied = True
        ekf.process(s)
    assert applied
    return ekf


def _offset_pose(ekf: LegOdometryEkf) -> np.ndarray:
    """The ekf's base pose moved by 2 cm and 0.3° (a measurement that changes the state)."""
    return _exp_right(_base_pose(ekf), np.r_[0.0, 0.0, np.radians(0.3), 0.02, -0.01, 0.005])


POSE_COV = np.diag([1e-3**2] * 3 + [0.01**2] * 3)


@pytest.mark.parametrize("stamp_s", [3.0, 3.0013], ids=["at-a-sample", "between-samples"])
def test_late_pose_gives_the_state_of_the_pose_applied_on_time(lap_samples, stamp_s):
    config, samples = lap_samples
    on_time = _replay(config, samples, stamp_s, stamp_s, _offset_pose, POSE_COV)
    late = _replay(config, samples, stamp_s, stamp_s + 0.4, _offset_pose, POSE_COV)
    assert on_time.summary()["lidar_updates"] == 1 and late.summary()["lidar_updates"] == 1
    assert late.summary()["lidar_replayed_samples"] > 0.4 * 400  # the IMU samples of 0.4 s (and the leg samples)
    np.testing.assert_allclose(_state(late), _state(on_time), rtol=0.0, atol=1e-9)
    # and the pose changed the state (else equal states would prove nothing)
    without = _replay(config, samples, stamp_s, stamp_s, _base_pose, np.eye(6) * 1e6)
    assert np.abs(_state(without)[:3] - _state(on_time)[:3]).max() > 1e-3
    # the counters of the replayed samples are those of one pass
    ignore = {"lidar_replayed_samples"}
    a = {k: v for k, v in on_time.summary().items() if k not in ignore}
    b = {k: v for k, v in late.summary().items() if k not in ignore}
    assert a.keys() == b.keys()
    for k, value in a.items():
        if isinstance(value, int | float) and not isinstance(value, bool):
            assert b[k] == pytest.approx(value, rel=0.0, abs=1e-9), k


@pytest.mark.xfail(strict=True, reason=(
    "documented approximation (ekf.py, step 9): retrodiction replays the front end's samples as they were made: a leg sample after the scan time was computed "
    "with the ekf's attitude and gyro bias before the pose update (frontend.py _on_joints: omega_base, world_R_base "
    "from feedback), so a pose applied late is not the pose applied on time once the front end is in the loop"))
def test_late_pose_through_the_shared_front_end_is_the_pose_applied_on_time(lap_log):
    config = load_config(CONFIGS / "scenarios" / "default.yaml")
    robot = load_robot(config.robot)
    stamp_s = 3.0
    finals = []
    for delay_s in (0.0, 0.4):
        shared = SharedFrontEnd(make_frontend(config, robot), make_ekf_filter(config, robot, replay_history_s=1.0))
        measured = None
        for m in LogReader(lap_log, config.topics, robot.foot_names, ground_truth=False):
            if measured is None and m.stamp_s > stamp_s:
                measured = _offset_pose(shared.ekf)
            if measured is not None and m.stamp_s > stamp_s + delay_s and shared.ekf.summary().get("lidar_updates", 0) == 0:
                shared.ekf.apply_pose(stamp_s, measured, POSE_COV)
            shared.step(m)
        finals.append(_state(shared.ekf))
    np.testing.assert_allclose(finals[1], finals[0], rtol=0.0, atol=1e-9)


def test_a_pose_older_than_the_history_is_counted_and_ignored(lap_samples):
    config, samples = lap_samples
    robot = load_robot(config.robot)
    ekf = make_ekf_filter(config, robot, replay_history_s=0.5)
    end_s = samples[-1].stamp_s
    poses = {}
    for s in samples:
        for t in (end_s - 0.8, end_s - 0.3):
            if t not in poses and s.stamp_s > t:
                poses[t] = _offset_pose(ekf)
        ekf.process(s)
    before = _state(ekf)
    assert not ekf.apply_pose(end_s - 0.8, poses[end_s - 0.8], POSE_COV)
    assert ekf.summary()["lidar_pose_too_old"] == 1
    assert "lidar_updates" not in ekf.summary() and "lidar_replayed_samples" not in ekf.summary()
    np.testing.assert_array_equal(_state(ekf), before)
    # within the history it is applied
    assert ekf.apply_pose(end_s - 0.3, poses[end_s - 0.3], POSE_COV)
    assert ekf.summary()["lidar_updates"] == 1 and ekf.summary()["lidar_pose_too_old"] == 1


# ----------------------------------------------------------------------------- 2. the pose update


@pytest.fixture(scope="module")
def standing_ekfs(tmp_path_factory) -> dict[str, tuple[FgquadConfig, list]]:
    """Per IMU mount, the front end's samples of 2.5 s standing (the default and the rotated, offset mount)."""
    out = {}
    for name, scenario in {"identity": "default.yaml", "rotated": "rotated_imu.yaml"}.items():
        log = tmp_path_factory.mktemp(name) / "stand.mcap"
        config = load_config(CONFIGS / "scenarios" / scenario, {"sim": {"duration_s": 2.5, "standing_s": 3.0}})
        simulate(config, log)
        out[name] = (config, _front_end_samples(config, log))
    return out


def _started(config: FgquadConfig, samples: list) -> LegOdometryEkf:
    ekf = make_ekf_filter(config, load_robot(config.robot), replay_history_s=1.0)
    for s in samples:
        ekf.process(s)
    assert ekf.started()
    return ekf


@pytest.mark.parametrize("mount", ["identity", "rotated"])
def test_a_true_pose_pulls_a_perturbed_filter_to_it(standing_ekfs, mount):
    config, samples = standing_ekfs[mount]
    ekf = _started(config, samples)
    truth = _base_pose(ekf)
    # perturb the filter: 5 cm and 2° off, its covariance widened to say so
    wrong = _exp_right(truth, np.r_[0.0, 0.0, np.radians(2.0), 0.05, -0.03, 0.0])
    f = ekf.filter
    f.R = wrong[:3, :3] @ ekf.base_R_imu
    f.p = wrong[:3, 3] + wrong[:3, :3] @ ekf.base_p_imu
    P = f.P.copy()
    P[0:3, 0:3] += np.eye(3) * 0.1**2
    P[6:9, 6:9] += np.eye(3) * np.radians(5.0) ** 2
    f.P = P
    cov = np.diag([np.radians(0.1) ** 2] * 3 + [0.005**2] * 3)
    assert ekf.apply_pose(samples[-1].stamp_s, truth, cov)
    after = _base_pose(ekf)
    rel = np.linalg.inv(truth) @ after
    assert np.linalg.norm(after[:3, 3] - truth[:3, 3]) < 0.1 * 0.058  # 90 % of the offset taken out
    assert np.degrees(np.linalg.norm(Rotation.from_matrix(rel[:3, :3]).as_rotvec())) < 0.2




@pytest.mark.parametrize("mount", ["identity", "rotated"])
@pytest.mark.parametrize(("rotvec", "tolerance"), [
    pytest.param((0.0, 0.0, 0.0), 1e-6, id="translation-off"),
    pytest.param((0.01, -0.02, 0.03), 0.5 * 0.0374 + 0.0374**2, id="2deg-off"),
])
def test_the_pose_covariance_is_of_the_base_in_gtsam_order(standing_ekfs, mount, rotvec, tolerance, rng):
    """With an uninformative prior the posterior is the measurement: the base pose becomes the measured
    one, and its covariance (the output's (δp world, δθ base)) the given [δθ, δt] base-frame one.
    A wrong frame (IMU instead of base, no lever arm, world instead of body translation) breaks both.
    With a rotation offset of |δθ| the ESKF's reset (G = I − ½[δθ]×, eskf_core step 8) re-expresses
    the covariance about the corrected attitude, a relative change of up to |δθ|/2, and the
    linearisation leaves |δθ|² (the tolerance: 2.0 % at 2.1°; measured 1.1 %)."""
    config, samples = standing_ekfs[mount]
    ekf = _started(config, samples)
    f = ekf.filter
    P = np.zeros((15, 15))
    P[0:3, 0:3] = np.eye(3) * 1e4
    P[6:9, 6:9] = np.eye(3) * 1e4
    P[3:6, 3:6] = np.eye(3) * 1e-2
    P[9:15, 9:15] = np.eye(6) * 1e-6
    f.P = P
    measured = _exp_right(_base_pose(ekf), np.r_[rotvec, 0.04, 0.02, -0.03])
    A = rng.normal(size=(6, 6))
    cov = (A @ A.T + np.eye(6)) * 1e-5  # correlated, rotation and translation coupled
    assert ekf.apply_pose(samples[-1].stamp_s, measured, cov)
    after = _base_pose(ekf)
    np.testing.assert_allclose(after[:3, 3], measured[:3, 3], atol=1e-6)
    np.testing.assert_allclose(after[:3, :3], measured[:3, :3], atol=1e-6)
    out = ekf._output(samples[-1].stamp_s).pose_covariance  # (δp world, δθ base)
    M = np.zeros((6, 6))
    M[0:3, 3:6] = measured[:3, :3]  # δp = R δt
    M[3:6, 0:3] = np.eye(3)
    expected = M @ cov @ M.T
    assert np.abs(out - expected).max() < tolerance * np.abs(expected).max()


# ----------------------------------------------------------------------------- a short LiDAR log and its map


def _room_config(log_dir: Path, **lidar) -> FgquadConfig:
    """lidar_room.yaml localising in ``map.xyz`` (the world's surfaces, in the sim world) from the true start."""
    over = {"map": str(log_dir / "map.xyz"), "init_map_T_base": [*ROOM_START_XY, 0.30, 0.0, 0.0, 0.0], **lidar}
    return load_config(ROOM, {"lidar": over})


def _room_log(log_dir: Path, duration_s: float, standing_s: float = 1.0) -> Path:
    """A lidar_room simulation and a map sampled from its world's surfaces (200k points, the sim world frame)."""
    config = load_config(ROOM, {"sim": {"duration_s": duration_s, "standing_s": standing_s}})
    log = log_dir / "room.mcap"
    simulate(config, log)
    points, _ = build_world(config.sim.world).sample_surface(200_000, np.random.default_rng(7))
    np.savetxt(log_dir / "map.xyz", points, fmt="%.5f")
    return log


@pytest.fixture(scope="module")
def room_log(tmp_path_factory) -> Path:
    """4 s of lidar_room: 1 s standing, then trotting (~30 scans)."""
    return _room_log(tmp_path_factory.mktemp("room"), 4.0)


def _lidar_steps(config: FgquadConfig, log: Path, patch_registrar=None) -> tuple[list[tuple[float, tuple]], SharedFrontEnd]:
    """(measurement stamp, LiDAR results delivered at it) for every step of the shared front end."""
    robot = load_robot(config.robot)
    shared = BuildContext(config, robot).shared_front_end()
    assert shared.lidar is not None
    if patch_registrar is not None:
        patch_registrar(shared.lidar.registrar)
    steps = []
    for m in LogReader(log, config.topics, robot.foot_names, ground_truth=False):
        steps.append((m.stamp_s, shared.step(m).lidar))
    return steps, shared



def test_the_ekf_keeps_no_replay_history_before_the_first_scan(room_log):
    """Until a scan arrives the ekf of a front end with a LiDAR stage keeps no states for retrodiction
    (a log without /points pays nothing for it); from the first scan on it keeps them."""
    config = _room_config(room_log.parent, worker=False)
    robot = load_robot(config.robot)
    shared = BuildContext(config, robot).shared_front_end()
    history_before = None
    for m in LogReader(room_log, config.topics, robot.foot_names, ground_truth=False):
        if isinstance(m, PointCloud):
            if m.stamp_s < 2.0:
                continue  # the LiDAR starts a second after the ekf (initialised at 1 s)
            if history_before is None:
                history_before = len(shared.ekf._replay)
                assert shared.ekf.filter is not None
        shared.step(m)
    shared.close()
    assert history_before == 0
    assert len(shared.ekf._replay) > 0

# ----------------------------------------------------------------------------- 3. causality and latency


def test_no_lidar_result_before_its_configured_latency(room_log):
    # The stage builds the map's structures and loads (in a fresh checkout: compiles) the numba
    # kernels when it is made (ScanProcessor._warm_up), so the first scans are not late for them.
    steps, shared = _lidar_steps(_room_config(room_log.parent, latency_s=0.3), room_log)
    delivered = [(t, r) for t, results in steps for r in results]
    assert len(delivered) >= 15, shared.lidar.summary()
    stamps = np.array([t for t, _ in steps])
    latencies = np.array(shared.lidar.latencies_s)
    late, previous = [], -np.inf
    for t, r in delivered:
        # the configured latency, or the processing time when that was longer (the first scan
        # builds the map's structures): a result is never used before its processing ended
        delay = r.available_s - r.stamp_s
        assert delay >= 0.3 - 1e-9
        late.append(abs(delay - 0.3) > 1e-9)
        assert abs(delay - 0.3) < 1e-9 or np.min(np.abs(latencies - delay)) < 1e-9 or r.available_s == previous
        assert r.available_s >= previous  # in order: a scan is processed after the one before it
        previous = r.available_s
        assert t >= r.available_s - 1e-9
        # delivered at the first measurement at or after it became available
        assert stamps[np.searchsorted(stamps, r.available_s - 1e-9)] == t
    assert not any(late), late  # the processing (30-50 ms a scan) never takes the 0.3 s (the test allowed 5 before the warm-up)
    assert shared.ekf.summary()["lidar_updates"] >= 10


def test_the_measured_latency_is_the_processing_time(room_log):
    import time

    def slow_down(registrar) -> None:
        localise = registrar.localise

        def slow(*args, **kwargs):
            time.sleep(0.05)
            return localise(*args, **kwargs)

        registrar.localise = slow

    steps, shared = _lidar_steps(_room_config(room_log.parent, latency_s=None, worker=False), room_log, slow_down)
    delivered = [(t, r) for t, results in steps for r in results]
    assert len(delivered) >= 15, shared.lidar.summary()
    latencies = np.array(shared.lidar.latencies_s)
    previous, own = -np.inf, 0
    for t, r in delivered:
        delay = r.available_s - r.stamp_s
        # one scan's measured processing time, or the end of the previous scan's when that was later
        own += np.min(np.abs(latencies - delay)) < 1e-9
        assert np.min(np.abs(latencies - delay)) < 1e-9 or r.available_s == previous
        previous = r.available_s
        assert 0.05 <= delay < 1.0
        assert t >= r.available_s - 1e-9
    assert own >= len(delivered) // 2


# ----------------------------------------------------------------------------- 4. variants see no LiDAR


def _trajectories(log: Path, config: FgquadConfig, names: list[str]):
    from fgquad.pipeline import run

    out = run(log, config, names)
    return {n: r.trajectory() for n, r in out.results.items()}, {n: r.summary for n, r in out.results.items()}


def _same(a, b) -> bool:
    return (np.array_equal(a.timestamps_s, b.timestamps_s) and np.array_equal(a.positions_xyz, b.positions_xyz)
            and np.array_equal(a.orientations_quat_xyzw, b.orientations_quat_xyzw))


@pytest.fixture(scope="module")
def room_run(room_log):
    """ekf, its proprio variant and graph with the LiDAR in one run of the short room log."""
    return _trajectories(room_log, _room_config(room_log.parent), ["ekf", "ekf_proprio", "graph"])


def test_a_variant_without_lidar_is_the_estimator_without_lidar(room_log, room_run):
    trajs, summaries = room_run
    assert summaries["ekf"]["lidar_updates"] >= 10  # the LiDAR did reach the ekf
    alone, _ = _trajectories(room_log, _room_config(room_log.parent, enabled=False), ["ekf"])
    assert _same(trajs["ekf_proprio"], alone["ekf"])
    assert not _same(trajs["ekf"], alone["ekf"])
    assert "lidar" not in summaries["ekf_proprio"] and "lidar_updates" not in summaries["ekf_proprio"]


def test_a_log_without_points_runs_as_without_lidar(lap_log):
    plain = load_config(CONFIGS / "scenarios" / "default.yaml")
    with_lidar = load_config(CONFIGS / "scenarios" / "default.yaml", {
        "lidar": {"map": "/nonexistent/map.ply", "init_map_T_base": [0.0] * 6, "latency_s": 0.1},
        "variants": {"ekf_proprio": {"base": "ekf", "lidar": False}},
    })
    a, _ = _trajectories(lap_log, plain, ["ekf", "graph"])
    b, summaries = _trajectories(lap_log, with_lidar, ["ekf", "graph", "ekf_proprio"])
    assert _same(a["ekf"], b["ekf"]) and _same(a["graph"], b["graph"]) and _same(a["ekf"], b["ekf_proprio"])
    assert "lidar" not in summaries["ekf"] and summaries["graph"].get("lidar_pose_factors", 0) == 0


# ----------------------------------------------------------------------------- 5. keyframes at sweep ends


def test_the_graph_closes_a_keyframe_at_every_sweep_end(room_log, room_run):
    trajs, summaries = room_run
    assert summaries["graph"]["lidar_pose_factors"] > 0
    keyframes = np.asarray(trajs["graph_keyframes"].timestamps_s)
    ends = []
    for m in LogReader(room_log, ground_truth=False):
        if isinstance(m, PointCloud):
            ends.append(m.stamp_s + float(m.fields["time"].max()))
    imu_dt = 1.0 / 400.0
    processed = [e for e in ends if keyframes[0] < e < keyframes[-1]]
    assert len(processed) >= 0.8 * len(ends) - 12  # all but those before the start (1 s standing)
    for e in processed:
        after = keyframes[keyframes >= e - 1e-9]
        assert after[0] - e <= imu_dt + 1e-6, f"no keyframe within one IMU interval after the sweep end {e:.4f} s"


# ----------------------------------------------------------------------------- 6. end to end (slow)


@pytest.fixture(scope="module")
def long_room_log(tmp_path_factory) -> Path:
    """25 s of lidar_room: 1 s standing, most of the first lap of the square."""
    return _room_log(tmp_path_factory.mktemp("long_room"), 25.0)


@pytest.mark.slow
def test_lidar_beats_proprioception_and_stays_near_the_truth(long_room_log, tmp_path):
    from fgquad.pipeline import compare

    config = _room_config(long_room_log.parent)
    names = ["ekf", "ekf_proprio", "graph", "graph_proprio"]
    metrics = compare(long_room_log, config, names, tmp_path)
    assert not metrics["failed"]
    truth = _truth(long_room_log)
    shift = np.r_[ROOM_START_XY, 0.0]
    err = {n: _errors(tmp_path / f"{n}.tum", truth, shift) for n in names}
    print({n: (round(p * 100, 2), round(y, 3)) for n, (p, y) in err.items()}, "[cm, deg]")
    for lidar, proprio in (("ekf", "ekf_proprio"), ("graph", "graph_proprio")):
        assert err[lidar][0] < err[proprio][0] and err[lidar][1] < err[proprio][1]
        assert err[lidar][0] < POS_BOUND_M[lidar] and err[lidar][1] < YAW_BOUND_DEG[lidar]


# measured on this log: ekf 0.69 cm / 0.39°, graph 1.06 cm / 0.17° (proprio: 5.2 cm / 1.33°, 4.2 cm / 0.72°)
POS_BOUND_M = {"ekf": 0.02, "graph": 0.025}
YAW_BOUND_DEG = {"ekf": 0.6, "graph": 0.35}


# ----------------------------------------------------------------------------- 7. a wrong start (slow)


@pytest.mark.slow
def test_a_wrong_start_in_the_map_is_never_accepted(long_room_log):
    """init_map_T_base 0.5 m and 10° off: every accepted scan-to-map pose must be the true one (in the map),
    and the ekf's poses must not be pulled off the truth (in the estimators' world)."""
    x, y = ROOM_START_XY
    wrong = [x + 0.4, y - 0.3, 0.30, 0.0, 0.0, np.radians(10.0)]
    config = _room_config(long_room_log.parent, init_map_T_base=wrong)
    steps, shared = _lidar_steps(config, long_room_log)
    poses = [r for _, results in steps for r in results if isinstance(r, LidarPose)]
    summary = shared.lidar.summary()
    map_T_world = np.asarray(summary["map_T_world"])
    t, p, rot = _truth(long_room_log)
    worst = {"map": np.zeros(2), "world": np.zeros(2)}
    for r in poses:
        k = int(np.argmin(np.abs(t - r.stamp_s)))
        true_sim = np.eye(4)
        true_sim[:3, :3], true_sim[:3, 3] = rot[k].as_matrix(), p[k]
        true_world = true_sim.copy()
        true_world[:3, 3] -= np.r_[ROOM_START_XY, 0.0]
        for frame, T_true, T_meas in (("map", true_sim, map_T_world @ r.world_T_base), ("world", true_world, r.world_T_base)):
            d = np.linalg.inv(T_true) @ T_meas
            e = [np.linalg.norm(d[:3, 3]), np.degrees(np.linalg.norm(Rotation.from_matrix(d[:3, :3]).as_rotvec()))]
            worst[frame] = np.maximum(worst[frame], e)
    print(f"accepted {len(poses)}; worst [m, deg] {worst}; {summary}")
    # measured: none accepted, 241 of 249 scans rejected by the Mahalanobis gate (8 before the start)
    assert summary["scans_rejected_gate"] + len(poses) > 0.9 * summary["scans"]
    for frame in ("map", "world"):
        assert worst[frame][0] < 0.10 and worst[frame][1] < 1.0, frame
    assert shared.ekf.summary().get("lidar_updates", 0) <= len(poses)  # only accepted poses reach the ekf


def test_a_worker_process_gives_the_same_outputs_as_processing_in_line(room_log):
    """With a fixed latency longer than the processing, where the scans are processed changes nothing.

    The latency is a floor under the measured processing time, so the comparison holds only while
    every scan took less than it (0.3 s was not enough on this 2-core machine under load: the first
    scan also refines the map start); that precondition is checked first."""
    latency_s = 0.6
    outputs = {}
    for worker in (False, True):
        config = _room_config(room_log.parent, latency_s=latency_s, worker=worker)
        outputs[worker] = _trajectories(room_log, config, ["ekf", "graph"])
    (in_line, in_line_summary), (in_worker, worker_summary) = outputs[False], outputs[True]
    for summary in (in_line_summary, worker_summary):
        assert summary["ekf"]["lidar"]["lidar_latency_ms_p99"] < 1e3 * latency_s, "a scan took longer than the fixed latency"
    for name in ("ekf", "graph"):
        assert _same(in_line[name], in_worker[name]), name
    assert worker_summary["ekf"]["lidar"]["lidar_poses"] == in_line_summary["ekf"]["lidar"]["lidar_poses"] >= 15
