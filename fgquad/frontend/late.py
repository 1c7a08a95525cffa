"""What the front end's late-result stages (LiDAR, tags) share: the estimate's pose and covariance
in the measurements' convention, the gate of a measured pose against the prediction, and when a
result becomes available in log time."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from fgquad.geometry import invert_pose, matrix_from_quat_xyzw, pose_matrix, so3_log

if TYPE_CHECKING:
    from fgquad.estimators.base import StateEstimate


def pose_from_estimate(est: StateEstimate) -> np.ndarray:
    """(4, 4) world_T_base of a state estimate."""
    return pose_matrix(matrix_from_quat_xyzw(est.world_q_base_xyzw), est.world_p_base)


def estimate_covariance(world_T_base: np.ndarray, pose_cov: np.ndarray) -> np.ndarray:
    """An estimate's pose covariance, (δp world, δθ base), in the measurements' order [δθ, δt] (base frame)."""
    R = world_T_base[:3, :3]
    P = np.zeros((6, 6))
    P[0:3, 0:3] = pose_cov[3:6, 3:6]
    P[3:6, 3:6] = R.T @ pose_cov[0:3, 0:3] @ R
    P[0:3, 3:6] = pose_cov[3:6, 0:3] @ R
    P[3:6, 0:3] = P[0:3, 3:6].T
    return P


def pose_mahalanobis2(predicted: np.ndarray, pred_cov: np.ndarray, measured: np.ndarray, cov: np.ndarray) -> float:
    """Squared Mahalanobis distance of a measured base pose from the prediction (inf when singular).

    ``pred_cov`` is the estimate's (δp world, δθ base); ``cov`` the measurement's [δθ, δt] (base frame).
    """
    rel = invert_pose(predicted) @ measured
    xi = np.r_[so3_log(rel[:3, :3]), rel[:3, 3]]  # [δθ, δt] in the base frame
    try:
        return float(xi @ np.linalg.solve(estimate_covariance(predicted, pred_cov) + cov, xi))
    except np.linalg.LinAlgError:
        return float("inf")


def available_at(stamp_s: float, elapsed_s: float, latency_s: float | None, previous_s: float) -> float:
    """When a result of the measurement at ``stamp_s`` may be used [s, log time].

    Its processing took ``elapsed_s`` of wall time; a configured ``latency_s`` is a floor under it
    (a result is never used before its processing ended), None means the measured time alone. The
    measurements are processed one after the other, so none is out before the one before it
    (``previous_s``, that one's availability).
    """
    delay = elapsed_s if latency_s is None else max(latency_s, elapsed_s)
    return max(stamp_s + delay, previous_s)
