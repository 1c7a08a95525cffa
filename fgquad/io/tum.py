"""TUM trajectory files: one pose per line, ``t x y z qx qy qz qw``.

Time is written with nanosecond resolution (``%.9f``); positions and quaternions with
Python's shortest round-trip representation, so ``read_tum(write_tum(traj))`` returns
the same floats. Lines starting with ``#`` are comments. This is the format evo's
``evo_ape tum`` / ``evo_rpe tum`` read.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from fgquad.errors import LogError
from fgquad.trajectory import Trajectory

log = logging.getLogger(__name__)

HEADER = "# timestamp tx ty tz qx qy qz qw"


def write_tum(path: str | Path, traj: Trajectory) -> Path:
    """Write a trajectory as a TUM file (velocities and covariances are not stored).

    Args:
        path: output file; its parent directory is created.
        traj: the trajectory; quaternions in (x, y, z, w) order as in the file.

    Returns:
        The written path.
    """
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    rows = np.column_stack([traj.positions_xyz, traj.orientations_quat_xyzw]).tolist()
    lines = [HEADER]
    lines += [f"{t:.9f} " + " ".join(repr(v) for v in row) for t, row in zip(traj.timestamps_s.tolist(), rows)]
    out.write_text("\n".join(lines) + "\n")
    return out


class TumStreamWriter:
    """Append poses to a TUM file as they come (same format as :func:`write_tum`)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = self.path.open("w")
        self._f.write(HEADER + "\n")

    def write(self, stamp_s: float, world_p: np.ndarray, world_q_xyzw: np.ndarray) -> None:
        self._f.write(f"{stamp_s:.9f} " + " ".join(repr(v) for v in [*np.asarray(world_p).tolist(), *np.asarray(world_q_xyzw).tolist()]) + "\n")

    def close(self) -> None:
        self._f.close()


def read_tum(path: str | Path) -> Trajectory:
    """Read a TUM file.

    Args:
        path: the file.

    Returns:
        The trajectory (no velocities, no covariances); empty if the file has no rows.

    Raises:
        LogError: missing file, or a row that is not 8 numbers.
    """
    src = Path(path)
    try:
        text = src.read_text()
    except FileNotFoundError:
        raise LogError(f"trajectory file not found: {src}") from None
    rows = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        fields = line.replace(",", " ").split()
        if len(fields) != 8:
            raise LogError(f"{src}:{lineno}: expected 8 values 't x y z qx qy qz qw', got {len(fields)}")
        try:
            rows.append([float(f) for f in fields])
        except ValueError:
            raise LogError(f"{src}:{lineno}: not a number in '{line}'") from None
    mat = np.asarray(rows, dtype=float).reshape(-1, 8)
    log.debug("read %d poses from %s", len(mat), src)
    return Trajectory(mat[:, 0], mat[:, 1:4], mat[:, 4:8])
