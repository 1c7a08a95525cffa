"""Pose prior and between factors (LiDAR scan-to-map, AprilTag), built-ins behind one API.

Covariances arrive in fgquad's convention, (δp, δθ): δp in the world (prior) or the
first pose's (between) frame, δθ right-perturbation in the body. GTSAM's Pose3 tangent
is (δθ, δt) with δt in the body frame, so :func:`pose_covariance_to_gtsam` reorders the
blocks and rotates δp into the body frame.
"""

from __future__ import annotations

import gtsam
import numpy as np

from factors.noise import gaussian, robust


def pose_covariance_to_gtsam(covariance_p_theta: np.ndarray, R: np.ndarray | None = None) -> np.ndarray:
    """(δp, δθ) covariance → GTSAM's (δθ, δt_body).

    Args:
        covariance_p_theta: 6x6, position block first, δp in the frame ``R`` maps from
            the body (world for a prior); None: δp already in the body frame.
        R: the pose's rotation (frame of δp ← body), or None.
    """
    C = np.asarray(covariance_p_theta, float)
    J = np.zeros((6, 6))  # (δθ, δt) = J (δp, δθ)
    J[0:3, 3:6] = np.eye(3)
    J[3:6, 0:3] = np.eye(3) if R is None else np.asarray(R, float).T
    return J @ C @ J.T


def make_pose_prior_factor(
    key: int, world_T_body: gtsam.Pose3, covariance: np.ndarray, kernel: str | None = None, k: float = 1.345
) -> gtsam.PriorFactorPose3:
    """Prior on a pose; ``covariance`` 6x6 in GTSAM's (δθ, δt) order (see :func:`pose_covariance_to_gtsam`)."""
    return gtsam.PriorFactorPose3(key, world_T_body, robust(gaussian(covariance), kernel, k))


def make_pose_between_factor(
    keys: tuple[int, int], a_T_b: gtsam.Pose3, covariance: np.ndarray, kernel: str | None = None, k: float = 1.345
) -> gtsam.BetweenFactorPose3:
    """Relative pose a_T_b between two poses (e.g. scan-to-scan); covariance as for the prior."""
    return gtsam.BetweenFactorPose3(keys[0], keys[1], a_T_b, robust(gaussian(covariance), kernel, k))
