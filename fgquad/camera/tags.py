"""Tags in an image, end to end: detect, solve each tag's pose, attach its covariance."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fgquad.camera.covariance import DEFAULT_SIGMA_PX, tag_pose_covariance
from fgquad.camera.detect import TagDetection, TagDetector, as_gray
from fgquad.camera.pose import AMBIGUITY_RATIO, TagPose, solve_tag_pose
from fgquad.errors import CameraError
from fgquad.measurements import CameraInfo


@dataclass(frozen=True)
class TagObservation:
    """One tag: its detection, its pose and the pose's 6x6 covariance.

    ``covariance`` is in GTSAM's Pose3 order [rotation, translation], a right perturbation of
    ``pose.camera_T_tag`` (:mod:`fgquad.camera.covariance`).
    """

    detection: TagDetection
    pose: TagPose
    covariance: np.ndarray


def observe_tags(image: np.ndarray, detector: TagDetector, camera: CameraInfo, tag_size_m: float,
                 sigma_px: float = DEFAULT_SIGMA_PX, priors: dict[int, np.ndarray] | None = None,
                 ambiguity_ratio: float = AMBIGUITY_RATIO) -> list[TagObservation]:
    """Every tag of the detector's family in ``image`` with ``camera_T_tag`` and its covariance.

    Args:
        image: H x W uint8 grayscale (or BGR) image, raw (the corners are undistorted through D).
        detector: a :class:`fgquad.camera.detect.TagDetector`.
        camera: intrinsics; its width and height, when not 0, must be the image's.
        tag_size_m: edge of the tags' black square [m].
        sigma_px: corner noise per axis [px].
        priors: predicted ``camera_T_tag`` by tag id, deciding ambiguous IPPE solutions.
        ambiguity_ratio: see :func:`fgquad.camera.pose.solve_tag_pose`.

    Raises:
        CameraError: an image whose size is not the calibration's, or an unusable image.
    """
    gray = as_gray(image)
    if camera.width and camera.height and gray.shape != (camera.height, camera.width):
        raise CameraError(f"image is {gray.shape[1]}x{gray.shape[0]} px but the calibration is for "
                          f"{camera.width}x{camera.height} px")
    priors = priors or {}
    out = []
    for detection in detector.detect(gray):
        pose = solve_tag_pose(detection.corners_px, tag_size_m, camera.K, camera.D, priors.get(detection.tag_id),
                              ambiguity_ratio)
        covariance = tag_pose_covariance(pose.camera_T_tag, tag_size_m, camera.K, camera.D, sigma_px)
        out.append(TagObservation(detection, pose, covariance))
    return out
