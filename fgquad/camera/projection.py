"""A square tag's corners seen by a camera: the tag-frame corners, their projection, its Jacobian.

The Jacobian is with respect to GTSAM's Pose3 tangent xi = [omega, v] perturbing on the right,
``camera_T_tag * Exp(xi)``: a tag-frame corner p, at c = R p + t in the camera frame, moves as
``d c / d xi = [-R [p]x, R]``, and its pixel by ``d uv / d c`` (pinhole and distortion, taken from
``cv2.projectPoints``' Jacobian with respect to a translation of the camera-frame points).
"""

from __future__ import annotations

import numpy as np

from fgquad.geometry import skew


def tag_object_points(tag_size_m: float) -> np.ndarray:
    """(4, 3) tag-frame corners [m] in the detection order: top-left, top-right, bottom-right, bottom-left."""
    h = 0.5 * tag_size_m
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


def _project(camera_T_tag: np.ndarray, tag_size_m: float, K: np.ndarray, D: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    import cv2

    camera_p = tag_object_points(tag_size_m) @ camera_T_tag[:3, :3].T + camera_T_tag[:3, 3]
    dist = None if D is None or np.size(D) == 0 else np.asarray(D, np.float64).ravel()
    uv, jac = cv2.projectPoints(camera_p, np.zeros(3), np.zeros(3), np.asarray(K, np.float64), dist)
    return uv.reshape(4, 2), jac


def project_corners(camera_T_tag: np.ndarray, tag_size_m: float, K: np.ndarray, D: np.ndarray | None = None) -> np.ndarray:
    """(4, 2) pixel positions [px] of the tag's corners seen from ``camera_T_tag`` (OpenCV's pixel convention).

    Args:
        camera_T_tag: 4x4 pose of the tag in the camera frame [m].
        tag_size_m: edge of the tag's black square [m].
        K: 3x3 camera matrix.
        D: distortion coefficients in OpenCV's order, or None.
    """
    return _project(camera_T_tag, tag_size_m, K, D)[0]


def reprojection_rms_px(camera_T_tag: np.ndarray, corners_px: np.ndarray, tag_size_m: float, K: np.ndarray,
                        D: np.ndarray | None = None) -> float:
    """sqrt(mean over the corners of the squared pixel distance) between projected and measured corners [px]."""
    residual = project_corners(camera_T_tag, tag_size_m, K, D) - np.asarray(corners_px, np.float64).reshape(4, 2)
    return float(np.sqrt(np.mean(np.sum(residual**2, axis=1))))


def corner_jacobian(camera_T_tag: np.ndarray, tag_size_m: float, K: np.ndarray, D: np.ndarray | None = None) -> np.ndarray:
    """(8, 6) d(corner pixels)/d xi for ``camera_T_tag * Exp(xi)``, xi = [omega, v] (module docstring).

    Rows are (u0, v0, u1, v1, ...) in the detection corner order. Arguments as :func:`project_corners`.
    """
    R = camera_T_tag[:3, :3]
    _, jac = _project(camera_T_tag, tag_size_m, K, D)
    duv_dc = jac[:, 3:6]  # the tvec columns: with rvec = tvec = 0, d uv / d camera_p of each point
    J = np.empty((8, 6))
    for i, p in enumerate(tag_object_points(tag_size_m)):
        J[2 * i:2 * i + 2] = duv_dc[2 * i:2 * i + 2] @ np.hstack([-R @ skew(p), R])
    return J
