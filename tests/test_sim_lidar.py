"""The simulated LiDAR: geometry against the world, motion distortion, determinism, the MCAP round trip."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from fgquad.config import FgquadConfig, SimWorldConfig, load_config
from fgquad.io.reader import LogReader
from fgquad.io.writer import LogWriter
from fgquad.measurements import GroundTruthPose, PointCloud
from fgquad.sim import Simulator, simulate
from fgquad.sim.lidar import SpinningLidar, make_lidar
from fgquad.sim.path import make_path
from fgquad.sim.world import World, build_world

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "configs" / "scenarios"
SIGMA = 0.03  # the VLP-16's range noise [m]


def _room(overrides: dict | None = None) -> FgquadConfig:
    """lidar_room.yaml, walking after 0.5 s so that a few seconds reach the first corner."""
    sim = {"standing_s": 0.5, "duration_s": 4.0}
    return load_config(SCENARIOS / "lidar_room.yaml", overrides={"sim": {**sim, **(overrides or {})}})


@pytest.fixture(scope="module")
def room() -> tuple[Simulator, object, World]:
    sim = Simulator(_room())
    assert sim.cfg.world is not None
    return sim, sim.build_scenario(), build_world(sim.cfg.world)


def _lidar(sim: Simulator, **overrides: float) -> SpinningLidar:
    assert sim.cfg.lidar is not None
    return make_lidar(sim.cfg.lidar.model_copy(update=overrides), sim.robot.base_T_lidar)


def _world_T_lidar(sim: Simulator, base, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """True world_R_lidar (N, 3, 3) and world_p_lidar (N, 3) at times t."""
    m = base.evaluate(t)
    T = sim.robot.base_T_lidar
    return m.world_R_base @ T[:3, :3], m.world_p_base + m.world_R_base @ T[:3, 3]


def _turning_sweep(base) -> float:
    """Start of a sweep [s] in the middle of the first corner (the fastest yaw)."""
    t = np.arange(0.1, 3.9, 0.1)
    return float(t[np.argmax(np.abs(base.evaluate(t + 0.05).world_omega_base[:, 2]))])


def _rms(d: np.ndarray) -> float:
    return float(np.sqrt(np.mean(d**2)))


def _to_world(sim: Simulator, base, cloud: PointCloud, at_s: np.ndarray) -> np.ndarray:
    R, p = _world_T_lidar(sim, base, at_s)
    return np.einsum("nij,nj->ni", R, cloud.points_xyz.astype(float)) + p


# ----------------------------------------------------------------------------- 1. geometry


def test_every_point_lies_on_a_surface_seen_from_the_pose_of_its_own_time(room, rng) -> None:
    sim, sc, world = room
    start = _turning_sweep(sc.base)
    assert abs(sc.base.evaluate(np.array([start + 0.05])).world_omega_base[0, 2]) > 1.0  # really turning
    # noise-free: exact up to float32
    exact = _lidar(sim, range_noise_m=0.0, dropout_probability=0.0).scan(world, sc.base, start, rng)
    t = start + exact.fields["time"].astype(float)
    assert len(exact.points_xyz) > 20000
    assert world.distance(_to_world(sim, sc.base, exact, t)).max() < 2e-3
    # with the VLP-16's noise: within 4 sigma (5 for the few tail draws of ~28000)
    noisy = _lidar(sim).scan(world, sc.base, start, rng)
    d = world.distance(_to_world(sim, sc.base, noisy, start + noisy.fields["time"].astype(float)))
    assert d.max() < 5 * SIGMA and np.mean(d > 4 * SIGMA) < 1e-3
    assert 0.5 * SIGMA < np.sqrt(np.mean(d**2)) < 1.1 * SIGMA
    # the sweep-start pose for every point would not fit the world while turning
    wrong = world.distance(_to_world(sim, sc.base, noisy, np.full(len(d), start)))
    assert np.mean(wrong > 4 * SIGMA) > 0.1 and np.sqrt(np.mean(wrong**2)) > 2.5 * SIGMA


def test_a_turned_mount_casts_from_the_turned_frame(room, rng) -> None:
    """A LiDAR mounted rolled and yawed: its points fit the world through that mount, not the Go1's."""
    sim, sc, world = room
    from fgquad.geometry import rpy_matrix

    T = np.eye(4)
    T[:3, :3], T[:3, 3] = rpy_matrix(np.array([0.3, -0.2, 1.0])), [-0.1, 0.05, 0.2]
    assert sim.cfg.lidar is not None
    lidar = make_lidar(sim.cfg.lidar.model_copy(update={"range_noise_m": 0.0}), T)
    cloud = lidar.scan(world, sc.base, 2.0, rng)
    m = sc.base.evaluate(2.0 + cloud.fields["time"].astype(float))
    xyz = cloud.points_xyz.astype(float)
    for mount, fits in ((T, True), (sim.robot.base_T_lidar, False)):
        world_p = np.einsum("nij,nj->ni", m.world_R_base @ mount[:3, :3], xyz) + m.world_p_base + m.world_R_base @ mount[:3, 3]
        assert (world.distance(world_p).max() < 2e-3) == fits


def test_rings_times_and_intensities_follow_the_vlp16_pattern(room, rng) -> None:
    sim, sc, world = room
    lidar = _lidar(sim)
    assert lidar.rays_per_sweep == 16 * 1800
    cloud = lidar.scan(world, sc.base, 1.0, rng)
    xyz, ring, time = cloud.points_xyz.astype(float), cloud.fields["ring"], cloud.fields["time"]
    elevation = np.rad2deg(np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1])))
    np.testing.assert_allclose(elevation, -15.0 + 2.0 * ring, atol=1e-3)  # range noise is along the ray
    assert ring.dtype == np.uint16 and set(np.unique(ring)) == set(range(16))
    assert time.dtype == np.float32 and 0.0 <= time.min() and time.max() < 0.1 and np.all(np.diff(time) >= 0)
    azimuth = np.unwrap(np.arctan2(xyz[:, 1], xyz[:, 0]))
    assert azimuth[-1] - azimuth[0] == pytest.approx(-2 * np.pi, abs=0.02)  # one clockwise turn
    r = np.linalg.norm(xyz, axis=1)
    assert r.min() >= 0.3 and r.max() <= 100.0
    i = cloud.fields["intensity"]
    assert i.dtype == np.float32 and 0.0 <= i.min() and i.max() <= 255.0
    floor = (ring < 4) & (xyz[:, 2] < -0.3)  # low beams on the floor: grazing, darker than the walls ahead
    assert np.median(i[floor]) < np.median(i[(ring == 7) | (ring == 8)])
    lost = 1.0 - len(r) / lidar.rays_per_sweep
    assert 0.005 < lost < 0.03  # 1 % dropout, no ray escapes the closed room


def test_deskewing_with_the_true_motion_makes_a_turning_scan_consistent(room, rng) -> None:
    """Raw points are in the LiDAR frame of their own time: moved with the true motion into the
    sweep-end frame, the scan placed at the sweep-end pose fits the walls; taken as they are, not."""
    sim, sc, world = room
    start = _turning_sweep(sc.base)
    cloud = _lidar(sim).scan(world, sc.base, start, rng)
    t = start + cloud.fields["time"].astype(float)
    R_i, p_i = _world_T_lidar(sim, sc.base, t)
    R_e, p_e = _world_T_lidar(sim, sc.base, np.array([start + 0.1]))
    world_p = np.einsum("nij,nj->ni", R_i, cloud.points_xyz.astype(float)) + p_i
    end_p = (world_p - p_e[0]) @ R_e[0]  # deskewed: in the LiDAR frame at sweep end
    deskewed = world.distance(end_p @ R_e[0].T + p_e[0])
    raw = world.distance(cloud.points_xyz.astype(float) @ R_e[0].T + p_e[0])
    assert _rms(deskewed) < 1.1 * SIGMA
    assert _rms(raw) > 5 * _rms(deskewed)


# ----------------------------------------------------------------------------- 2. the log


def _points_payloads(path: Path, topic: str) -> list[bytes]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [m.data for _, c, m in make_reader(f).iter_messages(topics=[topic])]


def _short(tmp_path: Path, name: str, seed: int | None = None, lidar: bool = True) -> tuple[FgquadConfig, Path]:
    config = _room({"duration_s": 1.0})
    if not lidar:
        config = config.model_copy(update={"sim": config.sim.model_copy(update={"lidar": None})})
    summary = simulate(config, tmp_path / f"{name}.mcap", seed=seed)
    return config, summary.path


def test_same_seed_same_points_different_seed_different_points(tmp_path: Path) -> None:
    config, a = _short(tmp_path, "a")
    _, b = _short(tmp_path, "b")
    _, c = _short(tmp_path, "c", seed=config.sim.seed + 1)
    pa, pb, pc = (_points_payloads(p, config.topics.points) for p in (a, b, c))
    assert len(pa) == 9  # sweeps starting at 0.1 ... 0.9 s, each ending by 1.0 s
    assert pa == pb and a.read_bytes() == b.read_bytes()
    assert all(x != y for x, y in zip(pa, pc))


def test_a_lidar_leaves_every_other_stream_unchanged(tmp_path: Path) -> None:
    """The lidar's random stream is spawned after the others: adding it changes no other byte."""
    config, with_lidar = _short(tmp_path, "with")
    _, without = _short(tmp_path, "without", lidar=False)
    from mcap.reader import make_reader

    def messages(path: Path) -> list[tuple[str, int, bytes]]:
        with open(path, "rb") as f:
            return [(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages(log_time_order=True)]

    others = [m for m in messages(with_lidar) if m[0] != config.topics.points]
    assert others == messages(without) and len(others) > 1000


def test_point_clouds_round_trip_through_the_log(tmp_path: Path, rng) -> None:
    n = 1000
    fields = {
        "intensity": rng.uniform(0, 255, n).astype(np.float32),
        "ring": rng.integers(0, 16, n).astype(np.uint16),
        "time": np.sort(rng.uniform(0, 0.1, n)).astype(np.float32),
    }
    clouds = [PointCloud(s, rng.normal(size=(n, 3)).astype(np.float32), "lidar", fields) for s in (0.1, 0.2)]
    path = tmp_path / "p.mcap"
    with LogWriter(path) as w:
        for c in clouds:
            w.write_point_cloud("/points", c, log_time_s=c.stamp_s + 0.1)
    read = [m for m in LogReader(path, required=()) if isinstance(m, PointCloud)]
    assert [m.stamp_s for m in read] == pytest.approx([0.1, 0.2], abs=1e-9)
    for c, m in zip(clouds, read):
        assert m.frame_id == "lidar" and m.points_xyz.dtype == np.float32
        np.testing.assert_array_equal(m.points_xyz, c.points_xyz)
        assert set(m.fields) == {"intensity", "ring", "time"}
        for k, v in c.fields.items():
            assert m.fields[k].dtype == v.dtype
            np.testing.assert_array_equal(m.fields[k], v)
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(path, "rb") as f:
        (_, _, _, msg), *_ = make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages()
    assert msg.point_step == 22 and msg.height == 1 and msg.is_dense and msg.width == n
    assert [(f.name, f.offset, f.datatype) for f in msg.fields] == [
        ("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("intensity", 12, 7), ("ring", 16, 4), ("time", 18, 7)
    ]  # fmt: skip


def test_simulated_scans_deskew_from_the_logged_truth(tmp_path: Path) -> None:
    """From the log alone (points, their time field and the 100 Hz ground truth, slerped), the
    scans fit the world: the stamp is the sweep start and time counts from it."""
    config = _room({"duration_s": 3.0})
    path = simulate(config, tmp_path / "r.mcap").path
    assert config.sim.world is not None
    world = build_world(config.sim.world)
    scans, poses = [], []
    for m in LogReader(path, config.topics, required=()):
        if isinstance(m, PointCloud):
            scans.append(m)
        elif isinstance(m, GroundTruthPose):
            poses.append(m)
    assert len(scans) == 29
    t = np.array([p.stamp_s for p in poses])
    slerp = Slerp(t, Rotation.from_quat([p.world_q_body_xyzw for p in poses]))
    pos = np.array([p.world_p_body for p in poses])
    base_p_lidar = np.asarray(config.robot.lidar.base_p_lidar)
    for scan in scans[-3:]:  # walking
        ts = scan.stamp_s + scan.fields["time"].astype(float)
        R = slerp(ts)
        p = np.stack([np.interp(ts, t, pos[:, i]) for i in range(3)], axis=1) + R.apply(base_p_lidar)
        d = world.distance(R.apply(scan.points_xyz.astype(float)) + p)
        assert np.sqrt(np.mean(d**2)) < 1.2 * SIGMA
        shifted = world.distance(R.apply(scan.points_xyz.astype(float)) + p + R.apply([0.05, 0.0, 0.0]))
        assert np.sqrt(np.mean(shifted**2)) > np.sqrt(np.mean(d**2)) + 0.005  # the test sees a 5 cm error


def test_the_default_scenario_writes_no_points(tmp_path: Path) -> None:
    config = load_config(SCENARIOS / "default.yaml", overrides={"sim": {"duration_s": 2.0}})
    assert config.sim.lidar is None and config.sim.world is None
    summary = simulate(config, tmp_path / "d.mcap")
    assert config.topics.points not in summary.message_counts
    assert _points_payloads(summary.path, config.topics.points) == []


# ----------------------------------------------------------------------------- 3. worlds, mounts and paths


def test_a_world_file_and_a_mesh_resolve_against_the_files_naming_them(tmp_path: Path, rng) -> None:
    from fgquad.lidar.open3d_loader import import_open3d

    o3d = import_open3d()
    (tmp_path / "worlds" / "meshes").mkdir(parents=True)
    box = o3d.geometry.TriangleMesh.create_box(2.0, 1.0, 0.5)
    assert o3d.io.write_triangle_mesh(str(tmp_path / "worlds" / "meshes" / "box.ply"), box)
    (tmp_path / "worlds" / "w.yaml").write_text("mesh: meshes/box.ply\nprimitives:\n  - {kind: floor, size_xy: [4.0, 4.0]}\n")
    (tmp_path / "s.yaml").write_text("world_file: worlds/w.yaml\nsim:\n  world:\n    mesh_reflectivity: 0.9\n  lidar: {}\n")
    config = load_config(tmp_path / "s.yaml")
    assert config.sim.world is not None and config.sim.world.mesh == str((tmp_path / "worlds" / "meshes" / "box.ply").resolve())
    assert config.sim.world.mesh_reflectivity == 0.9
    world = build_world(config.sim.world)
    assert len(world.mesh.triangles) == 12 + 2
    points, normals = world.sample_surface(5000, rng)
    assert world.distance(points).max() < 1e-4 and np.allclose(np.linalg.norm(normals, axis=1), 1.0)
    assert np.mean(points[:, 2] > 1e-6) == pytest.approx(5.0 / (16.0 + 7.0), abs=0.02)  # by area: the box's top and sides of all


def test_the_go1_carries_its_lidar_on_its_back_and_nothing_given_is_the_identity() -> None:
    from fgquad.robot import load_robot

    config = load_config(SCENARIOS / "lidar_room.yaml")
    T = load_robot(config.robot).base_T_lidar
    np.testing.assert_allclose(T[:3, 3], [0.05, 0.0, 0.12])
    np.testing.assert_allclose(T[:3, :3], np.eye(3))
    bare = load_config(overrides={"robot": {"lidar": {"base_p_lidar": None, "base_rpy_lidar": None}}})
    np.testing.assert_array_equal(load_robot(bare.robot).base_T_lidar, np.eye(4))
    turned = load_config(overrides={"robot": {"lidar": {"base_rpy_lidar": [0.0, 0.0, np.pi / 2]}}})
    np.testing.assert_allclose(load_robot(turned.robot).base_T_lidar[:2, :2], [[0, -1], [1, 0]], atol=1e-12)


@pytest.mark.parametrize("name", ["lidar_room", "lidar_mapping", "corridor"])
def test_scenario_paths_keep_clear_of_obstacles_and_stand_at_both_ends(name: str) -> None:
    config = load_config(SCENARIOS / f"{name}.yaml")
    assert config.sim.world is not None and config.sim.lidar is not None
    path, _ = make_path(config.sim.path)
    e = path.evaluate(np.linspace(0.0, path.length, 20000))
    obstacles = [p for p in config.sim.world.primitives if p.kind not in ("floor", "ceiling")]
    world = build_world(SimWorldConfig(primitives=obstacles))
    for z in (0.05, 0.3):
        assert world.distance(np.c_[e.xy, np.full(len(e.xy), z)]).min() >= 0.7
    scenario = Simulator(config).build_scenario()
    assert config.sim.standing_s >= 3.0 and scenario.schedule.end_s + 2.5 < config.sim.duration_s
    # heading, position and curvature continuous along the whole path (segment joins included)
    ds = path.length / (len(e.xy) - 1)
    assert np.abs(np.diff(e.xy, axis=0)).max() <= ds * 1.0001
    assert np.abs(np.diff(e.heading)).max() < 3 * ds / 0.3
    assert np.abs(np.diff(e.heading_s)).max() <= 1.01 * np.abs(e.heading_ss).max() * ds + 1e-12  # no jump at a join


def test_a_sequence_turns_each_segment_to_the_heading_it_starts_with() -> None:
    config = load_config(SCENARIOS / "lidar_room.yaml")
    path, _ = make_path(config.sim.path)
    square_m = path.length - make_path(config.sim.path.model_copy(update={"kind": "figure_eight", "segments": [], "laps": 1.0}))[0].length
    e = path.evaluate(np.array([0.0, square_m, path.length]))
    np.testing.assert_allclose(e.xy, np.tile(config.sim.path.origin_xy, (3, 1)), atol=1e-9)  # both laps close
    np.testing.assert_allclose(e.heading, [0.0, 4 * np.pi, 4 * np.pi], atol=1e-9)
