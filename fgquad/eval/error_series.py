"""Signed pose errors over time, for the error plots (paper Fig. 18).

The same pose pairs and the same alignment as the metrics: with ``"first_pose"``
(translation + yaw of the first pair) the position error at the last pair is the end
drift behind ``end_xy_m`` and the DDT, and the absolute angle errors are the ones whose
RMSE is ``rmse_rpy_deg``; with ``"se3"`` the norm of the position error is the ATE's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from fgquad.eval.metrics import aligned_pairs, euler_rpy_deg, wrap_deg
from fgquad.trajectory import Trajectory


@dataclass(frozen=True)
class PoseErrors:
    """An estimate's errors against the reference at each associated pose pair.

    Attributes:
        timestamps_s: (K,) estimate stamp of each pair [s].
        position_xyz_m: (K, 3) aligned estimate − reference position, world axes [m].
        rpy_deg: (K, 3) roll, pitch, yaw (ZYX Euler angles) of the aligned estimate minus
            the reference's, wrapped to [-180, 180) [deg].
    """

    timestamps_s: np.ndarray
    position_xyz_m: np.ndarray
    rpy_deg: np.ndarray


def pose_errors(
    reference: Trajectory,
    estimate: Trajectory,
    max_diff_s: float = 0.01,
    alignment: str = "first_pose",
    name: str = "estimate",
) -> PoseErrors:
    """Signed position and orientation errors of ``estimate`` over time.

    Args:
        reference: ground truth.
        estimate: the trajectory to score.
        max_diff_s: association tolerance [s].
        alignment: ``"first_pose"`` (as DDT, end drift, orientation RMSE) or ``"se3"`` (as the ATE).
        name: for error messages.

    Raises:
        EvalError: as ``metrics.ate`` (no overlap, too few pairs, degenerate, diverged).
    """
    a, al = aligned_pairs(reference, estimate, alignment, max_diff_s, name)
    est_p = a.estimate.positions_xyz @ al.rotation.T + al.translation
    est_q = (Rotation.from_matrix(al.rotation) * Rotation.from_quat(a.estimate.orientations_quat_xyzw)).as_quat()
    rpy = wrap_deg(euler_rpy_deg(est_q) - euler_rpy_deg(a.reference.orientations_quat_xyzw))
    return PoseErrors(a.estimate.timestamps_s.copy(), est_p - a.reference.positions_xyz, rpy)
