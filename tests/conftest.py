"""Shared fixtures: a seeded rng, the real-data folder, the Go1 config and robot."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from fgquad.datasets import shared_data_dir

ROOT = Path(__file__).resolve().parents[1]
DATA = shared_data_dir()
GO1_LOG = DATA / "go1_square" / "go1_square.mcap"
CONFIGS = ROOT / "configs"


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


@pytest.fixture(scope="session")
def go1_log() -> Path:
    if not GO1_LOG.is_file():
        pytest.skip(f"real data not found: {GO1_LOG}")
    return GO1_LOG


@pytest.fixture(scope="session")
def go1_robot():
    from fgquad.config import load_config
    from fgquad.robot import load_robot

    return load_robot(load_config().robot)
