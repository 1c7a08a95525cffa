"""LiDAR speed: per-step preprocessing times and NDT / GICP scan-to-map times (p50 / p99).

A VLP-16-sized scan (16 rings from -15 to +15 deg, 1800 azimuths: 28 800 rays) is ray-cast with
open3d's RaycastingScene into a simple room (12 x 8 x 3 m, four pillars, two boxes) from a
sensor 0.45 m above the floor, at poses along a path; the map is the room's surface sampled
every ~5 cm plus 1 cm noise. Each scan is preprocessed and registered to the map cropped around the truth,
from the truth perturbed by ~5 cm and ~1 deg (an IMU prediction's error). Target on this
2-core machine: preprocessing + NDT p50 <= 15 ms, p99 <= 40 ms.

    python benchmarks/lidar_speed.py [--scans 40]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.spatial.transform import Rotation

from fgquad.lidar.config import LidarPreprocessConfig, RegistrationConfig
from fgquad.lidar.open3d_loader import import_open3d
from fgquad.lidar.preprocess import STEPS, Preprocessor
from fgquad.lidar.registration import PointMap, register


def room_mesh():
    o3d = import_open3d()
    parts = []
    for size, centre in [((12.0, 8.0, 0.1), (0, 0, -0.05)), ((12.0, 8.0, 0.1), (0, 0, 3.05)),
                         ((0.1, 8.0, 3.0), (-6.05, 0, 1.5)), ((0.1, 8.0, 3.0), (6.05, 0, 1.5)),
                         ((12.0, 0.1, 3.0), (0, -4.05, 1.5)), ((12.0, 0.1, 3.0), (0, 4.05, 1.5)),
                         ((0.4, 0.4, 3.0), (-3, -2, 1.5)), ((0.4, 0.4, 3.0), (3, -2, 1.5)),
                         ((0.4, 0.4, 3.0), (-3, 2, 1.5)), ((0.4, 0.4, 3.0), (3, 2, 1.5)),
                         ((1.0, 0.6, 0.8), (1.0, 3.0, 0.4)), ((0.8, 0.8, 1.2), (-4.5, -3.0, 0.6))]:
        box = o3d.geometry.TriangleMesh.create_box(*size)
        box.translate(np.asarray(centre) - np.asarray(size) / 2)
        parts.append(box)
    mesh = parts[0]
    for p in parts[1:]:
        mesh += p
    return mesh


def vlp16_rays(world_T_lidar: np.ndarray) -> np.ndarray:
    elevation = np.radians(np.linspace(-15, 15, 16))
    azimuth = np.radians(np.arange(1800) * 0.2)
    el, az = np.meshgrid(elevation, azimuth, indexing="ij")
    directions = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1).reshape(-1, 3)
    world_dirs = directions @ world_T_lidar[:3, :3].T
    origins = np.broadcast_to(world_T_lidar[:3, 3], world_dirs.shape)
    return np.hstack([origins, world_dirs]).astype(np.float32)


def pose(x: float, y: float, yaw: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", yaw).as_matrix()
    T[:3, 3] = [x, y, 0.45]
    return T


def scans(n: int, rng: np.random.Generator) -> tuple[list[np.ndarray], list[np.ndarray], PointMap]:
    o3d = import_open3d()
    mesh = room_mesh()
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    clouds, poses = [], []
    for k in range(n):
        s = k / max(n - 1, 1)
        T = pose(-4.0 + 8.0 * s, -0.8 + 0.6 * np.sin(3 * s), 0.4 * np.sin(2 * np.pi * s))
        hit = scene.cast_rays(o3d.core.Tensor(vlp16_rays(T)))
        depth = hit["t_hit"].numpy()
        rays = vlp16_rays(T)
        ok = np.isfinite(depth)
        world = rays[ok, :3] + rays[ok, 3:] * depth[ok, None]
        world += rng.normal(scale=0.01, size=world.shape)  # ~1 cm range noise, like a VLP-16
        lidar = (world - T[:3, 3]) @ T[:3, :3]
        clouds.append(lidar)
        poses.append(T)
    o3d.utility.random.seed(0)
    surface = np.asarray(mesh.sample_points_uniformly(number_of_points=400_000).points)
    surface += rng.normal(scale=0.01, size=surface.shape)  # a map built from scans is as noisy as they are
    return clouds, poses, PointMap(surface, voxel_m=0.1)


def percentiles(values: list[float]) -> str:
    ms = np.asarray(values) * 1000
    return f"p50 {np.percentile(ms, 50):7.2f} ms   p99 {np.percentile(ms, 99):7.2f} ms"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scans", type=int, default=40)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    clouds, poses, world_map = scans(args.scans, rng)
    preprocess = Preprocessor(LidarPreprocessConfig.model_validate({"ground": {"sensor_height_m": 0.45}}))
    configs = {"ndt": RegistrationConfig(), "gicp": RegistrationConfig(),
               "gicp(open3d)": RegistrationConfig.model_validate({"gicp": {"backend": "open3d"}})}
    steps: dict[str, list[float]] = {s: [] for s in STEPS}
    timing: dict[str, list[float]] = {"preprocess": [], "crop": [], **{m: [] for m in configs}}
    errors: dict[str, list[tuple[float, float]]] = {m: [] for m in configs}
    counts = []
    for cloud, T in zip(clouds, poses):
        t0 = time.perf_counter()
        scan = preprocess(cloud)
        timing["preprocess"].append(time.perf_counter() - t0)
        for s in STEPS:
            steps[s].append(scan.times_s[s])
        counts.append(scan.counts)
        t0 = time.perf_counter()
        local = world_map.crop(T[:3, 3], 12.0)  # a fresh crop per scan: each method builds its target structures
        timing["crop"].append(time.perf_counter() - t0)
        guess = T @ np.block([[Rotation.from_rotvec(rng.normal(scale=np.radians(1.0), size=3)).as_matrix(),
                               rng.normal(scale=0.05, size=(3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]])
        for name, config in configs.items():
            result = register(scan.points, local, guess, name.split("(")[0], config)
            timing[name].append(result.time_s)
            delta = np.linalg.inv(T) @ result.target_T_source
            errors[name].append((np.linalg.norm(delta[:3, 3]),
                                 np.degrees(np.linalg.norm(Rotation.from_matrix(delta[:3, :3]).as_rotvec()))))
    mean_counts = {k: int(np.mean([c[k] for c in counts])) for k in counts[0]}
    print(f"{args.scans} ray-cast VLP-16 scans; mean points after each step: {mean_counts}")
    print(f"map: {len(world_map)} points; crop radius 12 m")
    for s in STEPS:
        print(f"  {s:<12} {percentiles(steps[s])}")
    for name in ["preprocess", "crop", *configs]:
        print(f"{name:<14} {percentiles(timing[name])}")
    for name in configs:
        e = np.asarray(errors[name])
        print(f"{name:<14} error vs truth: median {100 * np.median(e[:, 0]):.2f} cm / {np.median(e[:, 1]):.3f} deg, "
              f"max {100 * e[:, 0].max():.2f} cm / {e[:, 1].max():.3f} deg")
    total = np.asarray(timing["preprocess"]) + np.asarray(timing["ndt"])
    print(f"preprocess + ndt {percentiles(list(total))}   (target p50 <= 15 ms, p99 <= 40 ms)")


if __name__ == "__main__":
    main()
