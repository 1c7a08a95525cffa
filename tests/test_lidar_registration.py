"""Scan registration: the real pairs against their references, the Hessian covariance (Jacobian vs
numerical derivative, corridor degeneracy), gating, global registration, bad input and the CLI."""

from __future__ import annotations

import json
import time

import gtsam
import numpy as np
import pytest
from conftest import DATA
from scipy.spatial.transform import Rotation

from fgquad.errors import LidarError
from fgquad.lidar.config import GlobalRegistrationConfig, RegistrationConfig
from fgquad.lidar.open3d_loader import import_open3d
from fgquad.lidar.preprocess import voxel_downsample
from fgquad.lidar.registration import (
    PointMap,
    accept,
    evaluate,
    global_register,
    load_map,
    load_points,
    mahalanobis,
    point_to_plane_jacobian,
    point_to_plane_residuals,
    register,
)

LIDAR = DATA / "lidar"
# the PCL NDT tutorial's initial guess (data README)
ROOM_INIT = np.eye(4)
ROOM_INIT[:3, :3] = Rotation.from_rotvec([0.0, 0.0, 0.6931]).as_matrix()
ROOM_INIT[:3, 3] = [1.79387, 0.720047, 0.0]
# NDT is given a 0.2 m source, GICP the map's own 0.1 m (its covariances want equal densities)
SOURCE_VOXEL = {"ndt": 0.2, "gicp": 0.1}


def _pose(rotvec, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


def _error(T: np.ndarray, reference: np.ndarray) -> tuple[float, float]:
    delta = np.linalg.inv(reference) @ T
    return float(np.linalg.norm(delta[:3, 3])), float(np.degrees(np.linalg.norm(Rotation.from_matrix(delta[:3, :3]).as_rotvec())))


@pytest.fixture(scope="module")
def room():
    if not (LIDAR / "pcl_room_scan1.pcd").is_file():
        pytest.skip("real data absent")
    return (load_points(LIDAR / "pcl_room_scan2.pcd"), load_map(LIDAR / "pcl_room_scan1.pcd"),
            np.loadtxt(LIDAR / "pcl_room_T_target_source_gicp.txt"))


@pytest.fixture(scope="module")
def outdoor():
    if not (LIDAR / "small_gicp_target.ply").is_file():
        pytest.skip("real data absent")
    return (load_points(LIDAR / "small_gicp_source.ply"), load_map(LIDAR / "small_gicp_target.ply"),
            np.loadtxt(LIDAR / "small_gicp_T_target_source.txt"))


def _corridor(rng: np.random.Generator, n: int = 12000) -> np.ndarray:
    """Two parallel walls (y = +-1.5 m) and a floor (z = 0), 20 m along x."""
    x = rng.uniform(-10, 10, n)
    side = rng.integers(0, 3, n)
    y = np.where(side == 0, -1.5, np.where(side == 1, 1.5, rng.uniform(-1.5, 1.5, n)))
    z = np.where(side == 2, 0.0, rng.uniform(0, 2.5, n))
    return np.stack([x, y, z], axis=1) + rng.normal(scale=0.002, size=(n, 3))


# ----------------------------------------------------------------------------- real pairs


@pytest.mark.parametrize("method", ["ndt", "gicp"])
def test_pcl_room_pair_matches_the_reference(room, method):
    source, target, reference = room
    result = register(voxel_downsample(source, SOURCE_VOXEL[method]), target, ROOM_INIT, method)
    dt, dr = _error(result.target_T_source, reference)
    assert dt < 0.03 and dr < 0.5, (dt, dr)  # measured ndt 1.9 cm / 0.24 deg, gicp 1.4 cm / 0.24 deg
    assert result.converged and result.fitness > 0.7
    assert np.all(np.linalg.eigvalsh(result.covariance) > 0)


@pytest.mark.parametrize("method", ["ndt", "gicp"])
def test_small_gicp_pair_matches_the_reference_from_identity(outdoor, method):
    """Identity converges: the pair is ~0.5 m and 0.7 deg apart."""
    source, target, reference = outdoor
    result = register(voxel_downsample(source, SOURCE_VOXEL[method]), target, np.eye(4), method)
    dt, dr = _error(result.target_T_source, reference)
    assert dt < 0.02 and dr < 0.3, (dt, dr)  # measured ndt 1.5 cm / 0.25 deg, gicp 0.4 cm / 0.27 deg
    assert result.converged and result.fitness > 0.7


def _open3d_ndt(source: np.ndarray, target: PointMap, init: np.ndarray, floor: float) -> np.ndarray:
    o3d = import_open3d()
    n = RegistrationConfig().ndt
    option = o3d.pipelines.registration.NormalDistributionsTransformOption(
        voxel_size=n.voxel_m, min_points_per_voxel=n.min_points_per_voxel, covariance_regularization=floor,
        max_iteration=n.max_iterations, outlier_threshold=n.outlier_threshold,
        transformation_epsilon=n.transformation_epsilon, relative_objective=n.relative_objective)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(source))
    return np.asarray(o3d.pipelines.registration.registration_ndt(cloud, target.cloud, option, init).transformation)


@pytest.mark.parametrize("floor", [1e-2, 1e-3])
def test_ndt_is_open3d_registration_ndt_on_the_room_pair(room, floor):
    """Same Gaussians, same steps, same stops: the pose open3d's NDT reaches, to rounding."""
    from fgquad.lidar.ndt import align

    source, target, _ = room
    source = voxel_downsample(source, SOURCE_VOXEL["ndt"])
    n = RegistrationConfig().ndt
    ours, iterations = align(source, target.ndt_gaussians(n.voxel_m, n.min_points_per_voxel, floor), ROOM_INIT,
                             n.max_iterations, n.outlier_threshold, n.transformation_epsilon, n.relative_objective)
    assert iterations > 3
    np.testing.assert_allclose(ours, _open3d_ndt(source, target, ROOM_INIT, floor), atol=1e-9)


def test_ndt_is_open3d_registration_ndt_on_a_synthetic_scene(rng):
    """Without the real data: a box room with a pillar, the source 3 cm / 2 deg off."""
    from fgquad.lidar.ndt import align

    n = 30_000
    face = rng.integers(0, 6, n)
    u, v = rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)
    half = np.array([6.0, 4.0, 1.5])
    pts = np.stack([u, v, np.where(face % 2, 1.0, -1.0)], axis=1)
    for k in range(3):  # face 2k, 2k+1 lie on axis k
        sel = face // 2 == k
        pts[sel] = np.roll(pts[sel], k + 1, axis=1)
    pts = pts * half + np.array([0.0, 0.0, 1.5])
    pillar = np.stack([1.0 + 0.3 * np.cos(a := rng.uniform(0, 2 * np.pi, 4000)), 0.5 + 0.3 * np.sin(a), rng.uniform(0, 3, 4000)], axis=1)
    target = PointMap(np.vstack([pts, pillar]) + rng.normal(scale=0.005, size=(n + 4000, 3)), voxel_m=0.1)
    truth = _pose([0.0, 0.0, np.radians(2.0)], [0.03, -0.02, 0.01])
    source = (target.points[::3] - truth[:3, 3]) @ truth[:3, :3]  # truth^-1 applied to map points
    c = RegistrationConfig().ndt
    for floor in (1e-2, 1e-3):
        ours, _ = align(source, target.ndt_gaussians(c.voxel_m, c.min_points_per_voxel, floor), np.eye(4),
                        c.max_iterations, c.outlier_threshold, c.transformation_epsilon, c.relative_objective)
        np.testing.assert_allclose(ours, _open3d_ndt(source, target, np.eye(4), floor), atol=1e-9)
        assert _error(ours, truth)[0] < 0.01


def test_ndt_linear_system_kernel_matches_its_numpy_twin(rng):
    """Points inside, between and outside the voxels; some residuals beyond the outlier gate."""
    from fgquad.lidar.kernels import ndt_linear_system, ndt_linear_system_numpy
    from fgquad.lidar.ndt import voxel_gaussians

    map_points = rng.uniform(-3, 3, size=(6000, 3)) * [1.0, 1.0, 0.2]
    g = voxel_gaussians(map_points, 1.0, 10, 1e-3)
    assert 0 < len(g) and np.any(g.cell_of_voxel < 0)
    points = np.vstack([map_points[:600] + rng.normal(scale=0.1, size=(600, 3)), rng.uniform(-5, 5, size=(200, 3))])
    T = _pose(rng.normal(size=3) * 0.05, rng.normal(size=3) * 0.1)
    for threshold in (9.0, 2.0):
        args = (points, T[:3, :3], T[:3, 3], 1.0, g.key_min, g.dims, g.cell_of_voxel, g.means, g.information, threshold)
        JTJ, JTr, residual2, count = ndt_linear_system(*args)
        JTJ_np, JTr_np, residual2_np, count_np = ndt_linear_system_numpy(*args)
        assert count == count_np > 50
        np.testing.assert_allclose(JTJ, JTJ_np, rtol=1e-10, atol=1e-9)
        np.testing.assert_allclose(JTr, JTr_np, rtol=1e-10, atol=1e-9)
        assert residual2 == pytest.approx(residual2_np, rel=1e-10)
        np.testing.assert_allclose(JTJ, JTJ.T, atol=0)


def test_point_to_plane_hessian_kernel_matches_its_numpy_twin_and_the_jacobian(rng):
    from fgquad.lidar.kernels import (
        point_to_plane_hessian,
        point_to_plane_hessian_numpy,
    )

    source = rng.normal(size=(500, 3)) * 3.0
    targets = rng.normal(size=(300, 3)) * 3.0
    normals = rng.normal(size=(300, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    match = rng.integers(-1, 300, size=500)
    T = _pose(rng.normal(size=3), rng.normal(size=3))
    H, residual2, count = point_to_plane_hessian(source, T[:3, :3].copy(), T[:3, 3].copy(), match, targets, normals)
    H_np, residual2_np, count_np = point_to_plane_hessian_numpy(source, T[:3, :3], T[:3, 3], match, targets, normals)
    keep = match >= 0
    J = point_to_plane_jacobian(T, source[keep], normals[match[keep]])
    r = point_to_plane_residuals(T, source[keep], targets[match[keep]], normals[match[keep]])
    assert count == count_np == int(keep.sum()) < 500
    np.testing.assert_allclose(H, H_np, rtol=1e-11, atol=1e-9)
    np.testing.assert_allclose(H_np, J.T @ J, rtol=1e-12, atol=1e-9)
    assert residual2 == pytest.approx(residual2_np, rel=1e-12) and residual2 == pytest.approx(float(r @ r), rel=1e-12)


def test_voxel_gaussians_are_each_voxels_mean_and_floored_covariance(rng):
    from fgquad.lidar.ndt import voxel_gaussians

    points = rng.normal(size=(3000, 3)) * [2.0, 2.0, 0.05]
    g = voxel_gaussians(points, 1.0, 10, 1e-2)
    keys = np.floor(points + 0.5).astype(np.int64)
    for key in map(tuple, np.unique(keys, axis=0)):
        inside = points[np.all(keys == key, axis=1)]
        local = np.array(key) - g.key_min
        in_grid = np.all((local >= 0) & (local < g.dims))
        cell = g.cell_of_voxel[(local[0] * g.dims[1] + local[1]) * g.dims[2] + local[2]] if in_grid else -1
        if len(inside) < 10:
            assert cell == -1
            continue
        np.testing.assert_allclose(g.means[cell], inside.mean(axis=0), atol=1e-12)
        values, vectors = np.linalg.eigh(np.cov(inside.T))
        values = np.maximum(values, 1e-2 * values[-1])
        np.testing.assert_allclose(g.information[cell], vectors @ np.diag(1 / values) @ vectors.T, rtol=1e-8)


def test_covariance_differs_between_scans(room, outdoor):
    a = register(voxel_downsample(room[0], 0.2), room[1], room[2], "gicp")
    b = register(voxel_downsample(outdoor[0], 0.2), outdoor[1], outdoor[2], "gicp")
    ratio = np.diag(a.covariance) / np.diag(b.covariance)
    assert ratio.max() / ratio.min() > 1.5  # not a constant, nor a constant times a scale


# ----------------------------------------------------------------------------- the Hessian covariance


def test_point_to_plane_jacobian_matches_numerical_derivative(rng):
    T = _pose(rng.normal(size=3) * 0.5, rng.normal(size=3))
    p = rng.normal(size=(20, 3)) * 3
    n = rng.normal(size=(20, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    m = p @ T[:3, :3].T + T[:3, 3] + rng.normal(size=(20, 3)) * 0.1
    pose = gtsam.Pose3(T)

    def residual(xi: np.ndarray) -> np.ndarray:
        return point_to_plane_residuals(pose.compose(gtsam.Pose3.Expmap(xi)).matrix(), p, m, n)

    numerical = np.zeros((20, 6))
    h = 1e-6
    for k in range(6):
        e = np.zeros(6)
        e[k] = h
        numerical[:, k] = (residual(e) - residual(-e)) / (2 * h)
    np.testing.assert_allclose(point_to_plane_jacobian(T, p, n), numerical, atol=1e-7)


def test_corridor_leaves_the_along_corridor_translation_free(rng):
    cloud = _corridor(rng)
    target = PointMap(cloud, voxel_m=None)
    yaw = _pose([0.0, 0.0, 0.3], [0.0, 0.0, 0.0])  # the corridor along x, seen at an angle
    target_T_source = _pose([0.0, 0.0, 0.02], [0.3, -0.05, 0.02])
    source = (cloud[rng.choice(len(cloud), 3000, replace=False)] - target_T_source[:3, 3]) @ target_T_source[:3, :3]
    result = evaluate(source, target, target_T_source)
    cov_t = target_T_source[:3, :3] @ result.covariance[3:, 3:] @ target_T_source[:3, :3].T  # source axes -> target axes
    # along x only the normals' noise constrains it (their x components, ~0.01): measured 200x and 340x
    assert cov_t[0, 0] > 100 * cov_t[1, 1] and cov_t[0, 0] > 100 * cov_t[2, 2]
    assert result.hessian_eigenvalues[0] < 1e-4 * result.hessian_eigenvalues[-1]
    assert np.all(np.isfinite(result.covariance))
    # the same corridor with a cross wall is fully constrained
    wall = np.stack([np.full(1500, 9.0), rng.uniform(-1.5, 1.5, 1500), rng.uniform(0, 2.5, 1500)], axis=1)
    closed = np.vstack([cloud, wall]) @ yaw[:3, :3].T
    source = (closed - target_T_source[:3, 3]) @ target_T_source[:3, :3]
    full = evaluate(source, PointMap(closed, voxel_m=None), target_T_source)
    def conditioning(r):
        return r.hessian_eigenvalues[0] / r.hessian_eigenvalues[-1]

    assert conditioning(full) > 20 * conditioning(result)  # measured ~130x
    # the along-corridor direction is found degenerate and its information removed (the normals'
    # noise no longer passes for a measurement); the closed corridor has none
    (along,) = result.info["degenerate_directions"]
    assert abs((target_T_source[:3, :3] @ along)[0]) > 0.99
    assert cov_t[0, 0] > 1.0 and cov_t[1, 1] < 1e-4 and cov_t[2, 2] < 1e-4
    assert len(full.info["degenerate_directions"]) == 0
    kept = evaluate(source, PointMap(closed, voxel_m=None), target_T_source,
                    RegistrationConfig(covariance={"degeneracy_ratio": 0.0}))
    np.testing.assert_allclose(kept.covariance, full.covariance)


# ----------------------------------------------------------------------------- gating


def test_gate_accepts_the_prediction_and_rejects_a_jump(room):
    source, target, reference = room
    result = register(voxel_downsample(source, 0.2), target, reference, "ndt")
    predicted_cov = np.diag([0.02**2] * 3 + [0.05**2] * 3)
    assert mahalanobis(result, reference, predicted_cov) < 1.0
    assert accept(result, reference, predicted_cov)
    jumped = reference @ _pose([0, 0, 0], [0.5, 0, 0])
    assert mahalanobis(result, jumped, predicted_cov) > 50
    assert not accept(result, jumped, predicted_cov)
    result.fitness = 0.2
    assert not accept(result, reference, predicted_cov)


# ----------------------------------------------------------------------------- global registration


@pytest.mark.slow
def test_global_registration_finds_the_room_from_identity_deterministically(room):
    source, target, reference = room
    first = global_register(voxel_downsample(source, 0.2), target)
    assert first.confident, first.reason
    dt, dr = _error(first.registration.target_T_source, reference)
    assert dt < 0.05 and dr < 1.0, (dt, dr)
    threads = import_open3d().utility.get_max_threads()
    again = global_register(voxel_downsample(source, 0.2), target)
    np.testing.assert_allclose(first.registration.target_T_source, again.registration.target_T_source, atol=1e-9)  # threaded sums
    assert import_open3d().utility.get_max_threads() == threads  # RANSAC's one-thread limit is lifted after it


@pytest.mark.slow
def test_global_registration_keeps_only_upright_candidates(room):
    # the source's up from the estimator's gravity: the right match keeps it along the map's z; told
    # that up is sideways, no candidate is upright and the match is not confident (an upside-down
    # floor-on-ceiling match was accepted before this check)
    source, target, reference = room
    up = reference[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    upright = global_register(voxel_downsample(source, 0.2), target, source_up=up)
    assert upright.confident, upright.reason
    dt, dr = _error(upright.registration.target_T_source, reference)
    assert dt < 0.05 and dr < 1.0, (dt, dr)
    sideways = global_register(voxel_downsample(source, 0.2), target, source_up=reference[:3, :3].T @ np.array([1.0, 0.0, 0.0]))
    assert not sideways.confident and "upright" in sideways.reason, sideways.reason


def test_the_tilt_of_a_candidate_is_the_angle_of_the_up_it_carries_to_the_map():
    from fgquad.lidar.registration import _tilt_deg

    up = np.array([0.0, 0.0, 1.0])
    assert _tilt_deg(_pose([0.0, 0.0, 1.2], [3.0, 1.0, 0.0]), up) < 1e-6  # a yaw and a shift keep z up
    assert abs(_tilt_deg(_pose([np.pi, 0.0, 0.0], [0.0, 0.0, 2.85]), up) - 180.0) < 1e-6  # floor on ceiling
    tilted = _pose([0.1, 0.0, 0.0], [0.0, 0.0, 0.0])  # a sensor rolled 0.1 rad: its up, carried back, is z
    assert _tilt_deg(tilted, tilted[:3, :3].T @ up) < 1e-6
    assert abs(_tilt_deg(np.eye(4), tilted[:3, :3].T @ up) - np.degrees(0.1)) < 1e-6


def test_global_registration_rejects_a_featureless_plane(rng):
    floor = np.column_stack([rng.uniform(-8, 8, 20000), rng.uniform(-8, 8, 20000), rng.normal(scale=0.01, size=20000)])
    source = (floor[:8000] - [0.5, 0.3, 0.0]) @ _pose([0, 0, 0.4], [0, 0, 0])[:3, :3]
    result = global_register(source, floor, GlobalRegistrationConfig(ransac_max_iterations=20_000))
    assert not result.confident


def test_global_registration_rejects_an_unrelated_cloud(room, outdoor):
    result = global_register(voxel_downsample(room[0], 0.2), outdoor[1], GlobalRegistrationConfig(ransac_max_iterations=20_000))
    assert not result.confident, result.registration.fitness


# ----------------------------------------------------------------------------- map and bad input


def test_map_crop_is_a_ball_with_the_map_normals_and_cheap(rng):
    small = PointMap(rng.uniform(-20, 20, size=(40_000, 3)) * [1, 1, 0.1], voxel_m=None)
    crop = small.crop(np.array([1.0, 2.0, 0.0]), 5.0)
    d = np.linalg.norm(small.points - [1.0, 2.0, 0.0], axis=1)
    assert len(crop) == int((d <= 5.0).sum()) > 100
    idx = np.flatnonzero(d <= 5.0)
    np.testing.assert_array_equal(crop.points, small.points[idx])
    np.testing.assert_array_equal(crop.normals, small.normals[idx])
    big = PointMap(rng.uniform(-80, 80, size=(640_000, 3)) * [1, 1, 0.1 / 4], voxel_m=None)  # 16x the area, same density

    def best(m: PointMap) -> float:
        times = []
        for _ in range(5):
            t0 = time.perf_counter()
            m.crop(np.array([1.0, 2.0, 0.0]), 5.0)
            times.append(time.perf_counter() - t0)
        return min(times)

    assert best(big) < 4 * best(small) + 1e-3


def test_bad_input(tmp_path, rng):
    target = PointMap(rng.uniform(-5, 5, size=(2000, 3)), voxel_m=None)
    assert not register(np.zeros((0, 3)), target, np.eye(4)).converged  # empty: not converged
    assert not register(rng.normal(size=(10, 3)), target, np.eye(4)).converged  # too few points
    with pytest.raises(LidarError, match="NaN"):
        register(np.array([[np.nan, 0, 0]] * 100), target, np.eye(4))
    with pytest.raises(LidarError, match="4x4"):
        register(rng.normal(size=(100, 3)), target, np.eye(3))
    with pytest.raises(LidarError, match="unknown registration method"):
        register(rng.normal(size=(100, 3)), target, np.eye(4), "icp")
    with pytest.raises(LidarError, match="no such"):
        load_map(tmp_path / "missing.pcd")
    (tmp_path / "empty.pcd").write_bytes(b"")
    with pytest.raises(LidarError, match="no points"):
        load_map(tmp_path / "empty.pcd")
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(LidarError, match="not a point-cloud file"):
        load_map(tmp_path / "notes.txt")
    (tmp_path / "garbage.ply").write_text("this is not a ply file\n")
    with pytest.raises(LidarError):
        load_map(tmp_path / "garbage.ply")


def test_registration_config_rejects_unknown_keys_as_the_root_config_does():
    from pydantic import ValidationError

    from fgquad.config import _Model

    with pytest.raises(ValidationError):
        RegistrationConfig.model_validate({"ndt": {"voxel": 1.0}})
    assert RegistrationConfig.model_config == _Model.model_config


# ----------------------------------------------------------------------------- CLI


def test_register_cli_prints_the_matrix_and_writes_json(room, tmp_path, capsys):
    from fgquad.cli import main

    init = tmp_path / "init.txt"
    np.savetxt(init, ROOM_INIT)
    out = tmp_path / "out"
    code = main(["register", str(LIDAR / "pcl_room_scan2.pcd"), str(LIDAR / "pcl_room_scan1.pcd"), "--init", str(init),
                 "--out", str(out)])
    assert code == 0
    lines = capsys.readouterr().out.splitlines()
    matrix = np.array([[float(v) for v in line.split()] for line in lines[1:5]])
    assert "fitness" in lines[5] and "ms" in lines[5]
    payload = json.loads((out / "registration.json").read_text())
    np.testing.assert_allclose(matrix, payload["target_T_source"], atol=1e-8)
    dt, dr = _error(matrix, room[2])
    assert dt < 0.03 and dr < 0.5
    assert np.array(payload["covariance"]).shape == (6, 6)


def test_register_cli_bad_file_is_one_line(tmp_path, capsys):
    from fgquad.cli import main

    assert main(["register", str(tmp_path / "nope.pcd"), str(tmp_path / "nope2.pcd")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no such point-cloud file" in err[0]
