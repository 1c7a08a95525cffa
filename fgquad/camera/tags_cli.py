"""``fgquad tags IMAGE... --camera K.yaml --tag-size S``: detect tags and print each ``camera_T_tag``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from fgquad.errors import CameraError


def load_image(path: str | Path) -> np.ndarray:
    """An image file as uint8 grayscale.

    Raises:
        CameraError: a missing file, a folder, or a file OpenCV cannot decode.
    """
    import cv2

    path = Path(path)
    if not path.is_file():
        raise CameraError(f"image {path}: no such file")
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise CameraError(f"image {path}: not an image OpenCV can read")
    return image


def observation_dict(image: str, observation: Any) -> dict[str, Any]:
    """One observation as JSON-ready numbers."""
    from fgquad.geometry import roll_pitch_of, yaw_of

    d, pose = observation.detection, observation.pose
    T = pose.camera_T_tag
    roll, pitch = roll_pitch_of(T[:3, :3])
    return {
        "image": image, "id": d.tag_id, "family": d.family, "backend": d.backend,
        "corners_px": d.corners_px.tolist(), "decision_margin": None if np.isnan(d.decision_margin) else d.decision_margin,
        "hamming": d.hamming, "camera_T_tag": T.tolist(), "xyz_m": T[:3, 3].tolist(),
        "rpy_deg": np.degrees([roll, pitch, yaw_of(T[:3, :3])]).tolist(),
        "reprojection_error_px": pose.reprojection_error_px, "ambiguous": pose.ambiguous, "chosen_by": pose.chosen_by,
        "solutions": [{"camera_T_tag": s.camera_T_tag.tolist(), "reprojection_error_px": s.reprojection_error_px}
                      for s in pose.solutions],
        "covariance": observation.covariance.tolist(),
        "covariance_convention": "gtsam Pose3 [rotation, translation], right perturbation camera_T_tag * Exp(xi)",
        "detect_time_s": d.detect_time_s,
    }


def tags_command(args: argparse.Namespace) -> int:
    """Read the calibration and every image first (a bad one ends it in one line before any output), then
    print each image's tags: id, corners, ``camera_T_tag`` (xyz [m], rpy [deg] and the 4x4 matrix), the
    reprojection error, 1-sigma from the covariance, the detector's time; ``--json`` prints one JSON document."""
    import time

    from fgquad.camera.calibration import read_camera_info
    from fgquad.camera.detect import make_detector
    from fgquad.camera.tags import observe_tags

    if not args.tag_size > 0:
        raise CameraError(f"--tag-size must be positive, got {args.tag_size}")
    camera = read_camera_info(args.camera)
    detector = make_detector(args.family)
    images = {path: load_image(path) for path in args.images}
    results = []
    for path, image in images.items():
        t0 = time.perf_counter()
        observations = observe_tags(image, detector, camera, args.tag_size, sigma_px=args.sigma_px)
        results.append((path, observations, time.perf_counter() - t0))
    if args.json:
        print(json.dumps({"camera": str(args.camera), "tag_size_m": args.tag_size, "family": args.family, "sigma_px": args.sigma_px,
                          "images": [{"image": p, "time_s": t, "detections": [observation_dict(p, o) for o in obs]}
                                     for p, obs, t in results]}, indent=2))
        return 0
    for path, observations, total_s in results:
        print(f"{path}: {len(observations)} tag(s) of {args.family}, {total_s * 1000:.1f} ms (detection and pose)")
        for o in observations:
            _print_observation(observation_dict(path, o))
    return 0


def _print_observation(d: dict[str, Any]) -> None:
    corners = "  ".join(f"({u:.2f}, {v:.2f})" for u, v in d["corners_px"])
    std = np.sqrt(np.diag(np.asarray(d["covariance"])))
    x, y, z = d["xyz_m"]
    r, p, w = d["rpy_deg"]
    margin = "-" if d["decision_margin"] is None else f"{d['decision_margin']:.1f}"
    print(f"  id {d['id']} ({d['family']})  margin {margin}  corners [px] {corners}")
    print(f"    camera_T_tag xyz [m] {x:.4f} {y:.4f} {z:.4f}  rpy [deg] {r:.2f} {p:.2f} {w:.2f}  "
          f"reprojection {d['reprojection_error_px']:.3f} px{'  (ambiguous)' if d['ambiguous'] else ''}")
    print(f"    1-sigma rotation [deg] {' '.join(f'{v:.2f}' for v in np.degrees(std[:3]))}  "
          f"translation [mm] {' '.join(f'{v:.1f}' for v in 1000 * std[3:])}  detect {d['detect_time_s'] * 1000:.1f} ms")
    for row in d["camera_T_tag"]:
        print("     " + " ".join(f"{v: .6f}" for v in row))
