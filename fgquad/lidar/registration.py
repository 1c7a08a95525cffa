"""Scan registration: a prior map, NDT/GICP with a Hessian covariance, gating, and global registration.

``register`` aligns a source cloud to a target (a ``PointMap`` or a point array) from an initial
guess, by NDT (open3d's formulation, ``fgquad.lidar.ndt``) or by GICP (small_gicp by default; open3d's as an option), and returns a
``Registration`` whose covariance is the inverse of the point-to-plane Gauss-Newton Hessian at
the converged pose, not a constant.

Covariance convention, that of GTSAM's ``Pose3``: the tangent vector is xi = [omega, v]
(rotation first) and perturbs on the right, ``target_T_source * Exp(xi)``, so the 6x6 matrix can
go straight into ``gtsam.noiseModel.Gaussian.Covariance`` for a ``PriorFactorPose3``. For a source
point p (target normal n at its match m) the residual is r = n^T (R p + t - m), and

    d(T Exp(xi) p)/d xi = [-R [p]x , R]   =>   J = n^T [-R [p]x , R] = [p x a, a],  a = R^T n.

H = sum J^T J / sigma^2 over the inliers, sigma the inlier point-to-plane RMSE floored at
``sigma_floor_m``; covariance = (H + eps * lambda_max * I)^-1. Its eigenvalues are reported as
the degeneracy measure (a corridor leaves the along-corridor translation nearly free).

Bad input: a malformed cloud (wrong shape, NaN or infinite points, non-finite guess) raises
``LidarError``; a cloud that is merely too small (fewer than ``min_source_points``, empty
included) or a registration that fails returns a ``Registration`` with ``converged=False``.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from fgquad.errors import LidarError
from fgquad.lidar.config import GateConfig, GlobalRegistrationConfig, RegistrationConfig
from fgquad.lidar.kernels import point_to_plane_hessian
from fgquad.lidar.ndt import VoxelGaussians, voxel_gaussians
from fgquad.lidar.ndt import align as align_ndt
from fgquad.lidar.open3d_loader import import_open3d
from fgquad.lidar.preprocess import as_points, voxel_downsample

log = logging.getLogger(__name__)

POINT_CLOUD_SUFFIXES = (".pcd", ".ply", ".xyz", ".xyzn", ".xyzrgb", ".pts")


# ----------------------------------------------------------------------------- the map


def load_points(path: str | Path) -> np.ndarray:
    """(N, 3) float64 points of a PCD/PLY file.

    Raises:
        LidarError: a missing file, an unknown suffix, a file open3d reads no points from, or non-finite points.
    """
    path = Path(path)
    if not path.is_file():
        raise LidarError(f"{path}: no such point-cloud file")
    if path.suffix.lower() not in POINT_CLOUD_SUFFIXES:
        raise LidarError(f"{path}: not a point-cloud file (expected one of {', '.join(POINT_CLOUD_SUFFIXES)})")
    o3d = import_open3d()
    points = np.asarray(o3d.io.read_point_cloud(str(path)).points)
    if len(points) == 0:
        raise LidarError(f"{path}: no points (empty, corrupt or not a point cloud)")
    return as_points(points, str(path))


class PointMap:
    """A target cloud: voxel-downsampled, normals estimated once, and the structures registration needs.

    A crop keeps its own points and normals but shares the matching structures of the map it
    was cropped from: one KD-tree for the correspondences of GICP and of the Hessian, GICP's
    per-point covariances and NDT's voxel Gaussians, each built once per map on first use.
    Re-cropping is then one ball query, and a match outside the crop (a source point within
    ``max_correspondence_m`` of it, or in a voxel the crop's sphere cuts) is still found.

    Args:
        points_xyz: (N, 3) map points [m].
        voxel_m: downsampling voxel [m] (None: keep the points as they are).
        normal_radius_m, normal_max_nn: the normal estimation's neighbourhood.
    """

    def __init__(self, points_xyz: np.ndarray, voxel_m: float | None = 0.1, normal_radius_m: float = 0.5,
                 normal_max_nn: int = 20) -> None:
        points = as_points(points_xyz, "map")
        if voxel_m is not None:
            points = voxel_downsample(points, voxel_m)
        normals = np.zeros_like(points)
        if len(points) >= 3:
            o3d = import_open3d()
            cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
            cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=normal_radius_m, max_nn=normal_max_nn))
            normals = np.asarray(cloud.normals).reshape(-1, 3)
        self._init(points, normals, None)

    def _init(self, points: np.ndarray, normals: np.ndarray, source_map: PointMap | None) -> None:
        self.points = points
        self.normals = normals
        self._root = self if source_map is None else source_map._root  # owner of the matching structures
        self._tree: cKDTree | None = None
        self._cloud: Any = None
        self._nn_tree: Any = None
        self._gicp_cloud: Any = None
        self._ndt: dict[tuple[float, int, float], VoxelGaussians] = {}

    def __len__(self) -> int:
        return len(self.points)

    @property
    def tree(self) -> cKDTree | None:
        """scipy KD-tree of these points, for ball queries (built on first use; None when empty)."""
        if self._tree is None and len(self.points):
            self._tree = cKDTree(self.points)
        return self._tree

    @property
    def cloud(self) -> Any:
        """open3d point cloud with normals (NDT, open3d's GICP; built on first use)."""
        if self._cloud is None:
            o3d = import_open3d()
            self._cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(self.points))
            self._cloud.normals = o3d.utility.Vector3dVector(self.normals)
        return self._cloud

    def ndt_gaussians(self, voxel_m: float, min_points: int, covariance_regularization: float) -> VoxelGaussians:
        """NDT's voxel Gaussians (``fgquad.lidar.ndt``) of the whole map this one was cropped from, built
        once per setting: a crop shares them, as it shares the KD-tree (a voxel cut by the crop's
        sphere keeps its Gaussian, and a re-crop builds nothing)."""
        root, key = self._root, (voxel_m, min_points, covariance_regularization)
        if key not in root._ndt:
            root._ndt[key] = voxel_gaussians(root.points, voxel_m, min_points, covariance_regularization)
        return root._ndt[key]

    def crop(self, center_xyz: np.ndarray, radius_m: float) -> PointMap:
        """The map within ``radius_m`` of ``center_xyz`` (one ball query; normals and matching structures shared)."""
        if self.tree is None:
            return self
        idx = np.sort(np.asarray(self.tree.query_ball_point(np.asarray(center_xyz, dtype=np.float64)[:3], radius_m), dtype=np.int64))
        out = PointMap.__new__(PointMap)
        out._init(self.points[idx], self.normals[idx], self)
        return out

    def nearest(self, points_xyz: np.ndarray, max_distance_m: float) -> tuple[np.ndarray, np.ndarray]:
        """(indices into ``matched_points``, distances [m]) of each point's nearest map point; -1 / inf beyond
        ``max_distance_m``. Searches the whole map this one was cropped from (small_gicp's KD-tree,
        ~2x faster than scipy's on a scan: ``benchmarks/lidar_speed.py``)."""
        idx, sq = self._root._nearest_tree().batch_nearest_neighbor_search(points_xyz, num_threads=1)
        idx, dist = np.asarray(idx, dtype=np.int64), np.sqrt(np.asarray(sq, dtype=np.float64))
        far = (idx < 0) | (dist > max_distance_m)
        idx[far], dist[far] = -1, np.inf
        return idx, dist

    @property
    def matched_points(self) -> np.ndarray:
        """The points ``nearest`` indexes (those of the whole map)."""
        return self._root.points

    @property
    def matched_normals(self) -> np.ndarray:
        return self._root.normals

    def small_gicp_target(self, num_threads: int) -> tuple[Any, Any]:
        """small_gicp's point cloud (with covariances) and KD-tree of the whole map, built on first use."""
        root = self._root
        if root._gicp_cloud is None:
            import small_gicp

            root._gicp_cloud = small_gicp.PointCloud(root.points)
            small_gicp.estimate_covariances(root._gicp_cloud, root._nearest_tree(), num_threads=num_threads)
        return root._gicp_cloud, root._nearest_tree()

    def _nearest_tree(self) -> Any:
        if self._nn_tree is None:
            import small_gicp

            self._nn_tree = small_gicp.KdTree(self.points, num_threads=1)
        return self._nn_tree


def load_map(path: str | Path, config: RegistrationConfig | None = None) -> PointMap:
    """A ``PointMap`` from a PCD/PLY file (see ``load_points`` for the errors)."""
    c = config or RegistrationConfig()
    return PointMap(load_points(path), c.map_voxel_m, c.normal_radius_m, c.normal_max_nn)


# ----------------------------------------------------------------------------- pairwise registration


@dataclass(slots=True)
class Registration:
    """A registration result; ``covariance`` is 6x6 in GTSAM Pose3 tangent order [rotation, translation],
    a right perturbation of ``target_T_source`` (module docstring)."""

    target_T_source: np.ndarray
    covariance: np.ndarray
    fitness: float  # the fraction of source points with a target match within covariance.max_correspondence_m
    inlier_rmse: float  # [m] point-to-point RMS over those matches
    hessian_eigenvalues: np.ndarray  # (6,) ascending, of H in [1/rad^2, 1/m^2] units
    converged: bool
    n_source_points: int
    time_s: float
    method: str = ""
    info: dict[str, Any] = field(default_factory=dict)


def register(source_points: np.ndarray, target: PointMap | np.ndarray, init_target_T_source: np.ndarray,
             method: str | None = None, config: RegistrationConfig | None = None) -> Registration:
    """Align ``source_points`` to ``target`` from ``init_target_T_source``.

    Args:
        source_points: (N, 3) source points [m] (preprocessed: downsampled, ground kept or not).
        target: the map (a ``PointMap``, or points that are made one with ``config``'s voxel and normals).
        init_target_T_source: (4, 4) initial guess.
        method: "ndt" or "gicp" (default ``config.method``).
        config: registration settings (defaults in code).

    Raises:
        LidarError: malformed points or guess, an unknown method (see the module docstring).
    """
    t0 = time.perf_counter()
    c = config or RegistrationConfig()
    method = method or c.method
    if method not in _METHODS:
        raise LidarError(f"unknown registration method {method!r} (known: {', '.join(_METHODS)})")
    source = as_points(source_points, "source")
    init = np.asarray(init_target_T_source, dtype=np.float64)
    if init.shape != (4, 4) or not np.all(np.isfinite(init)):
        raise LidarError(f"initial guess: expected a finite 4x4 matrix, got shape {init.shape}")
    target_map = target if isinstance(target, PointMap) else PointMap(target, c.map_voxel_m, c.normal_radius_m, c.normal_max_nn)
    if len(source) < c.min_source_points or len(target_map) < c.min_source_points:
        log.debug("too few points to register: source %d, target %d", len(source), len(target_map))
        return _failed(init, len(source), method, time.perf_counter() - t0, "too few points")
    target_T_source, solver_converged = _METHODS[method](source, target_map, init, c)
    result = evaluate(source, target_map, target_T_source, c)
    result.converged = result.converged and solver_converged
    result.method, result.time_s = method, time.perf_counter() - t0
    return result


def _ndt(source: np.ndarray, target: PointMap, init: np.ndarray, c: RegistrationConfig) -> tuple[np.ndarray, bool]:
    n = c.ndt
    target_T_source = init
    # coarse to fine: the cells' covariance floor of the coarse pass widens the basin (a cell's plane
    # ~3 cm thick instead of ~1 cm), the fine pass then removes its bias; the coarse pass scores every
    # coarse_stride-th point (docs/lidar_speed.md)
    floors = [n.covariance_regularization] if n.coarse_covariance_regularization is None else \
        [n.coarse_covariance_regularization, n.covariance_regularization]
    for k, floor in enumerate(floors):
        gaussians = target.ndt_gaussians(n.voxel_m, n.min_points_per_voxel, floor)
        points = source[:: n.coarse_stride] if k < len(floors) - 1 else source
        target_T_source, _ = align_ndt(points, gaussians, target_T_source, n.max_iterations, n.outlier_threshold,
                                       n.transformation_epsilon, n.relative_objective)
    return target_T_source, True  # as open3d's, no convergence flag: evaluate() judges the result


def _gicp(source: np.ndarray, target: PointMap, init: np.ndarray, c: RegistrationConfig) -> tuple[np.ndarray, bool]:
    g = c.gicp
    if g.backend == "small_gicp":
        import small_gicp

        target_cloud, target_tree = target.small_gicp_target(g.num_threads)
        cloud = small_gicp.PointCloud(source)
        small_gicp.estimate_covariances(cloud, small_gicp.KdTree(cloud, num_threads=g.num_threads),
                                        num_neighbors=g.covariance_neighbors, num_threads=g.num_threads)
        result = small_gicp.align(target_cloud, cloud, target_tree, init, registration_type="GICP",
                                  max_correspondence_distance=g.max_correspondence_m, num_threads=g.num_threads,
                                  max_iterations=g.max_iterations, rotation_epsilon=np.radians(g.rotation_epsilon_deg),
                                  translation_epsilon=g.translation_epsilon_m)
        return np.asarray(result.T_target_source), bool(result.converged)
    o3d = import_open3d()
    reg = o3d.pipelines.registration
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(source))
    result = reg.registration_generalized_icp(cloud, target.cloud, g.max_correspondence_m, init,
                                              reg.TransformationEstimationForGeneralizedICP(),
                                              reg.ICPConvergenceCriteria(max_iteration=g.max_iterations))
    return np.asarray(result.transformation), True


_METHODS = {"ndt": _ndt, "gicp": _gicp}


def _failed(target_T_source: np.ndarray, n: int, method: str, time_s: float, reason: str) -> Registration:
    return Registration(target_T_source=target_T_source, covariance=np.eye(6) * 1e6, fitness=0.0, inlier_rmse=np.inf,
                        hessian_eigenvalues=np.zeros(6), converged=False, n_source_points=n, time_s=time_s,
                        method=method, info={"reason": reason})


# ----------------------------------------------------------------------------- the Hessian covariance


def point_to_plane_residuals(target_T_source: np.ndarray, source_points: np.ndarray, target_points: np.ndarray,
                             target_normals: np.ndarray) -> np.ndarray:
    """(N,) r_i = n_i^T (R p_i + t - m_i) [m] for matched pairs (p_i, m_i)."""
    moved = source_points @ target_T_source[:3, :3].T + target_T_source[:3, 3]
    return np.einsum("ij,ij->i", target_normals, moved - target_points)


def point_to_plane_jacobian(target_T_source: np.ndarray, source_points: np.ndarray, target_normals: np.ndarray) -> np.ndarray:
    """(N, 6) d r_i / d xi for ``target_T_source * Exp(xi)``, xi = [omega, v]: J_i = [p_i x a_i, a_i], a_i = R^T n_i."""
    a = target_normals @ target_T_source[:3, :3]  # rows a_i^T = n_i^T R
    return np.hstack([np.cross(source_points, a), a])


def evaluate(source: np.ndarray, target: PointMap, target_T_source: np.ndarray,
             config: RegistrationConfig | None = None) -> Registration:
    """Fitness, RMSE, Hessian and covariance of ``target_T_source`` (``converged`` when it is finite and
    has enough inliers; a degenerate scene converges with a near-zero Hessian eigenvalue; ``time_s``
    and ``method`` are left for the caller)."""
    c = (config or RegistrationConfig()).covariance
    min_points = (config or RegistrationConfig()).min_source_points
    if not np.all(np.isfinite(target_T_source)) or len(target) == 0:
        return _failed(target_T_source, len(source), "", 0.0, "non-finite result")
    moved = source @ target_T_source[:3, :3].T + target_T_source[:3, 3]
    idx, dist = target.nearest(moved, c.max_correspondence_m)
    inlier = idx >= 0
    n_in = int(inlier.sum())
    if n_in < max(6, min_points // 2):
        return _failed(target_T_source, len(source), "", 0.0, f"{n_in} inliers")
    JTJ, residual2, _ = point_to_plane_hessian(np.ascontiguousarray(source), target_T_source[:3, :3].copy(), target_T_source[:3, 3].copy(), idx,
                                               target.matched_points, target.matched_normals)
    sigma = max(float(np.sqrt(residual2 / n_in)), c.sigma_floor_m)
    hessian = JTJ / sigma**2
    eigenvalues = np.linalg.eigvalsh(hessian)
    hessian, degenerate = remove_degenerate_translation(hessian, c.degeneracy_ratio)
    regularised = hessian + np.eye(6) * (c.regularisation * max(eigenvalues[-1], 1e-12))
    covariance = np.linalg.inv(regularised) * c.scale
    covariance = 0.5 * (covariance + covariance.T)
    return Registration(target_T_source=target_T_source, covariance=covariance, fitness=n_in / len(source),
                        inlier_rmse=float(np.sqrt(np.mean(dist[inlier] ** 2))), hessian_eigenvalues=eigenvalues,
                        converged=True, n_source_points=len(source), time_s=0.0,
                        info={"sigma_m": sigma, "n_inliers": n_in, "degenerate_directions": degenerate})


def remove_degenerate_translation(hessian: np.ndarray, ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """``hessian`` without its information along degenerate translation directions, and those directions.

    The translation information with the rotation marginalised (the Schur complement
    H_tt - H_tr H_rr^-1 H_rt) is eigen-decomposed; a direction v whose eigenvalue is below
    ``ratio`` times the largest is degenerate, and H is projected onto the complement of
    u = [0, v]: (I - u u^T) H (I - u u^T). What the scan still says about the rotation and the
    other directions is kept.

    Returns:
        (6x6 Hessian, (k, 3) unit degenerate directions in the source frame; k = 0 when none).
    """
    none = np.zeros((0, 3))
    if ratio <= 0.0:
        return hessian, none
    try:
        info_t = hessian[3:, 3:] - hessian[3:, :3] @ np.linalg.solve(hessian[:3, :3], hessian[:3, 3:])
    except np.linalg.LinAlgError:
        return hessian, none
    values, vectors = np.linalg.eigh(0.5 * (info_t + info_t.T))
    weak = values < ratio * max(values[-1], 1e-12)
    if not np.any(weak):
        return hessian, none
    U = np.zeros((6, int(weak.sum())))
    U[3:, :] = vectors[:, weak]
    P = np.eye(6) - U @ U.T
    return P @ hessian @ P, vectors[:, weak].T


# ----------------------------------------------------------------------------- gating


def pose_error(predicted_target_T_source: np.ndarray, target_T_source: np.ndarray) -> np.ndarray:
    """xi = Log(predicted^-1 measured) = [omega, v] (GTSAM Pose3 tangent order, right perturbation)."""
    import gtsam

    delta = gtsam.Pose3(np.linalg.inv(predicted_target_T_source) @ target_T_source)
    return np.asarray(gtsam.Pose3.Logmap(delta))


def mahalanobis(registration: Registration, predicted_target_T_source: np.ndarray, predicted_cov: np.ndarray) -> float:
    """Squared Mahalanobis distance of the registration from the prediction, under both covariances
    (both in the right-perturbation [rotation, translation] convention)."""
    xi = pose_error(predicted_target_T_source, registration.target_T_source)
    return float(xi @ np.linalg.solve(np.asarray(predicted_cov) + registration.covariance, xi))


def accept(registration: Registration, predicted_target_T_source: np.ndarray, predicted_cov: np.ndarray,
           config: GateConfig | None = None) -> bool:
    """Converged, enough overlap (fitness) and consistent with the prediction (Mahalanobis gate)."""
    c = config or GateConfig()
    if not registration.converged or registration.fitness < c.min_fitness:
        return False
    return mahalanobis(registration, predicted_target_T_source, predicted_cov) <= c.max_mahalanobis2


# ----------------------------------------------------------------------------- global registration


@dataclass(slots=True)
class GlobalRegistration:
    """The best refined RANSAC candidate; ``confident`` only when it is unambiguous (``global_register``)."""

    registration: Registration
    confident: bool
    reason: str
    candidates: list[Registration]


def global_register(source_points: np.ndarray, target: PointMap | np.ndarray, config: GlobalRegistrationConfig | None = None,
                    registration_config: RegistrationConfig | None = None,
                    source_up: np.ndarray | None = None) -> GlobalRegistration:
    """Register without an initial guess: FPFH features + RANSAC, refined by NDT or GICP.

    RANSAC runs ``n_runs`` times with seeds ``seed, seed+1, ...``, each on one thread: open3d's
    parallel RANSAC is not deterministic for a given seed (its threads draw from one generator and
    stop early by a shared count; isl-org/Open3D#7475), so the same call gave results 2.5e-6 apart
    depending on the state of TBB's thread pool. Single-threaded it is deterministic given the seed,
    at about 1.5x the time of this call (one-off: relocalisation, not per scan). Open3D's thread
    limit is process-wide: other open3d calls running at the same time run on one thread meanwhile.
    The match is confident only when the best refined candidate has fitness >= ``min_fitness``, a
    full-rank Hessian, and every run's refined candidate agrees with it within
    ``agreement_translation_m`` / ``agreement_rotation_deg``: a symmetric or featureless scene
    gives runs that disagree (or a rank-deficient Hessian), an unrelated cloud a low fitness.

    ``source_up``: the direction opposite to gravity in the source frame (from the estimator's
    attitude), when the target's z is up (a map from ``fgquad map`` is: the graph's world frame is
    gravity-aligned). A candidate that tilts it more than ``max_tilt_deg`` from the target's z is
    discarded before the others are compared: a room's floor and ceiling make an upside-down match
    that RANSAC finds as consistently as the right one (lidar_room against a denoised map: roll
    180°, 2.85 m up, fitness above the bound; every later scan then registered to it). At least two
    upright candidates must remain and agree. ``max_tilt_deg`` None: no check.
    """
    t0 = time.perf_counter()
    c = config or GlobalRegistrationConfig()
    rc = registration_config or RegistrationConfig()
    source = as_points(source_points, "source")
    target_map = target if isinstance(target, PointMap) else PointMap(target, rc.map_voxel_m, rc.normal_radius_m, rc.normal_max_nn)
    src, src_f = _fpfh(source, c)
    tgt, tgt_f = _fpfh(target_map.points, c)
    if len(src.points) < 10 or len(tgt.points) < 10:
        failed = _failed(np.eye(4), len(source), c.refine, time.perf_counter() - t0, "too few points")
        return GlobalRegistration(failed, False, "too few points", [])
    candidates = [register(source, target_map, _ransac(src, tgt, src_f, tgt_f, c, c.seed + k), c.refine, rc)
                  for k in range(c.n_runs)]
    check = source_up is not None and c.max_tilt_deg is not None
    upright = [r for r in candidates if _tilt_deg(r.target_T_source, source_up) <= c.max_tilt_deg] if check else candidates
    best = max(upright if len(upright) >= 2 else candidates, key=lambda r: (r.converged, r.fitness))
    best.time_s = time.perf_counter() - t0
    if len(upright) < 2:
        tilts = ", ".join(f"{_tilt_deg(r.target_T_source, source_up):.0f}" for r in candidates)
        return GlobalRegistration(best, False, f"{len(upright)} of {len(candidates)} candidates upright (tilts {tilts} deg)", candidates)
    confident, reason = _confidence(best, upright, c)
    return GlobalRegistration(best, confident, reason, candidates)


def _tilt_deg(target_T_source: np.ndarray, source_up: np.ndarray) -> float:
    """The angle [deg] between the source's up, carried into the target, and the target's z."""
    up = np.asarray(target_T_source, float)[:3, :3] @ np.asarray(source_up, float)
    return float(np.degrees(np.arccos(np.clip(up[2] / np.linalg.norm(up), -1.0, 1.0))))


def _fpfh(points: np.ndarray, c: GlobalRegistrationConfig) -> tuple[Any, Any]:
    o3d = import_open3d()
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)).voxel_down_sample(c.voxel_m)
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=c.normal_radius_factor * c.voxel_m, max_nn=30))
    feature = o3d.pipelines.registration.compute_fpfh_feature(
        cloud, o3d.geometry.KDTreeSearchParamHybrid(radius=c.feature_radius_factor * c.voxel_m, max_nn=100))
    return cloud, feature


def _ransac(src: Any, tgt: Any, src_f: Any, tgt_f: Any, c: GlobalRegistrationConfig, seed: int) -> np.ndarray:
    o3d = import_open3d()
    reg = o3d.pipelines.registration
    distance = c.distance_factor * c.voxel_m
    threads = o3d.utility.get_max_threads()
    o3d.utility.set_max_threads(1)  # deterministic given the seed (global_register)
    try:
        o3d.utility.random.seed(seed)
        result = reg.registration_ransac_based_on_feature_matching(
            src, tgt, src_f, tgt_f, True, distance, reg.TransformationEstimationPointToPoint(False), 3,
            [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(distance)],
            reg.RANSACConvergenceCriteria(c.ransac_max_iterations, c.ransac_confidence))
    finally:
        o3d.utility.set_max_threads(threads)
    return np.asarray(result.transformation)


def _confidence(best: Registration, candidates: list[Registration], c: GlobalRegistrationConfig) -> tuple[bool, str]:
    if not best.converged:
        return False, "not converged (too few inliers)"
    if best.hessian_eigenvalues[0] < c.min_eigenvalue_ratio * best.hessian_eigenvalues[-1]:
        return False, "degenerate: the Hessian is near rank-deficient"
    if best.fitness < c.min_fitness:
        return False, f"fitness {best.fitness:.2f} < {c.min_fitness:.2f}"
    for other in candidates:
        delta = np.linalg.inv(best.target_T_source) @ other.target_T_source
        dt = float(np.linalg.norm(delta[:3, 3]))
        dr = float(np.degrees(np.linalg.norm(Rotation.from_matrix(delta[:3, :3]).as_rotvec())))
        if dt > c.agreement_translation_m or dr > c.agreement_rotation_deg:
            return False, f"RANSAC runs disagree ({dt:.2f} m, {dr:.1f} deg apart)"
    return True, "runs agree"
