"""Config: defaults in code, YAML overrides, unknown keys rejected at every depth."""

from __future__ import annotations

import re

import pytest
import yaml

from fgquad.config import load_config, simulated_robot, write_resolved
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
    assert load_config(CONFIGS / "scenarios" / "default.yaml") == simulated_robot(load_config())


def _numeric_fields(model: type, prefix: tuple[str, ...] = ()) -> list[tuple[tuple[str, ...], str]]:
    """(path, annotation) of every float/int field below a model, through nested models (not lists)."""
    from pydantic import BaseModel

    out = []
    for name, info in model.model_fields.items():
        ann = info.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            out += _numeric_fields(ann, (*prefix, name))
        elif ann in (float, int) or str(ann) in ("float | None", "int | None", "typing.Optional[float]"):
            out.append(((*prefix, name), str(ann)))
    return out


def _nested(path: tuple[str, ...], value: object) -> dict:
    out: object = value
    for key in reversed(path):
        out = {key: out}
    return out  # type: ignore[return-value]


# raw sensor units, where a negative reading or threshold can be real; a seed; signed quantities (a height below the sensor)
UNCONSTRAINED = {"threshold_on", "threshold_off", "seed", "max_ground_z_m"}  # max_ground_z_m: a height in the LiDAR frame
POSITIVE_KINDS = re.compile(r"noise|sigma|_hz$|rate|_rw$|threshold|tol|scale|gain|_s$|_m$|_mps|_radps|_mps2|every|samples|window")


def test_every_noise_sigma_rate_and_threshold_rejects_a_negative():
    from fgquad.config import FgquadConfig

    checked = []
    for path, _ in _numeric_fields(FgquadConfig):
        if path[-1] in UNCONSTRAINED or not POSITIVE_KINDS.search(path[-1]):
            continue
        with pytest.raises(ConfigError, match=re.escape(".".join(path))):
            load_config(overrides=_nested(path, -1.0))
        checked.append(".".join(path))
    assert "imu_noise.gyro_noise" in checked and "estimators.ekf.initial_sigma_tilt_rad" in checked and len(checked) > 100


@pytest.mark.parametrize(
    "override, where",
    [
        ({"imu_noise": {"gyro_noise": -1.0e-3}}, "imu_noise.gyro_noise"),
        ({"imu_noise": {"accel_noise": 0.0}}, "imu_noise.accel_noise"),  # a zero density makes the covariance singular
        ({"estimators": {"ekf": {"gate_probability": 1.5}}}, "estimators.ekf.gate_probability"),
        ({"estimators": {"gtsam_inekf": {"contact_sigma_m": [0.03, -0.03, 0.02]}}}, "estimators.gtsam_inekf.contact_sigma_m.1"),
        ({"estimators": {"graph": {"standstill_sigmas": [0.0, 1.0e-3]}}}, "estimators.graph.standstill_sigmas.0"),
        ({"sim": {"rates": {"imu_hz": 0}}}, "sim.rates.imu_hz"),
    ],
)
def test_bad_numbers_are_one_line_config_errors(override, where):
    with pytest.raises(ConfigError) as err:
        load_config(overrides=override)
    message = str(err.value)
    assert "\n" not in message and where in message and ("greater than" in message or "less than" in message), message


def test_values_with_a_meaning_at_zero_or_none_are_accepted():
    cfg = load_config(overrides={
        "sim": {"imu": {"gyro_noise": 0.0, "accel_bias_rw": 0.0}, "encoders": {"resolution_rad": 0.0}},  # a noiseless simulation
        "estimators": {"ekf": {"gate_probability": None, "gyro_noise": None}, "graph": {"encoder_sigma_rad": None}},
        "init": {"max_wait_s": 0.0},
    })
    assert cfg.estimators.ekf.gate_probability is None and cfg.sim.imu.gyro_noise == 0.0


@pytest.mark.parametrize("graph", [{"light_keyframes_lag_s": 0.05}, {"light_keyframes_lag_s": 0.2, "keyframe_rate_hz": 3.0},
                                   {"light_keyframes_lag_s": 3.0}])
def test_the_light_keyframes_lag_is_checked_against_the_keyframe_interval_and_the_lag(graph):
    """Marginalised sooner than a keyframe interval, a light keyframe would leave the smoother in the update that adds it
    (GTSAM refuses the update, and every one would fail); longer than the lag means nothing."""
    with pytest.raises(ConfigError, match="light_keyframes_lag_s"):
        load_config(overrides={"estimators": {"graph": graph}})
    load_config(overrides={"estimators": {"graph": {"light_keyframes_lag_s": None}}})  # null: the lag
