"""AprilTags in the estimators: the map frame found from the first images, causality of the tag
stage's results, the end-to-end gain on a simulated room with mapped tags, bad camera input, and a
log without camera streams running as before."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import CONFIGS
from scipy.spatial.transform import Rotation

from fgquad.config import FgquadConfig, load_config
from fgquad.errors import ConfigError
from fgquad.estimators.base import StateEstimate
from fgquad.estimators.context import BuildContext
from fgquad.frontend.lidar_stage import pose_from_estimate
from fgquad.frontend.samples import ImageArrived, TagPose, TagSighting
from fgquad.frontend.tag_fit import LocalisationImage, fit_map_T_world
from fgquad.frontend.tag_stage import make_tag_stage
from fgquad.geometry import invert_pose, pose_matrix, rot_z, so3_exp, yaw_of
from fgquad.io.reader import LogReader
from fgquad.measurements import CameraInfo, GroundTruthPose, Image
from fgquad.robot import load_robot
from fgquad.sim import simulate

TAGS_ROOM = CONFIGS / "scenarios" / "tags_room.yaml"


def _config(**camera) -> FgquadConfig:
    return load_config(TAGS_ROOM, {"camera": camera} if camera else None)


@pytest.fixture(scope="module")
def room_log(tmp_path_factory) -> Path:
    """20 s of tags_room: 2 s standing facing the east wall's tags, then most of the first side and turn."""
    log = tmp_path_factory.mktemp("tags") / "tags.mcap"
    simulate(load_config(TAGS_ROOM, {"sim": {"duration_s": 20.0}}), log)
    return log


def _stream(config: FgquadConfig, log: Path):
    """The shared front end of ``config`` over ``log``: its steps (stamp, tag results), the truth, the first ekf output."""
    robot = load_robot(config.robot)
    shared = BuildContext(config, robot).shared_front_end()
    steps, truth, first = [], [], None
    for m in LogReader(log, config.topics, robot.foot_names, ground_truth=True):
        if isinstance(m, GroundTruthPose):
            truth.append((m.stamp_s, pose_matrix(Rotation.from_quat(m.world_q_body_xyzw).as_matrix(), m.world_p_body)))
            continue
        step = shared.step(m)
        if first is None and step.ekf_output is not None:
            first = step.ekf_output
        steps.append((m.stamp_s, step.tags))
    return shared, steps, truth, first


# ----------------------------------------------------------------------------- 1. the map frame


def test_the_map_frame_is_found_from_the_first_images(room_log):
    shared, _, truth, first = _stream(_config(latency_s=0.1), room_log)
    stage = shared.tags
    assert stage.map_T_world is not None, stage.summary()
    # the sim world is the map: the truth of map_T_world is the true start pose against the ekf's
    stamps = np.array([t for t, _ in truth])
    true_start = truth[int(np.argmin(np.abs(stamps - first.stamp_s)))][1]
    true_map_T_world = true_start @ invert_pose(pose_from_estimate(first))
    d_xyz = stage.map_T_world[:3, 3] - true_map_T_world[:3, 3]
    d_yaw = np.degrees(abs(yaw_of(stage.map_T_world[:3, :3]) - yaw_of(true_map_T_world[:3, :3])))
    print(f"map_T_world error: {np.round(d_xyz * 1e3, 1)} mm, {d_yaw:.3f} deg")
    # measured on this log: (2.1, -1.9, -8.9) mm, 0.099 deg (before the fit weighed the images by the
    # corner noise their fits leave and one viewpoint's images as one: (2.4, -8.7, -9.1) mm, 0.11 deg);
    # z is the ekf's start pitch error times the 3.5 m to the tags (docs/camera.md)
    assert np.linalg.norm(d_xyz[:2]) < 0.005 and np.linalg.norm(d_xyz) < 0.012
    assert d_yaw < 0.25


def _localisation_images(rng, n: int, noise_rad_m: tuple[float, float] = (0.0, 0.0)):
    """n images 5 cm apart along x, measured through a known map_T_world with a random covariance each."""
    map_T_world = pose_matrix(rot_z(0.3), np.array([1.0, -2.0, 0.05]))
    images = []
    for i in range(n):
        world_T_base = pose_matrix(rot_z(0.01 * i), np.array([0.05 * i, 0.0, 0.3]))
        xi = np.r_[rng.normal(0.0, noise_rad_m[0], 3), rng.normal(0.0, noise_rad_m[1], 3)]
        measured = map_T_world @ world_T_base @ pose_matrix(so3_exp(xi[:3]), xi[3:])
        A = rng.normal(size=(6, 6)) * np.r_[0.01, 0.01, 0.01, 0.02, 0.02, 0.02]
        images.append(LocalisationImage(measured, A @ A.T + 1e-6 * np.eye(6), world_T_base, 1e-6 * np.eye(3), 0.5, 8))
    return map_T_world, images


def test_images_from_one_viewpoint_weigh_as_one(rng):
    _, images = _localisation_images(rng, 6, (0.002, 0.003))
    once, _ = fit_map_T_world(images, sigma_px=1.0)
    again, _ = fit_map_T_world(images[:1] * 5 + images[1:], sigma_px=1.0)  # the first viewpoint five times
    np.testing.assert_allclose(again, once, atol=1e-9)
    # the same five from five viewpoints 2 cm apart: five measurements, the fit moves towards theirs
    step = [pose_matrix(np.eye(3), np.array([0.0, 0.02 * k, 0.0])) for k in range(5)]
    apart = [LocalisationImage(images[0].map_T_base @ o, images[0].covariance, images[0].world_T_base @ o,
                               images[0].rotation_covariance, images[0].residual_px2, images[0].corners) for o in step]
    assert np.abs(fit_map_T_world(apart + images[1:], sigma_px=1.0)[0] - once).max() > 1e-4


def test_the_map_frame_fit_weighs_the_corner_noise_its_images_leave(rng):
    truth, images = _localisation_images(rng, 8)
    fitted, _ = fit_map_T_world(images, sigma_px=1.0)
    np.testing.assert_allclose(fitted, truth, atol=1e-9)  # noise-free measurements
    # the residuals say 0.1 px, not the configured 1 px: the fit's standard deviations are 10x smaller
    quiet = [LocalisationImage(im.map_T_base, im.covariance, im.world_T_base, 0.0 * im.rotation_covariance,
                               0.01 * im.residual_px2, im.corners) for im in images]
    loud = [LocalisationImage(im.map_T_base, im.covariance, im.world_T_base, 0.0 * im.rotation_covariance,
                              im.residual_px2, im.corners) for im in images]
    (_, (s_quiet, y_quiet)), (_, (s_loud, y_loud)) = fit_map_T_world(quiet, 1.0), fit_map_T_world(loud, 1.0)
    assert s_quiet == pytest.approx(0.1 * s_loud, rel=1e-6) and y_quiet == pytest.approx(0.1 * y_loud, rel=1e-6)


# ----------------------------------------------------------------------------- 2. causality and latency


def test_no_tag_result_before_its_configured_latency(room_log):
    shared, steps, _, _ = _stream(_config(latency_s=0.2), room_log)
    delivered = [(t, r) for t, results in steps for r in results]
    poses = [r for _, r in delivered if isinstance(r, TagPose)]
    assert len(poses) >= 50, shared.tags.summary()
    assert any(isinstance(r, TagSighting) for _, r in delivered)  # tags 6 and 7 are not in the map
    stamps = np.array([t for t, _ in steps])
    previous = -np.inf
    for t, r in delivered:
        assert r.available_s - r.stamp_s >= 0.2 - 1e-9
        assert r.available_s >= previous
        previous = r.available_s
        assert t >= r.available_s - 1e-9
        assert stamps[np.searchsorted(stamps, r.available_s - 1e-9)] == t  # at the first measurement after it
    summary = shared.summary()["tags"]
    assert summary["tag_updates"] >= 0.9 * len(poses)


# ----------------------------------------------------------------------------- 3. end to end


@pytest.mark.slow
def test_tags_beat_proprioception_and_stay_near_the_truth(room_log, tmp_path):
    from fgquad.pipeline import compare

    names = ["ekf", "ekf_notags", "graph", "graph_notags"]
    metrics = compare(room_log, _config(), names, tmp_path)
    assert not metrics["failed"]
    m = metrics["estimators"]
    print({n: (round(m[n]["ate_rmse_m"] * 100, 2), round(m[n]["end_yaw_deg"], 3)) for n in names}, "[cm, deg]")
    for tags, proprio in (("ekf", "ekf_notags"), ("graph", "graph_notags")):
        assert abs(m[tags]["end_yaw_deg"]) < abs(m[proprio]["end_yaw_deg"])
        assert m[tags]["ate_rmse_m"] <= 0.02
    assert abs(m["graph"]["end_yaw_deg"]) <= 0.3
    summary = json.loads((tmp_path / "summary.json").read_text())["estimators"]["graph"]["summary"]
    poses = summary["ekf"]["tags"]["tag_poses"]
    assert poses >= 100 and summary["ekf"]["tags"]["tag_updates"] == poses
    # every image's pose on a keyframe of its own stamp, none too late for the smoother's window
    assert summary["tag_pose_factors"] == poses and "tag_factors_outside_window" not in summary


# ----------------------------------------------------------------------------- 4. bad input


def test_a_tag_twice_or_a_non_rotation_in_the_map_is_one_config_error():
    with pytest.raises(ConfigError, match="tag id 3 is in the tag map twice"):
        _config(tag_map=[{"id": 3, "world_T_tag": [0.0] * 6}, {"id": 3, "world_T_tag": [1.0] * 6}])
    sheared = np.eye(4)
    sheared[0, 1] = 0.5
    with pytest.raises(ConfigError, match="not a rigid transform"):
        _config(tag_map=[{"id": 1, "world_T_tag": sheared.ravel().tolist()}])


def _estimate(t: float) -> StateEstimate:
    return StateEstimate(t, np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3), np.eye(6) * 1e-4)


def test_bad_camera_input_is_counted_and_the_run_goes_on():
    import cv2

    config = _config()
    stage = make_tag_stage(config, load_robot(config.robot))
    K = np.array([[460.0, 0.0, 319.5], [0.0, 460.0, 239.5], [0.0, 0.0, 1.0]])
    stage.on_camera_info(CameraInfo(0.0, 640, 480, np.diag([0.0, 0.0, 1.0]), np.zeros(5)))  # zero focal length
    assert stage.camera is None and stage.counters["camera_info_bad"] == 1
    assert stage.on_image(Image(0.05, b"", "png")) is None  # no intrinsics yet: skipped
    assert stage.counters["images_without_camera_info"] == 1
    stage.on_camera_info(CameraInfo(0.1, 640, 480, K, np.zeros(5)))
    small = cv2.imencode(".png", np.full((240, 320), 128, np.uint8))[1].tobytes()
    assert isinstance(stage.on_image(Image(0.2, b"not an image", "jpeg")), ImageArrived)
    assert isinstance(stage.on_image(Image(0.4, small, "png")), ImageArrived)
    blank = cv2.imencode(".png", np.full((480, 640), 128, np.uint8))[1].tobytes()
    assert isinstance(stage.on_image(Image(0.6, blank, "png")), ImageArrived)
    for t in np.arange(0.15, 0.8, 0.01):
        stage.on_state(_estimate(float(t)))
    assert stage.counters["images_undecodable"] == 1 and stage.counters["images_wrong_size"] == 1
    assert stage.poll(10.0) == [] and len(stage.latencies_s) == 1  # the blank image ran, found nothing


# ----------------------------------------------------------------------------- 5. no camera streams


def _same(a, b) -> bool:
    return (np.array_equal(a.timestamps_s, b.timestamps_s) and np.array_equal(a.positions_xyz, b.positions_xyz)
            and np.array_equal(a.orientations_quat_xyzw, b.orientations_quat_xyzw))


def test_a_log_without_camera_streams_runs_as_without_tags(tmp_path):
    from fgquad.pipeline import run

    log = tmp_path / "lap.mcap"
    simulate(load_config(CONFIGS / "scenarios" / "default.yaml", {"sim": {"duration_s": 6.0}}), log)
    plain = load_config(CONFIGS / "scenarios" / "default.yaml")
    with_tags = load_config(CONFIGS / "scenarios" / "default.yaml", {
        "camera": _config().camera.model_dump(mode="json"),
        "variants": {"ekf_notags": {"base": "ekf", "camera": False}},
    })
    a = run(log, plain, ["ekf", "graph"]).results
    b = run(log, with_tags, ["ekf", "graph", "ekf_notags"]).results
    for name in ("ekf", "graph"):
        assert _same(a[name].trajectory(), b[name].trajectory())
    assert _same(a["ekf"].trajectory(), b["ekf_notags"].trajectory())
    # no images in the log: the camera is off for the run, as the LiDAR is without /points
    assert "tags" not in b["ekf"].summary and "tags" not in b["ekf_notags"].summary


# ----------------------------------------------------------------------------- 6. landmarks


def test_unmapped_tags_become_landmarks_of_graph_and_batch(room_log, tmp_path):
    from fgquad.pipeline import compare

    metrics = compare(room_log, _config(landmarks=True), ["graph", "batch"], tmp_path)
    assert not metrics["failed"]
    summary = json.loads((tmp_path / "summary.json").read_text())["estimators"]
    for name in ("graph", "batch"):
        counters = summary[name]["summary"]
        assert counters["tag_landmarks"] == 2  # tags 6 and 7, each seen on one side of the square
        assert counters["tag_landmark_factors"] > 20
        assert metrics["estimators"][name]["ate_rmse_m"] <= 0.02
    graph = summary["graph"]["summary"]
    assert graph["fallbacks"] == 0 and graph["tag_landmark_factors"] >= 0.8 * graph["ekf"]["tags"]["tags_unmapped"]


@pytest.mark.slow
def test_landmarks_alone_without_a_tag_map_hold_the_heading(room_log, tmp_path):
    """No tag map: every tag seen is a landmark; re-seeing one corrects the heading the legs and IMU lose."""
    from fgquad.pipeline import compare

    config = load_config(TAGS_ROOM, {"camera": {"tag_map": None, "landmarks": True}})
    names = ["graph", "graph_notags", "batch"]
    metrics = compare(room_log, config, names, tmp_path)
    assert not metrics["failed"]
    m = metrics["estimators"]
    print({n: (round(m[n]["ate_rmse_m"] * 100, 2), round(m[n]["end_yaw_deg"], 3)) for n in names}, "[cm, deg]")
    summary = json.loads((tmp_path / "summary.json").read_text())["estimators"]["graph"]["summary"]
    assert summary["tag_landmarks"] == 8 and "tag_poses" not in summary["ekf"]["tags"]  # no map: no pose, no map frame
    assert abs(m["graph"]["end_yaw_deg"]) <= 0.5  # the target (on the full log: 0.03 deg, without tags 1.16)
    assert abs(m["graph"]["end_yaw_deg"]) < abs(m["graph_notags"]["end_yaw_deg"])
    assert abs(m["batch"]["end_yaw_deg"]) <= 0.5
