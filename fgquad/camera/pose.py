"""``camera_T_tag`` from a square tag's four corners by IPPE, keeping both ambiguous solutions.

A planar square seen in perspective has up to two poses that explain its corners: the second is the
first tilted the other way about an axis in the image plane (Collins & Bartoli, "Infinitesimal Plane-
based Pose Estimation", IJCV 2014). ``cv2.solvePnPGeneric(..., SOLVEPNP_IPPE_SQUARE)`` returns both.
:func:`solve_tag_pose` keeps them with their reprojection errors and chooses:

- the one with the smaller RMS reprojection error, unless
- the two errors are within ``ambiguity_ratio`` of each other (the worse one is at most that many
  times the better one: both explain the corners about as well as the pixel noise allows) and a
  prior pose is given; then the one whose rotation is nearer the prior's (geodesic angle). The
  translations of the two solutions nearly coincide, so rotation alone tells them apart.

Each IPPE solution is refined by a few Levenberg-Marquardt steps on the reprojection error (IPPE's closed
form is close to, not at, that minimum), so that the pose is the one the covariance describes.

Object points are the tag-frame corners of the package docstring: x right, y up on the face, z out of
the face toward the viewer. Distortion coefficients D (OpenCV's order) go to solvePnP and to the
reprojection, so distorted corners need no separate undistortion.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from fgquad.camera.projection import (
    reprojection_rms_px,
    tag_object_points,
)
from fgquad.errors import CameraError
from fgquad.geometry import pose_matrix, so3_log

# within this ratio of RMS reprojection errors the two IPPE solutions count as ambiguous: an error
# up to twice the better one is what the 2 residual degrees of freedom of 4 corners under pixel
# noise give by chance, so the error alone does not settle it
AMBIGUITY_RATIO = 2.0
# refined solutions closer than this [rad] are one minimum, not an ambiguity
SAME_SOLUTION_RAD = 1e-3
# at most this many Levenberg-Marquardt steps from each IPPE solution (it stops at a negligible step)
REFINE_ITERATIONS = 20


@dataclass(frozen=True)
class PoseSolution:
    """One IPPE solution and its RMS corner reprojection error [px]."""

    camera_T_tag: np.ndarray
    reprojection_error_px: float


@dataclass(frozen=True)
class TagPose:
    """The chosen pose of a tag and both IPPE solutions.

    Attributes:
        camera_T_tag: 4x4 pose of the tag frame in the camera frame [m].
        reprojection_error_px: RMS corner reprojection error of the chosen pose [px].
        solutions: both IPPE solutions, smaller reprojection error first.
        ambiguous: the two solutions are distinct and their errors within the ambiguity ratio.
        chosen_by: ``"reprojection"`` or ``"prior"``.
    """

    camera_T_tag: np.ndarray
    reprojection_error_px: float
    solutions: tuple[PoseSolution, ...]
    ambiguous: bool
    chosen_by: str


def ippe_solutions(corners_px: np.ndarray, tag_size_m: float, K: np.ndarray, D: np.ndarray | None = None,
                   refine: bool = True) -> list[PoseSolution]:
    """Both IPPE_SQUARE solutions for the corners, each refined (:func:`refine_pose`), smaller error first.

    Near a fronto-parallel view both may refine to the same minimum; they are kept all the same.

    Args:
        corners_px: (4, 2) corners [px], OpenCV's pixel convention, detection order.
        tag_size_m: edge of the tag's black square [m].
        K: 3x3 camera matrix.
        D: distortion coefficients in OpenCV's order, or None.
        refine: refine each solution by Levenberg-Marquardt on the reprojection error.

    Raises:
        CameraError: corners that are not 4 finite points, a non-positive tag size, or no solution.
    """
    import cv2

    corners = np.asarray(corners_px, np.float64).reshape(-1, 2)
    if corners.shape != (4, 2) or not np.all(np.isfinite(corners)):
        raise CameraError(f"expected 4 finite tag corners, got {corners.shape[0]} points")
    if not tag_size_m > 0:
        raise CameraError(f"tag size must be positive, got {tag_size_m}")
    n, rvecs, tvecs, _ = cv2.solvePnPGeneric(tag_object_points(tag_size_m), corners, np.asarray(K, np.float64), _dist(D),
                                             flags=cv2.SOLVEPNP_IPPE_SQUARE)
    solutions = []
    for rvec, tvec in zip(rvecs[:n], tvecs[:n]):
        solution = _solution(pose_matrix(cv2.Rodrigues(rvec)[0], np.ravel(tvec)), corners, tag_size_m, K, D)
        if refine:  # kept only where it lowers the error (a refinement from a bad start may end worse)
            solution = min(solution, _solution(refine_pose(solution.camera_T_tag, corners, tag_size_m, K, D), corners, tag_size_m, K, D),
                           key=lambda s: s.reprojection_error_px)
        solutions.append(solution)
    if not solutions:
        raise CameraError("IPPE found no pose for the tag's corners")
    return sorted(solutions, key=lambda s: s.reprojection_error_px)


def solve_tag_pose(corners_px: np.ndarray, tag_size_m: float, K: np.ndarray, D: np.ndarray | None = None,
                   prior_camera_T_tag: np.ndarray | None = None, ambiguity_ratio: float = AMBIGUITY_RATIO,
                   refine: bool = True) -> TagPose:
    """``camera_T_tag`` from the corners, chosen among the IPPE solutions (module docstring).

    Args:
        corners_px: (4, 2) corners [px], OpenCV's pixel convention, detection order.
        tag_size_m: edge of the tag's black square [m].
        K: 3x3 camera matrix.
        D: distortion coefficients in OpenCV's order, or None.
        prior_camera_T_tag: a predicted pose (e.g. from the last frame or the estimator) that decides
            between ambiguous solutions; None to decide by reprojection error alone.
        ambiguity_ratio: the solutions are ambiguous when worse error <= ratio * better error.
        refine: refine each IPPE solution by Levenberg-Marquardt on the reprojection error.

    Raises:
        CameraError: as :func:`ippe_solutions`.
    """
    solutions = ippe_solutions(corners_px, tag_size_m, K, D, refine)
    best = solutions[0]
    ambiguous = (len(solutions) > 1 and solutions[1].reprojection_error_px <= ambiguity_ratio * best.reprojection_error_px
                 and _angle(solutions[0].camera_T_tag, solutions[1].camera_T_tag) > SAME_SOLUTION_RAD)
    if ambiguous and prior_camera_T_tag is not None:
        nearest = min(solutions, key=lambda s: _angle(prior_camera_T_tag, s.camera_T_tag))
        return TagPose(nearest.camera_T_tag, nearest.reprojection_error_px, tuple(solutions), True, "prior")
    return TagPose(best.camera_T_tag, best.reprojection_error_px, tuple(solutions), ambiguous, "reprojection")


def refine_pose(camera_T_tag: np.ndarray, corners_px: np.ndarray, tag_size_m: float, K: np.ndarray,
                D: np.ndarray | None = None, iterations: int = REFINE_ITERATIONS) -> np.ndarray:
    """Levenberg-Marquardt on the corners' reprojection error from ``camera_T_tag``
    (``cv2.solvePnPRefineLM``, at most ``iterations`` steps).

    IPPE's closed form is only near the reprojection minimum (furthest from it when the tag faces the
    camera); the covariance of :mod:`fgquad.camera.covariance` is that of the minimum. OpenCV's LM
    reaches the same minimum as a Gauss-Newton in numpy (to 1e-5 m, 1e-7 px) in a seventh of the time.
    """
    import cv2

    T = np.asarray(camera_T_tag, np.float64)
    rvec = cv2.Rodrigues(np.ascontiguousarray(T[:3, :3]))[0]
    tvec = np.ascontiguousarray(T[:3, 3]).reshape(3, 1).copy()
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, int(iterations), 1e-12)
    corners = np.asarray(corners_px, np.float64).reshape(4, 1, 2)
    rvec, tvec = cv2.solvePnPRefineLM(tag_object_points(tag_size_m), corners, np.asarray(K, np.float64), _dist(D), rvec, tvec, criteria)
    return pose_matrix(cv2.Rodrigues(rvec)[0], np.ravel(tvec))


def _solution(camera_T_tag: np.ndarray, corners: np.ndarray, tag_size_m: float, K: np.ndarray, D: np.ndarray | None) -> PoseSolution:
    return PoseSolution(camera_T_tag, reprojection_rms_px(camera_T_tag, corners, tag_size_m, K, D))


def _angle(a_T_b: np.ndarray, a_T_c: np.ndarray) -> float:
    """The rotation angle between two poses' orientations [rad]."""
    return float(np.linalg.norm(so3_log(np.asarray(a_T_b)[:3, :3].T @ np.asarray(a_T_c)[:3, :3])))


def _dist(D: np.ndarray | None) -> np.ndarray | None:
    return None if D is None or np.size(D) == 0 else np.asarray(D, np.float64).ravel()
