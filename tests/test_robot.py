"""Robot model: name mapping, forward kinematics, Jacobians against numerical derivatives."""

from __future__ import annotations

import numpy as np
import pytest

from fgquad.config import FootConfig, RobotConfig, load_config
from fgquad.errors import RobotError
from fgquad.robot import load_robot

ROBOTS = {
    "go1": RobotConfig(name="go1", urdf="go1", base_frame="base"),
    "a1": RobotConfig(name="a1", urdf="a1", base_frame="base", imu={"frame": "imu_link"},
                      feet=[FootConfig(name=n, frame=f"{n}_foot") for n in ("FL", "FR", "RL", "RR")]),
    "anymal_c": RobotConfig(name="anymal_c", urdf="anymal_c", base_frame="base", imu={"frame": "imu_link"},
                            feet=[FootConfig(name=n, frame=f"{n}_FOOT") for n in ("LF", "RF", "LH", "RH")]),
    "solo12": RobotConfig(name="solo12", urdf="solo12", base_frame="base_link", imu={"frame": None},
                          feet=[FootConfig(name=n, frame=f"{n}_FOOT") for n in ("FL", "FR", "HL", "HR")]),
}


def _random_q(robot, rng):
    lo, hi = robot.model.lowerPositionLimit, robot.model.upperPositionLimit
    lo = np.where(np.isfinite(lo), lo, -np.pi)
    hi = np.where(np.isfinite(hi), hi, np.pi)
    return lo + (hi - lo) * rng.uniform(0.2, 0.8, size=robot.nq)


@pytest.mark.parametrize("name", sorted(ROBOTS))
def test_foot_jacobians_match_numerical_derivatives(name, rng):
    robot = load_robot(ROBOTS[name])
    assert len(robot.foot_names) == 4
    for _ in range(5):
        q = _random_q(robot, rng)
        jac = robot.foot_jacobians(q)
        num = np.empty_like(jac)
        eps = 1e-6
        for k in range(robot.nq):
            dq = np.zeros(robot.nq)
            dq[k] = eps
            num[:, :, k] = (robot.base_p_feet(q + dq) - robot.base_p_feet(q - dq)) / (2 * eps)
        np.testing.assert_allclose(jac, num, atol=1e-7)
        pos, jac2 = robot.foot_kinematics(q)
        np.testing.assert_allclose(pos, robot.base_p_feet(q))
        np.testing.assert_allclose(jac2, jac)


@pytest.mark.parametrize("name", sorted(ROBOTS))
def test_each_foot_depends_only_on_its_own_leg(name, rng):
    robot = load_robot(ROBOTS[name])
    jac = robot.foot_jacobians(_random_q(robot, rng))
    for i, foot in enumerate(robot.feet):
        assert len(foot.v_indices) == 3
        others = np.setdiff1d(np.arange(robot.model.nv), foot.v_indices)
        assert np.all(jac[i][:, others] == 0.0)
        assert np.linalg.matrix_rank(jac[i][:, foot.v_indices]) == 3


def test_joints_are_mapped_by_name_not_order(go1_robot, rng):
    q = _random_q(go1_robot, rng)
    named = go1_robot.named_from_q(q)
    names = list(named)
    rng.shuffle(names)
    q2 = go1_robot.q_from_named(names, np.array([named[n] for n in names]))
    np.testing.assert_array_equal(q2, q)


def test_joint_map_renames_log_joints(rng):
    cfg = ROBOTS["go1"].model_copy(update={"joint_map": {f"j{i}": n for i, n in enumerate(load_robot(ROBOTS["go1"]).joint_names)}})
    robot = load_robot(cfg)
    q = _random_q(robot, rng)
    log_names = [f"j{i}" for i in range(12)]
    np.testing.assert_array_equal(robot.q_from_named(log_names, q), q)


def test_go1_geometry_matches_the_urdf(go1_robot):
    np.testing.assert_allclose(go1_robot.base_p_imu, [-0.01592, -0.06659, -0.00617])
    np.testing.assert_allclose(go1_robot.base_R_imu, np.eye(3))
    assert [f.radius_m for f in go1_robot.feet] == [0.02] * 4
    # Neutral legs hang straight down: feet below the hips, x/y symmetric
    p = go1_robot.base_p_feet(go1_robot.q_neutral)
    assert np.all(p[:, 2] < -0.3)
    np.testing.assert_allclose(p[0, :2] * [1, -1], p[1, :2], atol=1e-9)


def test_inverse_kinematics_reaches_targets(go1_robot, rng):
    q0 = go1_robot.q_neutral.copy()
    q0[2::3] = -1.6
    q0[1::3] = 0.8
    target = go1_robot.base_p_feet(q0) + rng.normal(scale=0.03, size=(4, 3))
    q = go1_robot.inverse_kinematics(target, q0)
    np.testing.assert_allclose(go1_robot.base_p_feet(q), target, atol=1e-8)


def test_unknown_names_raise_robot_error(go1_robot):
    with pytest.raises(RobotError, match="unknown robot"):
        load_robot(RobotConfig(urdf="no_such_robot"))
    with pytest.raises(RobotError, match="frame 'XX_foot'"):
        load_robot(RobotConfig(feet=[FootConfig(name="XX", frame="XX_foot")]))
    with pytest.raises(RobotError, match="not a joint"):
        go1_robot.q_from_named(["bogus_joint"], np.zeros(1))
    with pytest.raises(RobotError, match="lacks joints"):
        go1_robot.q_from_named(["FL_hip_joint"], np.zeros(1))


def test_robot_yaml_matches_code_defaults():
    """configs/robots/go1.yaml restates the code defaults; the two must not drift apart."""
    import yaml
    from conftest import CONFIGS

    robot_yaml = yaml.safe_load((CONFIGS / "robots" / "go1.yaml").read_text())
    assert load_config(overrides={"robot": robot_yaml}).robot == load_config().robot
