"""The shipped robot YAMLs beyond the Go1 (A1, ANYmal C, Solo12, and the held-out Go2 and HyQ, added
after the library defaults were set and never tuned for): they load, stand as configured, and the ekf
and the graph track a simulated trot of each.

Every robot YAML names its feet FL, FR, RL, RR whatever the URDF calls them; the scenarios
``configs/scenarios/default_<robot>.yaml`` are default.yaml with the robot (and, for ANYmal C
Solo12, Go2 and HyQ, the foot sensors scaled by weight as the thresholds are; for HyQ the corners
widened to 0.6 m).
"""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from conftest import CONFIGS, simulate_and_score

from fgquad.config import FgquadConfig, load_config
from fgquad.measurements import GroundTruthPose, JointState
from fgquad.robot import load_robot
from fgquad.sim import simulate

ROBOTS = ("a1", "anymal_c", "solo12", "go2", "hyq")
FOOT_NAMES = ("FL", "FR", "RL", "RR")
URDF_FEET = {  # the URDF frames behind FL, FR, RL, RR
    "a1": ("FL_foot", "FR_foot", "RL_foot", "RR_foot"),
    "anymal_c": ("LF_FOOT", "RF_FOOT", "LH_FOOT", "RH_FOOT"),
    "solo12": ("FL_FOOT", "FR_FOOT", "HL_FOOT", "HR_FOOT"),
    "go2": ("FL_foot", "FR_foot", "RL_foot", "RR_foot"),
    "hyq": ("lf_foot", "rf_foot", "lh_foot", "rh_foot"),
}
URDF_MASS_KG = {"go1": 13.10, "a1": 13.74, "anymal_c": 52.13, "solo12": 2.50, "go2": 16.09, "hyq": 86.77}


def _config(robot: str, duration_s: float) -> FgquadConfig:
    return load_config(CONFIGS / "scenarios" / f"default_{robot}.yaml", {"sim": {"duration_s": duration_s}})


# ----------------------------------------------------------------------------- the robot loads


@pytest.mark.parametrize("name", ROBOTS)
def test_the_robot_yaml_over_the_go1_scenario_is_the_robot_of_its_own(name):
    """``load_config(default.yaml, {"robot": <robot yaml>})`` deep-merges over the Go1: nothing of it may stay."""
    robot_yaml = yaml.safe_load((CONFIGS / "robots" / f"{name}.yaml").read_text())
    merged = load_config(CONFIGS / "scenarios" / "default.yaml", {"robot": robot_yaml}).robot
    assert merged == _config(name, 10.0).robot
    assert merged.model_dump() == load_config(overrides={"robot": robot_yaml}).robot.model_dump()


@pytest.mark.parametrize("name", ROBOTS)
def test_feet_legs_and_mounts_are_found(name):
    config = _config(name, 10.0).robot
    robot = load_robot(config)
    assert robot.foot_names == FOOT_NAMES
    assert tuple(f.frame for f in robot.feet) == URDF_FEET[name]
    standing = robot.base_p_feet(robot.q_neutral)
    for foot, p in zip(robot.feet, standing):
        assert len(foot.joint_names) == 3
        assert np.sign(p[0]) == (1.0 if foot.name[0] == "F" else -1.0)  # front feet ahead of the base, rear behind
        assert np.sign(p[1]) == (1.0 if foot.name[1] == "L" else -1.0)  # left feet on the left
    R = robot.base_T_camera[:3, :3]
    np.testing.assert_allclose(R[:, 2], [1.0, 0.0, 0.0], atol=1e-3)  # the optical axis looks forward
    np.testing.assert_allclose(R[:, 1], [0.0, 0.0, -1.0], atol=1e-3)  # image down is down
    assert robot.base_T_lidar[2, 3] > 0.05  # on top of the trunk


def test_imu_mounts_come_from_the_urdf_where_it_has_one():
    a1 = load_robot(_config("a1", 10.0).robot)
    np.testing.assert_allclose(a1.base_p_imu, 0.0, atol=1e-9)
    np.testing.assert_allclose(a1.base_R_imu, np.eye(3), atol=1e-9)
    anymal = load_robot(_config("anymal_c", 10.0).robot)
    np.testing.assert_allclose(anymal.base_p_imu, [0.2488, 0.00835, 0.04628], atol=1e-4)
    np.testing.assert_allclose(anymal.base_R_imu, [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], atol=1e-6)
    np.testing.assert_allclose(anymal.base_T_lidar[:3, 3], [-0.364, 0.0, 0.1422], atol=1e-4)  # the URDF's lidar frame
    solo = _config("solo12", 10.0).robot
    assert solo.imu.frame is None  # not in the URDF: explicit
    np.testing.assert_allclose(load_robot(solo).base_R_imu, np.eye(3))
    hyq = load_robot(_config("hyq", 10.0).robot)  # upside down and facing back: x and z flipped
    np.testing.assert_allclose(hyq.base_p_imu, [0.29, 0.0, 0.0999], atol=1e-4)
    np.testing.assert_allclose(hyq.base_R_imu, np.diag([-1.0, 1.0, -1.0]), atol=1e-6)


@pytest.mark.parametrize("name", ROBOTS)
def test_foot_thresholds_scale_with_the_weight(name):
    go1 = load_config(CONFIGS / "scenarios" / "default.yaml")
    config = _config(name, 10.0)
    ratio = URDF_MASS_KG[name] / URDF_MASS_KG["go1"]
    for ours, theirs in zip(config.robot.feet, go1.robot.feet):
        assert ours.force.threshold_on == pytest.approx(theirs.force.threshold_on * ratio, rel=0.1)
        assert ours.force.threshold_off == pytest.approx(theirs.force.threshold_off * ratio, rel=0.1)
    # the simulated sensor sees the same loads in the same units: the trot-stance load of the
    # least sensitive foot stays well above threshold_on, and the noise well below threshold_off
    fs = config.sim.foot_sensors
    on, off = config.robot.feet[0].force.threshold_on, config.robot.feet[0].force.threshold_off
    assert min(o + g * fs.full_scale for o, g in zip(fs.offsets, fs.gains)) > 3.0 * on
    assert max(abs(o) for o in fs.offsets) + 3.0 * fs.noise < off + 0.5 * on


@pytest.mark.parametrize("name", ROBOTS)
def test_the_simulated_robot_stands_at_its_standing_height(name, tmp_path):
    config = _config(name, 1.5)  # the first 1.5 s of the 2 s standing
    simulate(config, tmp_path / "stand.mcap")
    robot = load_robot(config.robot)
    from fgquad.io.reader import LogReader

    heights, base_z = [], []
    for m in LogReader(tmp_path / "stand.mcap", config.topics, robot.foot_names):
        if isinstance(m, JointState):
            heights.append(-robot.base_p_feet(robot.q_from_named(m.names, m.positions))[:, 2])
        elif isinstance(m, GroundTruthPose):
            base_z.append(m.world_p_body[2])
    h = config.robot.standing_height_m
    np.testing.assert_allclose(np.mean(heights, axis=0), h, atol=1e-3)  # encoders: 1 mrad noise
    np.testing.assert_allclose(base_z, h, atol=1e-9)
    # the stance is a bent-knee one, well inside the legs' reach (0.6-0.8 of the stretched leg)
    stretched = -robot.base_p_feet(robot.q_neutral)[:, 2]
    assert np.all((0.6 * stretched < h) & (h < 0.8 * stretched))


# ----------------------------------------------------------------------------- end to end (slow)


@pytest.fixture(scope="module", params=ROBOTS)
def scored(request, tmp_path_factory) -> tuple[str, dict]:
    """12 s of each robot's default scenario (2 s standing, then ~4.9 m of the square at 0.5 m/s,
    the first corner included), run through ekf and graph and scored."""
    name = request.param
    metrics = simulate_and_score(_config(name, 12.0), tmp_path_factory.mktemp(name) / f"{name}.mcap", label=name)
    return name, metrics


# measured at 103e325 on these 12 s logs (ATE RMSE [cm], end yaw error [deg]):
#   a1:       ekf 0.25 / 0.27, graph 0.56 / 0.27
#   anymal_c: ekf 0.50 / 0.37, graph 0.45 / 0.15
#   solo12:   ekf 0.29 / 0.50, graph 0.43 / 0.01
# and at 3da0399, for the held-out robots (never tuned for):
#   go2:      ekf 0.23 / 0.04, graph 0.24 / 0.14
#   hyq:      ekf 0.29 / 0.08, graph 0.43 / 0.09
# bounds: about 2x each (the logs are deterministic: only a change of the estimators moves them)
ATE_BOUND_M = {
    "a1": {"ekf": 0.005, "graph": 0.012},
    "anymal_c": {"ekf": 0.01, "graph": 0.009},
    "solo12": {"ekf": 0.006, "graph": 0.009},
    "go2": {"ekf": 0.005, "graph": 0.005},
    "hyq": {"ekf": 0.006, "graph": 0.009},
}
END_YAW_BOUND_DEG = {
    "a1": {"ekf": 0.55, "graph": 0.55},
    "anymal_c": {"ekf": 0.75, "graph": 0.3},
    "solo12": {"ekf": 1.0, "graph": 0.1},
    "go2": {"ekf": 0.1, "graph": 0.3},
    "hyq": {"ekf": 0.2, "graph": 0.2},
}


@pytest.mark.slow
def test_ekf_and_graph_track_each_robot(scored):
    name, metrics = scored
    assert not metrics["failed"]
    assert metrics["path_length_m"] > 4.0
    for estimator in ("ekf", "graph"):
        m = metrics["estimators"][estimator]
        assert m["ate_rmse_m"] < ATE_BOUND_M[name][estimator], (name, estimator, m["ate_rmse_m"])
        assert m["end_yaw_deg"] < END_YAW_BOUND_DEG[name][estimator], (name, estimator, m["end_yaw_deg"])
