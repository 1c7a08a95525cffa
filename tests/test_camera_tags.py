"""Tag detection, pose and covariance: real images in ../shared/data/apriltag, synthetic renders with known
corners (the pixel convention, the tag frame), the IPPE ambiguity, the covariance's Jacobian and its
Monte-Carlo consistency, the ROS calibration reader and ``fgquad tags``."""

from __future__ import annotations

import itertools
import json

import cv2
import gtsam
import numpy as np
import pytest
from conftest import DATA

from fgquad.camera.calibration import read_camera_info
from fgquad.camera.covariance import tag_pose_covariance
from fgquad.camera.detect import APRILTAG_PIXEL_OFFSET_PX, make_detector
from fgquad.camera.pose import ippe_solutions, solve_tag_pose
from fgquad.camera.projection import corner_jacobian, project_corners
from fgquad.cli import main
from fgquad.errors import CameraError
from fgquad.geometry import pose_matrix, rot_x, rot_y, rot_z, so3_log

APRILTAG = DATA / "apriltag"
TAG_M = 0.065
ANGLES = [-70, -60, -50, -40, -30, -20, -10, 0, 10, 20, 30, 40, 50, 60, 70]
K_SAMPLE = np.array([336.7755634193813, 0.0, 333.3575643300718, 0.0, 336.02729840829176, 212.77376312080065, 0, 0, 1]).reshape(3, 3)
K_ROTATION = np.array([329.8729619143081, 0.0, 528.0, 0.0, 332.94611303946357, 396.0, 0.0, 0.0, 1.0]).reshape(3, 3)
K_SYNTH = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])
FACING = np.diag([1.0, -1.0, -1.0])  # camera_R_tag of a tag upright in front of the camera, facing it


def _ros_yaml(K: np.ndarray, width: int, height: int, D: list[float] | None = None) -> str:
    D = D if D is not None else [0.0] * 5
    P = np.hstack([K, np.zeros((3, 1))])
    return (f"image_width: {width}\nimage_height: {height}\ncamera_name: test\n"
            f"camera_matrix: {{rows: 3, cols: 3, data: {K.ravel().tolist()}}}\ndistortion_model: plumb_bob\n"
            f"distortion_coefficients: {{rows: 1, cols: {len(D)}, data: {D}}}\n"
            f"rectification_matrix: {{rows: 3, cols: 3, data: {np.eye(3).ravel().tolist()}}}\n"
            f"projection_matrix: {{rows: 3, cols: 4, data: {P.ravel().tolist()}}}\n")


def _render(camera_T_tag: np.ndarray, size_m: float = 0.1, tag_id: int = 7, dictionary: str = "DICT_APRILTAG_36h11") -> tuple[np.ndarray, np.ndarray]:
    """A 640x480 image of a tag at ``camera_T_tag`` and its true corners in OpenCV's convention."""
    n, pad = 160, 40  # the black square and the white margin [px]
    marker = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary)), tag_id, n)
    source = cv2.copyMakeBorder(marker, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=255)
    lo, hi = pad - 0.5, pad + n - 0.5  # the black square's outer edges, pixel centres at integers
    source_corners = np.array([[lo, lo], [hi, lo], [hi, hi], [lo, hi]], np.float32)
    corners = project_corners(camera_T_tag, size_m, K_SYNTH)
    H = cv2.getPerspectiveTransform(source_corners, corners.astype(np.float32))
    return cv2.warpPerspective(source, H, (640, 480), flags=cv2.INTER_LINEAR, borderValue=255), corners


def _tag_yaw_deg(reference_R: np.ndarray, R: np.ndarray) -> float:
    """The turn about the reference tag's y (vertical) axis from ``reference_R`` to ``R`` [deg]."""
    x = (reference_R.T @ R)[:, 0]
    return float(np.degrees(np.arctan2(-x[2], x[0])))


def _read(name: str) -> np.ndarray:
    return cv2.imread(str(APRILTAG / name), cv2.IMREAD_GRAYSCALE)


@pytest.fixture(scope="module")
def apriltag_dir():
    if not (APRILTAG / "test_image_rotation_0.png").is_file():
        pytest.skip(f"real data not found: {APRILTAG}")
    return APRILTAG


@pytest.fixture(scope="module")
def rotation_corners(apriltag_dir):
    """{backend: {angle: corners of tag 76}} over the rotation series (missing angles: not found)."""
    out = {}
    for backend in ("apriltag", "aruco"):
        detector = make_detector("tag36h11", backend=backend)
        found = {}
        for angle in ANGLES:
            detections = detector.detect(_read(f"test_image_rotation_{angle}.png"))
            assert {d.tag_id for d in detections} <= {76}, (backend, angle)  # no other id, ever
            if detections:
                found[angle] = detections[0].corners_px
        out[backend] = found
    return out


# ----------------------------------------------------------------------------- real images


def test_both_tags_found_in_the_sample_image(apriltag_dir):
    detections = make_detector("tag36h11").detect(_read("test_image.png"))
    assert {d.tag_id for d in detections} == {318, 387}
    for d in detections:
        assert d.corners_px.shape == (4, 2) and d.hamming == 0 and d.decision_margin > 20 and d.detect_time_s > 0
        pose = solve_tag_pose(d.corners_px, TAG_M, K_SAMPLE)
        assert 0.3 < pose.camera_T_tag[2, 3] < 2.0 and pose.reprojection_error_px < 1.5


def test_tag_76_in_every_rotation_image(rotation_corners):
    assert sorted(rotation_corners["apriltag"]) == ANGLES
    # OpenCV's DICT_APRILTAG_36h11 misses 70 degrees (docs/camera.md); it finds the rest
    assert set(ANGLES) - set(rotation_corners["aruco"]) <= {70} and len(rotation_corners["aruco"]) >= 14


def test_rotation_series_turn_and_distance(rotation_corners):
    poses = {a: solve_tag_pose(c, TAG_M, K_ROTATION).camera_T_tag for a, c in rotation_corners["apriltag"].items()}
    for angle, T in poses.items():
        # the file names count the turn the other way round from a right-handed turn about the tag's y (up) axis
        assert abs(_tag_yaw_deg(poses[0][:3, :3], T[:3, :3]) + angle) < 4.0, angle
    distances = np.array([np.linalg.norm(T[:3, 3]) for T in poses.values()])
    assert np.all(np.abs(distances - np.median(distances)) < 0.005) and 0.19 < np.median(distances) < 0.23


def test_half_pixel_convention_on_real_images(rotation_corners):
    """pupil-apriltags' raw corners are half a pixel right and down of cv2.cornerSubPix's; converted, they agree."""
    common = sorted(set(rotation_corners["apriltag"]) & set(rotation_corners["aruco"]))
    ours = np.array([rotation_corners["apriltag"][a] for a in common])
    subpix = np.array([rotation_corners["aruco"][a] for a in common])
    raw = ours + APRILTAG_PIXEL_OFFSET_PX
    assert np.all(np.abs((subpix - ours).mean(axis=(0, 1))) < 0.2)
    assert np.all(np.abs((subpix - raw).mean(axis=(0, 1)) + 0.5) < 0.2)


def test_pupil_pose_matches_ippe_only_with_the_shifted_centre(rotation_corners):
    from fgquad.camera.detect import pupil_detector

    fx, fy, cx, cy = K_ROTATION[0, 0], K_ROTATION[1, 1], K_ROTATION[0, 2], K_ROTATION[1, 2]
    with pupil_detector(families="tag36h11") as detector:
        for angle in (-70, -50, 50, 70):  # oblique: one clear solution, the same one for both solvers
            image = _read(f"test_image_rotation_{angle}.png")
            ours = solve_tag_pose(rotation_corners["apriltag"][angle], TAG_M, K_ROTATION).camera_T_tag[:3, 3]
            plain = detector.detect(image, True, (fx, fy, cx, cy), TAG_M)[0].pose_t.ravel()
            shifted = detector.detect(image, True, (fx, fy, cx + 0.5, cy + 0.5), TAG_M)[0].pose_t.ravel()
            assert np.linalg.norm((shifted - ours)[:2]) < 0.15e-3 < np.linalg.norm((plain - ours)[:2]), angle


# ----------------------------------------------------------------------------- synthetic renders


@pytest.mark.parametrize("camera_T_tag", [
    pose_matrix(FACING, [0.0, 0.0, 0.45]),
    pose_matrix(rot_y(0.5) @ rot_x(0.2) @ FACING, [0.05, -0.03, 0.5]),
    pose_matrix(rot_x(-0.4) @ rot_y(0.9) @ FACING, [-0.02, 0.02, 0.6]),
    pose_matrix(rot_y(0.3) @ FACING @ rot_z(2.0), [0.03, 0.0, 0.5]),  # turned in its plane
    pose_matrix(FACING @ rot_z(np.pi), [0.0, 0.02, 0.4]),  # upside down
])
def test_corners_and_tag_frame_on_a_render(camera_T_tag):
    """True corners in OpenCV's convention: both backends agree with them (pupil after its half pixel), in
    order; the tag frame is x right, y up, z toward the camera (IPPE's pose is the rendered one)."""
    image, truth = _render(camera_T_tag)
    for backend, mean_px, max_px in (("apriltag", 0.2, 0.4), ("aruco", 0.3, 0.6)):  # cornerSubPix: biased on sharp angles
        (d,) = make_detector("tag36h11", backend=backend).detect(image)
        assert d.tag_id == 7
        assert np.all(np.abs((d.corners_px - truth).mean(axis=0)) < mean_px) and np.abs(d.corners_px - truth).max() < max_px, backend
        if backend == "apriltag":
            assert np.all(np.abs((d.corners_px + APRILTAG_PIXEL_OFFSET_PX - truth).mean(axis=0) - 0.5) < 0.2)
        T = solve_tag_pose(d.corners_px, 0.1, K_SYNTH, prior_camera_T_tag=camera_T_tag).camera_T_tag
        assert np.degrees(np.linalg.norm(so3_log(camera_T_tag[:3, :3].T @ T[:3, :3]))) < 1.5
        assert np.linalg.norm(T[:3, 3] - camera_T_tag[:3, 3]) < 2e-3


def test_an_aruco_dictionary_goes_to_cv2_aruco():
    camera_T_tag = pose_matrix(rot_y(0.4) @ FACING, [0.0, 0.01, 0.5])
    image, truth = _render(camera_T_tag, tag_id=23, dictionary="DICT_4X4_50")
    (d,) = make_detector("DICT_4X4_50").detect(image)
    assert (d.tag_id, d.backend, d.hamming) == (23, "aruco", None) and np.abs(d.corners_px - truth).max() < 0.6
    assert make_detector("tag36h11").detect(image) == []
    with pytest.raises(CameraError, match="unknown ArUco dictionary"):
        make_detector("DICT_9X9_1")


def test_tag_frame_and_distortion():
    """An upright tag facing the camera: its corners run top-left, top-right, bottom-right, bottom-left in
    the image and its frame is x right, y up (image -y), z toward the camera. Distorted corners give the
    same pose when D is passed, and a wrong one when it is not."""
    truth = pose_matrix(FACING, [0.02, -0.01, 0.5])
    (u0, v0), (u1, v1), (u2, v2), (u3, v3) = project_corners(truth, 0.1, K_SYNTH)
    assert u0 < u1 and v1 < v2 and u2 > u3 and v3 > v0
    assert np.allclose(solve_tag_pose(project_corners(truth, 0.1, K_SYNTH), 0.1, K_SYNTH).camera_T_tag, truth, atol=1e-9)
    D = np.array([-0.3, 0.1, 0.0, 0.0, 0.0])
    oblique = pose_matrix(rot_y(0.6) @ FACING, [0.15, 0.1, 0.6])
    distorted = project_corners(oblique, 0.1, K_SYNTH, D)
    assert np.allclose(solve_tag_pose(distorted, 0.1, K_SYNTH, D, prior_camera_T_tag=oblique).camera_T_tag, oblique, atol=1e-7)
    assert np.linalg.norm(solve_tag_pose(distorted, 0.1, K_SYNTH).camera_T_tag[:3, 3] - oblique[:3, 3]) > 5e-3


def test_two_ippe_solutions_and_the_choice_by_prior(rng):
    camera_T_tag = pose_matrix(rot_y(0.25) @ FACING, [0.1, 0.05, 1.5])  # small and far: a real ambiguity
    exact = project_corners(camera_T_tag, 0.1, K_SYNTH)
    solutions = ippe_solutions(exact, 0.1, K_SYNTH)
    assert len(solutions) == 2 and solutions[0].reprojection_error_px < 1e-6 < solutions[1].reprojection_error_px
    other = solutions[1].camera_T_tag
    assert np.degrees(np.linalg.norm(so3_log(other[:3, :3].T @ camera_T_tag[:3, :3]))) > 10
    assert np.linalg.norm(other[:3, 3] - camera_T_tag[:3, 3]) < 0.02  # the flip is a rotation
    # with noise the two explain the corners about equally: the prior decides, either way
    for _ in range(50):
        noisy = exact + rng.normal(0.0, 1.0, exact.shape)
        pose = solve_tag_pose(noisy, 0.1, K_SYNTH)
        if pose.ambiguous:
            break
    assert pose.ambiguous and pose.chosen_by == "reprojection"
    for prior in (camera_T_tag, other):
        chosen = solve_tag_pose(noisy, 0.1, K_SYNTH, prior_camera_T_tag=prior)
        assert chosen.chosen_by == "prior"
        nearest = min(chosen.solutions, key=lambda s: np.linalg.norm(so3_log(prior[:3, :3].T @ s.camera_T_tag[:3, :3])))
        assert np.array_equal(chosen.camera_T_tag, nearest.camera_T_tag)
    # far apart in error: the prior is not asked
    clear = solve_tag_pose(exact, 0.1, K_SYNTH, prior_camera_T_tag=other)
    assert not clear.ambiguous and clear.chosen_by == "reprojection"


# ----------------------------------------------------------------------------- covariance


def test_corner_jacobian_against_numerical_derivatives():
    camera_T_tag = pose_matrix(rot_y(0.6) @ rot_x(0.3) @ FACING, [0.08, -0.05, 0.7])
    D = np.array([-0.28, 0.09, 0.001, -0.0005, -0.01])
    J = corner_jacobian(camera_T_tag, 0.1, K_SYNTH, D)
    numeric, h = np.zeros((8, 6)), 1e-6
    for k in range(6):
        xi = np.zeros(6)
        xi[k] = h
        plus = gtsam.Pose3(camera_T_tag).compose(gtsam.Pose3.Expmap(xi)).matrix()
        minus = gtsam.Pose3(camera_T_tag).compose(gtsam.Pose3.Expmap(-xi)).matrix()
        numeric[:, k] = (project_corners(plus, 0.1, K_SYNTH, D) - project_corners(minus, 0.1, K_SYNTH, D)).ravel() / (2 * h)
    np.testing.assert_allclose(J, numeric, rtol=1e-5, atol=1e-4)


def test_covariance_grows_with_distance_and_obliquity():
    def sigmas(tilt_rad: float, distance_m: float) -> np.ndarray:
        T = pose_matrix(rot_y(tilt_rad) @ FACING, [0.0, 0.0, distance_m])
        return np.sqrt(np.diag(tag_pose_covariance(T, 0.1, K_SYNTH, sigma_px=1.0)))

    near, mid, far = sigmas(0.5, 0.3), sigmas(0.5, 0.6), sigmas(0.5, 1.2)
    assert np.all(near < mid) and np.all(mid < far)
    assert 3.5 < far[5] / mid[5] < 4.5  # the depth along the tag's normal: as distance squared
    # turning the tag away foreshortens it along x: the in-plane position along x and the turn about the
    # normal grow; the turns out of the plane shrink (a frontal tag shows them only through perspective)
    tilts = [sigmas(np.radians(a), 0.6) for a in (0, 20, 40, 60)]
    for a, b in itertools.pairwise(tilts):
        assert b[3] > a[3] and b[2] > a[2] * 0.99 and b[0] < a[0] and b[1] < a[1]
    assert np.isclose(sigmas(0.5, 0.6)[0] * 2, np.sqrt(np.diag(tag_pose_covariance(
        pose_matrix(rot_y(0.5) @ FACING, [0, 0, 0.6]), 0.1, K_SYNTH, sigma_px=2.0)))[0])
    with pytest.raises(CameraError, match="sigma"):
        tag_pose_covariance(np.eye(4), 0.1, K_SYNTH, sigma_px=0.0)


def test_monte_carlo_nees(rng):
    """Corners with noise sigma: the solved poses' errors have the predicted covariance (NEES ~ 6)."""
    sigma = 1.0
    camera_T_tag = pose_matrix(rot_y(np.radians(30)) @ rot_x(np.radians(10)) @ FACING, [0.05, 0.02, 0.5])
    exact = project_corners(camera_T_tag, 0.1, K_SYNTH)
    truth = gtsam.Pose3(camera_T_tag)
    nees = []
    for _ in range(200):
        pose = solve_tag_pose(exact + rng.normal(0.0, sigma, exact.shape), 0.1, K_SYNTH)
        covariance = tag_pose_covariance(pose.camera_T_tag, 0.1, K_SYNTH, sigma_px=sigma)
        xi = gtsam.Pose3.Logmap(truth.between(gtsam.Pose3(pose.camera_T_tag)))
        nees.append(xi @ np.linalg.solve(covariance, xi))
    assert 4.5 < np.mean(nees) < 8.0


# ----------------------------------------------------------------------------- calibration and CLI


def test_ros_camera_info_reader(tmp_path):
    path = tmp_path / "K.yaml"
    path.write_text(_ros_yaml(K_ROTATION, 1056, 792, [-0.1, 0.01, 0.0, 0.0, 0.0]))
    info = read_camera_info(path)
    np.testing.assert_array_equal(info.K, K_ROTATION)
    assert (info.width, info.height, info.distortion_model) == (1056, 792, "plumb_bob")
    np.testing.assert_array_equal(info.D, [-0.1, 0.01, 0.0, 0.0, 0.0])
    bad = {
        "no such file": None,
        "not valid YAML": "camera_matrix: [1, 2\n",
        "no camera_matrix": "image_width: 10\n",
        "3x3 numbers": "camera_matrix: {rows: 3, cols: 3, data: [1, 0, 0, 0, 1, 0, 0, 0]}\n",
        "fx, fy > 0": "camera_matrix: {rows: 3, cols: 3, data: [-1, 0, 0, 0, 1, 0, 0, 0, 1]}\n",
        "unsupported distortion_model": _ros_yaml(K_ROTATION, 1, 1).replace("plumb_bob", "equidistant"),
        "takes": _ros_yaml(K_ROTATION, 1, 1, [0.1, 0.2, 0.3]),
    }
    for needle, text in bad.items():
        p = tmp_path / f"bad{len(needle)}.yaml"
        if text is not None:
            p.write_text(text)
        with pytest.raises(CameraError, match=needle):
            read_camera_info(p)


def test_tags_command_text_and_json(apriltag_dir, tmp_path, capsys):
    camera = tmp_path / "K.yaml"
    camera.write_text(_ros_yaml(K_ROTATION, 1056, 792))
    images = [str(apriltag_dir / f"test_image_rotation_{a}.png") for a in (0, 40)]
    assert main(["tags", *images, "--camera", str(camera), "--tag-size", "0.065"]) == 0
    text = capsys.readouterr().out
    assert text.count("id 76") == 2 and "camera_T_tag xyz [m]" in text and "reprojection" in text and " ms" in text
    assert main(["tags", *images, "--camera", str(camera), "--tag-size", "0.065", "--json", "--sigma-px", "2"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["sigma_px"] == 2.0 and [len(i["detections"]) for i in doc["images"]] == [1, 1]
    d = doc["images"][1]["detections"][0]
    assert d["id"] == 76 and np.array(d["camera_T_tag"]).shape == (4, 4) and np.array(d["covariance"]).shape == (6, 6)
    assert len(d["solutions"]) == 2 and 0.19 < np.linalg.norm(d["xyz_m"]) < 0.23 and d["detect_time_s"] > 0


def test_tags_command_bad_input_is_one_line(tmp_path, capsys):
    camera = tmp_path / "K.yaml"
    camera.write_text(_ros_yaml(K_SYNTH, 640, 480))
    image = tmp_path / "tag.png"
    cv2.imwrite(str(image), _render(pose_matrix(rot_y(0.4) @ FACING, [0.0, 0.0, 0.5]))[0])
    assert main(["tags", str(image), "--camera", str(camera), "--tag-size", "0.1"]) == 0
    assert "id 7 (tag36h11)" in capsys.readouterr().out
    not_an_image = tmp_path / "notes.png"
    not_an_image.write_text("not a png")
    broken, other = tmp_path / "broken.yaml", tmp_path / "other.yaml"
    broken.write_text("camera_matrix: {data: [1, 2, 3]}\n")
    other.write_text(_ros_yaml(K_ROTATION, 1056, 792))
    cases = {
        "no such file": [str(tmp_path / "missing.png"), "--camera", str(camera)],
        "not an image": [str(not_an_image), "--camera", str(camera)],
        "camera_matrix must hold": [str(image), "--camera", str(broken)],
        "calibration is for": [str(image), "--camera", str(other)],
        "unknown AprilTag family": [str(image), "--camera", str(camera), "--family", "tag99h1"],
    }
    for needle, argv in cases.items():
        assert main(["tags", *argv, "--tag-size", "0.1"]) == 2, needle
        captured = capsys.readouterr()
        assert captured.out == "" and captured.err.count("\n") == 1 and needle in captured.err, (needle, captured.err)
