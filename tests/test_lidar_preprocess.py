"""LiDAR preprocessing: deskew against scipy's Slerp and a moving sensor, range crop, ground removal
and small-cluster removal on the real scans, the Preprocessor's per-step record."""

from __future__ import annotations

from itertools import pairwise

import numpy as np
import pytest
from conftest import DATA
from pydantic import ValidationError
from scipy.spatial.transform import Rotation, Slerp

from fgquad.errors import LidarError
from fgquad.lidar.config import LidarPreprocessConfig
from fgquad.lidar.preprocess import (
    STEPS,
    GroundSegmenter,
    Preprocessor,
    SweepMotion,
    deskew,
    deskew_constant_velocity,
    range_mask,
    small_cluster_mask,
)

LIDAR = DATA / "lidar"


def _pose(rotvec: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


def _real(name: str) -> np.ndarray:
    path = LIDAR / name
    if not path.is_file():
        pytest.skip(f"real data absent: {path}")
    from fgquad.lidar.registration import load_points

    return load_points(path)


def _normals(points: np.ndarray) -> np.ndarray:
    from fgquad.lidar.open3d_loader import import_open3d

    o3d = import_open3d()
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=0.3, max_nn=20))
    return np.asarray(cloud.normals)


# ----------------------------------------------------------------------------- deskew


def test_deskew_matches_scipy_slerp_per_point(rng):
    poses_t = np.array([0.0, 0.03, 0.07, 0.1])
    poses = np.stack([_pose(rng.normal(size=3) * 0.3, rng.normal(size=3)) for _ in poses_t])
    points, times = rng.normal(size=(500, 3)) * 5, rng.uniform(0, 0.1, 500)
    t_ref = 0.05
    slerp = Slerp(poses_t, Rotation.from_matrix(poses[:, :3, :3]))
    trans = np.stack([np.interp(times, poses_t, poses[:, i, 3]) for i in range(3)], axis=1)
    world = slerp(times).apply(points) + trans
    ref_t = np.array([np.interp(t_ref, poses_t, poses[:, i, 3]) for i in range(3)])
    expected = slerp([t_ref]).inv().apply(world - ref_t)
    np.testing.assert_allclose(deskew(points, times, poses_t, poses, t_ref), expected, atol=1e-9)


def test_deskew_recovers_a_static_scene_seen_by_a_moving_sensor(rng):
    """Each point seen from the sensor pose at its own time; deskewed to the sweep end it is the
    scene seen from the end pose. The constant-velocity variant gets it from the relative motion."""
    world_T_start = _pose(np.array([0.0, 0.0, 0.2]), np.array([1.0, 2.0, 0.3]))
    start_T_end = _pose(np.array([0.01, -0.02, 0.25]), np.array([0.08, 0.02, 0.0]))  # 0.25 rad in 0.1 s: a fast turn
    duration = 0.1
    times = np.sort(rng.uniform(0, duration, 2000))
    world_points = rng.uniform(-8, 8, size=(2000, 3))
    steps = Rotation.from_matrix(start_T_end[:3, :3]).as_rotvec()
    seen = np.empty_like(world_points)
    for i, (t, w) in enumerate(zip(times, world_points)):  # the fabricator may loop; the code under test may not
        a = t / duration
        T = world_T_start @ _pose(a * steps, a * start_T_end[:3, 3])
        seen[i] = np.linalg.inv(T)[:3, :3] @ w + np.linalg.inv(T)[:3, 3]
    world_T_end = world_T_start @ start_T_end
    expected = world_points @ np.linalg.inv(world_T_end)[:3, :3].T + np.linalg.inv(world_T_end)[:3, 3]
    poses = np.stack([world_T_start, world_T_end])
    np.testing.assert_allclose(deskew(seen, times, np.array([0.0, duration]), poses, duration), expected, atol=1e-9)
    np.testing.assert_allclose(deskew_constant_velocity(seen, times, start_T_end, duration), expected, atol=1e-9)
    assert np.abs(seen - expected).max() > 0.5  # the skew was real


def test_deskew_rejects_times_outside_the_poses(rng):
    poses = np.stack([np.eye(4), np.eye(4)])
    with pytest.raises(LidarError, match="outside the poses"):
        deskew(rng.normal(size=(10, 3)), np.linspace(0, 0.2, 10), np.array([0.0, 0.1]), poses, 0.1)
    with pytest.raises(LidarError, match="point times"):
        deskew(rng.normal(size=(10, 3)), np.zeros(9), np.array([0.0, 0.1]), poses, 0.1)


# ----------------------------------------------------------------------------- steps


def test_range_mask_keeps_0_5_to_10_m():
    points = np.array([[0.2, 0, 0], [0.6, 0, 0], [0, 9.9, 0], [0, 0, 10.5], [6, 6, 6]])
    np.testing.assert_array_equal(range_mask(points, 0.5, 10.0), [False, True, True, False, False])


def test_config_rejects_unknown_keys_and_bad_ranges():
    with pytest.raises(ValidationError):
        LidarPreprocessConfig.model_validate({"clusters": {"min_pts": 30}})
    with pytest.raises(ValidationError):
        LidarPreprocessConfig.model_validate({"range_crop": {"min_range_m": 5, "max_range_m": 1}})


@pytest.mark.parametrize("method", ["patchworkpp", "ransac"])
def test_ground_on_the_real_room_takes_the_floor_and_no_wall(method):
    """PCL room scan1: floor at z ~ -1.3 m in the sensor frame, walls and a ceiling above."""
    points = _real("pcl_room_scan1.pcd")
    points = points[range_mask(points, 0.5, 10.0)]
    config = LidarPreprocessConfig.model_validate({"ground": {"method": method, "sensor_height_m": 1.3}}).ground
    ground = GroundSegmenter(config)(points)
    normals = _normals(points)
    floor_z = np.median(points[ground, 2])
    assert -1.4 < floor_z < -1.2
    assert ground.sum() > 8000
    vertical_normal = np.abs(normals[:, 2]) > np.cos(np.radians(30))  # floor-like surface
    assert vertical_normal[ground].mean() > 0.85
    wall = (np.abs(normals[:, 2]) < 0.3) & (points[:, 2] > floor_z + 0.3)
    assert wall.sum() > 10_000
    assert ground[wall].mean() < 0.01  # walls stay in the non-ground set
    high = points[:, 2] > floor_z + 1.5
    assert not ground[high].any()  # nothing a metre and a half above the floor is ground (the ceiling)


def test_ground_on_the_real_outdoor_scan():
    points = _real("small_gicp_source.ply")
    points = points[range_mask(points, 0.5, 10.0)]
    config = LidarPreprocessConfig.model_validate({"ground": {"sensor_height_m": 1.7}}).ground
    ground = GroundSegmenter(config)(points)
    normals = _normals(points)
    assert ground.mean() > 0.15
    assert (np.abs(normals[ground, 2]) > np.cos(np.radians(30))).mean() > 0.8  # measured 0.85: kerbs and verges
    assert (np.abs(normals[ground, 2]) < 0.3).mean() < 0.06  # wall-like: measured 0.04 (0.76 of the non-ground)
    assert np.percentile(points[ground, 2], 95) < -1.0


def test_cluster_filter_removes_isolated_points_and_keeps_structure(rng):
    points = _real("pcl_room_scan1.pcd")
    points = points[range_mask(points, 0.5, 10.0)]
    from scipy.spatial import cKDTree

    candidates = rng.uniform([-9, -6, -1.3], [9, 6, 1.6], size=(5000, 3))
    far, _ = cKDTree(points).query(candidates)
    outliers = candidates[far > 1.0][:25]
    assert len(outliers) == 25
    keep = small_cluster_mask(np.vstack([points, outliers]), 30, 0.25)
    assert not keep[len(points):].any()
    assert keep[: len(points)].mean() > 0.95


def test_preprocessor_records_each_step(rng):
    points = _real("small_gicp_source.ply")
    scan = Preprocessor(LidarPreprocessConfig.model_validate({"ground": {"sensor_height_m": 1.7}}))(points)
    assert list(scan.counts) == ["input", *STEPS] and list(scan.times_s) == list(STEPS)
    counts = [scan.counts[k] for k in ["input", *STEPS]]
    assert all(a >= b for a, b in pairwise(counts))
    assert scan.counts["range_crop"] < scan.counts["input"]  # the outdoor scan reaches past 10 m
    assert len(scan.points) == scan.counts["downsample"] < scan.counts["clusters"]
    assert len(scan.ground_points) == scan.counts["range_crop"] - scan.counts["ground"]
    assert np.linalg.norm(scan.points, axis=1).max() <= 10.0 + 1e-9


def test_preprocessor_deskews_a_point_cloud_with_times(rng):
    from fgquad.measurements import PointCloud

    points = rng.uniform(-5, 5, size=(3000, 3))
    times = rng.uniform(0, 0.1, 3000)
    poses = np.stack([np.eye(4), _pose(np.zeros(3), np.array([0.5, 0.0, 0.0]))])
    off = LidarPreprocessConfig.model_validate({"ground": {"enabled": False}, "clusters": {"enabled": False},
                                                "downsample": {"enabled": False}, "range_crop": {"enabled": False},
                                                "deskew": {"bin_s": 0.0}})
    cloud, motion = PointCloud(0.0, points, fields={"time": times}), SweepMotion(np.array([0.0, 0.1]), poses, 0.1)
    expected = points - np.array([0.5, 0, 0]) * (1 - times[:, None] / 0.1)
    np.testing.assert_allclose(Preprocessor(off)(cloud, motion).points, expected, atol=1e-12)
    binned = off.model_copy(update={"deskew": off.deskew.model_copy(update={"bin_s": 0.0005})})
    err = np.abs(Preprocessor(binned)(cloud, motion).points - expected).max()  # 5 m/s over half a bin at most
    assert 1e-6 < err <= 5.0 * 0.00025 + 1e-12
    unchanged = Preprocessor(off)(points)
    np.testing.assert_array_equal(unchanged.points, points)


def test_preprocessor_rejects_nan_points():
    with pytest.raises(LidarError, match="NaN"):
        Preprocessor()(np.array([[0.0, 1.0, np.nan], [1.0, 2.0, 3.0]]))


def test_binned_deskew_is_within_the_motion_over_half_a_bin(rng):
    """0.5 ms bins on a sensor turning at 2 rad/s and moving at 1 m/s: every point within
    2 rad/s x 0.25 ms x its range (+ 1 m/s x 0.25 ms) of the exact per-point deskew, and
    not equal to it (the bins are used)."""
    from fgquad.lidar.preprocess import deskew

    n = 28_800
    times = np.sort(rng.uniform(0.0, 0.1, n))
    points = rng.normal(size=(n, 3)) * 4.0
    poses_t = np.linspace(-0.01, 0.11, 49)
    poses = np.tile(np.eye(4), (len(poses_t), 1, 1))
    for k, t in enumerate(poses_t):
        c, s_ = np.cos(2.0 * t), np.sin(2.0 * t)
        poses[k, :3, :3] = [[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]]
        poses[k, :3, 3] = [1.0 * t, 0.0, 0.0]
    exact = deskew(points, times, poses_t, poses, 0.1)
    binned = deskew(points, times, poses_t, poses, 0.1, bin_s=0.0005)
    err = np.linalg.norm(binned - exact, axis=1)
    bound = 2.0 * 0.00025 * np.linalg.norm(points, axis=1) + 1.0 * 0.00025 + 1e-9
    assert np.all(err <= bound)
    assert err.max() > 1e-5


def test_binned_pose_kernel_matches_its_numpy_twin(rng: np.random.Generator) -> None:
    from fgquad.lidar.kernels import apply_binned_poses, apply_binned_poses_numpy

    n_bins = 7
    R_bins = Rotation.from_rotvec(rng.normal(size=(n_bins, 3))).as_matrix()
    t_bins = rng.normal(size=(n_bins, 3))
    points = rng.normal(size=(500, 3)) * 5.0
    which = rng.integers(0, n_bins, size=500)
    expected = apply_binned_poses_numpy(points, which, R_bins, t_bins)
    np.testing.assert_allclose(apply_binned_poses(points, which, R_bins, t_bins), expected, atol=1e-12)
    # a strided (N, 4) input's first three columns, as a PointCloud2 with padding gives them
    padded = np.hstack([points, rng.normal(size=(500, 1))])
    np.testing.assert_allclose(apply_binned_poses(padded[:, :3], which, R_bins, t_bins), expected, atol=1e-12)


def test_voxel_cluster_kernel_matches_its_numpy_twin(rng: np.random.Generator) -> None:
    """Blobs of every size around the origin (negative voxel indices too), chains that join only
    through a diagonal neighbour, and isolated voxels."""
    from fgquad.lidar.kernels import voxel_cluster_sizes, voxel_cluster_sizes_numpy

    centres = rng.uniform(-20, 20, size=(60, 3))
    sizes = rng.integers(1, 80, size=60)
    blobs = np.vstack([c + rng.normal(scale=0.3, size=(s, 3)) for c, s in zip(centres, sizes)])
    diagonal = np.arange(12)[:, None] * np.array([1.0, 1.0, 1.0]) * 0.25 + 30.0  # voxels touching at a corner
    points = np.vstack([blobs, diagonal, rng.uniform(-40, 40, size=(50, 3))])
    keys = np.floor(points / 0.25).astype(np.int64)
    expected = voxel_cluster_sizes_numpy(keys)
    np.testing.assert_array_equal(voxel_cluster_sizes(keys), expected)
    assert np.all(expected[len(blobs):len(blobs) + 12] == 12)  # the corner chain is one cluster
    assert len(np.unique(expected)) > 10
    assert len(voxel_cluster_sizes(np.zeros((0, 3), dtype=np.int64))) == 0


def test_range_crop_and_voxel_centroid_kernels_match_their_twins(rng: np.random.Generator) -> None:
    """The crop keeps the points in [min, max] in order; the centroids are open3d's, in another order
    (voxels of one point, of many, negative coordinates, a point exactly on the crop's bounds)."""
    from fgquad.lidar.kernels import range_crop, voxel_centroids
    from fgquad.lidar.preprocess import range_mask, voxel_downsample

    points = np.vstack([rng.uniform(-12, 12, size=(5000, 3)), rng.normal(scale=0.02, size=(400, 3)) + [3.0, -2.0, 0.5],
                        [[0.5, 0.0, 0.0], [0.0, -10.0, 0.0]]])
    np.testing.assert_array_equal(range_crop(points, 0.5, 10.0), points[range_mask(points, 0.5, 10.0)])
    for voxel in (0.1, 0.37):
        ours, open3d = voxel_centroids(points, voxel), voxel_downsample(points, voxel)
        assert len(ours) == len(open3d) < len(points)
        np.testing.assert_allclose(ours[np.lexsort(ours.T)], open3d[np.lexsort(open3d.T)], rtol=0.0, atol=1e-12)
    assert voxel_centroids(np.zeros((0, 3)), 0.1).shape == (0, 3) and range_crop(np.zeros((0, 3)), 0.5, 10.0).shape == (0, 3)


def test_interpolated_pose_kernel_matches_scipy_slerp(rng: np.random.Generator) -> None:
    """Slerp + linear position at times inside, at and between the pose times (uneven spacing, large turns)."""
    from fgquad.lidar.kernels import interpolated_poses, interpolated_poses_numpy

    poses_t = np.cumsum(rng.uniform(0.002, 0.02, size=12))
    # relative turns from 0 (the small-angle branch) through ~3 rad (the quaternion's trace-negative branches)
    turns = rng.normal(size=(11, 3))
    turns *= np.r_[0.0, 1e-9, 0.01, 0.3, 1.0, 2.0, 2.5, 2.8, 3.0, 3.1, 1.5][:, None] / np.linalg.norm(turns, axis=1, keepdims=True)
    rotations = [Rotation.from_rotvec(rng.normal(size=3))]
    for turn in turns:
        rotations.append(rotations[-1] * Rotation.from_rotvec(turn))
    rotations = np.stack([r.as_matrix() for r in rotations])
    positions = rng.normal(size=(12, 3))
    times = np.r_[poses_t, rng.uniform(poses_t[0], poses_t[-1], size=300)]
    R, p = interpolated_poses(times, poses_t, rotations, positions)
    R_np, p_np = interpolated_poses_numpy(times, poses_t, rotations, positions)
    np.testing.assert_allclose(R, R_np, atol=1e-12)
    np.testing.assert_allclose(p, p_np, atol=1e-12)
    np.testing.assert_allclose(R[:12], rotations, atol=1e-12)
