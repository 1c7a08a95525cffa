"""How degenerate scan-to-map registration is, per scene: the translation information's eigenvalue ratio.

For every k-th scan of a simulated log (deskewed with the true motion), GICP against a map
from the true pose, then the translation block of the point-to-plane Hessian with the
rotation marginalised (its Schur complement) and the ratio of its smallest to its largest
eigenvalue: ~1 when walls face every way, ~0 along a plain corridor. Prints its
percentiles and the along-direction sigma over the run; ``covariance.degeneracy_ratio`` is
chosen between the scenes (fgquad/lidar/config.py).

    python benchmarks/lidar_degeneracy.py C.mcap --scenario configs/scenarios/corridor.yaml --map cmap.ply
    python benchmarks/lidar_degeneracy.py L.mcap --scenario configs/scenarios/lidar_room.yaml
"""

from __future__ import annotations

import argparse

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("log")
    ap.add_argument("--scenario", required=True)
    ap.add_argument("--map", help="a map in the log's world frame (default: the world's surfaces)")
    ap.add_argument("--every", type=int, default=20)
    args = ap.parse_args()

    from lidar_speed import load_scans  # this folder

    from fgquad.config import load_config
    from fgquad.lidar.preprocess import Preprocessor
    from fgquad.lidar.registration import PointMap, load_map, register
    from fgquad.robot import load_robot
    from fgquad.sim.world import build_world

    cfg = load_config(args.scenario)
    robot = load_robot(cfg.robot)
    r = cfg.lidar.registration
    if args.map:
        point_map = load_map(args.map, r)
    else:
        points, _ = build_world(cfg.sim.world).sample_surface(2_000_000, np.random.default_rng(0))
        point_map = PointMap(points, r.map_voxel_m, r.normal_radius_m, r.normal_max_nn)
    no_removal = r.model_copy(update={"covariance": r.covariance.model_copy(update={"degeneracy_ratio": 0.0})})
    preprocessor = Preprocessor(cfg.lidar.preprocess)
    ratios, degenerate = [], 0
    for k, (cloud, motion, world_T_lidar) in enumerate(load_scans(args.log, cfg, robot, args.every)):
        points = preprocessor(cloud, motion).points
        result = register(points, point_map, world_T_lidar, "gicp", no_removal)
        H = np.linalg.inv(result.covariance / r.covariance.scale)
        info_t = H[3:, 3:] - H[3:, :3] @ np.linalg.solve(H[:3, :3], H[3:, :3].T)
        values = np.linalg.eigvalsh(info_t)
        ratios.append(values[0] / values[-1])
        degenerate += ratios[-1] < r.covariance.degeneracy_ratio
        if k % 5 == 0:
            print(f"t {cloud.stamp_s:6.1f} s  x {world_T_lidar[0, 3]:6.2f} m  ratio {ratios[-1]:.4f}  "
                  f"weakest sigma {1e3 / np.sqrt(values[0]):6.1f} mm  strongest {1e3 / np.sqrt(values[-1]):5.2f} mm")
    p = np.percentile(ratios, [0, 1, 50, 99, 100])
    print(f"{len(ratios)} scans: ratio min {p[0]:.4f}, p1 {p[1]:.4f}, p50 {p[2]:.4f}, p99 {p[3]:.4f}, max {p[4]:.4f}; "
          f"{degenerate} below degeneracy_ratio {r.covariance.degeneracy_ratio}")


if __name__ == "__main__":
    main()
