"""The simulated camera and AprilTags: the tag frame against pupil-apriltags and OpenCV, distortion,
clipping and occlusion, the log's messages, determinism, and the tags_room scenario."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from pupil_apriltags import Detector
from scipy.spatial.transform import Rotation

from fgquad.config import FgquadConfig, load_config
from fgquad.errors import RobotError
from fgquad.geometry import invert_pose, pose_matrix, rpy_matrix
from fgquad.io.reader import LogReader
from fgquad.measurements import CameraInfo, GroundTruthPose, Image
from fgquad.robot import load_robot
from fgquad.sim import Simulator, simulate
from fgquad.sim.camera import (
    PinholeCamera,
    SimCamera,
    base_T_camera,
    make_pinhole_camera,
    make_sim_camera,
)
from fgquad.sim.tags import TagScene, WorldTag, make_tags, tag_cells

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "configs" / "scenarios"
K = np.array([[460.0, 0.0, 319.5], [0.0, 460.0, 239.5], [0.0, 0.0, 1.0]])
D = np.array([-0.05, 0.02, 0.0, 0.0, 0.0])
SIZE = 0.16  # [m]
# pupil-apriltags (the AprilTag library) puts pixel centres at +0.5 (pixel i spans [i, i + 1]),
# OpenCV and our renderer at integers: its corners are ours + 0.5, so its pose wants the principal
# point + 0.5 and its corners less 0.5 go to cv2.solvePnP.
APRILTAG_OFFSET_PX = 0.5
# OpenCV's AprilTag markers (ours) are turned by 180 deg from the AprilTag library's: pupil's tag
# frame (y down, z into its upright tag) is ours (IPPE_SQUARE's: y up, z out) turned about y,
# and its corners (counter-clockwise from its bottom left) are ours in this order
PUPIL_R_OURS = np.diag([-1.0, 1.0, -1.0])
PUPIL_ORDER = [1, 0, 3, 2]


@pytest.fixture(scope="module")
def detector() -> Detector:
    from fgquad.camera.detect import pupil_detector

    with pupil_detector(families="tag36h11") as d:  # released in the safe order (its own __del__ crashes now and then)
        yield d


def _camera(d: np.ndarray = D) -> PinholeCamera:
    return PinholeCamera(640, 480, K, d, np.eye(4))


def _tag(camera_T_tag: np.ndarray, tag_id: int = 5, size_m: float = SIZE) -> WorldTag:
    """A tag placed in the camera frame (world = camera)."""
    return WorldTag(tag_id, size_m, camera_T_tag, tag_cells(tag_id))


def _grey(camera: PinholeCamera, tags: list[WorldTag], rng: np.random.Generator | None = None, **kw: float) -> np.ndarray:
    return SimCamera(camera, TagScene(tags), **kw).grey(np.eye(4), rng)  # type: ignore[arg-type]


def _angle_deg(R: np.ndarray) -> float:
    return float(np.rad2deg(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))


def _corners_px(camera: PinholeCamera, tag: WorldTag, camera_T_tag: np.ndarray) -> np.ndarray:
    return camera.project(tag.corners_tag() @ camera_T_tag[:3, :3].T + camera_T_tag[:3, 3])


# ----------------------------------------------------------------------------- 1. the tag frame, round trip


@pytest.mark.parametrize(
    "rpy, p",
    [
        ([np.pi + 0.3, 0.2, 0.1], [0.1, -0.05, 1.2]),  # near frontal (frontal: rpy = (pi, 0, 0))
        ([np.pi - 0.2, 0.7, -0.4], [-0.4, 0.2, 2.0]),  # 40 deg oblique, off axis
    ],
)
def test_a_rendered_tag_is_detected_at_its_true_pose(detector: Detector, rng, rpy: list[float], p: list[float]) -> None:
    camera = _camera()
    camera_T_tag = pose_matrix(rpy_matrix(np.array(rpy)), np.array(p))
    tag = _tag(camera_T_tag)
    grey = _grey(camera, [tag], rng)  # the default noise and blur
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2] + APRILTAG_OFFSET_PX, K[1, 2] + APRILTAG_OFFSET_PX
    # undistorted so that pupil's straight-edged quad and pose model fit
    flat = cv2.undistort(grey, K, D)
    (det,) = detector.detect(flat, estimate_tag_pose=True, camera_params=(fx, fy, cx, cy), tag_size=SIZE)
    assert det.tag_id == 5
    np.testing.assert_allclose(det.pose_t.ravel(), p, atol=5e-3)
    assert _angle_deg(det.pose_R.T @ camera_T_tag[:3, :3] @ PUPIL_R_OURS) < 1.0
    # reordered, pupil's corners are IPPE_SQUARE's (-s/2, s/2), (s/2, s/2), (s/2, -s/2), (-s/2, -s/2)
    (det,) = detector.detect(grey)
    corners = det.corners[PUPIL_ORDER] - APRILTAG_OFFSET_PX
    np.testing.assert_allclose(corners, _corners_px(camera, tag, camera_T_tag), atol=0.3)
    ok, rvec, tvec = cv2.solvePnP(tag.corners_tag(), corners, K, D, flags=cv2.SOLVEPNP_IPPE_SQUARE)
    assert ok
    np.testing.assert_allclose(tvec.ravel(), p, atol=5e-3)
    assert _angle_deg(cv2.Rodrigues(rvec)[0].T @ camera_T_tag[:3, :3]) < 1.0


def test_tags_are_opencvs_markers_which_pupil_reads_turned_by_180_degrees(detector: Detector) -> None:
    """If an OpenCV upgrade draws them as the AprilTag images (OpenCV 5's fix for opencv-python
    issue 1195), pupil's corner order and frame change here and in fgquad.camera."""
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    marker = cv2.aruco.generateImageMarker(dictionary, 3, 80, borderBits=1)
    image = np.full((200, 200), 255, np.uint8)
    image[60:140, 60:140] = marker
    (det,) = detector.detect(image)
    assert det.tag_id == 3 and det.corners[0, 0] > 100 and det.corners[0, 1] < 100  # its first corner: top right
    cells = tag_cells(3)
    assert cells.shape == (10, 10) and np.all(cells[0] == cells.max()) and np.all(cells[1, 1:-1] == cells.min())
    np.testing.assert_array_equal(cells[1:-1, 1:-1] > 0.5, marker[5::10, 5::10] > 127)


def test_fgquad_camera_finds_the_rendered_tags_at_their_true_pose(rng) -> None:
    """The detector stage (fgquad.camera, pupil-apriltags behind it) on a rendered image with distortion."""
    from fgquad.camera import make_detector, solve_tag_pose

    camera = _camera()
    poses = {
        4: pose_matrix(rpy_matrix(np.array([np.pi - 0.3, 0.5, 0.2])), np.array([-0.3, 0.1, 1.5])),
        9: pose_matrix(rpy_matrix(np.array([np.pi + 0.2, -0.4, -0.1])), np.array([0.35, -0.1, 1.8])),
    }
    grey = _grey(camera, [_tag(T, tag_id=i) for i, T in poses.items()], rng)
    detections = make_detector("tag36h11").detect(grey)
    assert sorted(d.tag_id for d in detections) == [4, 9]
    for d in detections:
        truth = poses[d.tag_id]
        np.testing.assert_allclose(d.corners_px, _corners_px(camera, _tag(truth), truth), atol=0.3)
        pose = solve_tag_pose(d.corners_px, SIZE, K, D)
        np.testing.assert_allclose(pose.camera_T_tag[:3, 3], truth[:3, 3], atol=5e-3)
        assert _angle_deg(pose.camera_T_tag[:3, :3].T @ truth[:3, :3]) < 1.0


# ----------------------------------------------------------------------------- 2. distortion, clipping, occlusion


def test_distortion_curves_straight_edges_as_opencv_projects_them() -> None:
    """The edge between a tag's black border and its quiet zone, column by column, lies on
    cv2.projectPoints' image of the straight 3D edge (noise and blur off)."""
    d = np.array([-0.25, 0.08, 0.001, -0.001, 0.0])
    camera = _camera(d)
    size = 0.8
    # the tag above the image but for the bottom of its black border, near the top of the image
    camera_T_tag = pose_matrix(rpy_matrix(np.array([np.pi, 0.0, 0.0])), np.array([0.0, -0.71, 0.8]))
    # 8 x 8 sub-pixels: a level edge's coverage steps by 1/8 px
    grey = _grey(camera, [_tag(camera_T_tag, size_m=size)], noise_grey=0.0, blur_px=0.0, supersample=8).astype(float)
    x = np.linspace(-0.45 * size, 0.45 * size, 400)
    edge = np.c_[x, np.full_like(x, -size / 2), np.zeros_like(x)] @ camera_T_tag[:3, :3].T + camera_T_tag[:3, 3]
    uv = camera.project(edge)
    chord = np.interp(uv[:, 0], uv[[0, -1], 0], uv[[0, -1], 1])
    assert np.abs(uv[:, 1] - chord).max() > 5.0  # really curved
    white, black = 255 * 0.85, 255 * 0.08
    errors = []
    for u in range(max(int(np.ceil(uv[0, 0])) + 2, 0), min(int(uv[-1, 0]) - 2, 639), 7):
        v_true = float(np.interp(u, uv[:, 0], uv[:, 1]))
        top = int(v_true) - 4
        column = grey[top : top + 9, u]  # black above the edge, white below
        assert column[0] < black + 1 and column[-1] > white - 1
        v = top - 0.5 + np.sum((white - column) / (white - black))  # an area-sampled edge: its black fraction
        errors.append(v - v_true)
    assert len(errors) > 40 and np.abs(errors).max() < 0.1


def test_detected_corners_follow_the_distortion(detector: Detector, rng) -> None:
    """A tag near the image corner, where the distortion moves it by many pixels: its detected
    corners are cv2.projectPoints' with D, not without."""
    d = np.array([-0.25, 0.08, 0.0, 0.0, 0.0])
    camera = _camera(d)
    camera_T_tag = pose_matrix(rpy_matrix(np.array([np.pi, 0.5, 0.0])), np.array([-0.75, -0.5, 1.3]))
    tag = _tag(camera_T_tag, size_m=0.12)
    (det,) = detector.detect(_grey(camera, [tag], rng))
    corners = det.corners[PUPIL_ORDER] - APRILTAG_OFFSET_PX
    true = _corners_px(camera, tag, camera_T_tag)
    undistorted = _corners_px(_camera(np.zeros(5)), tag, camera_T_tag)
    assert np.linalg.norm(true - undistorted, axis=1).min() > 20.0
    np.testing.assert_allclose(corners, true, atol=0.5)


def test_tags_behind_the_camera_turned_away_or_out_of_view_are_not_drawn() -> None:
    camera = _camera()
    nothing = _grey(camera, [], noise_grey=0.0)
    facing = rpy_matrix(np.array([np.pi, 0.0, 0.0]))  # z towards the camera
    unseen = [
        pose_matrix(facing, np.array([0.0, 0.0, -1.0])),  # behind the camera
        pose_matrix(rpy_matrix(np.array([0.0, 0.0, 0.0])), np.array([0.0, 0.0, 1.0])),  # seen from behind
        pose_matrix(facing, np.array([3.0, 0.0, 1.0])),  # beside the field of view
        pose_matrix(facing, np.array([0.0, 0.0, 0.005])),  # nearer than the near plane
    ]
    for T in unseen:
        np.testing.assert_array_equal(_grey(camera, [_tag(T, size_m=0.5)], noise_grey=0.0), nothing)
    # across the left border: drawn where it is in view only, without error
    T = pose_matrix(facing, np.array([-0.75, 0.0, 1.0]))
    changed = _grey(camera, [_tag(T, size_m=0.4)], noise_grey=0.0) != nothing
    u = np.flatnonzero(changed.any(axis=0))
    assert changed.any() and u.min() == 0 and u.max() < 200
    assert np.all(_corners_px(camera, _tag(T), T)[:, 0] < 120)
    # a large tag beside the camera, partly behind it: the part in front is drawn
    T = pose_matrix(rpy_matrix(np.array([np.pi, -1.2, 0.0])), np.array([-0.6, 0.0, 0.3]))
    changed = _grey(camera, [_tag(T, size_m=1.5)], noise_grey=0.0) != nothing
    assert 0.02 < changed.mean() < 0.9


def test_the_nearer_tag_hides_the_farther_in_any_order() -> None:
    camera = _camera()
    near = _tag(pose_matrix(rpy_matrix(np.array([np.pi, 0.0, 0.3])), np.array([0.05, 0.0, 1.0])), tag_id=1)
    far = _tag(pose_matrix(rpy_matrix(np.array([np.pi, 0.0, -0.2])), np.array([0.0, 0.05, 1.5])), tag_id=2, size_m=0.3)
    a = _grey(camera, [near, far], noise_grey=0.0)
    b = _grey(camera, [far, near], noise_grey=0.0)
    np.testing.assert_array_equal(a, b)
    alone = _grey(camera, [near], noise_grey=0.0)
    inside = cv2.fillConvexPoly(np.zeros((480, 640), np.uint8), _corners_px(camera, near, near.world_T_tag).astype(np.int32), 1)
    inside = cv2.erode(inside, np.ones((5, 5), np.uint8)) > 0
    np.testing.assert_array_equal(a[inside], alone[inside])  # the near tag, whole
    assert (a != alone).any()  # and the far one around it


def test_exposure_scales_the_image_and_gain_the_image_and_its_noise(rng) -> None:
    camera = _camera()
    tags = [_tag(pose_matrix(rpy_matrix(np.array([np.pi, 0.0, 0.0])), np.array([0.0, 0.0, 1.0])))]
    base = _grey(camera, tags, noise_grey=0.0).astype(float)
    np.testing.assert_allclose(_grey(camera, tags, noise_grey=0.0, exposure=0.5), 0.5 * base, atol=1.0)
    noisy = _grey(camera, tags, np.random.default_rng(1), noise_grey=3.0, blur_px=0.0).astype(float)
    amplified = _grey(camera, tags, np.random.default_rng(1), noise_grey=3.0, blur_px=0.0, exposure=0.5, gain=2.0).astype(float)
    flat = _grey(camera, tags, noise_grey=0.0, blur_px=0.0).astype(float)
    assert np.std(noisy - flat) == pytest.approx(3.0, rel=0.05)
    assert np.std(amplified - flat) == pytest.approx(6.0, rel=0.05)


def test_two_tags_with_one_id_are_refused() -> None:
    from fgquad.config import TagConfig
    from fgquad.errors import ConfigError

    tag = TagConfig(id=3, size_m=0.2, world_T_tag=[0.0] * 6)
    with pytest.raises(ConfigError):
        make_tags([tag, tag])


# ----------------------------------------------------------------------------- 3. mount and log


def test_the_go1_camera_looks_forward_from_the_trunk_and_a_urdf_frame_works() -> None:
    config = load_config(SCENARIOS / "tags_room.yaml")
    robot = load_robot(config.robot)
    T = base_T_camera(config.robot.camera, robot)
    np.testing.assert_allclose(T[:3, 3], [0.28, 0.0, 0.05])
    np.testing.assert_allclose(T[:3, :3], [[0, 0, 1], [-1, 0, 0], [0, -1, 0]], atol=1e-12)  # z fwd, x right, y down
    assert load_config().robot.camera == config.robot.camera  # code defaults = go1.yaml
    optical = config.robot.camera.model_copy(update={"base_p_camera": None, "base_rpy_camera": None, "frame": "camera_optical_face"})
    np.testing.assert_allclose(base_T_camera(optical, robot)[:3, 3], [0.2785, 0.0125, 0.0167], atol=1e-4)
    with pytest.raises(RobotError):
        base_T_camera(optical.model_copy(update={"frame": "no_such_frame"}), robot)


def _room(tmp_path: Path, name: str, duration_s: float = 1.0, seed: int | None = None, camera: bool = True) -> tuple[FgquadConfig, Path]:
    config = load_config(SCENARIOS / "tags_room.yaml", overrides={"sim": {"standing_s": 0.5, "duration_s": duration_s}})
    if not camera:
        config = config.model_copy(update={"sim": config.sim.model_copy(update={"camera": None})})
    return config, simulate(config, tmp_path / f"{name}.mcap", seed=seed).path


def _messages(path: Path) -> list[tuple[str, int, bytes]]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages(log_time_order=True)]


def test_same_seed_same_images_and_the_camera_changes_no_other_stream(tmp_path: Path) -> None:
    config, a = _room(tmp_path, "a")
    _, b = _room(tmp_path, "b")
    _, c = _room(tmp_path, "c", seed=config.sim.seed + 1)
    _, without = _room(tmp_path, "without", camera=False)
    camera_topics = {config.topics.image, config.topics.camera_info}
    images = [[m for m in _messages(p) if m[0] == config.topics.image] for p in (a, b, c)]
    assert len(images[0]) == 30 and a.read_bytes() == b.read_bytes() and images[0] == images[1]
    assert all(x[2] != y[2] for x, y in zip(images[0], images[2]))  # other noise
    others = [m for m in _messages(a) if m[0] not in camera_topics]
    assert others == _messages(without) and len(others) > 1000


def test_the_default_scenario_has_no_camera() -> None:
    config = load_config(SCENARIOS / "default.yaml")
    assert config.sim.camera is None and config.sim.tags == []
    assert load_config().sim.camera is None


def test_images_and_camera_info_round_trip_and_give_the_tags_world_poses(tmp_path: Path, detector: Detector) -> None:
    """From the log alone (images, camera info, ground truth) and the mount: each detected tag's
    world pose is the scenario's (the tag frame, the mount and the stamps agree)."""
    config, path = _room(tmp_path, "r", duration_s=3.0)
    images, infos, poses = [], [], []
    for m in LogReader(path, config.topics, required=()):
        {Image: images, CameraInfo: infos, GroundTruthPose: poses}.get(type(m), []).append(m)
    assert len(images) == len(infos) == 90
    np.testing.assert_allclose([m.stamp_s for m in images], np.arange(1, 91) / 30.0, atol=1e-9)
    info = infos[0]
    np.testing.assert_array_equal(info.K, np.reshape(config.robot.camera.K, (3, 3)))
    np.testing.assert_array_equal(info.D, config.robot.camera.D)
    assert (info.width, info.height, info.distortion_model) == (640, 480, "plumb_bob")
    assert images[0].format == "jpeg" and images[0].frame_id == "camera"
    robot = load_robot(config.robot)
    b_T_c = base_T_camera(config.robot.camera, robot)
    truth = {t.id: pose_matrix(rpy_matrix(np.array(t.world_T_tag[3:])), np.array(t.world_T_tag[:3])) for t in config.sim.tags}
    by_stamp = {round(p.stamp_s * 100): p for p in poses}
    position_errors, angle_errors = [], []  # [fraction of the distance], [deg]
    for image in images[::10]:
        gt = by_stamp.get(round(image.stamp_s * 100))
        if gt is None:  # the 100 Hz truth has no sample at this stamp
            continue
        world_T_camera = pose_matrix(Rotation.from_quat(gt.world_q_body_xyzw).as_matrix(), gt.world_p_body) @ b_T_c
        grey = cv2.undistort(cv2.imdecode(np.frombuffer(image.data, np.uint8), cv2.IMREAD_GRAYSCALE), info.K, info.D)
        params = (info.K[0, 0], info.K[1, 1], info.K[0, 2] + APRILTAG_OFFSET_PX, info.K[1, 2] + APRILTAG_OFFSET_PX)
        for det in detector.detect(grey, estimate_tag_pose=True, camera_params=params, tag_size=0.24):
            world_T_tag = world_T_camera @ pose_matrix(det.pose_R @ PUPIL_R_OURS, det.pose_t.ravel())
            position_errors.append(np.linalg.norm(world_T_tag[:3, 3] - truth[det.tag_id][:3, 3]) / np.linalg.norm(det.pose_t))
            angle_errors.append(_angle_deg(invert_pose(truth[det.tag_id])[:3, :3] @ world_T_tag[:3, :3]))
    # 25-40 px tags 3-4 m away through JPEG: a few degrees (a wrong convention is 90-180 deg off)
    assert len(position_errors) >= 6
    assert np.median(position_errors) < 0.005 and max(position_errors) < 0.05
    assert np.median(angle_errors) < 3.0 and max(angle_errors) < 20.0
    # the raw messages carry R = I and P = [K | 0]
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        _, _, _, msg = next(iter(reader.iter_decoded_messages(topics=[config.topics.camera_info])))
    np.testing.assert_array_equal(np.reshape(msg.r, (3, 3)), np.eye(3))
    np.testing.assert_array_equal(np.reshape(msg.p, (3, 4)), np.c_[info.K, np.zeros(3)])


def test_in_tags_room_the_camera_sees_a_tag_for_most_of_the_walk(detector: Detector) -> None:
    config = load_config(SCENARIOS / "tags_room.yaml")
    assert config.sim.lidar is None and 6 <= len(config.sim.tags) <= 8
    assert {t.mapped for t in config.sim.tags} == {True, False}
    sim = Simulator(config)
    scenario = sim.build_scenario()
    pinhole = make_pinhole_camera(config.robot.camera, sim.robot)
    assert config.sim.camera is not None
    camera = make_sim_camera(config.sim.camera, pinhole, TagScene(make_tags(config.sim.tags)))
    t = np.arange(config.sim.standing_s, scenario.base.time_law.end_s, 0.5)
    seen = [len(detector.detect(camera.grey(T, np.random.default_rng(0)))) > 0 for T in pinhole.world_T_camera(scenario.base, t)]
    assert np.mean(seen) > 0.9
    # tags 1-4 m from the path: every tag is between 1 and 5.5 m from the square's sides
    for tag in config.sim.tags:
        x, y = tag.world_T_tag[:2]
        d = np.hypot(np.clip(x, -1.5, 1.5) - x, np.clip(y, 0.0, 3.0) - y)
        assert 1.0 <= d <= 5.5
