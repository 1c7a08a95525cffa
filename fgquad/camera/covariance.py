"""Covariance of ``camera_T_tag`` from the corners' reprojection Jacobian and the pixel noise.

Convention, that of GTSAM's ``Pose3`` (and of :mod:`fgquad.lidar.registration`): the tangent vector
xi = [omega, v] (rotation first) perturbs on the right, ``camera_T_tag * Exp(xi)``, i.e. in the tag
frame, so the 6x6 matrix goes straight into ``gtsam.noiseModel.Gaussian.Covariance``.

With J the 8x6 Jacobian of the four corners' pixels (:func:`fgquad.camera.projection.corner_jacobian`)
and independent corner noise of sigma pixels per axis, the Gauss-Newton (Cramer-Rao) covariance of the
reprojection-error minimum is ``sigma^2 (J^T J)^-1``. It is linear: it holds while the pose error is
small against the tag's tilt, and it knows nothing of the other IPPE solution (a wrong choice between
the two is a gross error, which the ambiguity flag of :class:`fgquad.camera.pose.TagPose` reports).
"""

from __future__ import annotations

import numpy as np

from fgquad.camera.projection import corner_jacobian
from fgquad.errors import CameraError

# corner noise per axis [px]: above the corner spread between the two detectors and the reprojection
# residuals on the real images (benchmarks/tag_detection.py, docs/camera.md), leaving room for blur
DEFAULT_SIGMA_PX = 1.0


def tag_pose_covariance(camera_T_tag: np.ndarray, tag_size_m: float, K: np.ndarray, D: np.ndarray | None = None,
                        sigma_px: float = DEFAULT_SIGMA_PX) -> np.ndarray:
    """6x6 covariance of ``camera_T_tag``, sigma^2 (J^T J)^-1 (module docstring).

    Args:
        camera_T_tag: 4x4 pose of the tag in the camera frame [m].
        tag_size_m: edge of the tag's black square [m].
        K: 3x3 camera matrix.
        D: distortion coefficients in OpenCV's order, or None.
        sigma_px: standard deviation of each corner coordinate [px].

    Raises:
        CameraError: a non-positive sigma or a degenerate view (J^T J singular).
    """
    if not sigma_px > 0:
        raise CameraError(f"corner noise sigma must be positive, got {sigma_px} px")
    J = corner_jacobian(camera_T_tag, tag_size_m, K, D)
    information = J.T @ J
    if np.linalg.cond(information) > 1e14:
        raise CameraError("the tag's corners do not determine its pose (singular reprojection Jacobian)")
    covariance = sigma_px**2 * np.linalg.inv(information)
    return 0.5 * (covariance + covariance.T)
