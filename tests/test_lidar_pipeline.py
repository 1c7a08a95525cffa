"""The LiDAR as a user meets it: ``fgquad map``, ``compare --map`` with variants and the
``kiss_icp`` peer, a LiDAR outage, and logs without a LiDAR."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

from fgquad.cli import main
from fgquad.config import load_config
from fgquad.sim import simulate
from fgquad.sim.world import build_world

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
MAPPING = CONFIGS / "scenarios" / "lidar_mapping.yaml"
ROOM = CONFIGS / "scenarios" / "lidar_room.yaml"
MAPPING_START = np.array([0.0, -3.0, 0.0])  # lidar_mapping's start in the sim world (its world frame's origin, on the floor)


@pytest.fixture(scope="module")
def mapping_log(tmp_path_factory) -> Path:
    """14 s of lidar_mapping: 2 s standing, then the first metres of the loop."""
    log = tmp_path_factory.mktemp("mapping") / "M.mcap"
    simulate(load_config(MAPPING, {"sim": {"duration_s": 14.0, "standing_s": 2.0}}), log)
    return log


@pytest.mark.slow
def test_fgquad_map_builds_a_map_on_the_world_surfaces(mapping_log, tmp_path, capsys):
    out = tmp_path / "map.ply"
    assert main(["map", str(mapping_log), "--config", str(MAPPING), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "points, extent x" in printed and "scans/s" in printed
    # in a room every scan but the first anchors to the map before it (none is degenerate; a test on
    # the whole Hessian's eigenvalues once left half of them at their drifting smoothed pose)
    placed, anchored = (int(x) for x in re.search(r"; (\d+) of \d+ scans \((\d+) anchored", printed).groups())
    assert anchored >= 0.95 * placed - 1, printed
    from fgquad.lidar.registration import load_points

    points = load_points(out)
    assert len(points) > 20_000
    config = load_config(MAPPING)
    distance = build_world(config.sim.world).distance(points + MAPPING_START)
    # the VLP-16's range noise is 3 cm: a map point is a noisy return, placed at the smoothed pose
    assert np.percentile(distance, 50) < 0.04 and np.percentile(distance, 90) < 0.10
    lo, hi = points.min(axis=0) + MAPPING_START, points.max(axis=0) + MAPPING_START
    assert lo[0] > -6.5 and hi[0] < 6.5 and lo[1] > -4.5 and hi[1] < 4.5 and hi[2] < 3.3  # the 12 m x 8 m x 3 m room


def test_fgquad_map_needs_points_and_a_map_suffix(tmp_path, capsys):
    log = tmp_path / "plain.mcap"
    simulate(load_config(CONFIGS / "scenarios" / "default.yaml", {"sim": {"duration_s": 3.0}}), log)
    assert main(["map", str(log), "--out", str(tmp_path / "map.ply")]) == 2
    assert "no point clouds" in capsys.readouterr().err
    assert main(["map", str(log), "--out", str(tmp_path / "map.txt")]) == 2
    assert ".ply or .pcd" in capsys.readouterr().err


@pytest.fixture(scope="module")
def room_with_map(tmp_path_factory) -> tuple[Path, Path]:
    """12 s of lidar_room (1.5 s standing) and a map of the world's surfaces in the sim world frame."""
    d = tmp_path_factory.mktemp("room")
    config = load_config(ROOM, {"sim": {"duration_s": 12.0, "standing_s": 1.5}})
    log = d / "L.mcap"
    simulate(config, log)
    points, _ = build_world(config.sim.world).sample_surface(300_000, np.random.default_rng(3))
    np.savetxt(d / "map.xyz", points, fmt="%.5f")
    return log, d / "map.xyz"


def _room_yaml(tmp: Path, **extra: object) -> Path:
    """lidar_room.yaml with its start given in a map of the sim world (the run starts at (0, -0.9))."""
    import yaml

    data = yaml.safe_load(ROOM.read_text())
    data["robot_file"] = str(CONFIGS / "robots" / "go1.yaml")
    data["world_file"] = str(CONFIGS / "worlds" / "lab.yaml")
    data["lidar"] = {"init_map_T_base": [0.0, -0.9, 0.30, 0.0, 0.0, 0.0], "latency_s": 0.05, **extra}
    path = tmp / "room.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.mark.slow
def test_compare_with_a_map_scores_the_variants_and_kiss_icp(room_with_map, tmp_path, capsys):
    log, map_path = room_with_map
    out = tmp_path / "out"
    names = "ekf,graph,ekf_proprio,graph_proprio,kiss_icp"
    assert main(["compare", str(log), "--config", str(_room_yaml(tmp_path)), "--map", str(map_path),
                 "--estimators", names, "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())["estimators"]
    for name in names.split(","):
        assert "ate_rmse_m" in metrics[name], name
    # with LiDAR the yaw is held by the map; proprioception alone drifts
    for name in ("ekf", "graph"):
        assert metrics[name]["rmse_rpy_deg"]["yaw"] < metrics[f"{name}_proprio"]["rmse_rpy_deg"]["yaw"], name
        assert metrics[name]["ate_max_m"] < 0.03, name
    assert metrics["kiss_icp"]["ate_rmse_m"] < 0.15  # LiDAR-only odometry on 12 s: a sanity bound, not a target
    summary = json.loads((out / "summary.json").read_text())["estimators"]
    lidar = summary["ekf"]["summary"]["lidar"]
    assert lidar["lidar_poses"] > 50 and lidar["map_init_given"] == 1


@pytest.mark.slow
def test_a_lidar_outage_falls_back_to_the_legs_and_converges_again(tmp_path):
    """A 3 s outage at 5 s: the estimators run on through it; 2 s after the return the
    position error is back within 2 cm of the truth."""
    from fgquad import pipeline

    config = load_config(_room_yaml(tmp_path), {"sim": {"duration_s": 14.0, "standing_s": 1.5, "lidar": {"outages": [[5.0, 3.0]]}}})
    log = tmp_path / "D.mcap"
    simulate(config, log)
    points, _ = build_world(config.sim.world).sample_surface(300_000, np.random.default_rng(3))
    np.savetxt(tmp_path / "map.xyz", points, fmt="%.5f")
    config = load_config(_room_yaml(tmp_path, map=str(tmp_path / "map.xyz")))
    pipeline.compare(log, config, ["ekf", "graph"], tmp_path / "out")
    truth = np.loadtxt(tmp_path / "out" / "ground_truth.tum")
    start = np.array([0.0, -0.9, 0.0])
    for name in ("ekf", "graph"):
        est = np.loadtxt(tmp_path / "out" / f"{name}.tum")
        stamps = est[:, 0]
        assert stamps.max() > 13.0 and np.all(np.diff(stamps) > 0), name  # outputs all through the outage
        err = np.linalg.norm(est[:, 1:3] + start[:2] - np.stack([np.interp(stamps, truth[:, 0], truth[:, k]) for k in (1, 2)], 1), axis=1)
        after = (stamps > 10.0) & (stamps < 13.5)
        assert err[after].max() < 0.02, (name, err[after].max())


def test_kiss_icp_is_not_run_on_a_log_without_points(tmp_path, caplog):
    from fgquad import pipeline

    log = tmp_path / "plain.mcap"
    config = load_config(CONFIGS / "scenarios" / "default.yaml", {"sim": {"duration_s": 4.0}})
    simulate(config, log)
    out = pipeline.run(log, config, ["ekf", "kiss_icp"])
    assert "kiss_icp" not in out.results and "ekf" in out.results
    assert any("kiss_icp not run" in r.message for r in caplog.records)


@pytest.mark.slow
def test_without_a_start_the_run_is_located_by_global_registration(room_with_map, tmp_path):
    """No ``init_map_T_base``: the first scans are located by FPFH + RANSAC; the run then
    localises as with a given start (the same bounds as the compare test above)."""
    from fgquad import pipeline

    log, map_path = room_with_map
    config = load_config(_room_yaml(tmp_path, map=str(map_path)), {"lidar": {"init_map_T_base": None}})
    assert config.lidar.init_map_T_base is None
    out = tmp_path / "out"
    metrics = pipeline.compare(log, config, ["ekf", "graph"], out)["estimators"]
    lidar = json.loads((out / "summary.json").read_text())["estimators"]["ekf"]["summary"]["lidar"]
    assert lidar.get("map_init_global") == 1 and lidar["lidar_poses"] > 50
    for name in ("ekf", "graph"):
        assert metrics[name]["ate_max_m"] < 0.03 and metrics[name]["rmse_rpy_deg"]["yaw"] < 0.3, name
