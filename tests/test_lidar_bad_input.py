"""Bad LiDAR input: unreadable point clouds are skipped and counted (log and CDR paths), a bad map is one
error line before any estimator runs, and scans that do not register are counted while the estimators go on."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest
from conftest import CONFIGS

from fgquad.config import load_config
from fgquad.io import schemas
from fgquad.io.reader import LogReader
from fgquad.io.writer import LogWriter
from fgquad.measurements import ImuSample, PointCloud
from fgquad.sim import simulate

ROOM = CONFIGS / "scenarios" / "lidar_room.yaml"
F32, U8 = 7, 2  # PointField datatypes


def _cloud_msg(stamp_s: float, fields: list[tuple[str, int, int]], point_step: int, data: bytes, n: int) -> dict:
    ns = round(stamp_s * 1e9)
    return {
        "header": {"stamp": {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}, "frame_id": "lidar"},
        "height": 1, "width": n,
        "fields": [{"name": name, "offset": off, "datatype": dt, "count": 1} for name, off, dt in fields],
        "is_bigendian": False, "point_step": point_step, "row_step": point_step * n, "data": data, "is_dense": False,
    }


def _xyz(points: np.ndarray) -> bytes:
    return np.ascontiguousarray(points, dtype="<f4").tobytes()


XYZ = [("x", 0, F32), ("y", 4, F32), ("z", 8, F32)]

BAD_CLOUDS = {  # name: (fields, point_step, data, width), the counter key
    "no_xyz_fields": ([("a", 0, F32), ("b", 4, F32), ("c", 8, F32)], 12, _xyz(np.ones((5, 3))), 5),
    "unknown_datatype": ([*XYZ, ("intensity", 12, 42)], 16, bytes(16 * 5), 5),
    "empty": ([], 0, b"", 0),
    "truncated_data": (XYZ, 12, _xyz(np.ones((3, 3))), 5),
    "bad_layout": ([*XYZ, ("ring", 12, F32)], 14, bytes(14 * 5), 5),  # a float32 at 12 in a 14-byte point
    "no_finite_points": (XYZ, 12, _xyz(np.full((4, 3), np.nan)), 4),
}


def _write_log(path: Path, good_points: np.ndarray) -> None:
    """IMU at 100 Hz for 1 s; at 0.1 s ... one bad cloud of each kind, then a good one with NaN points."""
    with LogWriter(path) as w:
        for k in range(100):
            w.write_imu("/imu", ImuSample(0.01 * k + 0.005, np.zeros(3), np.array([0.0, 0.0, 9.81])))
        for k, (fields, step, data, n) in enumerate(BAD_CLOUDS.values()):
            w.write_raw("/points", schemas.POINT_CLOUD2, _cloud_msg(0.1 * (k + 1), fields, step, data, n), 0.1 * (k + 1))
        w.write_raw("/points", schemas.POINT_CLOUD2, _cloud_msg(0.9, XYZ, 12, _xyz(good_points), len(good_points)), 0.9)


@pytest.fixture
def good_points(rng) -> np.ndarray:
    points = rng.normal(size=(50, 3))
    points[[3, 17, 40]] = [np.nan, 0.0, 0.0], [0.0, np.inf, 0.0], [0.0, 0.0, -np.inf]
    return points


def test_unreadable_point_clouds_are_skipped_counted_and_warned_about_once(tmp_path, good_points, caplog):
    log = tmp_path / "bad.mcap"
    _write_log(log, good_points)
    reader = LogReader(log, required=("imu",))
    with caplog.at_level(logging.WARNING, logger="fgquad.io.reader"):
        measurements = list(reader)
    clouds = [m for m in measurements if isinstance(m, PointCloud)]
    assert len(clouds) == 1 and clouds[0].stamp_s == pytest.approx(0.9)
    finite = np.all(np.isfinite(good_points), axis=1)
    np.testing.assert_array_equal(clouds[0].points_xyz, good_points[finite].astype(np.float32))
    assert sum(isinstance(m, ImuSample) for m in measurements) == 100  # the stream went on
    stats = reader.stats.as_dict()
    assert stats["skipped_point_clouds"] == dict.fromkeys(BAD_CLOUDS, 1)
    assert stats["dropped_nonfinite_points"] == 3
    warnings = [r for r in caplog.records if r.levelno == logging.WARNING and "point cloud" in r.getMessage()]
    assert len(warnings) == 1 and "skipped_point_clouds" in warnings[0].getMessage()


def test_the_cdr_path_skips_the_same_clouds(tmp_path, good_points):
    from fgquad.config import TopicsConfig
    from fgquad.online import CdrDecoder, read_raw

    log = tmp_path / "bad.mcap"
    _write_log(log, good_points)
    decoder = CdrDecoder(TopicsConfig(), ())
    out = [decoder.decode(m.topic, m.ros_type, m.data) for m in read_raw(log, TopicsConfig(), ()) if m.topic == "/points"]
    assert [m is not None for m in out] == [False] * len(BAD_CLOUDS) + [True]
    assert len(out[-1].points_xyz) == 47
    stats = decoder._convert.stats.as_dict()
    assert stats["skipped_point_clouds"] == dict.fromkeys(BAD_CLOUDS, 1) and stats["dropped_nonfinite_points"] == 3


def test_undecodable_point_cloud_bytes_are_skipped(tmp_path):
    """Bytes on /points that do not decode as a PointCloud2 (a cut message): skipped and counted, the run goes on."""
    log = tmp_path / "cut.mcap"
    with LogWriter(log) as w:
        w.write_imu("/imu", ImuSample(0.01, np.zeros(3), np.array([0.0, 0.0, 9.81])))
        w.write_raw("/points", schemas.POINT_CLOUD2, _cloud_msg(0.02, XYZ, 12, _xyz(np.ones((2, 3))), 2), 0.02)
        w.write_encoded("/points", schemas.POINT_CLOUD2, b"\x00\x01\x00\x00" + b"\x07" * 10, 0.03)
        w.write_imu("/imu", ImuSample(0.04, np.zeros(3), np.array([0.0, 0.0, 9.81])))
    reader = LogReader(log, required=("imu",))
    out = list(reader)
    assert [type(m).__name__ for m in out] == ["ImuSample", "PointCloud", "ImuSample"]
    assert reader.stats.skipped_point_clouds == {"undecodable": 1}


# ----------------------------------------------------------------------------- maps


@pytest.fixture(scope="module")
def room_log(tmp_path_factory) -> Path:
    log = tmp_path_factory.mktemp("room") / "room.mcap"
    simulate(load_config(ROOM, {"sim": {"duration_s": 3.0, "standing_s": 1.0}}), log)
    return log


def _bad_maps(folder: Path) -> dict[str, Path]:
    empty = folder / "empty.ply"
    empty.write_bytes(b"")
    garbage = folder / "garbage.pcd"
    garbage.write_text("this is not a point cloud\n")
    notes = folder / "notes.txt"
    notes.write_text("1 2 3\n")
    return {"missing": folder / "missing.ply", "empty": empty, "garbage": garbage, "wrong-suffix": notes}


@pytest.mark.parametrize("kind", ["missing", "empty", "garbage", "wrong-suffix"])
def test_a_bad_map_is_one_error_line_before_any_estimator_runs(room_log, tmp_path, capsys, kind, monkeypatch):
    from fgquad import cli, pipeline

    ran = []
    monkeypatch.setattr(pipeline, "run_estimators", lambda *a, **k: ran.append(1))
    map_path = _bad_maps(tmp_path)[kind]
    out = tmp_path / "out"
    code = cli.main(["compare", str(room_log), "--config", str(ROOM), "--map", str(map_path), "--out", str(out),
                     "--estimators", "ekf"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and err[0].startswith("fgquad: error:") and map_path.name in err[0], err
    assert not ran


def test_scans_that_do_not_register_are_counted_and_the_estimators_go_on(room_log, tmp_path, rng):
    from fgquad.pipeline import run

    far = tmp_path / "elsewhere.xyz"
    np.savetxt(far, rng.uniform(-1.0, 1.0, size=(200, 3)) + [500.0, 500.0, 0.0])
    config = load_config(ROOM, {"lidar": {"map": str(far)}})
    with_map = run(room_log, config, ["ekf", "ekf_proprio"])
    lidar = with_map.results["ekf"].summary["lidar"]
    failed = lidar.get("scans_not_registered", 0) + lidar.get("scans_rejected_fitness", 0) + lidar.get("scans_rejected_gate", 0)
    assert failed >= 15, lidar
    assert "lidar_updates" not in with_map.results["ekf"].summary
    ekf, proprio = with_map.results["ekf"].trajectory(), with_map.results["ekf_proprio"].trajectory()
    np.testing.assert_array_equal(ekf.positions_xyz, proprio.positions_xyz)  # nothing of the failed scans reached it
    # a preprocessing that leaves too few points: counted, skipped
    config = load_config(ROOM, {"lidar": {"map": str(far), "preprocess": {"range_crop": {"max_range_m": 0.6}}}})
    few = run(room_log, config, ["ekf"]).results["ekf"].summary["lidar"]
    assert few.get("scans_too_few_points", 0) + few.get("scans_bad", 0) >= 15, few
