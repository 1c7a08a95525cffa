"""A simulated laser-tracker calibration session, written in ``fgquad calibrate tracker``'s input format.

A known ``base_T_camera``; the robot standing before the tracker (``tracker_T_base``); a board of
tag36h11 tags held at several postures before the camera (``camera_T_board``). The tracker measures
the base's and the board's target balls with Gaussian noise per axis; the camera's images are rendered
by the simulator's ray caster (:class:`fgquad.sim.tags.TagScene`, world = the camera frame) with its
blur and pixel noise. Written: ``session.yaml``, ``camera.yaml`` (ROS camera_info) and one PNG per
posture (docs/calibration.md describes the format).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from fgquad.camera.extrinsics import TRACKER_SIGMA_M, TagBoard
from fgquad.config import CameraMountConfig, RobotConfig
from fgquad.geometry import pose_matrix, rot_x, rpy_matrix, so3_exp

# target balls on the trunk's top and the board's rim [m] (CAD positions in each body's frame)
BASE_POINTS = {"trunk_fl": [0.20, 0.09, 0.07], "trunk_fr": [0.20, -0.09, 0.07], "trunk_rl": [-0.20, 0.09, 0.07],
               "trunk_rr": [-0.20, -0.09, 0.07], "trunk_mast": [0.0, 0.0, 0.16]}
BOARD_POINTS = {"board_tl": [-0.14, 0.14, 0.0], "board_tr": [0.14, 0.14, 0.0], "board_br": [0.14, -0.14, 0.0],
                "board_bl": [-0.14, -0.14, 0.0], "board_post": [0.0, -0.16, -0.06]}


def default_board() -> TagBoard:
    """A 3 x 3 grid of 5 cm tag36h11 tags (ids 0-8) at a 7 cm pitch, row 0 at the top."""
    pitch = 0.07
    centres = {3 * r + c: np.array([(c - 1) * pitch, (1 - r) * pitch, 0.0]) for r in range(3) for c in range(3)}
    return TagBoard("tag36h11", 0.05, centres)


@dataclass
class SessionSpec:
    """What to simulate.

    Attributes:
        base_T_camera: the true extrinsic (None: the Go1's forward camera, ``robot.camera``'s default).
        camera: intrinsics and image size (``robot.camera``'s fields; its pose is ignored).
        board: the tags on the board.
        n_postures: board postures.
        distance_m: range of the board's distance from the camera [m].
        tilt_rad: largest tilt of the board away from facing the camera, about each of its axes [rad].
        sigma_m: the tracker's noise per axis on every ball [m].
        noise_grey, blur_px: the images' pixel noise [grey levels] and optical blur [px].
        tracker_T_base: the robot's pose in the tracker frame.
        bump: posture index -> board_T_bumped (4x4): the board moved by this between the image and the
            tracker's measurement (a wrong posture).
        seed: random seed.
    """

    base_T_camera: np.ndarray | None = None
    camera: CameraMountConfig = field(default_factory=lambda: RobotConfig().camera)
    board: TagBoard = field(default_factory=default_board)
    n_postures: int = 12
    distance_m: tuple[float, float] = (0.45, 0.75)
    tilt_rad: float = 0.6
    sigma_m: float = TRACKER_SIGMA_M
    noise_grey: float = 2.0
    blur_px: float = 0.6
    tracker_T_base: np.ndarray = field(default_factory=lambda: pose_matrix(rpy_matrix(np.array([0.0, 0.0, 2.6])), np.array([3.0, -1.2, 0.25])))
    bump: dict[int, np.ndarray] = field(default_factory=dict)
    seed: int = 0


@dataclass(frozen=True)
class SimSession:
    """A written session and its truth."""

    path: Path
    base_T_camera: np.ndarray
    camera_T_board: list[np.ndarray]


def simulate_session(out_dir: str | Path, spec: SessionSpec | None = None) -> SimSession:
    """Write a simulated tracker session into ``out_dir`` (module docstring).

    Args:
        out_dir: folder for session.yaml, camera.yaml and the images (created).
        spec: what to simulate (defaults: :class:`SessionSpec`).
    """
    import cv2
    import yaml

    spec = spec or SessionSpec()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(spec.seed)
    base_T_camera = _default_base_T_camera(spec.camera) if spec.base_T_camera is None else np.asarray(spec.base_T_camera, float)
    cam = _pinhole(spec.camera)
    (out / "camera.yaml").write_text(yaml.safe_dump(_camera_info(spec.camera), sort_keys=False))
    postures, truth = [], []
    for k in range(spec.n_postures):
        camera_T_board = _posture(rng, spec)
        grey = _render(cam, spec, camera_T_board, rng)
        image = f"posture_{k:02d}.png"
        cv2.imwrite(str(out / image), grey)
        tracker_T_board = spec.tracker_T_base @ base_T_camera @ camera_T_board @ spec.bump.get(k, np.eye(4))
        postures.append({"image": image, "base": _measure(spec.tracker_T_base, BASE_POINTS, spec.sigma_m, rng),
                         "board": _measure(tracker_T_board, BOARD_POINTS, spec.sigma_m, rng)})
        truth.append(camera_T_board)
    b = spec.board
    session = {"camera": "camera.yaml",
               "board": {"family": b.family, "size_m": b.size_m, "tags": {int(i): [float(v) for v in p] for i, p in b.board_p_tags.items()}},
               "tracker_sigma_m": spec.sigma_m, "base_points": BASE_POINTS, "board_points": BOARD_POINTS, "postures": postures}
    path = out / "session.yaml"
    path.write_text(yaml.safe_dump(session, sort_keys=False, default_flow_style=None))
    return SimSession(path, base_T_camera, truth)


def _default_base_T_camera(mount: CameraMountConfig) -> np.ndarray:
    return pose_matrix(rpy_matrix(np.asarray(mount.base_rpy_camera or [0.0] * 3, float)), np.asarray(mount.base_p_camera or [0.0] * 3, float))


def _pinhole(mount: CameraMountConfig) -> object:
    from fgquad.sim.camera import PinholeCamera

    return PinholeCamera(mount.width, mount.height, np.reshape(mount.K, (3, 3)), np.asarray(mount.D), np.eye(4))


def _camera_info(mount: CameraMountConfig) -> dict:
    return {"image_width": mount.width, "image_height": mount.height, "camera_name": "sim",
            "camera_matrix": {"rows": 3, "cols": 3, "data": [float(v) for v in mount.K]},
            "distortion_model": "plumb_bob", "distortion_coefficients": {"rows": 1, "cols": 5, "data": [float(v) for v in mount.D]}}


def _posture(rng: np.random.Generator, spec: SessionSpec) -> np.ndarray:
    """A board pose in view: facing the camera (its z toward it, y up in the image), tilted and turned."""
    distance = rng.uniform(*spec.distance_m)
    offset = rng.uniform(-0.12, 0.12, 2) * distance  # the centre within the middle of the image
    tilt = np.array([rng.uniform(-spec.tilt_rad, spec.tilt_rad), rng.uniform(-spec.tilt_rad, spec.tilt_rad), rng.uniform(-0.5, 0.5)])
    return pose_matrix(rot_x(np.pi) @ rpy_matrix(tilt), np.array([offset[0], offset[1], distance]))


def _render(cam: object, spec: SessionSpec, camera_T_board: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    from fgquad.sim.camera import SimCamera
    from fgquad.sim.tags import TagScene, WorldTag, tag_cells

    b = spec.board
    tags = [WorldTag(i, b.size_m, camera_T_board @ pose_matrix(np.eye(3), p), tag_cells(i)) for i, p in b.board_p_tags.items()]
    return SimCamera(cam, TagScene(tags), noise_grey=spec.noise_grey, blur_px=spec.blur_px).grey(np.eye(4), rng)  # type: ignore[arg-type]


def _measure(tracker_T_body: np.ndarray, points: dict[str, list[float]], sigma_m: float, rng: np.random.Generator) -> dict[str, list[float]]:
    """The tracker's reading of each ball [m], noise ``sigma_m`` per axis."""
    xyz = np.array(list(points.values())) @ tracker_T_body[:3, :3].T + tracker_T_body[:3, 3]
    xyz = xyz + rng.normal(0.0, sigma_m, xyz.shape)
    return {name: [round(float(v), 7) for v in p] for name, p in zip(points, xyz)}


def bumped(rotation_rad: float = np.radians(0.5), translation_m: float = 0.004) -> np.ndarray:
    """A board knocked between image and measurement: turned about its x and moved along its x and z."""
    return pose_matrix(so3_exp(np.array([rotation_rad, 0.0, 0.0])), np.array([translation_m, 0.0, translation_m]))

