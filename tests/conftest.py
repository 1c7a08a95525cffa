"""Shared fixtures: a seeded rng, the real-data folder, the Go1 config and robot; and the simulate-run-score
helper of the per-robot and per-gait tests."""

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


def simulate_and_score(config, log: Path, names: tuple[str, ...] = ("ekf", "graph"), label: str = "") -> dict:
    """Simulate ``config`` into ``log``, run ``names`` on it and score them (``evaluate``'s metrics).
    Prints each estimator's ATE [cm] and end yaw [deg] (seen with ``pytest -s``)."""
    from fgquad.eval.metrics import evaluate
    from fgquad.pipeline import run
    from fgquad.sim import simulate

    simulate(config, log)
    out = run(log, config, list(names))
    metrics = evaluate(out.truth.trajectory(), {n: out.results[n].trajectory() for n in names}, config=config.eval)
    print(label, {n: (round(m["ate_rmse_m"] * 100, 2), round(m["end_yaw_deg"], 3)) for n, m in metrics["estimators"].items()},
          "[cm, deg]")
    return metrics
