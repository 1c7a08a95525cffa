"""Scan-to-map registration error against the truth on a simulated log, and how honest its covariance is.

For every k-th scan of a simulated LiDAR log: deskew with the true motion (to measure the
registration alone), preprocess, register against a reference map sampled from the world's
surfaces, from the true pose perturbed by (--offset-m, --offset-deg); report the error
against the true pose (translation, rotation) per method, and the NEES of the Hessian
covariance (mean 6 when it is honest).

``--visible-map`` keeps only the surface samples within 5 cm of a scan point (every 5th scan,
deskewed with the truth), as a map built from scans would: the world's surfaces also hold the
hidden outer faces of its 0.2 m walls, which a 1 m NDT cell averages with the inner ones
(docs/lidar_speed.md).

    python benchmarks/lidar_registration_accuracy.py L.mcap --scenario configs/scenarios/lidar_room.yaml
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("log")
    ap.add_argument("--scenario", required=True)
    ap.add_argument("--every", type=int, default=10)
    ap.add_argument("--offset-m", type=float, default=0.05)
    ap.add_argument("--offset-deg", type=float, default=1.0)
    ap.add_argument("--methods", default="ndt,gicp")
    ap.add_argument("--map", help="a prior map (PLY/PCD) in the log's world frame instead of the world's surfaces")
    ap.add_argument("--visible-map", action="store_true", help="only the surfaces the scans see (module docstring)")
    ap.add_argument("--map-offset", type=float, nargs=3, default=[0.0, 0.0, 0.0], help="world_p of the map's origin")
    args = ap.parse_args()

    import gtsam
    from lidar_speed import (  # the same truth as the speed benchmark (this folder)
        sweep_motion,
        true_lidar_motion,
    )
    from scipy.spatial import cKDTree

    from fgquad.config import load_config
    from fgquad.lidar.preprocess import Preprocessor, deskew, voxel_downsample
    from fgquad.lidar.registration import PointMap, register
    from fgquad.robot import load_robot
    from fgquad.sim.world import build_world

    cfg = load_config(args.scenario)
    robot = load_robot(cfg.robot)
    world = build_world(cfg.sim.world)
    pts, _ = world.sample_surface(2_000_000, np.random.default_rng(0))
    ref = None if args.visible_map else PointMap(pts, cfg.lidar.registration.map_voxel_m)
    clouds, world_T_lidar = true_lidar_motion(args.log, cfg, robot)
    if args.visible_map:
        seen = []
        for cloud in clouds[::5]:
            motion = sweep_motion(cloud, world_T_lidar)
            poses = motion.world_T_lidar
            local = deskew(cloud.points_xyz, cloud.fields["time"], motion.poses_t, poses, motion.t_ref)
            seen.append(voxel_downsample(local @ poses[-1][:3, :3].T + poses[-1][:3, 3], 0.05))
        near, _ = cKDTree(np.vstack(seen)).query(pts, distance_upper_bound=0.05)
        ref = PointMap(pts[np.isfinite(near)], cfg.lidar.registration.map_voxel_m)
        print(f"visible map: {len(ref)} map points")
    pre = Preprocessor(cfg.lidar.preprocess)
    crop: list = []  # (centre, map) cropped again after a third of the radius, as the front end does
    rng = np.random.default_rng(1)
    rows: dict[str, list] = {m: [] for m in args.methods.split(",")}
    for cloud in clouds[5 :: args.every]:
        motion = sweep_motion(cloud, world_T_lidar)
        scan = pre(cloud, motion)
        true = motion.world_T_lidar[-1]
        d = np.r_[rng.normal(size=3) * np.deg2rad(args.offset_deg) / np.sqrt(3), rng.normal(size=3) * args.offset_m / np.sqrt(3)]
        guess = true @ gtsam.Pose3.Expmap(d).matrix()
        radius = cfg.lidar.map_crop_radius_m
        if not crop or np.linalg.norm(guess[:3, 3] - crop[0]) > radius / 3.0:
            crop[:] = [guess[:3, 3].copy(), ref.crop(guess[:3, 3], radius)]
        local = crop[1]
        for method, out in rows.items():
            t0 = time.perf_counter()
            r = register(scan.points, local, guess, method, cfg.lidar.registration)
            dt = time.perf_counter() - t0
            xi = np.asarray(gtsam.Pose3.Logmap(gtsam.Pose3(np.linalg.inv(true) @ r.target_T_source)))
            nees = float(xi @ np.linalg.solve(r.covariance, xi)) if r.converged else np.nan
            out.append((np.linalg.norm(xi[3:]), np.rad2deg(np.linalg.norm(xi[:3])), nees, r.fitness, dt, len(scan.points)))
    for method, r in rows.items():
        a = np.array(r)
        print(f"{method}: {len(a)} scans, {a[:, 5].mean():.0f} points; translation error p50 {np.median(a[:, 0]) * 100:.2f} cm, "
              f"max {a[:, 0].max() * 100:.2f} cm; rotation p50 {np.median(a[:, 1]):.3f} deg, max {a[:, 1].max():.3f} deg; "
              f"NEES mean {np.nanmean(a[:, 2]):.1f} (6 if honest); fitness p50 {np.median(a[:, 3]):.2f}; "
              f"time p50 {np.median(a[:, 4]) * 1e3:.1f} ms")


if __name__ == "__main__":
    main()
