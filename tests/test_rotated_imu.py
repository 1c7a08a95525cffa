"""A rotated IMU mount (configs/robots/go1_rotated_imu.yaml: 90° about z, 180° about x) scores
as the identity mount: every use of base_R_imu in the front end and the estimators is exercised.
An IMU far from the base origin (ANYmal C's is 25 cm ahead) scores as one at the origin."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import CONFIGS, simulate_and_score

from fgquad.config import deep_merge, load_config
from fgquad.robot import load_robot
from fgquad.sweep import load_grid
from fgquad.sweep.cell import cell_config

# a 30 s lap with a noise-free IMU: the two logs then differ only in the IMU axes (and rounding),
# so the estimates must agree far closer than any mount bug (a 180° roll, a swapped axis) allows
SHORT = {"sim": {"duration_s": 30.0, "path": {"laps": 1.0},
                 "imu": {"gyro_noise": 0.0, "accel_noise": 0.0, "gyro_bias_rw": 0.0, "accel_bias_rw": 0.0}}}  # fmt: skip
SCENARIOS = {"identity": CONFIGS / "scenarios" / "default.yaml", "rotated": CONFIGS / "scenarios" / "rotated_imu.yaml"}


def test_rotated_mount_config():
    cfg = load_config(SCENARIOS["rotated"])
    B = load_robot(cfg.robot).base_R_imu
    np.testing.assert_allclose(B, [[0, 1, 0], [1, 0, 0], [0, 0, -1]], atol=1e-15)
    # the same physical biases as the default scenario's
    default = load_config(SCENARIOS["identity"]).sim.imu
    np.testing.assert_allclose(B @ cfg.sim.imu.gyro_bias0, default.gyro_bias0, atol=1e-15)
    np.testing.assert_allclose(B @ cfg.sim.imu.accel_bias0, default.accel_bias0, atol=1e-15)


@pytest.fixture(scope="module")
def scores(tmp_path_factory) -> dict[str, dict]:
    return {mount: simulate_and_score(load_config(scenario, overrides=SHORT), tmp_path_factory.mktemp(mount) / "lap.mcap",
                                      label=mount)["estimators"] for mount, scenario in SCENARIOS.items()}


@pytest.mark.slow
@pytest.mark.parametrize("name", ["ekf", "graph"])
def test_rotated_mount_scores_as_the_identity_mount(scores, name):
    ident, rot = scores["identity"][name], scores["rotated"][name]
    assert ident["ate_rmse_m"] < 0.05
    assert rot["ate_rmse_m"] == pytest.approx(ident["ate_rmse_m"], abs=2e-3, rel=0.05)
    assert rot["end_xy_m"] == pytest.approx(ident["end_xy_m"], abs=5e-3)
    assert rot["end_yaw_deg"] == pytest.approx(ident["end_yaw_deg"], abs=0.05)
    for axis in ("roll", "pitch", "yaw"):
        assert rot["rmse_rpy_deg"][axis] == pytest.approx(ident["rmse_rpy_deg"][axis], abs=0.05)


# ----------------------------------------------------------------------------- the IMU's lever arm

NOISE_FREE_IMU = {"sim": {"imu": {"gyro_noise": 0.0, "accel_noise": 0.0, "gyro_bias_rw": 0.0, "accel_bias_rw": 0.0}}}
LEVERS = {"origin": [0.0, 0.0, 0.0], "ahead": [0.25, 0.0, 0.05]}  # base_p_imu [m]; ANYmal C's: (0.249, 0.008, 0.046)


@pytest.fixture(scope="module")
def lever_scores(tmp_path_factory) -> dict[str, dict]:
    """The standard sweep's Go1 trot at 0.6 m/s (one lap of the 2 m square, 19 s), its IMU noise-free,
    simulated and run with the IMU at the base origin and 25 cm ahead of it (no rotation)."""
    spec = {s.name: s for s in load_grid(CONFIGS / "sweeps" / "standard.yaml").cells}["go1-trot-fast-seed0"]
    base = deep_merge(cell_config(spec).model_dump(mode="json"), NOISE_FREE_IMU)
    out = {}
    for mount, lever in LEVERS.items():
        cfg = load_config(None, deep_merge(base, {"robot": {"imu": {"base_p_imu": lever, "base_rpy_imu": [0.0, 0.0, 0.0]}}}))
        out[mount] = simulate_and_score(cfg, tmp_path_factory.mktemp(mount) / "lap.mcap", label=mount)["estimators"]
    return out


# measured (ATE / end xy [cm], origin -> ahead): ekf 0.14 / 0.18 -> 0.15 / 0.18, graph 0.60 / 1.28 -> 0.63 / 1.26.
# Before the ekf took a delayed leg velocity's lever arm ω × base_p_imu at that velocity's time (it took the
# newest gyro sample's), the ekf ahead was 1.21 / 1.14: the height drifted (ANYmal C, trot at 0.55 m/s: 2.4 cm in 20 s).
@pytest.mark.slow
@pytest.mark.parametrize("name", ["ekf", "graph"])
def test_an_imu_ahead_of_the_base_scores_as_one_at_its_origin(lever_scores, name):
    origin, ahead = lever_scores["origin"][name], lever_scores["ahead"][name]
    assert origin["ate_rmse_m"] < 0.01
    assert ahead["ate_rmse_m"] == pytest.approx(origin["ate_rmse_m"], abs=1e-3, rel=0.1)
    assert ahead["end_xy_m"] == pytest.approx(origin["end_xy_m"], abs=2e-3)
