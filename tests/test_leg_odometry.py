"""Leg odometry: Jacobian and eq.-3 velocity, covariance consistency, Algorithms 1 and 2,
rolling feet, frozen encoders, and the ``kin`` estimator on simulated and real logs.

Simulated logs give the truth: /ground_truth/twist is the world-frame base velocity and
angular rate, rotated into the base with the true orientation; /ground_truth/contact the
true stance. A second fabricator makes four feet whose 2 cm spheres roll on the ground
(the simulator's feet are points at the foot frame) while the base moves and pitches.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from fgquad.config import load_config
from fgquad.errors import ConfigError
from fgquad.estimators.base import load_all, make_estimator
from fgquad.estimators.kin import KinematicOdometry
from fgquad.frontend.differentiator import LeastSquaresDifferentiator
from fgquad.estimators.leg_position import FootholdLegPosition, IncrementalLegPosition
from fgquad.frontend.leg_velocity import LegOdometry, LegVelocity, make_leg_odometry
from fgquad.geometry import rot_y, so3_log
from fgquad.io.reader import LogReader
from fgquad.measurements import GroundTruthContact, GroundTruthPose, GroundTruthTwist, ImuSample, JointState
from fgquad.sim import simulate

from conftest import CONFIGS  # noqa: E402

NOISE_FREE: dict[str, Any] = {
    "imu": {
        "gyro_noise": 0.0, "accel_noise": 0.0, "gyro_bias_rw": 0.0, "accel_bias_rw": 0.0,
        "gyro_bias0": [0.0] * 3, "accel_bias0": [0.0] * 3,
    },
    "encoders": {"noise_rad": 0.0, "resolution_rad": 0.0},
}


# ----------------------------------------------------------------------------- fabricators


@dataclass
class TruthLog:
    """Joint states of a simulated log with the truth at the same stamps (100 Hz)."""

    joints: list[JointState]
    world_p: np.ndarray  # (N, 3)
    world_R: np.ndarray  # (N, 3, 3)
    base_v: np.ndarray  # (N, 3) true base velocity, base frame
    base_omega: np.ndarray  # (N, 3) true angular rate, base frame
    stance: list[dict[str, bool]]  # true contact

    def index(self, stamp_s: float) -> int:
        return int(round(stamp_s * 100.0))

    def path_length(self) -> float:
        return float(np.sum(np.linalg.norm(np.diff(self.world_p[:, :2], axis=0), axis=1)))


def _read_truth_log(path: Path, config) -> TruthLog:
    joints, poses, twists, contacts = [], [], [], []
    for m in LogReader(path, config.topics, tuple(f.name for f in config.robot.feet)):
        if isinstance(m, JointState):
            joints.append(m)
        elif isinstance(m, GroundTruthPose):
            poses.append(m)
        elif isinstance(m, GroundTruthTwist):
            twists.append(m)
        elif isinstance(m, GroundTruthContact):
            contacts.append(m)
    assert [j.stamp_s for j in joints] == [p.stamp_s for p in poses] == [t.stamp_s for t in twists]
    R = Rotation.from_quat(np.array([p.world_q_body_xyzw for p in poses])).as_matrix()
    return TruthLog(
        joints=joints,
        world_p=np.array([p.world_p_body for p in poses]),
        world_R=R,
        base_v=np.einsum("nji,nj->ni", R, np.array([t.linear for t in twists])),
        base_omega=np.einsum("nji,nj->ni", R, np.array([t.angular for t in twists])),
        stance=[dict(zip(c.feet, map(bool, c.in_contact))) for c in contacts],
    )


@pytest.fixture(scope="module")
def walk(tmp_path_factory) -> TruthLog:
    """Noise-free trot of 10 s along the default square (straight, then into the first corner), point feet."""
    config = load_config(overrides={"sim": {**NOISE_FREE, "duration_s": 10.0, "standing_s": 1.0, "rolling_feet": False}})
    path = tmp_path_factory.mktemp("walk") / "walk.mcap"
    simulate(config, path)
    return _read_truth_log(path, config)


@pytest.fixture(scope="module")
def rolling_walk(tmp_path_factory) -> TruthLog:
    """The same trot with the feet's collision spheres rolling (the simulator's default)."""
    config = load_config(overrides={"sim": {**NOISE_FREE, "duration_s": 10.0, "standing_s": 1.0}})
    path = tmp_path_factory.mktemp("rolling_walk") / "walk.mcap"
    simulate(config, path)
    return _read_truth_log(path, config)


def _run_velocity(
    lo: LegOdometry, log: TruthLog, joints: list[JointState] | None = None, omega: np.ndarray | None = None
) -> dict[float, LegVelocity]:
    """Feed a log with the true stance and orientation; outputs by joint stamp."""
    out = {}
    for k, js in enumerate(joints or log.joints):
        w = log.base_omega[k] if omega is None else omega[k]
        v = lo.update(js, w, log.stance[k], log.world_R[k])
        if v is not None:
            out[js.stamp_s] = v
    return out


def _standing_q(robot) -> np.ndarray:
    names = robot.joint_names
    return robot.q_from_named(names, np.array([0.0 if "hip" in n else (0.8 if "thigh" in n else -1.5) for n in names]))


def _base_motion(t: float, duration_s: float, dx_m: float = 0.12) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Forward by dx (smoothstep), bobbing and pitching: world_p, world_v, world_R, base ω."""
    u, w = t / duration_s, 2.0 * np.pi / duration_s
    p = np.array([dx_m * (3 * u**2 - 2 * u**3), 0.0, 0.01 * np.sin(w * t)])
    v = np.array([dx_m * (6 * u - 6 * u**2) / duration_s, 0.0, 0.01 * w * np.cos(w * t)])
    return p, v, rot_y(0.05 * np.sin(w * t)), np.array([0.0, 0.05 * w * np.cos(w * t), 0.0])


@dataclass
class StanceStream:
    joints: list[JointState]
    world_p: np.ndarray
    world_R: np.ndarray
    base_v: np.ndarray
    base_omega: np.ndarray


def _stance_stream(robot, radius_m: float, duration_s: float = 1.0, dt: float = 0.0025, velocities: bool = False) -> StanceStream:
    """All four feet on flat ground, each sphere of ``radius_m`` rolling without slip.

    Rolling moves a sphere's centre by r (Δφ × e_z) for a world rotation Δφ of the foot
    link, so each sample solves IK for the centres and the foot rotations together (a few
    fixed-point passes). ``radius_m`` = 0 keeps the foot-frame origins fixed (point feet);
    ``velocities`` logs exact joint velocities (central differences of the IK over 1e-4 s).
    """
    pin = robot._pin
    e_z = np.array([0.0, 0.0, 1.0])

    def foot_rotations(q: np.ndarray) -> np.ndarray:
        pin.forwardKinematics(robot.model, robot.data, q)
        pin.updateFramePlacements(robot.model, robot.data)
        return np.array([robot.data.oMf[f.frame_id].rotation for f in robot.feet])

    q = _standing_q(robot)
    p0, _, R0, _ = _base_motion(0.0, duration_s)
    centres = p0 + robot.base_p_feet(q) @ R0.T
    Rf_prev = R0 @ foot_rotations(q)
    joints, P, Rs, V, W = [], [], [], [], []
    for t in np.arange(0.0, duration_s + 1e-9, dt):
        p, v, R, w = _base_motion(t, duration_s)
        dphi = np.zeros((len(robot.feet), 3))
        for _ in range(4):
            c = centres + radius_m * np.cross(dphi, e_z)
            q = robot.inverse_kinematics((c - p) @ R, q)
            Rf = R @ foot_rotations(q)
            dphi = np.array([so3_log(a @ b.T) for a, b in zip(Rf, Rf_prev)])
        centres, Rf_prev = c, Rf
        named = robot.named_from_q(q)
        qd = None
        if velocities:
            assert radius_m == 0.0
            h = 1e-4
            ends = []
            for s in (-h, h):
                ps, _, Rs_, _ = _base_motion(t + s, duration_s)
                ends.append(robot.named_from_q(robot.inverse_kinematics((centres - ps) @ Rs_, q)))
            qd = np.array([(ends[1][n] - ends[0][n]) / (2 * h) for n in named])
        joints.append(JointState(float(t), tuple(named), np.array(list(named.values())), qd))
        P.append(p)
        Rs.append(R)
        V.append(R.T @ v)
        W.append(w)
    return StanceStream(joints, np.array(P), np.array(Rs), np.array(V), np.array(W))


# ----------------------------------------------------------------------------- differentiator


def test_differentiator_is_exact_for_quadratics_and_has_the_documented_noise_gain() -> None:
    h = 0.01
    regular = 0.3 + np.arange(7) * h
    irregular = regular + np.array([0, 1, -1, 2, 0, -2, 1]) * 1e-3
    cases = [  # (differentiator, stamps): order 1 is exact for quadratics only at the centre of regular stamps
        (LeastSquaresDifferentiator(7, 1, 3), regular),
        (LeastSquaresDifferentiator(5, 2, 0), irregular),
        (LeastSquaresDifferentiator(7, 2, 1), irregular),
    ]
    for diff, t in cases:
        x = 1.0 + 2.0 * t - 3.0 * t**2
        c = diff.weights(t[-diff.window :])
        t_eval = t[len(t) - 1 - diff.lag_samples]
        assert c @ x[-diff.window :] == pytest.approx(2.0 - 6.0 * t_eval, abs=1e-9)
    c = LeastSquaresDifferentiator(5, 1).weights(irregular[:5])
    assert c @ (1.0 + 2.0 * irregular[:5]) == pytest.approx(2.0, abs=1e-9)  # and for lines on any stamps
    for n in (3, 5, 9):  # order 1: sum c² = 12 / (h² N (N² − 1))
        assert LeastSquaresDifferentiator(n, 1).regular_noise_gain(h) == pytest.approx(12.0 / (h * h * n * (n * n - 1)))
    assert LeastSquaresDifferentiator(5, 2).regular_noise_gain(h) > 10 * LeastSquaresDifferentiator(5, 1).regular_noise_gain(h)
    with pytest.raises(ValueError):
        LeastSquaresDifferentiator(2, 2)


# ----------------------------------------------------------------------------- velocity against the truth


def test_jacobian_velocity_with_logged_joint_velocities_is_exact(go1_robot) -> None:
    stream = _stance_stream(go1_robot, 0.0, duration_s=0.5, velocities=True)
    lo = LegOdometry(go1_robot, rolling_feet=False)
    errors = []
    for k, js in enumerate(stream.joints):
        out = lo.update(js, stream.base_omega[k], dict.fromkeys(go1_robot.foot_names, True), stream.world_R[k])
        assert out is not None and out.delay_s == 0.0 and len(out.feet) == 4
        errors.append(out.base_v - stream.base_v[k])
    assert np.max(np.abs(errors)) < 1e-4
    assert np.max(np.linalg.norm(stream.base_v, axis=1)) > 0.15  # it moved


def test_jacobian_velocity_matches_the_simulated_truth(go1_robot, walk: TruthLog) -> None:
    lo = LegOdometry(go1_robot, rolling_feet=False)
    outs = _run_velocity(lo, walk)
    assert len(outs) > 0.85 * len(walk.joints)
    err = np.array([v.base_v - walk.base_v[walk.index(t - v.delay_s)] for t, v in outs.items()])
    speed = np.array([np.linalg.norm(walk.base_v[walk.index(t)]) for t in outs])
    assert speed.max() > 0.45 and np.abs(walk.base_omega[:, 2]).max() > 0.5  # walking and turning
    rms = np.sqrt(np.mean(err**2, axis=0))
    assert np.all(rms < 3e-3), rms  # the differentiator's cubic term only
    assert np.max(np.abs(err)) < 1e-2
    np.testing.assert_allclose([v.delay_s for v in outs.values()], 0.02)  # centre of 5 samples at 100 Hz


def test_rolling_model_matches_the_simulated_rolling_feet(go1_robot, rolling_walk: TruthLog) -> None:
    # the simulator's rolling spheres and the estimator's rolling model agree as the point models do;
    # the point model on rolling feet is biased by the rolling speed (~r times the calf's rate)
    rms = {}
    for rolling in (True, False):
        outs = _run_velocity(LegOdometry(go1_robot, rolling_feet=rolling), rolling_walk)
        err = np.array([v.base_v - rolling_walk.base_v[rolling_walk.index(t - v.delay_s)] for t, v in outs.items()])
        rms[rolling] = np.sqrt(np.mean(err**2, axis=0))
    assert np.all(rms[True] < 3e-3), rms
    assert rms[False][0] > 3.0 * rms[True][0], rms


def test_eq3_window_velocity_matches_the_truth_over_its_window(go1_robot, walk: TruthLog) -> None:
    def errors(window_omega: str) -> np.ndarray:
        lo = LegOdometry(go1_robot, method="window", window_samples=15, window_omega=window_omega, rolling_feet=False)
        outs = _run_velocity(lo, walk)
        assert len(outs) > 0.5 * len(walk.joints)
        err = []
        for t, v in outs.items():
            k = walk.index(t)
            # the window difference is the window's mean velocity (trapezoid over its samples)
            vt = walk.base_v[k - 15 : k + 1]
            err.append(v.base_v - (0.5 * (vt[0] + vt[-1]) + vt[1:-1].sum(axis=0)) / 15.0)
        return np.array(err)

    exact = errors("mean")
    assert np.all(np.sqrt(np.mean(exact**2, axis=0)) < 4e-3) and np.max(np.abs(exact)) < 1e-2
    # the paper's literal ω_k × p_k mixes the latest rate with a 0.15 s mean: biased in turns
    literal = errors("latest")
    assert np.sqrt(np.mean(literal**2)) > 5 * np.sqrt(np.mean(exact**2))


# ----------------------------------------------------------------------------- covariance consistency


@pytest.mark.parametrize("method", ["jacobian", "window"])
def test_reported_covariance_is_consistent_with_encoder_and_gyro_noise(
    go1_robot, walk: TruthLog, rng: np.random.Generator, method: str
) -> None:
    """NEES of (noisy − noise-free) outputs: the errors the noise causes, against the reported covariance."""
    sigma_q, sigma_w = 1e-3, 0.01
    kwargs = dict(method=method, encoder_sigma_rad=sigma_q, gyro_sigma_radps=sigma_w, velocity_floor_mps=0.0, rolling_feet=False)
    clean = _run_velocity(LegOdometry(go1_robot, **kwargs), walk)
    noisy_joints = [JointState(j.stamp_s, j.names, j.positions + rng.normal(0.0, sigma_q, len(j.positions))) for j in walk.joints]
    noisy_omega = walk.base_omega + rng.normal(0.0, sigma_w, walk.base_omega.shape)
    noisy = _run_velocity(LegOdometry(go1_robot, **kwargs), walk, noisy_joints, noisy_omega)
    assert noisy.keys() == clean.keys()
    fused, per_foot = [], []
    for t, v in noisy.items():
        e = v.base_v - clean[t].base_v
        fused.append(e @ np.linalg.solve(v.covariance, e))
        for foot in v.feet:
            ef = v.per_foot_v[foot] - clean[t].per_foot_v[foot]
            per_foot.append(ef @ np.linalg.solve(v.per_foot_cov[foot], ef))
    assert len(fused) > 300
    assert 2.5 < np.mean(fused) < 3.5, np.mean(fused)
    assert 2.5 < np.mean(per_foot) < 3.5, np.mean(per_foot)
    # the floor adds model error on top: the same errors then look smaller
    floored = _run_velocity(LegOdometry(go1_robot, **{**kwargs, "velocity_floor_mps": 0.05}), walk, noisy_joints, noisy_omega)
    t0 = next(iter(floored))
    assert np.all(np.linalg.eigvalsh(floored[t0].covariance - noisy[t0].covariance) > 0)


# ----------------------------------------------------------------------------- Algorithms 1 and 2


def test_algorithms_1_and_2_track_the_true_position(go1_robot, walk: TruthLog) -> None:
    lo = LegOdometry(go1_robot, rolling_feet=False)
    alg1 = IncrementalLegPosition(walk.world_p[0])
    alg2 = FootholdLegPosition(walk.world_p[0], len(go1_robot.foot_names))
    world_v = None
    worst = [0.0, 0.0]
    for k, js in enumerate(walk.joints):
        v = lo.update(js, walk.base_omega[k], walk.stance[k], walk.world_R[k])
        if v is not None:
            world_v = walk.world_R[k] @ v.base_v
        for i, alg in enumerate((alg1, alg2)):
            alg.update(walk.world_R[k], lo.last_sample, world_v)
            worst[i] = max(worst[i], float(np.linalg.norm((alg.world_p_base - walk.world_p[k])[:2])))
    distance = walk.path_length()
    assert distance > 3.0
    assert worst[0] < 3e-3 * distance and worst[1] < 3e-3 * distance, worst  # a few mm per metre
    assert abs(alg1.world_p_base[2] - walk.world_p[-1, 2]) < 0.02
    # true trot timing has short flights (no foot down): they coast on the leg velocity
    assert alg1.coasting.unsupported > 0 and alg1.coasting.coasted == alg1.coasting.unsupported


def test_algorithm_2_registers_footholds_at_touchdown_and_forgets_them_at_liftoff(go1_robot) -> None:
    from fgquad.frontend.leg_velocity import KinematicSample

    feet = np.array([[0.2, 0.1, -0.3], [0.2, -0.1, -0.3], [-0.2, 0.1, -0.3], [-0.2, -0.1, -0.3]])
    alg = FootholdLegPosition(np.array([1.0, 2.0, 0.3]), 4)
    alg.update(np.eye(3), KinematicSample(0.0, feet, np.array([True, False, False, True]), True))
    np.testing.assert_allclose(alg.footholds[0], [1.2, 2.1, 0.0])
    assert np.isnan(alg.footholds[1]).all()
    moved = feet - [0.05, 0.0, 0.0]  # the base moved 5 cm forward over the planted feet
    alg.update(np.eye(3), KinematicSample(0.01, moved, np.array([True, True, False, True]), True))
    np.testing.assert_allclose(alg.world_p_base, [1.05, 2.0, 0.3])
    np.testing.assert_allclose(alg.footholds[1], [1.05 + 0.15, 2.0 - 0.1, 0.0])  # registered from the new estimate
    alg.update(np.eye(3), KinematicSample(0.02, moved, np.array([False, True, False, False]), True))
    assert np.isnan(alg.footholds[0]).all() and np.isnan(alg.footholds[3]).all()
    np.testing.assert_allclose(alg.world_p_base, [1.05, 2.0, 0.3])


# ----------------------------------------------------------------------------- rolling feet


def test_rolling_model_removes_the_error_of_rolling_spherical_feet(go1_robot) -> None:
    radius = 0.02
    assert all(f.radius_m == pytest.approx(radius) for f in go1_robot.feet)  # from the URDF
    stream = _stance_stream(go1_robot, radius)
    results = {}
    for rolling in (True, False):
        lo = LegOdometry(go1_robot, rolling_feet=rolling, velocity_floor_mps=0.0)
        alg1 = IncrementalLegPosition(stream.world_p[0])
        alg2 = FootholdLegPosition(stream.world_p[0], 4)
        err = []
        for k, js in enumerate(stream.joints):
            v = lo.update(js, stream.base_omega[k], dict.fromkeys(go1_robot.foot_names, True), stream.world_R[k])
            alg1.update(stream.world_R[k], lo.last_sample)
            alg2.update(stream.world_R[k], lo.last_sample)
            if v is not None:
                err.append(v.base_v - stream.base_v[k - 2])  # centred differentiator: 2 samples back
        end = [np.linalg.norm(a.world_p_base - stream.world_p[-1]) for a in (alg1, alg2)]
        results[rolling] = (float(np.sqrt(np.mean(np.square(err)))), max(end))
    (v_on, p_on), (v_off, p_off) = results[True], results[False]
    assert v_on < 5e-4 and p_on < 1e-4, results[True]
    assert v_off > 10 * v_on and p_off > 5e-3, results[False]  # ~7 % of the 12 cm the base moved


def test_rolling_anchors_stay_fixed_in_the_world(go1_robot) -> None:
    stream = _stance_stream(go1_robot, 0.02, duration_s=0.5)
    lo = LegOdometry(go1_robot, rolling_feet=True)
    world = []
    for k, js in enumerate(stream.joints):
        lo.update(js, stream.base_omega[k], dict.fromkeys(go1_robot.foot_names, True), stream.world_R[k])
        world.append(stream.world_p[k] + lo.base_p_feet @ stream.world_R[k].T)
    world = np.array(world)
    assert np.max(np.abs(world - world[0])) < 1e-4
    np.testing.assert_allclose(world[0, :, 2], world[0, 0, 2])  # the ground under every foot


# ----------------------------------------------------------------------------- bad input


def test_frozen_encoders_and_joint_gaps_give_no_garbage(go1_robot, walk: TruthLog) -> None:
    joints = list(walk.joints)
    k0, k1 = 300, 350  # 0.5 s frozen while walking
    frozen = [JointState(j.stamp_s, j.names, joints[k0].positions.copy()) for j in joints[k0:k1]]
    joints[k0:k1] = frozen
    keep = [k for k in range(len(joints)) if not 600 <= k < 620]  # a 0.2 s gap in the joint stream
    lo = LegOdometry(go1_robot, rolling_feet=False)
    outs = {}
    for k in keep:
        v = lo.update(joints[k], walk.base_omega[k], walk.stance[k], walk.world_R[k])
        if v is not None:
            outs[k] = v
    s = lo.summary()
    assert s["frozen_episodes"] == 1 and s["frozen_samples"] >= 45
    assert s["joint_gaps"] == 1 and s["history_restarts"] >= 3  # start, after the freeze, after the gap
    assert not any(k0 + 3 < k <= k1 for k in outs)  # nothing while frozen (after frozen_s)
    err = np.array([np.linalg.norm(v.base_v - walk.base_v[k - 2]) for k, v in outs.items() if not k0 <= k <= k0 + 3])
    assert err.max() < 0.02, err.max()
    # standing still with unchanged encoders is not a freeze
    still = LegOdometry(go1_robot)
    for k in range(20):
        still.update(JointState(k * 0.01, joints[0].names, joints[0].positions), np.zeros(3), walk.stance[0])
    assert "frozen_episodes" not in still.summary() and still.joints_still()



def test_encoder_noise_alone_does_not_read_as_joint_motion(go1_robot, walk: TruthLog) -> None:
    """Standing joints read with 1 mrad encoder noise at 100 Hz are still in (nearly) every window; a
    joint that moves 20 mrad within the window is not."""
    names, q0 = walk.joints[0].names, np.asarray(walk.joints[0].positions, float)
    rng = np.random.default_rng(3)
    lo = LegOdometry(go1_robot, encoder_sigma_rad=1.0e-3)
    still = []
    for k in range(1000):
        lo.update(JointState(k * 0.01, names, q0 + rng.normal(0.0, 1.0e-3, q0.shape)), np.zeros(3), walk.stance[0])
        if k >= 10:
            still.append(lo.joints_still())
    assert np.mean(still) > 0.99, np.mean(still)  # a fixed 5 mrad tolerance gave ~0.8
    q = q0.copy()
    for k in range(1000, 1011):
        q[2] += 2.0e-3  # 20 mrad over 0.1 s
        lo.update(JointState(k * 0.01, names, q + rng.normal(0.0, 1.0e-3, q0.shape)), np.zeros(3), walk.stance[0])
    assert not lo.joints_still()

def test_standing_joints_read_still_whatever_the_stamps_jitter(go1_robot, walk: TruthLog) -> None:
    """The real Go1 log's joint stamps are 2.4-2.6 ms apart, not on a grid: the samples kept within the
    last 0.1 s then spanned less than 0.1 s most of the time, and the joints never read still (no
    standstill update or factor on the real lap at all, its standing start included)."""
    names, q0 = walk.joints[0].names, np.asarray(walk.joints[0].positions, float)
    rng = np.random.default_rng(5)
    lo = LegOdometry(go1_robot)
    t, still = 0.0, []
    for k in range(400):
        t += rng.uniform(2.4e-3, 2.6e-3)
        lo.update(JointState(t, names, q0), np.zeros(3), walk.stance[0])
        if t > 0.11:
            still.append(lo.joints_still())
    assert all(still), np.mean(still)


def test_non_finite_and_out_of_order_joint_samples_are_dropped(go1_robot, walk: TruthLog) -> None:
    lo = LegOdometry(go1_robot)
    js = walk.joints[10]
    assert lo.update(JointState(js.stamp_s, js.names, np.full(len(js.positions), np.nan)), np.zeros(3), walk.stance[10]) is None
    lo.update(js, np.zeros(3), walk.stance[10])
    assert lo.update(walk.joints[9], np.zeros(3), walk.stance[9]) is None
    assert lo.update(walk.joints[11], np.array([np.inf, 0.0, 0.0]), walk.stance[11]) is None
    s = lo.summary()
    assert (s["rejected_nonfinite"], s["rejected_stamp"], s["samples"]) == (2, 1, 1)


def test_liftoff_guard_delays_and_keeps_lifting_feet_out(go1_robot, walk: TruthLog) -> None:
    guard = 3
    lo = LegOdometry(go1_robot, rolling_feet=False, liftoff_guard_samples=guard)
    outs = _run_velocity(lo, walk)
    np.testing.assert_allclose([v.delay_s for v in outs.values()], 0.01 * (2 + guard))
    err = np.array([v.base_v - walk.base_v[walk.index(t - v.delay_s)] for t, v in outs.items()])
    assert np.all(np.sqrt(np.mean(err**2, axis=0)) < 3e-3)
    # a foot lifting at k is not used for the velocity of k − guard
    for t, v in outs.items():
        k = walk.index(t)
        for foot in v.feet:
            assert walk.stance[k][foot]
    assert lo.last_sample.stamp_s == pytest.approx(walk.joints[-1 - guard].stamp_s)


def test_make_leg_odometry_unpacks_the_config(go1_robot) -> None:
    config = load_config(CONFIGS / "go1_square.yaml")
    lo = make_leg_odometry(config, go1_robot)
    assert lo.rolling and lo.guard == config.leg_odometry.liftoff_guard_samples > 0
    np.testing.assert_allclose(lo.radius, 0.02)
    assert make_leg_odometry(load_config(), go1_robot).rolling  # feet are spheres that roll, in the simulator too
    with pytest.raises(ConfigError):
        load_config(overrides={"leg_odometry": {"method": "fourier"}})


# ----------------------------------------------------------------------------- the kin estimator


def _run(est, messages) -> list:
    return [out for m in messages if (out := est.process(m)) is not None]


@pytest.fixture(scope="module")
def noisy_walk(tmp_path_factory) -> tuple[list, list[GroundTruthPose], Any]:
    """The default scenario (noise, biases, foot-sensor offsets and jitter), shortened to 16 s."""
    config = load_config(CONFIGS / "scenarios" / "default.yaml", overrides={"sim": {"duration_s": 16.0}})
    path = tmp_path_factory.mktemp("noisy") / "default16.mcap"
    simulate(config, path)
    messages = list(LogReader(path, config.topics, tuple(f.name for f in config.robot.feet)))
    truth = [m for m in messages if isinstance(m, GroundTruthPose)]
    return messages, truth, config


def _trajectory_errors(outs, truth: list[GroundTruthPose]) -> tuple[float, float, float]:
    """(end xy error / path [-], max xy error [m], max roll/pitch error [deg]) at the truth stamps."""
    by_stamp = {round(o.stamp_s, 6): o for o in outs}
    pairs = [(by_stamp[round(g.stamp_s, 6)], g) for g in truth if round(g.stamp_s, 6) in by_stamp]
    p_err = np.array([(o.world_p_base - g.world_p_body)[:2] for o, g in pairs])
    R_err = [
        Rotation.from_quat(g.world_q_body_xyzw).inv() * Rotation.from_quat(o.world_q_base_xyzw) for o, g in pairs
    ]
    tilt = max(np.degrees(np.arccos(np.clip(r.as_matrix()[2, 2], -1.0, 1.0))) for r in R_err)
    path = np.sum(np.linalg.norm(np.diff([g.world_p_body[:2] for _, g in pairs], axis=0), axis=1))
    return float(np.linalg.norm(p_err[-1]) / path), float(np.max(np.linalg.norm(p_err, axis=1))), float(tilt)


def test_kin_on_the_default_simulation_has_bounded_drift(go1_robot, noisy_walk) -> None:
    messages, truth, config = noisy_walk
    est = make_estimator("kin", config, go1_robot)
    assert isinstance(est, KinematicOdometry)
    outs = _run(est, messages)
    imu = [m for m in messages if isinstance(m, ImuSample)]
    assert len(outs) == len([m for m in imu if m.stamp_s >= outs[0].stamp_s])  # one per IMU sample
    end_ratio, worst_xy, tilt = _trajectory_errors(outs, truth)
    assert end_ratio < 0.02, end_ratio
    # measured 0.9°: 1 s of standing pins the gyro bias to ~1e-3 rad/s (the simulated gyro noise)
    assert worst_xy < 0.1 and tilt < 1.2, (worst_xy, tilt)
    s = est.summary()
    assert s["init_static"] and s["alg1_alg2_end_difference_m"] < 0.1
    assert all(np.all(np.isfinite(o.pose_covariance)) for o in outs[-10:])


def test_kin_with_frozen_encoders_stays_finite_and_bounded(go1_robot, noisy_walk) -> None:
    messages, truth, config = noisy_walk
    joints = [m for m in messages if isinstance(m, JointState)]
    frozen_at = next(j for j in joints if j.stamp_s >= 8.0)
    stream = [
        JointState(m.stamp_s, m.names, frozen_at.positions.copy()) if isinstance(m, JointState) and 8.0 <= m.stamp_s < 8.5 else m
        for m in messages
    ]
    est = make_estimator("kin", config, go1_robot)
    outs = _run(est, stream)
    assert all(np.all(np.isfinite(o.world_p_base)) and np.all(np.isfinite(o.world_v_base)) for o in outs)
    s = est.summary()
    assert s["leg_odometry"]["frozen_episodes"] == 1 and s["leg_samples_rejected"] >= 40
    end_ratio, worst_xy, _ = _trajectory_errors(outs, truth)
    assert worst_xy < 0.3 and end_ratio < 0.05, (worst_xy, end_ratio)  # coasts 0.2 s, then holds for 0.3 s
    steps = np.linalg.norm(np.diff([o.world_p_base for o in outs], axis=0), axis=1)
    assert steps.max() < 0.02  # no jump when the encoders come back (measured 9 mm)


def test_kin_algorithm_switch_and_contact_sources(go1_robot, noisy_walk) -> None:
    messages, truth, config = noisy_walk
    assert "kin" in load_all()
    short = [m for m in messages if m.stamp_s < 8.0]
    ends = {}
    for algorithm, contact in ((1, "threshold"), (2, "threshold"), (1, "fsm")):
        overrides = {"sim": {"duration_s": 16.0}, "estimators": {"kin": {"algorithm": algorithm, "contact": contact}}}
        cfg = load_config(CONFIGS / "scenarios" / "default.yaml", overrides=overrides)
        est = make_estimator("kin", cfg, go1_robot)
        outs = _run(est, short)
        ends[(algorithm, contact)] = outs[-1].world_p_base
        s = est.summary()
        assert s["algorithm"] == algorithm
        np.testing.assert_allclose(outs[-1].world_p_base, s[f"alg{algorithm}_end_world_p_base"], atol=0.01)
    g_end = truth[int(round(7.99 * 100))].world_p_body
    for key, p in ends.items():
        assert np.linalg.norm((p - g_end)[:2]) < 0.1, key
    with pytest.raises(ConfigError):
        make_estimator("kin", load_config(overrides={"estimators": {"kin": {"stance_thresholds": {"XX": [1.0, 0.5]}}}}), go1_robot)
    with pytest.raises(ConfigError):
        make_estimator("kin", load_config(overrides={"estimators": {"kin": {"stance_thresholds": {"FL": [1.0, 5.0]}}}}), go1_robot)


def test_kin_on_the_real_go1_lap(go1_log) -> None:
    from fgquad.estimators.runner import run_estimators
    from fgquad.eval.metrics import ate, end_drift, path_length
    from fgquad.robot import load_robot

    config = load_config(CONFIGS / "go1_square.yaml")
    robot = load_robot(config.robot)
    reader = LogReader(go1_log, config.topics, robot.foot_names, required=("imu", "joint_states", "ground_truth_pose"))
    results, truth = run_estimators(reader, {"kin": make_estimator("kin", config, robot)})
    res = results["kin"]
    traj, gt = res.trajectory(), truth.trajectory()
    assert np.all(np.isfinite(traj.positions_xyz)) and np.all(np.isfinite(traj.orientations_quat_xyzw))
    assert res.timing()["output_rate_hz"] == pytest.approx(400.0, rel=0.02)
    drift = end_drift(gt, traj)
    # measured: end 0.16 m (-6.0 deg, the gyro's), ATE 0.10 m, distance 96 % of the mocap's
    assert drift.xy_m < 0.25 and abs(drift.yaw_error_deg) < 8.0, (drift.xy_m, drift.yaw_error_deg)
    assert ate(gt, traj).rmse < 0.15
    assert 0.92 < path_length(traj) / path_length(gt) < 1.02
    assert res.summary["init_static"] and res.summary["leg_odometry"].get("frozen_episodes", 0) == 0


# ----------------------------------------------------------------------------- the compiled sample step


def _same(a: Any, b: Any) -> bool:
    """Equal to the bit: arrays by value (NaN equal to NaN), the rest by ==."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return a is not None and b is not None and np.array_equal(a, b, equal_nan=True) and np.shape(a) == np.shape(b)
    return a == b


@pytest.mark.parametrize(
    ("options", "logged_velocities"),
    [
        ({}, False),
        ({}, True),
        ({"rolling_feet": False}, False),
        ({"liftoff_guard_samples": 2, "skip_touchdown_samples": 3}, False),
        ({"liftoff_guard_samples": 1}, True),
        ({"differentiator": LeastSquaresDifferentiator(7, 1, 1)}, False),
    ],
    ids=["defaults", "logged-velocities", "point-feet", "guard-and-skip", "guard-logged", "window-7-lag-1"],
)
def test_the_compiled_sample_step_gives_what_the_python_steps_gave_to_the_bit(
    go1_robot, rolling_walk: TruthLog, options: dict, logged_velocities: bool, rng
) -> None:
    """The Jacobian method's one-call step (``leg_kernels.leg_sample_kernel``) against the Python path it replaces,
    on a noisy rolling trot with flickering contacts, frozen encoders, joint gaps, a non-finite sample, a repeated
    stamp and no orientation now and then: every output, anchor set and kinematic sample equal with ``==``."""
    options = {"rolling_feet": True, **options}  # the config's default (the class's is point feet)
    compiled, python = LegOdometry(go1_robot, **options), LegOdometry(go1_robot, **options)
    assert compiled._compiled
    python._compiled = False
    joints = []
    for k, js in enumerate(rolling_walk.joints):
        positions = js.positions + rng.normal(0.0, 1e-3, js.positions.shape)
        if 400 <= k < 440:  # frozen encoders
            positions = joints[-1].positions if k > 400 else positions
        velocities = (js.velocities if js.velocities is not None else np.gradient(positions)) if logged_velocities else None
        if logged_velocities and (k % 97 == 13 or 300 <= k < 306):  # samples whose logged velocities are not finite
            velocities = np.full_like(positions, np.nan)
        stamp = js.stamp_s + 0.2 * ((k >= 700) + (k >= 777) + (k >= 851))  # gaps of 0.2 s, at three gait phases
        if k == 555:
            positions = positions.copy()
            positions[3] = np.nan
        if k == 600:
            stamp = joints[-1].stamp_s  # a repeated stamp
        joints.append(JointState(stamp, js.names, positions, velocities))
    n_outputs = 0
    for k, js in enumerate(joints):
        stance = dict(rolling_walk.stance[k])
        if 300 <= k < 306:  # no foot in stance while the logged velocities are missing: which one counts decides
            stance = dict.fromkeys(stance, False)
        if rng.random() < 0.05:  # a contact flicker
            foot = rng.choice(list(stance))
            stance[foot] = not stance[foot]
        omega = rolling_walk.base_omega[k] + rng.normal(0.0, 0.01, 3)
        R = None if k % 50 == 7 else rolling_walk.world_R[k]
        got, want = compiled.update(js, omega, stance, R), python.update(js, omega, stance, R)
        assert (got is None) == (want is None), k
        if got is not None:
            n_outputs += 1
            for field in ("stamp_s", "base_v", "covariance", "feet", "foot_v", "foot_cov", "method", "delay_s"):
                assert _same(getattr(got, field), getattr(want, field)), (k, field)
        assert _same(compiled.base_p_feet, python.base_p_feet), k
        a, b = compiled.last_sample, python.last_sample
        assert (a is None) == (b is None), k
        if a is not None:
            for field in ("stamp_s", "base_p_feet", "stance", "contiguous", "world_R_base", "q"):
                assert _same(getattr(a, field), getattr(b, field)), (k, field)
        assert compiled.joints_still() == python.joints_still()
    assert list(compiled.summary().items()) == list(python.summary().items())  # the counters' order too
    s = compiled.summary()
    assert n_outputs > 0.6 * len(joints)
    if logged_velocities and compiled.guard:  # the logged velocity G samples back missing: no output, not a crash
        assert s["no_logged_velocity"] > 0
    assert s["frozen_episodes"] == 1 and s["joint_gaps"] == 3 and s["rejected_nonfinite"] == 1 and s["rejected_stamp"] == 1
