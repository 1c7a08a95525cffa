"""Where the real recordings are: ``$FGQUAD_DATA_DIR``, else ``../shared/data`` next to the project."""

from __future__ import annotations

import os
from pathlib import Path

PROJECT_ROOT = Path(__file__).resolve().parents[1]


def shared_data_dir() -> Path:
    """The folder holding go1_square/, lidar/ and apriltag/ (it may not exist)."""
    env = os.environ.get("FGQUAD_DATA_DIR")
    return Path(env) if env else PROJECT_ROOT.parent / "shared" / "data"


def go1_square_log() -> Path:
    return shared_data_dir() / "go1_square" / "go1_square.mcap"
