"""Rigid alignments of an estimate onto its reference.

- ``umeyama_alignment``: the least-squares SE(3) (no scale) mapping estimate positions onto
  reference positions, as evo's ``-a`` (``evo.core.geometry.umeyama_alignment``).
- ``first_pose_yaw_alignment``: translation + yaw that puts the first estimate pose on
  the first reference pose. Roll and pitch are not aligned: gravity makes them
  observable, so an error in them is the estimator's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from fgquad.errors import EvalError
from fgquad.geometry import DegenerateFitError, rigid_fit
from fgquad.trajectory import Trajectory


@dataclass(frozen=True)
class Alignment:
    """ref_T_est: a rigid transform applied on the left of every estimate pose.

    Attributes:
        rotation: (3, 3) ref_R_est.
        translation: (3,) ref_p_est [m].
    """

    rotation: np.ndarray
    translation: np.ndarray

    @staticmethod
    def identity() -> Alignment:
        return Alignment(np.eye(3), np.zeros(3))

    def apply(self, traj: Trajectory) -> Trajectory:
        """The trajectory moved into the reference frame (velocities rotated, covariances dropped)."""
        rot = Rotation.from_matrix(self.rotation)
        positions = traj.positions_xyz @ self.rotation.T + self.translation
        quats = (rot * Rotation.from_quat(traj.orientations_quat_xyzw)).as_quat() if len(traj) else traj.orientations_quat_xyzw
        vel = None if traj.velocities_xyz is None else traj.velocities_xyz @ self.rotation.T
        return Trajectory(traj.timestamps_s.copy(), positions, quats, vel, None)


def umeyama_alignment(source_xyz: np.ndarray, target_xyz: np.ndarray) -> Alignment:
    """Rotation and translation minimising sum |target - (R source + t)|^2 (Umeyama 1991, no scale).

    Follows evo's implementation step by step (:func:`fgquad.geometry.rigid_fit`).

    Args:
        source_xyz: (N, 3) estimate positions [m].
        target_xyz: (N, 3) associated reference positions [m].

    Raises:
        EvalError: the points do not determine a rotation (all on one point or one line).
    """
    try:
        r, t = rigid_fit(source_xyz, target_xyz)
    except DegenerateFitError:
        raise EvalError("degenerate trajectory: the positions do not determine an SE(3) alignment") from None
    return Alignment(r, t)


def yaw_rad(quat_xyzw: np.ndarray) -> np.ndarray:
    """Yaw of the ZYX (yaw-pitch-roll) Euler angles [rad], in (-pi, pi]."""
    return Rotation.from_quat(np.atleast_2d(quat_xyzw)).as_euler("xyz")[:, 2]


def first_pose_yaw_alignment(
    ref_p0: np.ndarray, ref_q0_xyzw: np.ndarray, est_p0: np.ndarray, est_q0_xyzw: np.ndarray
) -> Alignment:
    """Translation + yaw that maps the estimate's first pose onto the reference's first pose.

    Args:
        ref_p0, ref_q0_xyzw: first reference position [m] and orientation (x, y, z, w).
        est_p0, est_q0_xyzw: first (associated) estimate position and orientation.
    """
    dyaw = float(yaw_rad(ref_q0_xyzw)[0] - yaw_rad(est_q0_xyzw)[0])
    r = Rotation.from_euler("z", dyaw).as_matrix()
    return Alignment(r, np.asarray(ref_p0, dtype=float) - r @ np.asarray(est_p0, dtype=float))
