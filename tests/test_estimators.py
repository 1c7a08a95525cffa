"""The first estimators: static initialisation, contact hysteresis, dead reckoning, the GTSAM peer.

Synthetic IMU streams come from analytic base trajectories: the IMU point's
acceleration and the IMU's angular rate by central differences of world_T_imu(t) =
world_T_base(t) · base_T_imu, then specific force f = imu_R_world (a + g_up).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from fgquad.estimators.base import load_all, make_estimator
from fgquad.estimators.dead_reckoning import DeadReckoning
from fgquad.estimators.peers.gtsam_inekf import GtsamInekf
from fgquad.frontend.contact_threshold import ThresholdContactDetector
from fgquad.frontend.static_init import (
    StaticInitializer,
    floored_noise,
    initial_base_position,
    static_gyro_bias_sigma,
)
from fgquad.geometry import (
    matrix_from_quat_xyzw,
    roll_pitch_of,
    rot_x,
    rot_y,
    rot_z,
    so3_exp,
    so3_log,
    wrap_angle,
    yaw_of,
)
from fgquad.measurements import FootForce, ImuSample, JointState

G = 9.81
DT = 0.0025  # 400 Hz
from conftest import GO1_LOG  # noqa: E402

RotFn = Callable[[float], np.ndarray]
PosFn = Callable[[float], np.ndarray]


def imu_stream(
    world_R_base: RotFn,
    world_p_base: PosFn,
    stamps: np.ndarray,
    base_R_imu: np.ndarray = np.eye(3),
    base_p_imu: np.ndarray = np.zeros(3),
    gyro_bias: np.ndarray = np.zeros(3),
    gyro_sigma: float = 0.0,
    accel_sigma: float = 0.0,
    rng: np.random.Generator | None = None,
    h: float = 1e-4,
) -> list[ImuSample]:
    """Exact IMU readings (plus optional bias and white noise) of an analytic base motion."""

    def R_imu(t: float) -> np.ndarray:
        return world_R_base(t) @ base_R_imu

    def p_imu(t: float) -> np.ndarray:
        return world_p_base(t) + world_R_base(t) @ base_p_imu

    out = []
    for t in stamps:
        omega = so3_log(R_imu(t - h).T @ R_imu(t + h)) / (2.0 * h)
        acc = (p_imu(t + h) - 2.0 * p_imu(t) + p_imu(t - h)) / h**2
        f = R_imu(t).T @ (acc + np.array([0.0, 0.0, G]))
        omega = omega + gyro_bias
        if rng is not None:
            omega = omega + rng.normal(0.0, gyro_sigma, 3)
            f = f + rng.normal(0.0, accel_sigma, 3)
        out.append(ImuSample(float(t), omega, f))
    return out


def stamps_until(t_end: float) -> np.ndarray:
    return np.arange(1, int(round(t_end / DT)) + 1) * DT


def initializer(base_R_imu: np.ndarray = np.eye(3), **kwargs: float) -> StaticInitializer:
    return StaticInitializer(base_R_imu=base_R_imu, gravity_mps2=G, **kwargs)


# ----------------------------------------------------------------------------- static initialisation


def test_static_init_recovers_roll_pitch_and_gyro_bias_after_standing_up(rng: np.random.Generator) -> None:
    roll, pitch = 0.06, -0.09
    base_R_imu = rot_z(0.4) @ rot_x(np.pi)  # upside-down, turned mount
    bias = np.array([0.012, -0.02, 0.006])
    stand_up_s = 0.7

    def R(t: float) -> np.ndarray:  # sways in pitch while standing up, then still
        sway = 0.05 * np.sin(2.0 * np.pi * 1.5 * t) * (1.0 - t / stand_up_s) if t < stand_up_s else 0.0
        return rot_y(pitch + sway) @ rot_x(roll)

    def p(t: float) -> np.ndarray:
        rise = 0.2 * min(t / stand_up_s, 1.0)
        return np.array([0.0, 0.0, rise - 0.2 * np.sin(np.pi * min(t / stand_up_s, 1.0)) / np.pi])

    samples = imu_stream(R, p, stamps_until(3.0), base_R_imu, np.array([0.1, 0.05, 0.02]), bias, 0.01, 0.1, rng)
    init = initializer(base_R_imu)
    result = next(r for s in samples if (r := init.add(s)) is not None)

    assert result.static
    assert result.window_s[0] >= stand_up_s - 1e-9, "initialised on the stand-up motion"
    assert result.stamp_s < stand_up_s + 1.0 + 0.3, "took too long to find the static window"
    est_roll, est_pitch = roll_pitch_of(result.world_R_base)
    assert abs(est_roll - roll) < 1e-3 and abs(est_pitch - pitch) < 1e-3
    assert abs(yaw_of(result.world_R_base)) < 1e-12
    np.testing.assert_allclose(result.imu_gyro_bias, bias, atol=2e-3)


def test_static_init_measures_the_noise_floor_and_the_estimators_never_go_below_it(rng: np.random.Generator) -> None:
    samples = imu_stream(lambda t: rot_x(0.05), lambda t: np.zeros(3), stamps_until(3.0), np.eye(3), np.zeros(3),
                         np.zeros(3), 0.01, 0.1, rng)  # per-sample sigmas: 0.01 rad/s, 0.1 m/s² at DT
    init = initializer()
    result = next(r for s in samples if (r := init.add(s)) is not None)
    gyro, accel = result.imu_noise_floor
    assert gyro == pytest.approx(0.01 * DT**0.5, rel=0.15) and accel == pytest.approx(0.1 * DT**0.5, rel=0.15)
    assert floored_noise(gyro / 10, 10 * accel, result) == (gyro, 10 * accel, True)  # a floor, not a ceiling
    assert floored_noise(2 * gyro, 0.6 * accel, result) == (2 * gyro, 0.6 * accel, False)  # near it: kept
    assert floored_noise(1e-9, 1e-9, replace(result, imu_noise_floor=None)) == (1e-9, 1e-9, False)  # not static: no floor
    # the gyro-bias prior of a static start is the density an estimator uses (floored) over the window's length
    length = result.window_s[1] - result.window_s[0]
    assert static_gyro_bias_sigma(gyro, result) == pytest.approx(gyro / length**0.5)
    assert static_gyro_bias_sigma(gyro, replace(result, static=False)) is None
    # ... and never above what was known of the bias before the window (a density configured 10x too large)
    prior = 0.5 * gyro / length**0.5
    assert static_gyro_bias_sigma(gyro, result, prior) == prior
    assert static_gyro_bias_sigma(gyro, result, 1e3) == pytest.approx(gyro / length**0.5)


GO1_FEET = np.array([[0.19, -0.13, 0.0], [0.19, 0.13, 0.0], [-0.19, -0.13, 0.0], [-0.19, 0.13, 0.0]])  # world, on the ground


def _swaying_start(rate: np.ndarray, base_R_imu: np.ndarray, bias: np.ndarray, rng: np.random.Generator):
    """IMU samples and per-sample foot positions of a base turning slowly at ``rate`` (world) on fixed feet."""

    def R(t: float) -> np.ndarray:
        return so3_exp(rate * t) @ rot_x(0.02)

    def p(t: float) -> np.ndarray:
        return np.array([0.0, 0.0, 0.3])

    stamps = stamps_until(2.0)
    samples = imu_stream(R, p, stamps, base_R_imu, np.zeros(3), bias, 0.002, 0.02, rng)
    feet = [(GO1_FEET - p(t)) @ R(t) + rng.normal(0.0, 1e-4, GO1_FEET.shape) for t in stamps]
    return samples, feet


def _initialise(init: StaticInitializer, samples: list[ImuSample], feet: list[np.ndarray] | None):
    for k, sample in enumerate(samples):
        if feet is not None:
            init.add_feet(sample.stamp_s, feet[k])
        if (result := init.add(sample)) is not None:
            return result
    raise AssertionError("no initial state")


def test_static_init_takes_the_sway_the_feet_see_out_of_the_gyro_bias(rng: np.random.Generator) -> None:
    # the real Go1 turns at ~1.6e-3 rad/s in yaw while it "stands still"; the gyro mean then
    # reads bias + sway, which the stillness test cannot tell apart
    rate = np.array([-4e-4, 3e-4, 1.6e-3])
    base_R_imu = rot_z(0.4) @ rot_x(np.pi)
    bias = np.array([0.002, -0.001, 0.0015])
    samples, feet = _swaying_start(rate, base_R_imu, bias, rng)
    with_feet = _initialise(initializer(base_R_imu), samples, feet)
    gyro_only = _initialise(initializer(base_R_imu), samples, None)
    assert with_feet.static and gyro_only.static
    imu_rate = base_R_imu.T @ rot_x(0.02).T @ rate  # the world rate in the IMU axes (the sway is small)
    np.testing.assert_allclose(gyro_only.imu_gyro_bias, bias + imu_rate, atol=3e-4)
    np.testing.assert_allclose(with_feet.imu_feet_rate, imu_rate, atol=1e-4)
    np.testing.assert_allclose(with_feet.imu_gyro_bias, bias, atol=3e-4)


def test_static_init_leaves_the_gyro_mean_alone_when_the_feet_see_no_rotation(rng: np.random.Generator) -> None:
    samples, feet = _swaying_start(np.zeros(3), np.eye(3), np.array([0.002, -0.001, 0.0015]), rng)
    with_feet = _initialise(initializer(), samples, feet)
    gyro_only = _initialise(initializer(), samples, None)
    assert with_feet.imu_feet_rate is None, "encoder noise taken for a rotation"
    np.testing.assert_array_equal(with_feet.imu_gyro_bias, gyro_only.imu_gyro_bias)


def test_static_init_ignores_feet_that_moved(rng: np.random.Generator) -> None:
    samples, feet = _swaying_start(np.array([0.0, 0.0, 1.6e-3]), np.eye(3), np.zeros(3), rng)
    feet = [f + np.array([[0.0, 0.0, 0.0]] * 3 + [[0.02 * k / len(feet), 0.0, 0.0]]) for k, f in enumerate(feet)]  # one foot slides 2 cm
    result = _initialise(initializer(), samples, feet)
    assert result.imu_feet_rate is None


def test_static_init_falls_back_to_the_gyro_on_two_feet(rng: np.random.Generator) -> None:
    samples, feet = _swaying_start(np.array([0.0, 0.0, 1.6e-3]), np.eye(3), np.zeros(3), rng)
    result = _initialise(initializer(), samples, [f[:2] for f in feet])  # two points fix no rotation about their line
    assert result.static and result.imu_feet_rate is None


def test_static_init_gives_up_after_max_wait_on_a_moving_imu(rng: np.random.Generator) -> None:
    def R(t: float) -> np.ndarray:
        return rot_x(0.1 * np.sin(2.0 * t)) @ rot_z(0.3 * t)

    samples = imu_stream(R, lambda t: np.zeros(3), stamps_until(6.0), gyro_bias=np.array([0.01, 0.0, 0.0]), gyro_sigma=0.01, accel_sigma=0.1, rng=rng)
    init = initializer(max_wait_s=3.0)
    results = [init.add(s) for s in samples]
    first = next(i for i, r in enumerate(results) if r is not None)
    result = results[first]
    assert not result.static
    assert samples[first].stamp_s == pytest.approx(3.0 + DT, abs=2 * DT)
    np.testing.assert_array_equal(result.imu_gyro_bias, 0.0)
    # the fallback tilt is approximate (the window moved) but within the 0.1 rad sway
    up_est, up_true = result.world_R_base.T[:, 2], R(result.stamp_s).T[:, 2]
    assert np.arccos(np.clip(up_est @ up_true, -1.0, 1.0)) < 0.1


def test_static_init_gives_up_after_max_wait_when_the_imu_never_fills_a_window() -> None:
    # an IMU that drops out during the wait: no window is ever long enough to test, and the
    # fallback initialises from what was buffered (the prefix-sum rewrite raised NameError here)
    up = np.array([0.0, 0.0, G])
    init = initializer(max_wait_s=10.0)
    assert init.add(ImuSample(0.0, np.zeros(3), up)) is None
    result = init.add(ImuSample(11.0, np.zeros(3), up))
    assert result is not None and not result.static and result.stamp_s == 11.0
    np.testing.assert_allclose(result.world_R_base, np.eye(3), atol=1e-12)
    np.testing.assert_array_equal(result.imu_gyro_bias, 0.0)


def test_initial_base_position_puts_the_ground_at_zero() -> None:
    feet = np.array([[0.2, 0.1, -0.3], [0.2, -0.1, -0.32], [-0.2, 0.1, -0.3], [-0.2, -0.1, -0.28]])
    p = initial_base_position(np.eye(3), feet)
    np.testing.assert_allclose(p, [0.0, 0.0, 0.3])
    np.testing.assert_allclose(initial_base_position(np.eye(3), None), 0.0)


# ----------------------------------------------------------------------------- contact hysteresis


def test_threshold_detector_hysteresis_per_foot() -> None:
    det = ThresholdContactDetector(["A", "B"], thresholds_on=[50.0, 100.0], thresholds_off=[20.0, 40.0])
    seq_a = [0, 30, 49.9, 50, 30, 21, 20, 35, 60, np.nan, 10]
    want_a = [0, 0, 0, 1, 1, 1, 0, 0, 1, 1, 0]
    got = []
    for value in seq_a:
        det.update("A", value)
        got.append(int(det.in_contact[0]))
    assert got == want_a
    assert det.rejected_nonfinite == 1
    # foot B has its own thresholds: 60 is on for A but not for B
    assert not det.update("B", 60.0) and not det.in_contact[1]
    assert det.update("B", 100.0) and det.in_contact[1]
    assert not det.update("B", 41.0) and det.in_contact[1]
    assert det.update("B", 39.0) and not det.in_contact[1]
    assert not det.update("C", 500.0) and det.unknown_feet == 1
    assert (det.touchdowns, det.liftoffs) == (3, 3)
    with pytest.raises(ValueError):
        ThresholdContactDetector(["A"], [10.0], [20.0])


# ----------------------------------------------------------------------------- dead reckoning


def _run(est, measurements) -> list:
    return [out for m in measurements if (out := est.process(m)) is not None]


def test_dead_reckoning_matches_constant_acceleration_and_yaw_rate(rng: np.random.Generator) -> None:
    t0 = 1.2 + DT / 2  # motion starts between samples
    R0 = rot_y(-0.05) @ rot_x(0.08)
    accel = np.array([0.3, -0.2, 0.1])
    yaw_rate = 0.2
    base_R_imu, base_p_imu = rot_z(0.5) @ rot_x(0.2), np.array([0.05, -0.07, 0.02])
    bias = np.array([0.004, -0.003, 0.002])

    def R(t: float) -> np.ndarray:  # yaw rate ramps up over 0.5 s (a rate step would kick the offset IMU)
        tau = max(t - t0, 0.0)
        return rot_z(yaw_rate * (tau**2 / 1.0 if tau < 0.5 else tau - 0.25)) @ R0

    def p(t: float) -> np.ndarray:
        return 0.5 * accel * max(t - t0, 0.0) ** 2

    samples = imu_stream(R, p, stamps_until(t0 + 5.0), base_R_imu, base_p_imu, bias, 5e-4, 5e-3, rng)
    est = DeadReckoning(initializer(base_R_imu), base_R_imu, base_p_imu, gravity_mps2=G)
    outs = _run(est, samples)

    assert len(outs) == len([s for s in samples if s.stamp_s >= outs[0].stamp_s])  # one per IMU sample
    assert outs[0].stamp_s < t0
    last = outs[-1]
    tau = last.stamp_s - t0
    np.testing.assert_allclose(last.world_p_base, p(last.stamp_s), atol=0.02)  # 4.5 m travelled
    np.testing.assert_allclose(last.world_v_base, accel * tau, atol=0.01)
    assert np.linalg.norm(p(last.stamp_s)) > 4.0
    R_est = matrix_from_quat_xyzw(last.world_q_base_xyzw)
    assert np.degrees(np.linalg.norm(so3_log(R_est.T @ R(last.stamp_s)))) < 0.2
    assert np.all(np.linalg.eigvalsh(last.pose_covariance) > -1e-12)
    assert last.pose_covariance[0, 0] > outs[0].pose_covariance[0, 0]  # uncertainty grows


def test_dead_reckoning_reports_the_base_not_the_offset_imu() -> None:
    """Spin in place about the base: the offset IMU circles, the base must stay put."""
    t0 = 1.2 + DT / 2
    base_R_imu, base_p_imu = rot_z(-0.7) @ rot_x(np.pi), np.array([0.2, -0.1, 0.05])

    def yaw(t: float) -> float:  # 1 rad/s^2 for 2 s, then 2 rad/s
        tau = max(t - t0, 0.0)
        return 0.5 * tau**2 if tau < 2.0 else 2.0 + 2.0 * (tau - 2.0)

    samples = imu_stream(lambda t: rot_z(yaw(t)), lambda t: np.zeros(3), stamps_until(t0 + 4.0), base_R_imu, base_p_imu)
    outs = _run(DeadReckoning(initializer(base_R_imu), base_R_imu, base_p_imu, gravity_mps2=G), samples)
    drift = max(np.linalg.norm(o.world_p_base) for o in outs)
    assert drift < 0.01, f"base moved {drift:.3f} m (the IMU circles at {np.linalg.norm(base_p_imu[:2]):.2f} m)"
    assert abs(wrap_angle(yaw_of(matrix_from_quat_xyzw(outs[-1].world_q_base_xyzw)) - yaw(outs[-1].stamp_s))) < 1e-3
    assert np.linalg.norm(outs[-1].world_v_base) < 0.01


# ----------------------------------------------------------------------------- gtsam_inekf frames


def _smooth_onset(tau: float) -> float:
    """0 -> 1 over 1 s with zero slope at both ends (a kink would be an unmeasured IMU impulse)."""
    return 0.5 * (1.0 - np.cos(np.pi * min(max(tau, 0.0), 1.0)))


def swaying_on_fixed_feet(imu_rpy: list[float]) -> tuple[object, list, RotFn, PosFn, float]:
    """A Go1 whose IMU is 19 cm off the base and rotated by ``imu_rpy``, swaying on fixed feet.

    Exact IMU (400 Hz), joint states from inverse kinematics and loaded foot sensors;
    still until ``t0``, then sways for 3 s.

    Returns:
        (robot, stream, world_R_base(t), world_p_base(t), t0).
    """
    from fgquad.config import ImuMountConfig, RobotConfig
    from fgquad.robot import load_robot

    robot = load_robot(RobotConfig(imu=ImuMountConfig(base_p_imu=[0.15, -0.1, 0.05], base_rpy_imu=imu_rpy)))
    names = robot.joint_names
    q = robot.q_from_named(names, np.array([0.0 if "hip" in n else (0.8 if "thigh" in n else -1.5) for n in names]))
    base_p_feet0 = robot.base_p_feet(q)
    height = -base_p_feet0[:, 2].mean()
    world_p_feet = base_p_feet0 + [0.0, 0.0, height]
    t0 = 1.5 + DT / 2

    def R(t: float) -> np.ndarray:
        tau, e = t - t0, _smooth_onset(t - t0)
        s = np.sin(2 * np.pi * 0.7 * tau) * e
        return rot_z(0.25 * s) @ rot_y(0.08 * np.sin(2 * np.pi * 1.1 * tau) * e) @ rot_x(0.06 * s)

    def p(t: float) -> np.ndarray:
        tau, e = t - t0, _smooth_onset(t - t0)
        sway = np.array([0.03 * np.sin(np.pi * tau), 0.02 * np.sin(1.8 * np.pi * tau), 0.02 * np.sin(2.6 * np.pi * tau)])
        return np.array([0.0, 0.0, height]) + e * sway

    stream: list = []
    for sample in imu_stream(R, p, stamps_until(t0 + 3.0), robot.base_R_imu, robot.base_p_imu):
        t = sample.stamp_s
        q = robot.inverse_kinematics((world_p_feet - p(t)) @ R(t), q)  # base_p_foot = R^T (world_p_foot - p)
        named = robot.named_from_q(q)
        stream += [sample, JointState(t, tuple(named), np.array(list(named.values())))]
        stream += [FootForce(t, foot, 200.0) for foot in robot.foot_names]
    return robot, stream, R, p, t0


@pytest.mark.parametrize("imu_rpy", [[0.3, 0.0, 0.5], [np.pi, 0.0, 0.5]], ids=["tilted-mount", "upside-down-mount"])
def test_gtsam_inekf_tracks_a_base_swaying_on_fixed_feet(imu_rpy: list[float]) -> None:
    """Frames check: IMU 19 cm off the base and rotated; feet fixed; exact IMU and kinematics.

    GTSAM's state is the IMU, body points are in the base frame and body_P_imu maps them;
    any mix-up (body points relative to the IMU, identity body_P_imu, base = IMU) shows
    here as centimetres of error. The upside-down mount also makes GTSAM's full-contact
    initialisation throw, which exercises the restart path.
    """
    robot, stream, R, p, t0 = swaying_on_fixed_feet(imu_rpy)
    n = len(robot.foot_names)
    est = GtsamInekf(robot, initializer(robot.base_R_imu), ThresholdContactDetector(robot.foot_names, [50.0] * n, [25.0] * n), gravity_mps2=G)
    outs = _run(est, stream)

    assert outs[0].stamp_s < t0 and outs[-1].stamp_s == pytest.approx(t0 + 3.0, abs=DT)
    pos_err = max(np.linalg.norm(o.world_p_base - p(o.stamp_s)) for o in outs)
    rot_err = max(np.linalg.norm(so3_log(matrix_from_quat_xyzw(o.world_q_base_xyzw).T @ R(o.stamp_s))) for o in outs)
    assert pos_err < 3e-3, f"base position off by {pos_err * 1e3:.1f} mm"
    assert np.degrees(rot_err) < 0.05
    if imu_rpy[0] == np.pi:
        assert est.summary()["restarts"] >= 1


# ----------------------------------------------------------------------------- NaN robustness (both estimators)


def _standing_stream(robot, rng: np.random.Generator, duration_s: float = 3.0) -> list:
    """A Go1 standing still: IMU at 400 Hz, joints and foot sensors at 400 Hz, all feet loaded."""
    names = robot.joint_names
    positions = np.array([0.0 if "hip" in n else (0.8 if "thigh" in n else -1.5) for n in names])
    stream: list = []
    for t in stamps_until(duration_s):
        stream.append(ImuSample(t, rng.normal(0.0, 0.01, 3) + [0.002, -0.001, 0.003], rng.normal(0.0, 0.1, 3) + [0.0, 0.0, G]))
        stream.append(JointState(t, names, positions + rng.normal(0.0, 1e-3, len(names))))
        for foot in robot.foot_names:
            stream.append(FootForce(t, foot, 200.0 + rng.normal(0.0, 5.0)))
    return stream


def _inject_nans(stream: list) -> tuple[list, dict[str, int]]:
    count = {"imu": 0, "joints": 0, "force": 0}
    for i, m in enumerate(stream):
        if isinstance(m, ImuSample) and i % 97 == 0:
            m.imu_omega = m.imu_omega.copy()
            m.imu_omega[1] = np.nan
            count["imu"] += 1
        elif isinstance(m, ImuSample) and i % 131 == 0:
            m.imu_f = np.full(3, np.inf)
            count["imu"] += 1
        elif isinstance(m, JointState) and i % 53 == 1:
            m.positions = m.positions.copy()
            m.positions[4] = np.nan
            count["joints"] += 1
        elif isinstance(m, FootForce) and i % 41 == 2:
            m.value = float("nan")
            count["force"] += 1
    return stream, count


def test_nan_measurements_give_finite_outputs(go1_robot, rng: np.random.Generator) -> None:
    stream, injected = _inject_nans(_standing_stream(go1_robot, rng))
    assert min(injected.values()) > 10
    n = len(go1_robot.foot_names)
    ekf = GtsamInekf(go1_robot, initializer(), ThresholdContactDetector(go1_robot.foot_names, [50.0] * n, [25.0] * n), gravity_mps2=G)
    dr = DeadReckoning(initializer(), go1_robot.base_R_imu, go1_robot.base_p_imu, gravity_mps2=G, robot=go1_robot)
    for est in (ekf, dr):
        outs = _run(est, stream)
        assert len(outs) > 500, est.name
        for o in outs:
            assert np.all(np.isfinite(o.world_p_base)) and np.all(np.isfinite(o.world_q_base_xyzw))
            assert np.all(np.isfinite(o.world_v_base)) and np.all(np.isfinite(o.pose_covariance))
        assert est.summary()["rejected_nonfinite"] >= injected["imu"], est.name
        # standing on the ground: start height from kinematics, base stays near it
        assert outs[0].world_p_base[2] == pytest.approx(0.311, abs=0.005)
    assert ekf.summary()["rejected_nonfinite_force"] == injected["force"]
    ekf_outs = _run(
        GtsamInekf(go1_robot, initializer(), ThresholdContactDetector(go1_robot.foot_names, [50.0] * n, [25.0] * n), gravity_mps2=G),
        _inject_nans(_standing_stream(go1_robot, np.random.default_rng(7)))[0],
    )
    assert np.linalg.norm(ekf_outs[-1].world_p_base - ekf_outs[0].world_p_base) < 0.02


# ----------------------------------------------------------------------------- registry and the real log


def test_factories_are_registered(go1_robot) -> None:
    from fgquad.config import load_config

    registry = load_all()
    config = load_config()
    assert isinstance(registry["dead_reckoning"].factory(config, go1_robot, None), DeadReckoning)
    assert isinstance(registry["gtsam_inekf"].factory(config, go1_robot, None), GtsamInekf)
    # the registry's metadata: report order (the paper's ekf, then the graph), online or offline
    assert list(registry)[:3] == ["ekf", "graph", "batch"]
    assert not registry["batch"].online and registry["graph"].online and registry["ekf"].online


def test_estimators_of_one_run_share_one_front_end_and_one_ekf(go1_robot) -> None:
    from fgquad.config import load_config
    from fgquad.estimators.base import make_estimators

    estimators, context = make_estimators(["ekf", "graph", "batch", "kin"], load_config(), go1_robot)
    shared = context.shared
    assert shared is not None and context.dependents == {"ekf", "graph", "batch"}
    assert estimators["graph"].shared is shared and estimators["batch"].shared is shared and estimators["ekf"].shared is shared
    alone = make_estimator("graph", load_config(), go1_robot)
    assert alone.shared is not shared  # built alone, an estimator has a front end of its own


def _end_drift(result, truth) -> tuple[float, float, float]:
    """(end_xy [m], end_yaw [deg], ATE RMSE [m]) as benchmarks/real_log_check.py computes them."""
    est, gt = result.trajectory(), truth.trajectory()
    t, p, q = est.timestamps_s, est.positions_xyz, est.orientations_quat_xyzw
    g0 = int(np.searchsorted(gt.timestamps_s, t[0]))
    e0, e1 = (int(np.argmin(np.abs(t - gt.timestamps_s[i]))) for i in (g0, -1))
    yaw_e = [yaw_of(matrix_from_quat_xyzw(q[i])) for i in (e0, e1)]
    yaw_g = [yaw_of(matrix_from_quat_xyzw(gt.orientations_quat_xyzw[i])) for i in (g0, -1)]
    end = gt.positions_xyz[g0] + rot_z(yaw_g[0] - yaw_e[0]) @ (p[e1] - p[e0])
    end_xy = float(np.linalg.norm((end - gt.positions_xyz[-1])[:2]))
    end_yaw = float(np.degrees(wrap_angle((yaw_e[1] - yaw_e[0]) - (yaw_g[1] - yaw_g[0]))))
    idx = np.array([int(np.argmin(np.abs(t - s))) for s in gt.timestamps_s])
    A, B = p[idx], gt.positions_xyz
    U, _, Vt = np.linalg.svd((B - B.mean(0)).T @ (A - A.mean(0)))
    Rm = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    err = B - B.mean(0) - (A - A.mean(0)) @ Rm.T
    return end_xy, end_yaw, float(np.sqrt(np.mean(np.sum(err**2, axis=1))))


def test_gtsam_inekf_on_the_real_go1_lap() -> None:
    if not GO1_LOG.is_file():
        pytest.skip(f"real data not found: {GO1_LOG}")
    from fgquad.config import load_config
    from fgquad.estimators.base import make_estimator
    from fgquad.estimators.runner import run_estimators
    from fgquad.io.reader import LogReader
    from fgquad.robot import load_robot

    config = load_config(Path(__file__).resolve().parents[1] / "configs" / "go1_square.yaml")
    robot = load_robot(config.robot)
    reader = LogReader(GO1_LOG, config.topics, robot.foot_names, required=("imu", "joint_states", "ground_truth_pose"))
    first_imu_s: list[float] = []

    def stream():
        for m in reader:
            if isinstance(m, ImuSample) and not first_imu_s:
                first_imu_s.append(m.stamp_s)
            yield m

    results, truth = run_estimators(stream(), {"gtsam_inekf": make_estimator("gtsam_inekf", config, robot)})
    res = results["gtsam_inekf"]
    end_xy, end_yaw, ate = _end_drift(res, truth)
    # measured: 0.14 m, -6.1 deg, ATE 0.22 m (README reference for this peer: 0.14 m, 6 deg, 0.22 m)
    assert end_xy < 0.25, f"end xy {end_xy:.3f} m"
    assert abs(end_yaw) < 8.0, f"end yaw {end_yaw:.2f} deg"
    assert ate < 0.3, f"ATE {ate:.3f} m"
    assert res.summary["gtsam_errors"] == 0 and res.summary["init_static"]
    assert 1.5 < res.summary["init_stamp_s"] - first_imu_s[0] < 2.2  # the static stand, not the stand-up
    assert res.timing()["output_rate_hz"] == pytest.approx(400.0, rel=0.02)
