"""Config: defaults in code, YAML overrides, unknown keys rejected at every depth."""

from __future__ import annotations

import pytest
import yaml

from fgquad.config import load_config, write_resolved
from fgquad.errors import ConfigError

from conftest import CONFIGS


def test_defaults_need_no_file():
    cfg = load_config()
    assert cfg.robot.urdf == "go1" and [f.name for f in cfg.robot.feet] == ["FL", "FR", "RL", "RR"]
    assert cfg.sim.gait.swing_s == 0.3 and cfg.sim.gait.stance_s == 0.3
    assert cfg.sim.rates.imu_hz == 400 and cfg.sim.rates.joints_hz == 100


@pytest.mark.parametrize(
    "text, key",
    [
        ("bogus: 1\n", "bogus"),
        ("sim:\n  gait:\n    swing_time: 0.2\n", "sim.gait.swing_time"),
        ("robot:\n  feet:\n    - {name: FL, frame: FL_foot, force: {level: 3}}\n", "robot.feet.0.force.level"),
        ("estimators:\n  gtsam_inekf:\n    contact_hz: 5\n", "estimators.gtsam_inekf.contact_hz"),
    ],
)
def test_unknown_keys_are_errors_at_every_depth(tmp_path, text, key):
    path = tmp_path / "c.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=f"unknown config key '{key}'"):
        load_config(path)


def test_bad_values_and_files(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("sim:\n  duration_s: not-a-number\n")
    with pytest.raises(ConfigError, match="sim.duration_s"):
        load_config(path)
    path.write_text("robot:\n  feet:\n    - {name: FL, frame: FL_foot, force: {threshold_on: 1, threshold_off: 5}}\n")
    with pytest.raises(ConfigError, match="threshold_off"):
        load_config(path)
    path.write_text("- a list\n")
    with pytest.raises(ConfigError, match="mapping"):
        load_config(path)
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.yaml")


def test_go1_square_config_has_per_foot_thresholds():
    cfg = load_config(CONFIGS / "go1_square.yaml")
    on = {f.name: f.force.threshold_on for f in cfg.robot.feet}
    assert on["FR"] < on["FL"]  # FR's sensor reads ~3x lower than the others
    assert cfg.robot.imu.frame == "imu_link"


def test_resolved_config_round_trips(tmp_path):
    cfg = load_config(CONFIGS / "go1_square.yaml")
    path = write_resolved(cfg, tmp_path / "out")
    again = load_config(path)
    assert again == cfg
    assert yaml.safe_load(path.read_text())["robot"]["feet"][1]["force"]["threshold_on"] == 45.0


def test_default_scenario_yaml_matches_code_defaults():
    """configs/scenarios/default.yaml restates the built-in scenario that `fgquad demo` runs."""
    assert load_config(CONFIGS / "scenarios" / "default.yaml") == load_config()
