"""``fgquad calibrate tracker SESSION.yaml`` and ``fgquad calibrate handeye LOG.mcap``: ``base_T_camera``.

Reads the inputs (a tracker session, docs/calibration.md; or a log with images and ground truth),
calls :mod:`fgquad.camera.extrinsics`, prints the ``camera:`` block for the robot YAML with the fit,
and with ``--out DIR`` writes it as ``camera.yaml`` beside ``report.json``.
"""

from __future__ import annotations

import argparse
import json
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field, ValidationError, model_validator

from fgquad.config_base import ConfigModel
from fgquad.errors import CameraError, LogError

Point = list[float]


class TagSpec(ConfigModel):
    family: str = "tag36h11"
    size_m: float = Field(gt=0.0)
    id: int = Field(ge=0)


class BoardSpec(ConfigModel):
    family: str = "tag36h11"
    size_m: float = Field(gt=0.0)
    tags: dict[int, list[float]] = Field(min_length=1)  # id -> centre [x, y, z] in the board frame [m]


class PostureSpec(ConfigModel):
    image: str
    base: dict[str, list[float]]
    board: dict[str, list[float]]


class SessionSpec(ConfigModel):
    """A tracker session (docs/calibration.md); paths relative to the session file."""

    camera: str
    tag: TagSpec | None = None
    board: BoardSpec | None = None
    sigma_px: float | None = Field(None, gt=0.0)  # None: estimated from each image's PnP residuals
    tracker_sigma_m: float = Field(30e-6, gt=0.0)
    base_points: dict[str, list[float]]
    board_points: dict[str, list[float]]
    postures: list[PostureSpec]

    @model_validator(mode="after")
    def _one_target(self) -> SessionSpec:
        if (self.tag is None) == (self.board is None):
            raise ValueError("give either tag: {family, size_m, id} or board: {family, size_m, tags}")
        for name, xyz in [*self.base_points.items(), *self.board_points.items(),
                          *((n, p) for q in self.postures for n, p in [*q.base.items(), *q.board.items()])]:
            if len(xyz) != 3 or not np.all(np.isfinite(xyz)):
                raise ValueError(f"ball {name}: expected [x, y, z], got {xyz}")
        return self


@cache
def _detector(family: str) -> Any:
    """One detector per family for the process (each is freed safely: ``detect.release_pupil_detector``)."""
    from fgquad.camera.detect import make_detector

    return make_detector(family)


def load_session(path: str | Path) -> SessionSpec:
    """The session YAML, validated. Raises CameraError (one line) on a missing or malformed file."""
    import yaml

    path = Path(path)
    if not path.is_file():
        raise CameraError(f"session {path}: no such file")
    try:
        data = yaml.safe_load(path.read_text())
        return SessionSpec.model_validate(data)
    except yaml.YAMLError as exc:
        raise CameraError(f"session {path}: not valid YAML ({str(exc).splitlines()[0]})") from None
    except ValidationError as exc:
        e = exc.errors()[0]
        raise CameraError(f"session {path}: {'.'.join(map(str, e['loc'])) or 'top level'}: {e['msg']}") from None


def tracker_postures(session: SessionSpec, root: Path) -> tuple[list[Any], list[str], Any]:
    """The postures that can be used, a note per skipped one, and the camera calibration."""
    from fgquad.camera.calibration import read_camera_info
    from fgquad.camera.extrinsics import (
        Posture,
        TagBoard,
        board_pose,
        frame_from_points,
    )
    from fgquad.camera.tags_cli import load_image

    camera = read_camera_info(root / session.camera)
    spec = session.board or session.tag
    tags = session.board.tags if session.board else {session.tag.id: [0.0, 0.0, 0.0]}
    board = TagBoard(spec.family, spec.size_m, {int(i): np.asarray(p, float) for i, p in tags.items()})
    detector = _detector(spec.family)
    postures, skipped = [], []
    for k, q in enumerate(session.postures):
        name = f"posture {k} ({q.image})"
        try:
            base = frame_from_points(session.base_points, q.base, session.tracker_sigma_m, f"{name} base")
            target = frame_from_points(session.board_points, q.board, session.tracker_sigma_m, f"{name} board")
        except CameraError as exc:
            skipped.append(str(exc))
            continue
        seen = board_pose(detector.detect(load_image(root / q.image)), board, camera.K, camera.D, session.sigma_px)
        if seen is None:
            skipped.append(f"{name}: no tag of the board found in the image")
            continue
        postures.append(Posture(base, target, seen.camera_T_board, seen.covariance, q.image))
    return postures, skipped, camera


def camera_block(base_T_camera: np.ndarray, camera: Any) -> dict[str, Any]:
    """The robot YAML's ``camera:`` fields (:class:`fgquad.config.CameraMountConfig`)."""
    from fgquad.geometry import roll_pitch_of, yaw_of

    R = base_T_camera[:3, :3]
    return {"base_p_camera": [round(float(v), 6) for v in base_T_camera[:3, 3]],
            "base_rpy_camera": [round(float(v), 7) for v in (*roll_pitch_of(R), yaw_of(R))],
            "width": int(camera.width), "height": int(camera.height),
            "K": [float(v) for v in np.ravel(camera.K)], "D": [float(v) for v in np.ravel(camera.D)]}


def sigmas(covariance: np.ndarray, base_T_camera: np.ndarray) -> dict[str, list[float]]:
    """1-sigma of ``base_T_camera``: rotation [deg] about the camera's axes, translation [mm] along the
    camera's and along the base's axes (the covariance is a right perturbation, in the camera frame)."""
    R = base_T_camera[:3, :3]
    return {"rotation_deg_camera_xyz": np.degrees(np.sqrt(np.diag(covariance)[:3])).tolist(),
            "translation_mm_camera_xyz": (1000.0 * np.sqrt(np.diag(covariance)[3:])).tolist(),
            "translation_mm_base_xyz": (1000.0 * np.sqrt(np.diag(R @ covariance[3:, 3:] @ R.T))).tolist()}


def read_handeye_samples(log: str | Path, config: Any, tag_sizes_m: dict[int, float], family: str = "tag36h11",
                         sigma_px: float = 1.0) -> tuple[list[Any], dict[str, int]]:
    """One sample per static tag (id -> edge [m]) per image of ``log``, with the ground-truth base pose at its stamp.

    Raises:
        LogError: no ground-truth pose in the log. CameraError: no image or no camera calibration.
    """
    import cv2

    from fgquad.camera.covariance import tag_pose_covariance
    from fgquad.camera.extrinsics import HandEyeSample, interpolate_poses
    from fgquad.camera.pose import solve_tag_pose
    from fgquad.geometry import matrix_from_quat_xyzw, pose_matrix
    from fgquad.io.reader import LogReader
    from fgquad.measurements import CameraInfo, GroundTruthPose, Image

    images, infos, truth = [], [], []
    for m in LogReader(log, config.topics, required=()):
        {Image: images, CameraInfo: infos, GroundTruthPose: truth}.get(type(m), []).append(m)
    if len(truth) < 2:
        raise LogError(f"{log}: no ground-truth base pose ({config.topics.ground_truth_pose}) to pair the images with")
    if not images or not infos:
        raise CameraError(f"{log}: no {'images' if not images else 'camera_info'} ({config.topics.image})")
    camera, detector = infos[0], _detector(family)
    stamps = np.array([p.stamp_s for p in truth])
    world_T_base = np.array([pose_matrix(matrix_from_quat_xyzw(p.world_q_body_xyzw), p.world_p_body) for p in truth])
    at_images, inside = interpolate_poses(stamps, world_T_base, np.array([m.stamp_s for m in images]))
    samples, counts = [], {"images": len(images), "without_tag": 0, "outside_ground_truth": 0}
    for image, W, ok in zip(images, at_images, inside):
        grey = cv2.imdecode(np.frombuffer(image.data, np.uint8), cv2.IMREAD_GRAYSCALE)
        if grey is None:
            raise CameraError(f"{log}: the image at {image.stamp_s:.3f} s is not one OpenCV can decode ({image.format})")
        if camera.width and camera.height and grey.shape != (camera.height, camera.width):
            raise CameraError(f"{log}: images are {grey.shape[1]}x{grey.shape[0]} px, the camera_info {camera.width}x{camera.height}")
        found = [d for d in detector.detect(grey) if d.tag_id in tag_sizes_m]
        if not found:
            counts["without_tag"] += 1
        elif not ok:
            counts["outside_ground_truth"] += 1
        for d in found if ok else []:
            size = tag_sizes_m[d.tag_id]
            pose = solve_tag_pose(d.corners_px, size, camera.K, camera.D)
            solutions = [(s.camera_T_tag, tag_pose_covariance(s.camera_T_tag, size, camera.K, camera.D, sigma_px)) for s in pose.solutions
                         if s is pose.solutions[0] or not np.allclose(s.camera_T_tag, pose.camera_T_tag)]
            samples.append(HandEyeSample(image.stamp_s, W, tuple(solutions), d.tag_id))
    return samples, counts


def calibrate_command(args: argparse.Namespace) -> int:
    """Dispatch ``fgquad calibrate tracker|handeye``."""
    return _tracker(args) if args.mode == "tracker" else _handeye(args)


def _tracker(args: argparse.Namespace) -> int:
    from fgquad.camera.extrinsics import solve_base_T_camera

    out = _out_dir(args.out)
    session = load_session(args.session)
    postures, skipped, camera = tracker_postures(session, Path(args.session).parent)
    for note in skipped:
        print(f"skipped {note}")
    if len(postures) < 3:
        raise CameraError(f"{args.session}: {len(postures)} usable posture(s) of {len(session.postures)}, need >= 3")
    solution = solve_base_T_camera(postures)
    rows = [{"posture": p.name, "translation_mm": float(t), "rotation_deg": float(r), "mahalanobis": float(m)}
            for p, t, r, m in zip(postures, solution.residual_mm, solution.residual_deg, solution.mahalanobis)]
    print(f"{len(postures)} postures ({len(skipped)} skipped); residual of each posture's base_T_camera:")
    for r in rows:
        print(f"  {r['posture']:<24} {r['translation_mm']:7.3f} mm  {r['rotation_deg']:7.4f} deg  chi2(6) {r['mahalanobis']:7.2f}")
    report = {"method": "tracker least squares on SE(3)", "base_T_camera": solution.base_T_camera.tolist(),
              "covariance": solution.covariance.tolist(), "sigma": sigmas(solution.covariance, solution.base_T_camera), "postures": rows, "skipped": skipped}
    return _finish(camera_block(solution.base_T_camera, camera), report, out)


def _handeye(args: argparse.Namespace) -> int:
    from fgquad.camera.extrinsics import handeye_least_squares, handeye_opencv
    from fgquad.config import load_config
    from fgquad.measurements import CameraInfo

    out = _out_dir(args.out)
    config = load_config(args.config)
    known = {t.id: t.size_m for t in config.sim.tags}
    sizes = {i: args.tag_size or known.get(i) for i in args.tag_id}
    if None in sizes.values():
        raise CameraError(f"tag {min(i for i, v in sizes.items() if v is None)}: give --tag-size (the config's sim.tags does not have it)")
    if not Path(args.log).is_file():
        raise LogError(f"{args.log}: no such file")
    samples, counts = read_handeye_samples(args.log, config, sizes, args.family, args.sigma_px)
    by_tag = {i: [s for s in samples if s.tag_id == i] for i in sizes}
    if sum(len(v) >= 3 for v in by_tag.values()) == 0:
        raise CameraError(f"{args.log}: tag(s) {', '.join(map(str, sizes))} paired with ground truth in "
                          f"{len(samples)} image(s), need >= 3 of one tag")
    opencv = {i: handeye_opencv(v) for i, v in by_tag.items() if len(v) >= 3}
    solution = handeye_least_squares([s for v in by_tag.values() if len(v) >= 3 for s in v], list(opencv.values()))
    print(f"{counts['images']} images: {', '.join(f'tag {i} in {len(v)}' for i, v in by_tag.items())} ({counts['without_tag']} "
          f"without any, {counts['outside_ground_truth']} outside the ground truth); {solution.rechosen} IPPE solution(s) re-chosen")
    print(f"base rotation span [deg]: {' '.join(f'{v:.2f}' for v in solution.rotation_span_deg)} "
          "(a small one leaves the extrinsic weakly observable about that axis)")
    print(f"residuals: translation median {np.median(solution.residual_mm):.2f} mm, rotation median "
          f"{np.median(solution.residual_deg):.3f} deg; variance factor {solution.variance_factor:.3g}")
    for i, T in opencv.items():
        mm, deg = _difference(T, solution.base_T_camera)
        print(f"cv2.calibrateHandEye (Park) on tag {i} differs from the least squares by {mm:.1f} mm, {deg:.3f} deg")
    report = {"method": "hand-eye least squares (base_T_camera and each world_T_tag)", "base_T_camera": solution.base_T_camera.tolist(),
              "covariance": solution.covariance.tolist(), "sigma": sigmas(solution.covariance, solution.base_T_camera),
              "variance_factor": solution.variance_factor, "opencv_park_base_T_camera": {i: T.tolist() for i, T in opencv.items()},
              "world_T_tags": {i: T.tolist() for i, T in solution.world_T_tags.items()},
              "rotation_span_deg": solution.rotation_span_deg.tolist(), "counts": counts, "rechosen": solution.rechosen,
              "residual_mm": solution.residual_mm.tolist(), "residual_deg": solution.residual_deg.tolist()}
    mount = config.robot.camera
    camera = CameraInfo(0.0, mount.width, mount.height, np.reshape(mount.K, (3, 3)), np.asarray(mount.D))
    return _finish(camera_block(solution.base_T_camera, camera), report, out)


def _difference(a_T_b: np.ndarray, a_T_c: np.ndarray) -> tuple[float, float]:
    """Translation [mm] and angle [deg] of ``a_T_b^-1 a_T_c``."""
    from fgquad.geometry import invert_pose, so3_log

    d = invert_pose(a_T_b) @ a_T_c
    return 1000.0 * float(np.linalg.norm(d[:3, 3])), float(np.degrees(np.linalg.norm(so3_log(d[:3, :3]))))


def _out_dir(out: str | None) -> Path | None:
    if out is None:
        return None
    from fgquad.cli import _writable_dir

    return _writable_dir(out)


def _finish(block: dict[str, Any], report: dict[str, Any], out: Path | None) -> int:
    import yaml

    s = report["sigma"]
    print(f"1-sigma rotation [deg] about camera x y z {' '.join(f'{v:.4f}' for v in s['rotation_deg_camera_xyz'])}  "
          f"translation [mm] along base x y z {' '.join(f'{v:.3f}' for v in s['translation_mm_base_xyz'])}")
    text = yaml.safe_dump({"camera": block}, sort_keys=False, default_flow_style=None)
    print(text, end="")
    if out is not None:
        (out / "camera.yaml").write_text(text)
        (out / "report.json").write_text(json.dumps({"camera": block, **report}, indent=2))
        print(f"wrote {out / 'camera.yaml'} and {out / 'report.json'}")
    return 0
