"""TUM trajectory files: exact round trip, readable by evo, clear errors."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fgquad.errors import LogError
from fgquad.io.tum import read_tum, write_tum
from fgquad.trajectory import Trajectory


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20240611)


def _random_trajectory(rng: np.random.Generator, n: int = 500) -> Trajectory:
    stamps = 1.7e9 + np.cumsum(rng.uniform(0.001, 0.02, n))  # epoch-like stamps stress the time format
    stamps = np.round(stamps * 1e9) / 1e9
    positions = rng.normal(0.0, 30.0, (n, 3)) * rng.uniform(1e-6, 1.0, (n, 1))
    quats = Rotation.random(n, random_state=rng.integers(1 << 31)).as_quat()
    return Trajectory(stamps, positions, quats)


def test_round_trip_is_exact(tmp_path, rng):
    traj = _random_trajectory(rng)
    path = write_tum(tmp_path / "sub" / "traj.tum", traj)
    back = read_tum(path)
    assert len(back) == len(traj)
    np.testing.assert_allclose(back.timestamps_s, traj.timestamps_s, rtol=0, atol=5e-7)  # ns in the file
    np.testing.assert_array_equal(back.positions_xyz, traj.positions_xyz)
    np.testing.assert_array_equal(back.orientations_quat_xyzw, traj.orientations_quat_xyzw)
    assert back.velocities_xyz is None


def test_evo_reads_the_same_poses(tmp_path, rng):
    from evo.tools import file_interface

    traj = _random_trajectory(rng, 50)
    path = write_tum(tmp_path / "traj.tum", traj)
    evo_traj = file_interface.read_tum_trajectory_file(str(path))
    back = read_tum(path)
    np.testing.assert_array_equal(evo_traj.timestamps, back.timestamps_s)
    np.testing.assert_array_equal(evo_traj.positions_xyz, back.positions_xyz)
    np.testing.assert_array_equal(evo_traj.orientations_quat_wxyz, np.roll(back.orientations_quat_xyzw, 1, axis=1))


def test_comments_and_blank_lines_are_skipped(tmp_path):
    path = tmp_path / "t.tum"
    path.write_text("# header\n\n1.5 1 2 3 0 0 0 1\n# mid\n2.5 4 5 6 0 0 1 0\n")
    traj = read_tum(path)
    np.testing.assert_array_equal(traj.timestamps_s, [1.5, 2.5])
    np.testing.assert_array_equal(traj.orientations_quat_xyzw[1], [0, 0, 1, 0])


@pytest.mark.parametrize("body", ["1 2 3 4 5 6 7\n", "1 2 3 4 5 6 7 x\n"])
def test_malformed_row_is_a_log_error(tmp_path, body):
    path = tmp_path / "bad.tum"
    path.write_text("# ok\n" + body)
    with pytest.raises(LogError, match=r"bad\.tum:2"):
        read_tum(path)


def test_missing_file_is_a_log_error(tmp_path):
    with pytest.raises(LogError, match="not found"):
        read_tum(tmp_path / "nope.tum")


def test_stream_writer_writes_what_write_tum_writes(tmp_path, rng):
    from fgquad.io.tum import TumStreamWriter

    traj = _random_trajectory(rng, 200)
    w = TumStreamWriter(tmp_path / "s" / "stream.tum")
    for t, p, q in zip(traj.timestamps_s, traj.positions_xyz, traj.orientations_quat_xyzw):
        w.write(float(t), p, q)
    w.close()
    write_tum(tmp_path / "whole.tum", traj)
    assert (tmp_path / "s" / "stream.tum").read_text() == (tmp_path / "whole.tum").read_text()
