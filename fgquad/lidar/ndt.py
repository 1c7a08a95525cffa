"""NDT registration: open3d's formulation, with the target's voxel Gaussians built once per map.

The model and the steps are those of open3d's ``registration_ndt`` (0.20): the target's points
are grouped in cubic voxels (a point's voxel is its coordinates over the edge, rounded); a voxel
with at least ``min_points`` points holds a Gaussian whose covariance eigenvalues are floored at
``covariance_regularization`` times its largest. A source point moved by the pose is scored
against the Gaussians of its voxel and of the six face neighbours; a residual counts when its
squared Mahalanobis distance is at most ``outlier_threshold``. Gauss-Newton on a left update
[omega, v] (the rotation applied as Rz Ry Rx of omega's components, as open3d does) stops after
``max_iterations``, when the mean objective changes by less than ``relative_objective``, when
the update is shorter than ``transformation_epsilon``, or when the system is ill-posed.

What differs is the cost, not the result: open3d rebuilds the Gaussians on every call and
scores the fitness after every iteration; here the Gaussians are built once per map and cached
(``PointMap.ndt_gaussians``), looked up in a dense voxel grid, and the linear system is one
numba kernel (``kernels.ndt_linear_system``). ``tests/test_lidar_registration.py`` holds the
result to open3d's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from fgquad.errors import LidarError
from fgquad.lidar.kernels import ndt_linear_system

MAX_GRID_VOXELS = 1 << 26  # the dense voxel grid's int32 table: 256 MB (1 m voxels: 1 km x 1 km x 67 m)


@dataclass(frozen=True, slots=True)
class VoxelGaussians:
    """The target's NDT Gaussians and the dense grid that finds a voxel's Gaussian.

    ``cell_of_voxel`` is row-major over ``dims`` voxels from ``key_min`` (a voxel index is
    ``floor(x / voxel_m + 0.5)`` per axis), -1 where no Gaussian is. The grid spans the Gaussians'
    voxels and two empty layers around them, so a point's face neighbours are in the grid whenever
    its own voxel is not in the outer layer (the kernel's one bounds test per point).
    """

    voxel_m: float
    key_min: np.ndarray  # (3,) int64
    dims: np.ndarray  # (3,) int64
    cell_of_voxel: np.ndarray  # (prod(dims),) int32
    means: np.ndarray  # (M, 3) [m]
    information: np.ndarray  # (M, 3, 3) inverse covariances [1/m^2]

    def __len__(self) -> int:
        return len(self.means)


def voxel_gaussians(points_xyz: np.ndarray, voxel_m: float, min_points: int,
                    covariance_regularization: float) -> VoxelGaussians:
    """The NDT Gaussians of ``points_xyz`` (module docstring); the covariance is the unbiased one (n - 1).

    Raises:
        LidarError: the occupied voxels span more than ``MAX_GRID_VOXELS``.
    """
    inv = 1.0 / voxel_m
    keys = np.floor(points_xyz * inv + 0.5).astype(np.int64)
    if len(keys) == 0:
        return _empty(voxel_m)
    low = keys.min(axis=0)
    extent = keys.max(axis=0) - low + 1
    linear = _linear(keys - low, extent)
    _, first, inverse, counts = np.unique(linear, return_index=True, return_inverse=True, return_counts=True)
    sums = np.stack([np.bincount(inverse, points_xyz[:, i]) for i in range(3)], axis=1)
    means = sums / counts[:, None]
    centred = points_xyz - means[inverse]
    covariance = np.empty((len(counts), 3, 3))
    for i in range(3):
        for j in range(i, 3):
            covariance[:, i, j] = covariance[:, j, i] = np.bincount(inverse, centred[:, i] * centred[:, j])
    keep = counts >= min_points
    covariance = covariance[keep] / (counts[keep] - 1)[:, None, None]
    values, vectors = np.linalg.eigh(covariance)
    largest = values[:, -1]
    ok = np.isfinite(largest) & (largest > 0.0)
    values = np.maximum(values[ok], covariance_regularization * largest[ok, None])
    vectors = vectors[ok]
    information = np.einsum("nij,nj,nkj->nik", vectors, 1.0 / values, vectors)
    cell_keys = keys[first[keep][ok]]
    if len(cell_keys) == 0:
        return _empty(voxel_m)
    key_min = cell_keys.min(axis=0) - 2
    dims = cell_keys.max(axis=0) - key_min + 3
    if int(np.prod(dims)) > MAX_GRID_VOXELS:
        raise LidarError(f"NDT: the map spans {dims.tolist()} voxels of {voxel_m} m, more than {MAX_GRID_VOXELS}")
    cell_of_voxel = np.full(int(np.prod(dims)), -1, dtype=np.int32)
    cell_of_voxel[_linear(cell_keys - key_min, dims)] = np.arange(len(cell_keys), dtype=np.int32)
    return VoxelGaussians(voxel_m, key_min, dims, cell_of_voxel, np.ascontiguousarray(means[keep][ok]),
                          np.ascontiguousarray(information))


def _linear(keys: np.ndarray, dims: np.ndarray) -> np.ndarray:
    return (keys[:, 0] * dims[1] + keys[:, 1]) * dims[2] + keys[:, 2]


def _empty(voxel_m: float) -> VoxelGaussians:
    return VoxelGaussians(voxel_m, np.zeros(3, np.int64), np.ones(3, np.int64), np.full(1, -1, np.int32),
                          np.zeros((0, 3)), np.zeros((0, 3, 3)))


def align(source_xyz: np.ndarray, gaussians: VoxelGaussians, init_target_T_source: np.ndarray, max_iterations: int,
          outlier_threshold: float, transformation_epsilon: float, relative_objective: float) -> tuple[np.ndarray, int]:
    """(target_T_source, iterations run) of NDT from ``init_target_T_source`` (module docstring for the stops).

    Args:
        source_xyz: (N, 3) source points [m].
        gaussians: the target's ``VoxelGaussians``.
        init_target_T_source: (4, 4) initial guess.
        max_iterations, outlier_threshold, transformation_epsilon, relative_objective: open3d's
            ``NormalDistributionsTransformOption`` fields of the same names.
    """
    source = np.ascontiguousarray(source_xyz, dtype=np.float64)
    T = np.array(init_target_T_source, dtype=np.float64)
    if len(gaussians) == 0:
        return T, 0
    g = gaussians
    previous = np.inf
    for iteration in range(max_iterations):
        JTJ, JTr, residual2, count = ndt_linear_system(source, T[:3, :3].copy(), T[:3, 3].copy(), 1.0 / g.voxel_m, g.key_min, g.dims,
                                                       g.cell_of_voxel, g.means, g.information, outlier_threshold)
        if count < 6:
            break
        objective = residual2 / count
        if iteration > 0 and abs(previous - objective) / max(abs(previous), np.finfo(float).eps) < relative_objective:
            break
        previous = objective
        if not (np.all(np.isfinite(JTJ)) and np.all(np.isfinite(JTr))):
            break
        eigenvalues, vectors = np.linalg.eigh(JTJ)
        if eigenvalues[-1] <= 0.0 or eigenvalues[0] <= eigenvalues[-1] / 1e12:  # rank-deficient: open3d's test
            break
        update = vectors @ ((vectors.T @ -JTr) / eigenvalues)  # the solve, from the decomposition the test needed
        if not np.all(np.isfinite(update)):
            break
        T = _left_update(update) @ T
        if np.linalg.norm(update) < transformation_epsilon:
            break
    return T, iteration + 1


def _left_update(x: np.ndarray) -> np.ndarray:
    """open3d's ``TransformVector6dToMatrix4d``: rotation Rz(x2) Ry(x1) Rx(x0), translation x[3:]."""
    ca, cb, cc = math.cos(x[0]), math.cos(x[1]), math.cos(x[2])
    sa, sb, sc = math.sin(x[0]), math.sin(x[1]), math.sin(x[2])
    return np.array([[cc * cb, cc * sb * sa - sc * ca, cc * sb * ca + sc * sa, x[3]],
                     [sc * cb, sc * sb * sa + cc * ca, sc * sb * ca - cc * sa, x[4]],
                     [-sb, cb * sa, cb * ca, x[5]],
                     [0.0, 0.0, 0.0, 1.0]])
