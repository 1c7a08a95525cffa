"""The LiDAR's compiled per-point kernel and its numpy twin.

``apply_binned_poses`` moves each point by the rigid motion of its time bin: the step of the
binned deskew (``preprocess.deskew`` with ``bin_s > 0``) that touches every point of a sweep.
The numpy twin gathers an (N, 3, 3) array of rotations first; the kernel reads each bin's
rotation in place (``benchmarks/lidar_speed.py``). ``tests/test_lidar_preprocess.py`` holds the
kernel to the twin.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def apply_binned_poses(points_xyz, bin_of_point, R_bins, t_bins):
    """(N, 3) ``R_bins[b] @ p + t_bins[b]`` for each point p of bin b.

    Args:
        points_xyz: (N, 3) float64 points [m].
        bin_of_point: (N,) int64 bin index of each point, in [0, len(R_bins)).
        R_bins: (B, 3, 3) rotation of each bin.
        t_bins: (B, 3) translation of each bin [m].
    """
    n = points_xyz.shape[0]
    out = np.empty((n, 3))
    for i in range(n):
        b = bin_of_point[i]
        x, y, z = points_xyz[i, 0], points_xyz[i, 1], points_xyz[i, 2]
        for r in range(3):
            out[i, r] = R_bins[b, r, 0] * x + R_bins[b, r, 1] * y + R_bins[b, r, 2] * z + t_bins[b, r]
    return out


def apply_binned_poses_numpy(points_xyz: np.ndarray, bin_of_point: np.ndarray, R_bins: np.ndarray,
                             t_bins: np.ndarray) -> np.ndarray:
    """The numpy twin of ``apply_binned_poses``."""
    return np.einsum("nij,nj->ni", R_bins[bin_of_point], points_xyz) + t_bins[bin_of_point]
