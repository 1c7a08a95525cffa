"""fgquad sweep: grid expansion and naming, grids that extend others, cell durations, failing cells reported by name,
and a tiny sweep end to end on a local Dask cluster (two cells, ekf and graph)."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import psutil
import pytest
import yaml
from conftest import CONFIGS

from fgquad.config import deep_merge
from fgquad.sim.path import make_path
from fgquad.sim.simulator import RAMP_S, Simulator
from fgquad.sweep import GridError, load_grid, run_sweep
from fgquad.sweep.cell import cell_config, walking_duration_s

SCENARIOS = CONFIGS / "scenarios"
TINY = {"sim": {"standing_s": 1.0, "path": {"kind": "straight", "size_m": 0.6, "laps": 1.0}}}


def write_grid(folder: Path, grid: dict) -> Path:
    path = folder / "grid.yaml"
    path.write_text(yaml.safe_dump(grid, sort_keys=False))
    return path


# ----------------------------------------------------------------------------- the grid


def test_the_axes_expand_in_order_into_named_cells_with_merged_overrides(tmp_path):
    grid = write_grid(tmp_path, {
        "base": str(SCENARIOS / "default.yaml"),
        "overrides": {"sim": {"path": {"size_m": 2.0, "laps": 1.0}}},
        "axes": {
            "robot": {"go1": {}, "a1": {"robot_file": str(CONFIGS / "robots" / "a1.yaml")},
                      "solo12": {"scenario": str(SCENARIOS / "default_solo12.yaml")}},
            "speed": {"0.2": {"sim": {"path": {"speed_mps": 0.2}}}, "0.5": {"sim": {"path": {"speed_mps": 0.5}}}},
        },
        "seed": [0, 3],
        "rules": [{"when": {"robot": "a1", "speed": ["0.5"]}, "set": {"sim": {"path": {"speed_mps": 0.45}}}}],
        "logs": [{"name": "lap", "log": "{data}/go1_square/go1_square.mcap", "config": str(CONFIGS / "go1_square.yaml")}],
    })
    g = load_grid(grid)
    assert g.axis_names == ["robot", "speed", "seed"]
    assert [c.name for c in g.cells[:4]] == ["go1-0.2-seed0", "go1-0.2-seed3", "go1-0.5-seed0", "go1-0.5-seed3"]
    assert len(g.cells) == 3 * 2 * 2 + 1 and g.cells[-1].name == "lap"
    by_name = {c.name: c for c in g.cells}
    assert by_name["a1-0.2-seed3"].labels == {"robot": "a1", "speed": "0.2", "seed": "3"}

    a1 = cell_config(by_name["a1-0.5-seed3"])
    assert a1.robot.name == "a1" and a1.sim.seed == 3
    assert a1.sim.path.speed_mps == 0.45  # the rule, after the axes
    assert a1.sim.path.size_m == 2.0 and a1.sim.path.laps == 1.0  # the grid's overrides stay under the axes
    assert cell_config(by_name["a1-0.2-seed0"]).sim.path.speed_mps == 0.2
    solo = cell_config(by_name["solo12-0.2-seed0"])
    assert solo.robot.name == "solo12" and solo.sim.foot_sensors.full_scale == 114.0  # its own scenario's sensors
    assert cell_config(by_name["go1-0.2-seed0"]).robot.name == "go1"
    lap = by_name["lap"]
    assert lap.log.endswith("go1_square/go1_square.mcap") and "{data}" not in lap.log and not lap.auto_duration


@pytest.mark.parametrize(("grid", "needle"), [
    ({"axes": {"robot": {"go1": {}}}, "estimator": ["ekf"]}, "estimator: unknown key"),
    ({"axes": {"robot": {"go 1": {}}}}, "label 'go 1'"),
    ({"axes": {"robot": {"go1": {}}}, "rules": [{"when": {"robot": "a1"}, "set": {}}]}, "no value 'a1'"),
    ({"axes": {"robot": {"go1": {}}}, "logs": [{"name": "go1", "log": "x.mcap"}]}, "two cells are named 'go1'"),
])
def test_a_bad_grid_is_one_error_naming_what_is_wrong(tmp_path, grid, needle):
    with pytest.raises(GridError, match=needle):
        load_grid(write_grid(tmp_path, grid))



def write_yaml(path: Path, data: dict) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def test_extends_merges_the_file_over_its_base_dicts_by_key_and_lists_whole(tmp_path):
    write_yaml(tmp_path / "root.yaml", {
        "estimators": ["ekf", "graph", "batch"],
        "overrides": {"sim": {"path": {"size_m": 2.0, "laps": 1.0}, "imu": {"gyro_noise": 1e-3}}},
        "axes": {"speed": {"slow": {"sim": {"path": {"speed_mps": 0.2}}}, "fast": {"sim": {"path": {"speed_mps": 0.5}}}}},
        "seed": [0, 1],
        "rules": [{"when": {"speed": "fast"}, "set": {"sim": {"gait": {"swing_s": 0.25}}}}],
        "logs": [{"name": "lap", "log": "{data}/go1_square/go1_square.mcap"}],
    })
    write_yaml(tmp_path / "mid.yaml", {"extends": "root.yaml", "estimators": ["ekf"], "seed": 3,
                                       "overrides": {"sim": {"imu": {"gyro_noise": 1e-4}}}})
    g = load_grid(write_yaml(tmp_path / "top.yaml", {
        "extends": "mid.yaml",  # a chain: top over mid over root
        "axes": {"speed": {"fast": {"sim": {"path": {"speed_mps": 0.6}}}, "medium": {"sim": {"path": {"speed_mps": 0.35}}}}},
        "rules": [],
        "logs": [],  # the base's real logs dropped
    }))
    assert g.config.estimators == ["ekf"] and g.config.seed == [3]  # a list given replaces the base's
    assert g.axis_names == ["speed", "seed"]
    assert [c.name for c in g.cells] == ["slow-seed3", "fast-seed3", "medium-seed3"]  # an axis merges value by value
    by_name = {c.name: c for c in g.cells}
    assert by_name["fast-seed3"].overrides == {"sim": {"path": {"size_m": 2.0, "laps": 1.0, "speed_mps": 0.6},
                                                       "imu": {"gyro_noise": 1e-4}, "seed": 3}}  # no rule left
    assert load_grid(tmp_path / "mid.yaml").cells[-1].name == "lap"  # mid keeps root's log and rules
    assert load_grid(tmp_path / "mid.yaml").cells[1].overrides["sim"]["gait"] == {"swing_s": 0.25}


def test_a_base_grids_paths_stay_relative_to_its_own_folder(tmp_path):
    robot = {"name": "tiny", "urdf": "tiny.urdf"}
    write_yaml(tmp_path / "base" / "robots" / "tiny.yaml", robot)
    write_yaml(tmp_path / "other" / "robots" / "tiny.yaml", {**robot, "name": "other_tiny"})
    write_yaml(tmp_path / "base" / "grid.yaml", {
        "base": "scenario.yaml",
        "overrides": {"robot_file": "robots/tiny.yaml"},
        "axes": {"robot": {"go1": {"scenario": "go1.yaml"}, "tiny": {"robot_file": "robots/tiny.yaml"}}},
        "logs": [{"name": "lap", "log": "lap.mcap", "config": "lap.yaml", "overrides": {"robot_file": "robots/tiny.yaml"}},
                 {"name": "shared", "log": "{data}/go1_square/go1_square.mcap"}],
    })
    g = load_grid(write_yaml(tmp_path / "other" / "grid.yaml", {
        "extends": "../base/grid.yaml",
        "axes": {"robot": {"mine": {"scenario": "mine.yaml"}}},
        "rules": [{"when": {"robot": "mine"}, "set": {"robot_file": "robots/tiny.yaml"}}],  # the extending file's own
    }))
    base, other = tmp_path / "base", tmp_path / "other"
    go1, tiny, mine, lap, shared = g.cells
    assert go1.scenario == str(base / "go1.yaml") and tiny.scenario == str(base / "scenario.yaml")
    assert mine.scenario == str(other / "mine.yaml")
    assert go1.overrides["robot"] == {"name": "tiny", "urdf": str(base / "robots" / "tiny.urdf")}
    assert mine.overrides["robot"]["name"] == "other_tiny"
    assert (lap.log, lap.scenario) == (str(base / "lap.mcap"), str(base / "lap.yaml")) and lap.overrides["robot"]["name"] == "tiny"
    assert shared.log.endswith("go1_square/go1_square.mcap") and "{data}" not in shared.log and "base" not in shared.log



def test_a_grid_loaded_by_a_relative_path_keeps_each_files_paths_relative_to_that_file(tmp_path, monkeypatch):
    write_yaml(tmp_path / "sweeps" / "base" / "robots" / "tiny.yaml", {"name": "tiny", "urdf": "urdf/tiny.urdf"})
    write_yaml(tmp_path / "sweeps" / "base" / "grid.yaml", {"base": "scenario.yaml",
                                                             "axes": {"robot": {"tiny": {"robot_file": "robots/tiny.yaml"}}}})
    write_yaml(tmp_path / "sweeps" / "top" / "grid.yaml", {"extends": "../base/grid.yaml",
                                                            "logs": [{"name": "lap", "log": "lap.mcap", "config": "lap.yaml"}]})
    (tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(tmp_path / "elsewhere")  # neither grid's folder
    tiny, lap = load_grid(Path("..") / "sweeps" / "top" / "grid.yaml").cells
    base, top = tmp_path / "sweeps" / "base", tmp_path / "sweeps" / "top"
    assert tiny.scenario == str(base / "scenario.yaml")
    assert tiny.overrides == {"robot": {"name": "tiny", "urdf": str(base / "robots" / "urdf" / "tiny.urdf")}}
    assert (lap.log, lap.scenario) == (str(top / "lap.mcap"), str(top / "lap.yaml"))


def test_a_grid_built_in_memory_takes_relative_paths_against_the_working_directory(tmp_path, monkeypatch):
    from fgquad.sweep.grid import GridConfig, expand

    write_yaml(tmp_path / "robots" / "tiny.yaml", {"name": "tiny", "urdf": "tiny.urdf"})
    monkeypatch.chdir(tmp_path)
    grid = GridConfig.model_validate({"base": "scenario.yaml", "overrides": {"robot_file": "robots/tiny.yaml"},
                                      "axes": {"robot": {"tiny": {}}}})
    (cell,) = expand(grid)
    assert cell.overrides == {"robot": {"name": "tiny", "urdf": str(tmp_path / "robots" / "tiny.urdf")}}
    assert cell.scenario == "scenario.yaml"  # read by load_config, from the working directory
    assert grid.overrides == {"robot_file": "robots/tiny.yaml"}  # the grid itself is not changed


def test_an_unreadable_robot_file_is_a_grid_error_naming_it(tmp_path):
    grid = write_grid(tmp_path, {"axes": {"robot": {"tiny": {"robot_file": "robots/none.yaml"}}}})
    with pytest.raises(GridError, match=r"robot_file: config file not found: .*robots/none\.yaml"):
        load_grid(grid)

@pytest.mark.parametrize(("files", "needle"), [
    ({"a.yaml": {"extends": "b.yaml"}, "b.yaml": {"extends": "a.yaml"}}, r"extends makes a cycle: .*a\.yaml -> .*b\.yaml -> .*a\.yaml"),
    ({"a.yaml": {"extends": "a.yaml"}}, r"extends makes a cycle: .*a\.yaml -> .*a\.yaml"),
    ({"a.yaml": {"extends": "none.yaml"}}, r"grid file not found: .*none\.yaml \(extended by .*a\.yaml\)"),
    ({"a.yaml": {"extends": "b.yaml"}, "b.yaml": {"axes": {"robot": {"go1": {}}}, "estimator": ["ekf"]}},
     r"b\.yaml: estimator: unknown key \(extended by .*a\.yaml\)"),
    ({"a.yaml": {"extends": ["b.yaml"]}}, r"a\.yaml: extends: the path of another grid file"),
])
def test_an_extends_cycle_or_a_bad_base_is_one_error_naming_the_files(tmp_path, files, needle):
    for name, grid in files.items():
        write_yaml(tmp_path / name, grid)
    with pytest.raises(GridError, match=needle):
        load_grid(tmp_path / "a.yaml")


def test_the_good_gyro_grid_is_the_standard_simulated_cells_with_a_better_gyro():
    standard = load_grid(CONFIGS / "sweeps" / "standard.yaml")
    good = load_grid(CONFIGS / "sweeps" / "good_gyro.yaml")
    gyro = {"sim": {"imu": {"gyro_noise": 1.0e-4}}, "imu_noise": {"gyro_noise": 1.0e-4}}
    simulated = [c for c in standard.cells if c.log is None]
    assert len(simulated) == 72 and len(standard.cells) == 73
    assert good.cells == [dataclasses.replace(c, overrides=deep_merge(c.overrides, gyro)) for c in simulated]
    assert good.config.estimators == ["ekf", "graph", "batch"] and good.axis_names == standard.axis_names

def test_a_cell_lasts_its_standing_its_path_at_its_speed_its_last_steps_and_a_tail(tmp_path):
    grid = write_grid(tmp_path, {
        "base": str(SCENARIOS / "default.yaml"),
        "overrides": {"sim": {"path": {"size_m": 2.0, "laps": 1.0}}},
        "duration": {"tail_s": 1.5},
        "axes": {"speed": {"0.2": {"sim": {"path": {"speed_mps": 0.2}}}, "0.6": {"sim": {"path": {"speed_mps": 0.6}}},
                           "fixed": {"sim": {"duration_s": 9.0}}}},
    })
    g = load_grid(grid)
    slow, fast, fixed = (cell_config(c, g.config.duration.tail_s) for c in g.cells)
    length_m = make_path(slow.sim.path)[0].length
    assert 7.0 < length_m < 8.0  # one lap of a 2 m square, corners rounded
    cycle_s = slow.sim.gait.swing_s + slow.sim.gait.stance_s
    assert slow.sim.duration_s == pytest.approx(2.0 + length_m / 0.2 + RAMP_S + 2 * cycle_s + 1.5, abs=1e-3)
    assert fast.sim.duration_s == pytest.approx(2.0 + length_m / 0.6 + RAMP_S + 2 * cycle_s + 1.5, abs=1e-3)
    assert fixed.sim.duration_s == 9.0  # a cell that sets its duration keeps it
    # the robot is done walking, every foot down, tail_s before the log ends
    for config in (slow, fast):
        schedule = Simulator(config).build_scenario().schedule
        assert schedule.end_s <= config.sim.duration_s - 1.5 + 1e-6
        assert walking_duration_s(config, 0.0) >= schedule.end_s - 1e-6


# ----------------------------------------------------------------------------- running


def _children() -> set[int]:
    """This process's live children, but multiprocessing's resource tracker (one per parent, for its whole
    life). A child that exits while it is listed (a zombie not yet reaped, or gone) has not been left behind."""
    out = set()
    for p in psutil.Process().children(recursive=True):
        try:
            if p.status() != psutil.STATUS_ZOMBIE and "resource_tracker" not in " ".join(p.cmdline()):
                out.add(p.pid)
        except (psutil.ZombieProcess, psutil.NoSuchProcess):
            continue
    return out


def test_failed_cells_are_reported_by_name_and_the_others_complete(tmp_path):
    grid = write_grid(tmp_path, {
        "base": str(SCENARIOS / "default.yaml"),
        "estimators": ["ekf"],
        "overrides": TINY,
        "duration": {"tail_s": 0.5},
        "axes": {"speed": {
            "0.4": {"sim": {"path": {"speed_mps": 0.4}}},
            "high": {"sim": {"gait": {"step_height_m": 0.5}}},  # feet lifted beyond the legs: the simulator's IK fails
            "bad": {"sim": {"path": {"speed_mps": -1.0}}},  # no such config: fails on the driver
        }},
    })
    before = _children()
    seen: list[tuple[str, str, int, int]] = []
    result = run_sweep(grid, tmp_path / "out", workers=1, on_result=lambda r, done, total: seen.append((r.name, r.status, done, total)))
    assert sorted((name, status) for name, status, _, _ in seen) == [("0.4", "ok"), ("bad", "failed"), ("high", "failed")]
    assert [done for _, _, done, _ in seen] == [1, 2, 3] and {t for *_, t in seen} == {3}
    errors = {r.name: r.error for r in result.failed}
    assert set(errors) == {"high", "bad"}
    assert errors["high"].split(":")[0] in ("RobotError", "ReachError") and "inverse kinematics" in errors["high"]
    assert errors["bad"].startswith("ConfigError") and "speed_mps" in errors["bad"]
    out = tmp_path / "out"
    assert json.loads((out / "cells" / "0.4" / "metrics.json").read_text())["estimators"]["ekf"]["ate_rmse_m"] < 0.05
    assert json.loads((out / "cells" / "high" / "cell.json").read_text())["status"] == "failed"
    assert "Traceback" in (out / "cells" / "high" / "error.txt").read_text()
    table = list(csv.DictReader((out / "summary.csv").open()))
    assert [(r["cell"], r["status"]) for r in table] == [("0.4", "ok"), ("high", "failed"), ("bad", "failed")]
    md = (out / "summary.md").read_text()
    assert "**high**: R" in md and "**bad**: ConfigError" in md
    assert not (_children() - before)  # the cluster's processes are gone


def _dies_on_crash(name, config, log, estimators, keep_logs):
    """A cell job whose worker dies outright on the cell named "crash" (as a segfault would)."""
    import os

    from fgquad.sweep.cell import CellResult

    if name == "crash":
        os._exit(3)
    return CellResult(name, "ok")


def test_a_cell_that_kills_its_worker_fails_by_name_and_the_others_complete():
    from fgquad.sweep.engine import cluster, map_cells

    jobs = [(name, {}, None, 1.0) for name in ("crash", "a", "b", "c")]  # with one worker, the others wait behind it
    with cluster(workers=1) as client:
        results = {r.name: r for r in map_cells(client, jobs, ["ekf"], False, job=_dies_on_crash)}
    assert {n: r.status for n, r in results.items()} == {"a": "ok", "crash": "failed", "b": "ok", "c": "ok"}
    assert results["crash"].error.startswith("KilledWorker: the worker process died running this cell")


def test_a_sweep_runs_on_the_scheduler_at_an_address(tmp_path):
    from dask.distributed import LocalCluster

    grid = write_grid(tmp_path, {"base": str(SCENARIOS / "default.yaml"), "estimators": ["ekf"], "overrides": TINY,
                                 "duration": {"tail_s": 0.5}, "axes": {"robot": {"go1": {}}}})
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        result = run_sweep(grid, tmp_path / "out", address=cluster.scheduler_address)
        assert len(cluster.scheduler.workers) == 1  # still up: the sweep leaves a cluster it did not start alone
    assert [(r.name, r.status) for r in result.results] == [("go1", "ok")]
    assert (tmp_path / "out" / "cells" / "go1" / "metrics.json").is_file()  # the worker's files, written by the driver


def test_an_unknown_estimator_stops_the_sweep_before_any_work(tmp_path):
    from fgquad.errors import EstimatorError

    grid = write_grid(tmp_path, {"base": str(SCENARIOS / "default.yaml"), "estimators": ["ekf", "grahp"],
                                 "axes": {"robot": {"go1": {}}}})
    with pytest.raises(EstimatorError, match="grahp"):
        run_sweep(grid, tmp_path / "out", workers=1)
    assert not (tmp_path / "out" / "summary.csv").exists()


def test_the_smoke_sweep_end_to_end_from_the_command_line(tmp_path):
    out = tmp_path / "sweep"
    proc = subprocess.run([sys.executable, "-m", "fgquad", "sweep", str(CONFIGS / "sweeps" / "smoke.yaml"), "--out", str(out),
                           "--workers", "2"], check=False, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "2 cells, 0 failed" in proc.stdout and "graph" in proc.stdout
    table = list(csv.DictReader((out / "summary.csv").open()))
    cells = {r["cell"] for r in table}
    assert cells == {"go1-0.4", "solo12-0.4"}
    for row in table:
        assert row["status"] == "ok" and row["robot"] in ("go1", "solo12") and row["speed"] == "0.4"
        assert 0.0 < float(row["ate_rmse_m"]) < 0.03 and abs(float(row["end_yaw_deg"])) < 3.0
        assert float(row["speed_mps"]) == 0.4 and 0.9 < float(row["path_m"]) < 1.3
        if row["estimator"] in ("ekf", "graph"):
            assert 0.0 < float(row["nees_position"]) < 30.0 and math.isfinite(float(row["nees_orientation"]))
            assert float(row["realtime_factor"]) > 1.0
    assert {r["estimator"] for r in table} >= {"ekf", "graph"}
    assert {r["le_ekf"] for r in table if r["estimator"] == "graph"} <= {"True", "False"}
    for cell in cells:
        metrics = json.loads((out / "cells" / cell / "metrics.json").read_text())
        assert set(metrics["estimators"]) >= {"ekf", "graph"} and metrics["failed"] == {}
        assert (out / "cells" / cell / "config.yaml").is_file() and not (out / "cells" / cell / "log.mcap").exists()
    md = (out / "summary.md").read_text()
    assert "| go1-0.4 |" in md and "graph ≤ ekf" in md and "![ate_heatmap](ate_heatmap.png)" in md
    for png in ("ate_heatmap.png", "end_yaw_heatmap.png", "ate_by_axes.png", "end_yaw_by_axes.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and (out / png).stat().st_size > 5000


def test_a_missing_grid_is_one_line(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "fgquad", "sweep", str(tmp_path / "none.yaml"), "--out", str(tmp_path / "o")],
                          check=False, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and proc.stderr.strip().splitlines() == [f"fgquad: error: grid file not found: {tmp_path / 'none.yaml'}"]


@pytest.mark.parametrize("grid", sorted(p.name for p in (CONFIGS / "sweeps").glob("*.yaml")))
def test_every_shipped_grid_expands_into_valid_cells(grid):
    """Each grid in configs/sweeps loads, its cells have unique names and every cell's config validates
    (a robot, a gait and a duration the simulator accepts), without running anything."""
    g = load_grid(CONFIGS / "sweeps" / grid)
    names = [c.name for c in g.cells]
    assert names and len(set(names)) == len(names)
    for c in g.cells:
        if c.log is None:
            cfg = cell_config(c)
            assert cfg.sim.duration_s > cfg.sim.standing_s
