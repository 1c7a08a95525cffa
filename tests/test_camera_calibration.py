"""Camera-to-base calibration: tracker frames (Kabsch), the SE(3) least squares on a simulated tracker
session, a bumped posture, hand-eye on a simulated tags_room log, and the ``fgquad calibrate`` CLI."""

from __future__ import annotations

from pathlib import Path

import gtsam
import numpy as np
import pytest
import yaml

from fgquad.camera.calibrate_cli import (
    load_session,
    read_handeye_samples,
    tracker_postures,
)
from fgquad.camera.calibration_sim import (
    BOARD_POINTS,
    SessionSpec,
    bumped,
    simulate_session,
)
from fgquad.camera.extrinsics import (
    frame_from_points,
    handeye_least_squares,
    handeye_opencv,
    handeye_residual,
    solve_base_T_camera,
)
from fgquad.cli import main
from fgquad.config import CameraMountConfig, load_config
from fgquad.errors import CameraError
from fgquad.geometry import invert_pose, pose_matrix, rpy_matrix, so3_log
from fgquad.sim import simulate

ROOT = Path(__file__).resolve().parents[1]
ROOM = ROOT / "configs" / "scenarios" / "tags_room.yaml"


def _error(truth: np.ndarray, estimate: np.ndarray) -> tuple[float, float]:
    """Translation [mm] and angle [deg] between two poses."""
    d = invert_pose(truth) @ estimate
    return 1000.0 * float(np.linalg.norm(d[:3, 3])), float(np.degrees(np.linalg.norm(so3_log(d[:3, :3]))))


def _random_pose(rng: np.random.Generator) -> np.ndarray:
    return pose_matrix(rpy_matrix(rng.uniform(-np.pi, np.pi, 3)), rng.uniform(-3.0, 3.0, 3))


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory):
    return simulate_session(tmp_path_factory.mktemp("session"))


# ----------------------------------------------------------------------------- tracker frames


def test_kabsch_frame_recovers_a_known_pose_and_its_noise(rng: np.random.Generator) -> None:
    tracker_T_board = _random_pose(rng)
    sigma = 30e-6
    nominal = {k: np.asarray(v) for k, v in BOARD_POINTS.items()}
    errors = []
    for _ in range(200):
        measured = {k: tracker_T_board[:3, :3] @ p + tracker_T_board[:3, 3] + rng.normal(0, sigma, 3) for k, p in nominal.items()}
        frame = frame_from_points(nominal, measured, sigma)
        errors.append(gtsam.Pose3.Logmap(gtsam.Pose3(invert_pose(tracker_T_board) @ frame.tracker_T_body)))
    errors = np.array(errors)
    assert frame.names == tuple(nominal) and 5e-6 < frame.rms_m < 60e-6
    # the spread of the fits is the covariance's (each axis within 30 %)
    np.testing.assert_allclose(errors.std(axis=0), np.sqrt(np.diag(frame.covariance)), rtol=0.3)
    assert np.abs(errors).max(axis=0)[3:].max() < 1e-4


def test_kabsch_frame_refuses_two_balls_and_a_line() -> None:
    nominal = {"a": [0, 0, 0], "b": [1, 0, 0], "c": [2, 0, 0]}
    with pytest.raises(CameraError, match="2 target ball"):
        frame_from_points(nominal, {"a": [0, 0, 0], "b": [1, 0, 0], "z": [0, 1, 0]})
    with pytest.raises(CameraError, match="one line"):
        frame_from_points(nominal, {"a": [0, 0, 0], "b": [1, 0, 0], "c": [2, 0, 0]})


# ----------------------------------------------------------------------------- tracker session


def test_simulated_tracker_session_recovers_the_extrinsic(session) -> None:
    postures, skipped, _ = tracker_postures(load_session(session.path), session.path.parent)
    assert len(postures) == 12 and not skipped
    solution = solve_base_T_camera(postures)
    mm, deg = _error(session.base_T_camera, solution.base_T_camera)
    assert mm < 1.0 and deg < 0.1  # the target
    # residuals consistent with the propagated noise: chi2(6) per posture, mean ~6
    assert 1.0 < np.mean(solution.mahalanobis) < 20.0
    assert solution.residual_mm.max() < 5.0 and solution.residual_deg.max() < 0.5
    sigma = np.sqrt(np.diag(solution.covariance))
    assert np.all(sigma[3:] < 1e-3) and np.all(sigma[:3] < np.radians(0.1))


def test_a_bumped_board_shows_as_the_largest_residual(tmp_path: Path) -> None:
    s = simulate_session(tmp_path, SessionSpec(n_postures=8, bump={5: bumped()}, seed=3))
    postures, _, _ = tracker_postures(load_session(s.path), s.path.parent)
    solution = solve_base_T_camera(postures)
    # largest under each posture's own covariance (an oblique view's PnP can turn as far, and be expected to)
    assert int(np.argmax(solution.mahalanobis)) == 5
    assert solution.mahalanobis[5] > 5 * np.median(solution.mahalanobis)


# ----------------------------------------------------------------------------- hand-eye


def test_handeye_residual_jacobians_match_numerical_derivatives(rng: np.random.Generator) -> None:
    C, W, X, L = (_random_pose(rng) for _ in range(4))
    _, jx, jl = handeye_residual(C, W, X, L)

    def f(c: gtsam.Pose3, w: gtsam.Pose3, x: gtsam.Pose3, ll: gtsam.Pose3) -> np.ndarray:
        return handeye_residual(c.matrix(), w.matrix(), x.matrix(), ll.matrix())[0]

    args = [gtsam.Pose3(T) for T in (C, W, X, L)]
    np.testing.assert_allclose(jx, _numerical(f, args, 2), atol=1e-6)
    np.testing.assert_allclose(jl, _numerical(f, args, 3), atol=1e-6)


def _numerical(f, args: list[gtsam.Pose3], which: int, h: float = 1e-6) -> np.ndarray:
    """Central differences of ``f`` in a right perturbation (``retract``) of argument ``which``."""
    columns = []
    for i in range(6):
        step = np.zeros(6)
        step[i] = h
        plus, minus = list(args), list(args)
        plus[which], minus[which] = args[which].retract(step), args[which].retract(-step)
        columns.append((f(*plus) - f(*minus)) / (2 * h))
    return np.stack(columns, axis=1)


def test_handeye_maps_opencv_conventions_on_well_conditioned_motion(rng: np.random.Generator) -> None:
    """Rotations about every axis and exact tag poses: cv2 (gripper = base, target = tag) and the least
    squares both give base_T_camera and world_T_tag exactly."""
    from fgquad.camera.extrinsics import HandEyeSample

    base_T_camera, world_T_tag = _random_pose(rng), _random_pose(rng)
    samples = []
    for k in range(10):
        world_T_base = pose_matrix(rpy_matrix(rng.uniform(-0.6, 0.6, 3)), rng.uniform(-1.0, 1.0, 3))
        camera_T_tag = invert_pose(world_T_base @ base_T_camera) @ world_T_tag
        samples.append(HandEyeSample(0.1 * k, world_T_base, ((camera_T_tag, np.diag([1e-6] * 3 + [1e-8] * 3)),)))
    opencv = handeye_opencv(samples)
    assert max(_error(base_T_camera, opencv)) < 1e-4
    start = base_T_camera @ pose_matrix(rpy_matrix(np.array([0.05, -0.04, 0.1])), np.array([0.03, 0.02, -0.05]))
    solution = handeye_least_squares(samples, [start])
    assert max(_error(base_T_camera, solution.base_T_camera)) < 1e-4
    assert max(_error(world_T_tag, solution.world_T_tags[0])) < 1e-4


@pytest.fixture(scope="module")
def room_log(tmp_path_factory: pytest.TempPathFactory):
    config = load_config(ROOM, {"sim": {"duration_s": 12}})
    path = tmp_path_factory.mktemp("room") / "room12.mcap"
    simulate(config, path)
    mount = config.robot.camera
    truth = pose_matrix(rpy_matrix(np.asarray(mount.base_rpy_camera)), np.asarray(mount.base_p_camera))
    return config, path, truth


def test_handeye_on_a_simulated_log_recovers_the_configured_mount(room_log) -> None:
    config, path, truth = room_log
    samples, counts = read_handeye_samples(path, config, {0: 0.24, 1: 0.24, 2: 0.24, 6: 0.24})
    assert counts["images"] == 360 and len(samples) > 400
    starts = [handeye_opencv([s for s in samples if s.tag_id == i]) for i in (0, 1, 2, 6)]
    solution = handeye_least_squares(samples, starts)
    mm, deg = _error(truth, solution.base_T_camera)
    assert mm < 5.0 and deg < 0.5  # the target (docs/calibration.md has the measured numbers)
    # a planar trot: the base turns about its z (yaw) far more than about any other axis
    assert solution.rotation_span_deg[0] > 20 * solution.rotation_span_deg[2]
    one = [s for s in samples if s.tag_id == 2]
    single = handeye_least_squares(one, [handeye_opencv(one)])
    mm, deg = _error(truth, single.base_T_camera)
    assert mm < 5.0 and deg < 0.5
    # the covariance knows the weak direction: the mount's height, along the yaw axis (base z)
    for solved in (solution, single):
        R = solved.base_T_camera[:3, :3]
        assert int(np.argmax(np.diag(R @ solved.covariance[3:, 3:] @ R.T))) == 2


# ----------------------------------------------------------------------------- CLI


def test_cli_tracker_writes_a_camera_block_the_config_takes(session, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["calibrate", "tracker", str(session.path), "--out", str(tmp_path / "out")]) == 0
    text = capsys.readouterr().out
    assert "posture_11.png" in text and "base_rpy_camera" in text
    block = yaml.safe_load((tmp_path / "out" / "camera.yaml").read_text())["camera"]
    mount = CameraMountConfig(**block)
    T = pose_matrix(rpy_matrix(np.asarray(mount.base_rpy_camera)), np.asarray(mount.base_p_camera))
    mm, deg = _error(session.base_T_camera, T)
    assert mm < 1.0 and deg < 0.1
    import json

    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert len(report["postures"]) == 12 and report["skipped"] == []


def test_cli_handeye_prints_both_solutions(room_log, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    _, path, truth = room_log
    argv = ["calibrate", "handeye", str(path), "--config", str(ROOM), "--tag-id", "2", "--out", str(tmp_path)]
    assert main(argv) == 0
    out = capsys.readouterr().out
    assert "cv2.calibrateHandEye" in out and "base rotation span" in out
    block = yaml.safe_load((tmp_path / "camera.yaml").read_text())["camera"]
    T = pose_matrix(rpy_matrix(np.asarray(block["base_rpy_camera"])), np.asarray(block["base_p_camera"]))
    assert _error(truth, T)[0] < 5.0
    assert main(["calibrate", "handeye", str(path), "--config", str(ROOM), "--tag-id", "99"]) == 2
    assert "give --tag-size" in capsys.readouterr().err
    assert main(["calibrate", "handeye", str(tmp_path / "none.mcap"), "--config", str(ROOM), "--tag-id", "2"]) == 2
    assert "no such file" in capsys.readouterr().err


def _rewrite(session_path: Path, out: Path, change) -> Path:
    data = yaml.safe_load(session_path.read_text())
    change(data)
    data["camera"] = str(session_path.parent / data["camera"])
    for p in data["postures"]:
        p["image"] = str(session_path.parent / p["image"])
    path = out / "session.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_cli_bad_sessions_are_one_line(session, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    import cv2

    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((480, 640), 128, np.uint8))

    def damage(data: dict) -> None:
        for name in list(data["postures"][0]["board"])[:3]:
            del data["postures"][0]["board"][name]  # 2 balls left
        data["postures"][1]["image"] = str(blank)

    assert main(["calibrate", "tracker", str(_rewrite(session.path, tmp_path, damage))]) == 0
    out = capsys.readouterr().out
    assert "10 postures (2 skipped)" in out and "2 target ball(s)" in out and "no tag of the board" in out

    def few(data: dict) -> None:
        data["postures"] = data["postures"][:2]

    assert main(["calibrate", "tracker", str(_rewrite(session.path, tmp_path, few))]) == 2
    assert "2 usable posture(s) of 2, need >= 3" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    for text, message in [("camera: [\n", "not valid YAML"), ("camera: c.yaml\npostures: []\n", "base_points"),
                          (("camera: c.yaml\ntag: {size_m: 0.1, id: 1}\nboard: {size_m: 0.1, tags: {0: [0, 0, 0]}}\n"
                            "base_points: {}\nboard_points: {}\npostures: []\n"), "either tag")]:
        bad.write_text(text)
        assert main(["calibrate", "tracker", str(bad)]) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1
