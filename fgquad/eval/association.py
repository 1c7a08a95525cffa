"""Associate an estimate with its reference by timestamp, exactly as evo does.

``associate`` reproduces ``evo.core.sync.associate_trajectories`` with the
``nearest_time`` method (evo 1.38): the trajectory with fewer poses is walked, and each
of its stamps is matched to the nearest stamp of the other within ``max_diff_s``
(ties go to the earlier stamp), so that ``evo_ape``/``evo_rpe`` and ``fgquad.eval``
score the same pose pairs.

Non-finite estimate poses (NaN/Inf position or quaternion, zero quaternion) are dropped
before association and counted; more than ``max_nonfinite_fraction`` of them means the
estimator diverged and is an error rather than something to score around.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from fgquad.errors import EvalError
from fgquad.trajectory import Trajectory

log = logging.getLogger(__name__)

MIN_ASSOCIATED_POSES = 10
MAX_NONFINITE_FRACTION = 0.01


@dataclass(frozen=True)
class Association:
    """Matched pose pairs between a reference and an estimate.

    Attributes:
        ref_idx: (M,) indices into the reference trajectory.
        est_idx: (M,) indices into the estimate trajectory as given (before dropping).
        reference: the reference reduced to ``ref_idx``.
        estimate: the estimate reduced to ``est_idx``.
        n_dropped_nonfinite: estimate poses dropped for NaN/Inf.
    """

    ref_idx: np.ndarray
    est_idx: np.ndarray
    reference: Trajectory
    estimate: Trajectory
    n_dropped_nonfinite: int = 0

    def __len__(self) -> int:
        return len(self.ref_idx)


def subset(traj: Trajectory, idx: np.ndarray) -> Trajectory:
    """The trajectory reduced to the poses ``idx`` (velocities and covariances too)."""
    return Trajectory(
        traj.timestamps_s[idx],
        traj.positions_xyz[idx],
        traj.orientations_quat_xyzw[idx],
        None if traj.velocities_xyz is None else traj.velocities_xyz[idx],
        None if traj.pose_covariances is None else np.asarray(traj.pose_covariances)[idx],
    )


def finite_pose_mask(traj: Trajectory) -> np.ndarray:
    """True where position, quaternion and stamp are finite and the quaternion is non-zero."""
    q = traj.orientations_quat_xyzw
    return (
        np.isfinite(traj.timestamps_s)
        & np.all(np.isfinite(traj.positions_xyz), axis=1)
        & np.all(np.isfinite(q), axis=1)
        & (np.linalg.norm(q, axis=1) > 1e-12)
    )


def matching_time_indices(
    stamps_1: np.ndarray, stamps_2: np.ndarray, max_diff_s: float = 0.01, offset_2_s: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the best-matching stamps, as ``evo.core.sync.matching_time_indices``.

    Each stamp of ``stamps_1`` gets the nearest stamp of ``stamps_2 + offset_2_s`` if it
    is within ``max_diff_s`` [s]; on a tie the earlier one. Vectorised, same decisions.

    Returns:
        (indices into stamps_1, indices into stamps_2), equally long.
    """
    s1 = np.asarray(stamps_1, dtype=float)
    s2 = np.asarray(stamps_2, dtype=float) + offset_2_s
    if len(s1) == 0 or len(s2) == 0:
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    if not np.all(np.diff(s2) >= 0):
        # evo's fallback for unsorted stamps: plain nearest neighbour.
        log.warning("stamps are not sorted, using slower linear matching")
        best = np.array([int(np.argmin(np.abs(s2 - t))) for t in s1])
        ok = np.abs(s2[best] - s1) <= max_diff_s
        return np.nonzero(ok)[0], best[ok]
    in_range = (s1 >= s2[0] - max_diff_s) & (s1 <= s2[-1] + max_diff_s)
    upper = np.minimum(np.searchsorted(s2, s1, side="right"), len(s2) - 1)
    diff_ub = s2[upper] - s1
    diff_lb = np.where(upper > 0, s1 - s2[np.maximum(upper - 1, 0)], np.inf)
    take_ub = (diff_ub <= max_diff_s) & (diff_ub < diff_lb)
    take_lb = ~take_ub & (diff_lb <= max_diff_s) & (diff_lb <= diff_ub)
    ok = in_range & (take_ub | take_lb)
    best = np.where(take_ub, upper, upper - 1)
    return np.nonzero(ok)[0], best[ok].astype(int)


def associate(
    reference: Trajectory,
    estimate: Trajectory,
    max_diff_s: float = 0.01,
    offset_s: float = 0.0,
    min_poses: int = MIN_ASSOCIATED_POSES,
    max_nonfinite_fraction: float = MAX_NONFINITE_FRACTION,
    name: str = "estimate",
) -> Association:
    """Match estimate poses to reference poses by time (evo's ``nearest_time`` sync).

    Args:
        reference: ground truth.
        estimate: the trajectory to score.
        max_diff_s: largest accepted stamp difference [s] (evo ``--t_max_diff``).
        offset_s: constant added to the estimate's stamps for matching (evo ``--t_offset``).
        min_poses: fewer matched pairs than this is an error.
        max_nonfinite_fraction: largest tolerated share of non-finite estimate poses.
        name: the estimate's name, for messages.

    Raises:
        EvalError: diverged (too many non-finite poses), no overlap, or too few pairs.
    """
    ref_keep = np.nonzero(finite_pose_mask(reference))[0]
    if len(ref_keep) < len(reference):
        log.warning("reference: dropped %d non-finite poses", len(reference) - len(ref_keep))
    est_keep = np.nonzero(finite_pose_mask(estimate))[0]
    n_bad = len(estimate) - len(est_keep)
    if n_bad:
        if n_bad > max_nonfinite_fraction * len(estimate):
            raise EvalError(f"{name}: {n_bad} of {len(estimate)} poses are NaN/Inf (diverged?)")
        log.warning("%s: dropped %d non-finite poses of %d", name, n_bad, len(estimate))
    if len(est_keep) == 0 or len(ref_keep) == 0:
        raise EvalError(f"{name}: no poses to score" if len(ref_keep) else "reference has no poses")

    ref_t = reference.timestamps_s[ref_keep]
    est_t = estimate.timestamps_s[est_keep]
    # evo walks the trajectory with fewer poses (the estimate on a tie).
    est_longer = len(est_t) > len(ref_t)
    if est_longer:
        i_ref, i_est = matching_time_indices(ref_t, est_t, max_diff_s, offset_s)
    else:
        i_est, i_ref = matching_time_indices(est_t, ref_t, max_diff_s, -offset_s)
    if len(i_ref) == 0:
        raise EvalError(
            f"{name}: no pose within {max_diff_s} s of a reference pose "
            f"(estimate {est_t[0]:.3f}..{est_t[-1]:.3f} s, reference {ref_t[0]:.3f}..{ref_t[-1]:.3f} s)"
        )
    if len(i_ref) < min_poses:
        raise EvalError(f"{name}: only {len(i_ref)} poses matched the reference within {max_diff_s} s (need {min_poses})")
    ref_idx = ref_keep[i_ref]
    est_idx = est_keep[i_est]
    return Association(ref_idx, est_idx, subset(reference, ref_idx), subset(estimate, est_idx), n_bad)
