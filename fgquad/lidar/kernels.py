"""The LiDAR's compiled kernels, each with its numpy twin.

- ``apply_binned_poses`` moves each point by the rigid motion of its time bin, and
  ``interpolated_poses`` gives those motions (slerp, linear position): the binned deskew
  (``preprocess.deskew`` with ``bin_s > 0``). Twins: an (N, 3, 3) gather, scipy's ``Slerp``.
- ``voxel_cluster_sizes``: the small-cluster filter's connected components of occupied voxels
  (hash table and union-find). Twin: a sort, binary searches and scipy's ``connected_components``.
- ``ndt_linear_system``: NDT's Gauss-Newton system against voxel Gaussians (``fgquad.lidar.ndt``).
  Twin: the Jacobians stacked, ``einsum``.
- ``point_to_plane_hessian``: the registration covariance's J^T J (``registration.evaluate``).
  Twin: ``np.cross`` and a matrix product.
- ``range_crop`` and ``voxel_centroids``: the preprocessing's range crop and downsample. Twins:
  a boolean mask, open3d's ``voxel_down_sample`` (the same centroids in another order).
- ``plane_projection``: the prior map's points onto their neighbourhoods' robust planes
  (``mapping.project_to_local_planes``). Twin: ``mapping.project_to_local_planes_numpy``, the
  weighted moments of every neighbourhood at once.

The shared 3-vector helpers (cross product, SO(3) exponential, quaternion of a matrix) come from
``fgquad.kernels``. ``tests/test_lidar_preprocess.py`` and ``tests/test_lidar_registration.py``
hold each kernel to its twin; ``benchmarks/lidar_speed.py`` measures them in the per-scan path.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from fgquad.kernels import cross3, quat_xyzw_from_rows, so3_exp9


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


@njit(cache=True)
def interpolated_poses(times, poses_t, rotations, positions):
    """(B, 3, 3) rotations and (B, 3) positions at ``times``: slerp R_k Exp(alpha Log(R_k^T R_k+1)), linear position.

    Segment k is the last pose time at or before t (the first and last segments extend past the ends);
    alpha = (t - t_k) / (t_k+1 - t_k) clipped to [0, 1]. Log takes the shorter way, from the unit
    quaternion with w >= 0 (2 atan2(|v|, w) along v), as scipy's ``Slerp`` does.

    Args:
        times: (B,) query times [s].
        poses_t: (K,) increasing pose times [s], K >= 2.
        rotations, positions: (K, 3, 3) and (K, 3) the poses.
    """
    K = poses_t.shape[0]
    steps = np.empty((K - 1, 3))
    for k in range(K - 1):
        m = np.empty((3, 3))  # R_k^T R_k+1
        for r in range(3):
            for c in range(3):
                m[r, c] = rotations[k, 0, r] * rotations[k + 1, 0, c] + rotations[k, 1, r] * rotations[k + 1, 1, c] \
                    + rotations[k, 2, r] * rotations[k + 1, 2, c]
        x, y, z, w = quat_xyzw_from_rows(m[0, 0], m[0, 1], m[0, 2], m[1, 0], m[1, 1], m[1, 2], m[2, 0], m[2, 1], m[2, 2])
        v = math.sqrt(x * x + y * y + z * z)
        scale = 2.0 * math.atan2(v, w) / v if v > 1e-12 else 2.0 / w
        steps[k, 0], steps[k, 1], steps[k, 2] = scale * x, scale * y, scale * z
    n = times.shape[0]
    R = np.empty((n, 3, 3))
    p = np.empty((n, 3))
    for i in range(n):
        k = min(max(np.searchsorted(poses_t, times[i], side="right") - 1, 0), K - 2)
        alpha = min(max((times[i] - poses_t[k]) / (poses_t[k + 1] - poses_t[k]), 0.0), 1.0)
        e = so3_exp9(alpha * steps[k, 0], alpha * steps[k, 1], alpha * steps[k, 2])
        for r in range(3):
            for c in range(3):
                R[i, r, c] = rotations[k, r, 0] * e[c] + rotations[k, r, 1] * e[3 + c] + rotations[k, r, 2] * e[6 + c]
            p[i, r] = positions[k, r] + alpha * (positions[k + 1, r] - positions[k, r])
    return R, p


def interpolated_poses_numpy(times: np.ndarray, poses_t: np.ndarray, rotations: np.ndarray,
                             positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The twin of ``interpolated_poses``: scipy's ``Slerp`` and ``np.interp`` (times within the poses)."""
    from scipy.spatial.transform import Rotation, Slerp

    R = Slerp(poses_t, Rotation.from_matrix(rotations))(times).as_matrix()
    return R, np.stack([np.interp(times, poses_t, positions[:, i]) for i in range(3)], axis=1)


# ----------------------------------------------------------------------------- NDT

# the voxels whose Gaussians a point is scored against: its own and the six face neighbours (open3d's
# neighbor_search_type=1)
NDT_OFFSETS = np.array([[0, 0, 0], [-1, 0, 0], [1, 0, 0], [0, -1, 0], [0, 1, 0], [0, 0, -1], [0, 0, 1]], dtype=np.int64)


@njit(cache=True)
def ndt_linear_system(points_xyz, R, t, inv_voxel_m, key_min, dims, cell_of_voxel, means, information,
                      outlier_threshold):
    """The Gauss-Newton system of NDT at the pose (R, t): (J^T W J (6, 6), J^T W r (6,), sum r^T W r, count).

    Each source point p is moved to q = R p + t and scored against the Gaussian (mean mu, information W)
    of its voxel and of the six face neighbours; a residual r = q - mu counts when r^T W r is finite and
    at most ``outlier_threshold``. Its Jacobian for a left update [omega, v] of the pose is J = [-[q]x, I].

    Args:
        points_xyz: (N, 3) source points [m].
        R, t: (3, 3) rotation and (3,) translation [m] of the pose.
        inv_voxel_m: 1 / the voxel edge [1/m]; a point's voxel is floor(q / voxel + 0.5) per axis.
        key_min, dims: (3,) int64 lowest voxel index and the grid's extent per axis.
        cell_of_voxel: (prod(dims),) int32 Gaussian of each voxel of the grid, row-major, -1 for none;
            none in the grid's outer two layers.
        means, information: (M, 3) and (M, 3, 3) the Gaussians.
        outlier_threshold: the largest squared Mahalanobis distance of a residual.
    """
    # the upper triangles of J^T W J = [[S^T W S, S^T W], [W S, W]] and J^T W r = [S^T W r, W r], S = -[q]x,
    # summed in scalars: with B = [q]x W (column j: q x w_j), S^T W = B and S^T W S = -B [q]x
    rr00 = rr01 = rr02 = rr11 = rr12 = rr22 = 0.0
    b00 = b01 = b02 = b10 = b11 = b12 = b20 = b21 = b22 = 0.0
    w00s = w01s = w02s = w11s = w12s = w22s = 0.0
    g0 = g1 = g2 = g3 = g4 = g5 = 0.0
    residual2 = 0.0
    count = 0
    steps = (NDT_OFFSETS[:, 0] * dims[1] + NDT_OFFSETS[:, 1]) * dims[2] + NDT_OFFSETS[:, 2]  # row-major
    for i in range(points_xyz.shape[0]):
        px, py, pz = points_xyz[i, 0], points_xyz[i, 1], points_xyz[i, 2]
        qx = R[0, 0] * px + R[0, 1] * py + R[0, 2] * pz + t[0]
        qy = R[1, 0] * px + R[1, 1] * py + R[1, 2] * pz + t[1]
        qz = R[2, 0] * px + R[2, 1] * py + R[2, 2] * pz + t[2]
        kx = np.int64(np.floor(qx * inv_voxel_m + 0.5)) - key_min[0]
        ky = np.int64(np.floor(qy * inv_voxel_m + 0.5)) - key_min[1]
        kz = np.int64(np.floor(qz * inv_voxel_m + 0.5)) - key_min[2]
        if kx < 1 or ky < 1 or kz < 1 or kx > dims[0] - 2 or ky > dims[1] - 2 or kz > dims[2] - 2:
            continue  # the grid's outer layer holds no Gaussian (ndt.VoxelGaussians): nor do its neighbours
        base = (kx * dims[1] + ky) * dims[2] + kz
        for o in range(7):
            c = cell_of_voxel[base + steps[o]]
            if c < 0:
                continue
            dx, dy, dz = qx - means[c, 0], qy - means[c, 1], qz - means[c, 2]
            w00, w01, w02 = information[c, 0, 0], information[c, 0, 1], information[c, 0, 2]
            w11, w12, w22 = information[c, 1, 1], information[c, 1, 2], information[c, 2, 2]
            wx = w00 * dx + w01 * dy + w02 * dz
            wy = w01 * dx + w11 * dy + w12 * dz
            wz = w02 * dx + w12 * dy + w22 * dz
            distance = dx * wx + dy * wy + dz * wz
            if not np.isfinite(distance) or distance > outlier_threshold:
                continue
            c00, c10, c20 = cross3(qx, qy, qz, w00, w01, w02)
            c01, c11, c21 = cross3(qx, qy, qz, w01, w11, w12)
            c02, c12, c22 = cross3(qx, qy, qz, w02, w12, w22)
            rr00 -= c01 * qz - c02 * qy
            rr01 -= c02 * qx - c00 * qz
            rr02 -= c00 * qy - c01 * qx
            rr11 -= c12 * qx - c10 * qz
            rr12 -= c10 * qy - c11 * qx
            rr22 -= c20 * qy - c21 * qx
            b00 += c00
            b01 += c01
            b02 += c02
            b10 += c10
            b11 += c11
            b12 += c12
            b20 += c20
            b21 += c21
            b22 += c22
            w00s += w00
            w01s += w01
            w02s += w02
            w11s += w11
            w12s += w12
            w22s += w22
            r0, r1, r2 = cross3(qx, qy, qz, wx, wy, wz)
            g0 += r0
            g1 += r1
            g2 += r2
            g3 += wx
            g4 += wy
            g5 += wz
            residual2 += distance
            count += 1
    JTJ = np.array([[rr00, rr01, rr02, b00, b01, b02],
                    [rr01, rr11, rr12, b10, b11, b12],
                    [rr02, rr12, rr22, b20, b21, b22],
                    [b00, b10, b20, w00s, w01s, w02s],
                    [b01, b11, b21, w01s, w11s, w12s],
                    [b02, b12, b22, w02s, w12s, w22s]])
    return JTJ, np.array([g0, g1, g2, g3, g4, g5]), residual2, count


def ndt_linear_system_numpy(points_xyz: np.ndarray, R: np.ndarray, t: np.ndarray, inv_voxel_m: float,
                            key_min: np.ndarray, dims: np.ndarray, cell_of_voxel: np.ndarray, means: np.ndarray,
                            information: np.ndarray, outlier_threshold: float) -> tuple[np.ndarray, np.ndarray, float, int]:
    """The numpy twin of ``ndt_linear_system``: J built per residual, J^T W J summed by einsum."""
    q = points_xyz @ R.T + t
    keys = np.floor(q * inv_voxel_m + 0.5).astype(np.int64) - key_min
    JTJ, JTr, residual2, count = np.zeros((6, 6)), np.zeros(6), 0.0, 0
    for offset in NDT_OFFSETS:
        k = keys + offset
        inside = np.all((k >= 0) & (k < dims), axis=1)
        cell = np.full(len(q), -1, dtype=np.int64)
        cell[inside] = cell_of_voxel[(k[inside, 0] * dims[1] + k[inside, 1]) * dims[2] + k[inside, 2]]
        p, cell = q[cell >= 0], cell[cell >= 0]
        r = p - means[cell]
        W = information[cell]
        Wr = np.einsum("nij,nj->ni", W, r)
        distance = np.einsum("ni,ni->n", r, Wr)
        keep = np.isfinite(distance) & (distance <= outlier_threshold)
        p, W, Wr = p[keep], W[keep], Wr[keep]
        J = np.zeros((len(p), 3, 6))
        J[:, 0, 1], J[:, 0, 2], J[:, 1, 0], J[:, 1, 2], J[:, 2, 0], J[:, 2, 1] = p[:, 2], -p[:, 1], -p[:, 2], p[:, 0], p[:, 1], -p[:, 0]
        J[:, :, 3:] = np.eye(3)
        JTJ += np.einsum("nki,nkl,nlj->ij", J, W, J)
        JTr += np.einsum("nki,nk->i", J, Wr)
        residual2 += float(distance[keep].sum())
        count += int(keep.sum())
    return JTJ, JTr, residual2, count


# ----------------------------------------------------------------------------- small clusters

# the 13 voxel offsets after (0, 0, 0) in lexicographic order: each 26-neighbour pair is visited once
HALF_NEIGHBOURHOOD = np.array([(dx, dy, dz) for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dz in (-1, 0, 1)
                               if (dx, dy, dz) > (0, 0, 0)], dtype=np.int64)


@njit(cache=True, inline="always")
def _voxel_slot(table_keys, table_ids, x, y, z):
    """The open-addressing slot of voxel (x, y, z): where it is, or the empty slot it would take."""
    mask = table_ids.shape[0] - 1
    slot = ((x * 73856093) ^ (y * 19349663) ^ (z * 83492791)) & mask
    while table_ids[slot] >= 0 and not (table_keys[slot, 0] == x and table_keys[slot, 1] == y and table_keys[slot, 2] == z):
        slot = (slot + 1) & mask
    return slot


@njit(cache=True, inline="always")
def _root(parent, v):
    while parent[v] != v:
        parent[v] = parent[parent[v]]  # path halving
        v = parent[v]
    return v


@njit(cache=True)
def voxel_cluster_sizes(voxel_keys):
    """(N,) the number of points in each point's cluster: the connected components of the occupied
    voxels under the 26-neighbourhood.

    One pass puts the points' voxels in a hash table (open addressing), a second joins each voxel
    with its 13 forward neighbours (union-find); no sort.

    Args:
        voxel_keys: (N, 3) int64 voxel index of each point.
    """
    n = voxel_keys.shape[0]
    capacity = 16
    while capacity < 2 * n:
        capacity *= 2
    table_keys = np.empty((capacity, 3), dtype=np.int64)
    table_ids = np.full(capacity, -1, dtype=np.int64)
    voxel_of_point = np.empty(n, dtype=np.int64)
    keys = np.empty((n, 3), dtype=np.int64)
    counts = np.zeros(n, dtype=np.int64)
    n_voxels = 0
    for i in range(n):
        x, y, z = voxel_keys[i, 0], voxel_keys[i, 1], voxel_keys[i, 2]
        slot = _voxel_slot(table_keys, table_ids, x, y, z)
        if table_ids[slot] < 0:
            table_ids[slot] = n_voxels
            table_keys[slot, 0], table_keys[slot, 1], table_keys[slot, 2] = x, y, z
            keys[n_voxels, 0], keys[n_voxels, 1], keys[n_voxels, 2] = x, y, z
            n_voxels += 1
        voxel_of_point[i] = table_ids[slot]
        counts[table_ids[slot]] += 1
    parent = np.arange(n_voxels)
    for v in range(n_voxels):
        for o in range(HALF_NEIGHBOURHOOD.shape[0]):
            slot = _voxel_slot(table_keys, table_ids, keys[v, 0] + HALF_NEIGHBOURHOOD[o, 0],
                               keys[v, 1] + HALF_NEIGHBOURHOOD[o, 1], keys[v, 2] + HALF_NEIGHBOURHOOD[o, 2])
            if table_ids[slot] >= 0:
                a, b = _root(parent, v), _root(parent, table_ids[slot])
                if a != b:
                    parent[max(a, b)] = min(a, b)
    sizes = np.zeros(n_voxels, dtype=np.int64)
    for v in range(n_voxels):
        sizes[_root(parent, v)] += counts[v]
    out = np.empty(n, dtype=np.int64)
    for i in range(n):
        out[i] = sizes[_root(parent, voxel_of_point[i])]
    return out


def voxel_cluster_sizes_numpy(voxel_keys: np.ndarray) -> np.ndarray:
    """The numpy twin of ``voxel_cluster_sizes``: one sort, 13 binary searches and scipy's connected components."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    if len(voxel_keys) == 0:
        return np.zeros(0, dtype=np.int64)
    keys = voxel_keys - (voxel_keys.min(axis=0) - 1)  # >= 1, so a neighbour at -1 stays non-negative
    dims = keys.max(axis=0) + 2
    linear = (keys[:, 0] * dims[1] + keys[:, 1]) * dims[2] + keys[:, 2]
    voxels, inverse, counts = np.unique(linear, return_inverse=True, return_counts=True)
    rows, cols = [], []
    for dx, dy, dz in HALF_NEIGHBOURHOOD:
        neighbour = voxels + (dx * dims[1] + dy) * dims[2] + dz
        idx = np.minimum(np.searchsorted(voxels, neighbour), len(voxels) - 1)
        hit = voxels[idx] == neighbour
        rows.append(np.flatnonzero(hit))
        cols.append(idx[hit])
    r, c = np.concatenate(rows), np.concatenate(cols)
    graph = coo_matrix((np.ones(len(r), dtype=np.int8), (r, c)), shape=(len(voxels), len(voxels)))
    _, labels = connected_components(graph, directed=False)
    return np.bincount(labels, weights=counts).astype(np.int64)[labels[inverse]]


# ----------------------------------------------------------------------------- the registration's Hessian


@njit(cache=True)
def point_to_plane_hessian(source_xyz, R, t, match, target_points, target_normals):
    """(J^T J (6, 6), sum r^2 [m^2], count) of the point-to-plane residuals of the matched points.

    A source point p with ``match`` m >= 0 has r = n_m^T (R p + t - x_m) and J = [p x a, a],
    a = R^T n_m (``registration.point_to_plane_jacobian``); an unmatched point (-1) is skipped.

    Args:
        source_xyz: (N, 3) source points [m].
        R, t: (3, 3) rotation and (3,) translation [m] of target_T_source.
        match: (N,) int64 index into ``target_points`` of each point's match, -1 for none.
        target_points, target_normals: (M, 3) target points [m] and unit normals.
    """
    H = np.zeros((6, 6))
    J = np.empty(6)
    residual2 = 0.0
    count = 0
    for i in range(source_xyz.shape[0]):
        m = match[i]
        if m < 0:
            continue
        px, py, pz = source_xyz[i, 0], source_xyz[i, 1], source_xyz[i, 2]
        nx, ny, nz = target_normals[m, 0], target_normals[m, 1], target_normals[m, 2]
        qx = R[0, 0] * px + R[0, 1] * py + R[0, 2] * pz + t[0] - target_points[m, 0]
        qy = R[1, 0] * px + R[1, 1] * py + R[1, 2] * pz + t[1] - target_points[m, 1]
        qz = R[2, 0] * px + R[2, 1] * py + R[2, 2] * pz + t[2] - target_points[m, 2]
        r = nx * qx + ny * qy + nz * qz
        ax = R[0, 0] * nx + R[1, 0] * ny + R[2, 0] * nz  # a = R^T n
        ay = R[0, 1] * nx + R[1, 1] * ny + R[2, 1] * nz
        az = R[0, 2] * nx + R[1, 2] * ny + R[2, 2] * nz
        J[0], J[1], J[2] = cross3(px, py, pz, ax, ay, az)
        J[3], J[4], J[5] = ax, ay, az
        for a in range(6):
            for b in range(a, 6):
                H[a, b] += J[a] * J[b]
        residual2 += r * r
        count += 1
    for a in range(6):
        for b in range(a):
            H[a, b] = H[b, a]
    return H, residual2, count


def point_to_plane_hessian_numpy(source_xyz: np.ndarray, R: np.ndarray, t: np.ndarray, match: np.ndarray,
                                 target_points: np.ndarray, target_normals: np.ndarray) -> tuple[np.ndarray, float, int]:
    """The numpy twin of ``point_to_plane_hessian``: the (n, 6) Jacobian stacked, then J^T J."""
    keep = match >= 0
    p, x, n = source_xyz[keep], target_points[match[keep]], target_normals[match[keep]]
    r = np.einsum("ij,ij->i", n, p @ R.T + t - x)
    a = n @ R
    J = np.hstack([np.cross(p, a), a])
    return J.T @ J, float(r @ r), int(keep.sum())


@njit(cache=True)
def plane_projection(points_xyz, first, neighbours, distances, bandwidth_m, inlier_m, iterations, planarity, min_neighbours):
    """Each point moved onto its neighbourhood's robust plane where that is planar (``mapping.project_to_local_planes``).

    Per point: Gaussian weights in the distance (σ ``bandwidth_m``), then ``iterations`` rounds of
    Tukey weights (zero beyond ``inlier_m``) in the distance to the plane of the previous round;
    the plane is the weighted centroid and the covariance's smallest eigenvector. Planar: at
    least ``min_neighbours`` neighbours and the smallest eigenvalue below ``planarity`` times the
    middle one. The moments are taken about the point itself, as the twin takes them.

    Args:
        points_xyz: (N, 3) points [m].
        first: the index of the first point to move; the rows below are points first, first + 1, ...
        neighbours: (n, K) int64 indices into ``points_xyz`` (N where there is none: scipy's cKDTree).
        distances: (n, K) their distances [m] (inf where there is none).

    Returns:
        (n, 3) the points first .. first + n - 1, moved or not.
    """
    n, k = neighbours.shape
    out = points_xyz[first:first + n].copy()
    local = np.empty((k, 3))
    w_distance = np.empty(k)
    w = np.empty(k)
    cov = np.empty((3, 3))
    for i in range(n):
        m = 0
        for j in range(k):
            q = neighbours[i, j]
            if q >= points_xyz.shape[0]:
                continue
            local[m, 0] = points_xyz[q, 0] - points_xyz[first + i, 0]
            local[m, 1] = points_xyz[q, 1] - points_xyz[first + i, 1]
            local[m, 2] = points_xyz[q, 2] - points_xyz[first + i, 2]
            d = distances[i, j] / bandwidth_m
            w_distance[m] = math.exp(-0.5 * d * d)
            w[m] = w_distance[m]
            m += 1
        if m < min_neighbours:
            continue
        nx = ny = nz = offset = 0.0
        lam0 = lam1 = 0.0
        for it in range(iterations + 1):
            total = cx = cy = cz = sxx = sxy = sxz = syy = syz = szz = 0.0
            for j in range(m):
                x, y, z, wj = local[j, 0], local[j, 1], local[j, 2], w[j]
                total += wj
                cx += wj * x
                cy += wj * y
                cz += wj * z
                sxx += wj * x * x
                sxy += wj * x * y
                sxz += wj * x * z
                syy += wj * y * y
                syz += wj * y * z
                szz += wj * z * z
            cx, cy, cz = cx / total, cy / total, cz / total
            cov[0, 0] = sxx / total - cx * cx
            cov[0, 1] = cov[1, 0] = sxy / total - cx * cy
            cov[0, 2] = cov[2, 0] = sxz / total - cx * cz
            cov[1, 1] = syy / total - cy * cy
            cov[1, 2] = cov[2, 1] = syz / total - cy * cz
            cov[2, 2] = szz / total - cz * cz
            eigenvalues, eigenvectors = np.linalg.eigh(cov)
            nx, ny, nz = eigenvectors[0, 0], eigenvectors[1, 0], eigenvectors[2, 0]
            lam0, lam1 = eigenvalues[0], eigenvalues[1]
            offset = -(cx * nx + cy * ny + cz * nz)  # the point's distance to the plane
            if it < iterations:
                for j in range(m):
                    u = (local[j, 0] * nx + local[j, 1] * ny + local[j, 2] * nz + offset) / inlier_m
                    u = 1.0 - u * u
                    u = max(0.0, u)
                    w[j] = w_distance[j] * u * u + 1e-12 * w_distance[j]  # never every weight lost
        if lam0 < planarity * lam1:
            out[i, 0] -= offset * nx
            out[i, 1] -= offset * ny
            out[i, 2] -= offset * nz
    return out


# ----------------------------------------------------------------------------- range crop, voxel centroids


@njit(cache=True)
def range_crop(points_xyz, min_range_m, max_range_m):
    """The points whose distance from the sensor is in [min_range_m, max_range_m], in their order.
    Twin: ``points[preprocess.range_mask(points, ...)]``."""
    n = points_xyz.shape[0]
    lo, hi = min_range_m * min_range_m, max_range_m * max_range_m
    keep = np.empty(n, dtype=np.bool_)
    count = 0
    for i in range(n):
        r2 = points_xyz[i, 0] * points_xyz[i, 0] + points_xyz[i, 1] * points_xyz[i, 1] + points_xyz[i, 2] * points_xyz[i, 2]
        keep[i] = r2 >= lo and r2 <= hi
        count += keep[i]
    out = np.empty((count, 3))
    k = 0
    for i in range(n):
        if keep[i]:
            out[k, 0], out[k, 1], out[k, 2] = points_xyz[i, 0], points_xyz[i, 1], points_xyz[i, 2]
            k += 1
    return out


@njit(cache=True)
def voxel_centroids(points_xyz, voxel_m):
    """The centroid of the points in each occupied voxel, in the order the voxels are first met.

    The voxels are open3d's (``PointCloud.voxel_down_sample``): the grid starts half a voxel below
    the cloud's minimum, and each voxel's points are summed in their order, so the centroids are
    open3d's; only their order differs (open3d's is its hash map's). Twin: ``preprocess.voxel_downsample``.
    """
    n = points_xyz.shape[0]
    if n == 0:
        return np.empty((0, 3))
    lo = np.empty(3)
    for d in range(3):
        lo[d] = points_xyz[0, d]
    for i in range(1, n):
        for d in range(3):
            lo[d] = min(lo[d], points_xyz[i, d])
    for d in range(3):
        lo[d] -= 0.5 * voxel_m
    capacity = 16
    while capacity < 2 * n:
        capacity *= 2
    table_keys = np.empty((capacity, 3), dtype=np.int64)
    table_ids = np.full(capacity, -1, dtype=np.int64)
    sums = np.zeros((n, 3))
    counts = np.zeros(n, dtype=np.int64)
    n_voxels = 0
    for i in range(n):
        x = np.int64(math.floor((points_xyz[i, 0] - lo[0]) / voxel_m))
        y = np.int64(math.floor((points_xyz[i, 1] - lo[1]) / voxel_m))
        z = np.int64(math.floor((points_xyz[i, 2] - lo[2]) / voxel_m))
        slot = _voxel_slot(table_keys, table_ids, x, y, z)
        if table_ids[slot] < 0:
            table_ids[slot] = n_voxels
            table_keys[slot, 0], table_keys[slot, 1], table_keys[slot, 2] = x, y, z
            n_voxels += 1
        v = table_ids[slot]
        sums[v, 0] += points_xyz[i, 0]
        sums[v, 1] += points_xyz[i, 1]
        sums[v, 2] += points_xyz[i, 2]
        counts[v] += 1
    out = np.empty((n_voxels, 3))
    for v in range(n_voxels):
        out[v, 0], out[v, 1], out[v, 2] = sums[v, 0] / counts[v], sums[v, 1] / counts[v], sums[v, 2] / counts[v]
    return out
