"""A timed 6-DoF trajectory with optional velocity and covariance (evo-like naming)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Trajectory:
    """world_T_base over time.

    Attributes:
        timestamps_s: (N,) strictly increasing [s].
        positions_xyz: (N, 3) world_p_base [m].
        orientations_quat_xyzw: (N, 4) world_q_base, unit, (x, y, z, w).
        velocities_xyz: (N, 3) world_v_base [m/s], or None.
        pose_covariances: (N, 6, 6) covariance of (δp [m], δθ [rad]), or None.
    """

    timestamps_s: np.ndarray
    positions_xyz: np.ndarray
    orientations_quat_xyzw: np.ndarray
    velocities_xyz: np.ndarray | None = None
    pose_covariances: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.timestamps_s = np.asarray(self.timestamps_s, dtype=float).reshape(-1)
        self.positions_xyz = np.asarray(self.positions_xyz, dtype=float).reshape(-1, 3)
        self.orientations_quat_xyzw = np.asarray(self.orientations_quat_xyzw, dtype=float).reshape(-1, 4)
        n = len(self.timestamps_s)
        if len(self.positions_xyz) != n or len(self.orientations_quat_xyzw) != n:
            raise ValueError("trajectory arrays differ in length")
        if self.velocities_xyz is not None:
            self.velocities_xyz = np.asarray(self.velocities_xyz, dtype=float).reshape(-1, 3)

    def __len__(self) -> int:
        return len(self.timestamps_s)

    @property
    def duration_s(self) -> float:
        return float(self.timestamps_s[-1] - self.timestamps_s[0]) if len(self) > 1 else 0.0

    @property
    def path_length_m(self) -> float:
        return float(np.sum(np.linalg.norm(np.diff(self.positions_xyz, axis=0), axis=1))) if len(self) > 1 else 0.0
