"""How good a prior map is: its points' distance to the simulated world's true surfaces, and its
rigid offset from the world (GICP of the map onto a dense sample of the surfaces).

    python benchmarks/lidar_map_quality.py map.ply --scenario configs/scenarios/lidar_mapping.yaml

The map is in the mapping run's world frame, whose origin is that run's start on the floor
(``--start x y``, lidar_mapping: 0 -3): a point p of the map is p + start in the sim world.
"""

from __future__ import annotations

import argparse

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("map")
    ap.add_argument("--scenario", required=True)
    ap.add_argument("--start", type=float, nargs=2, default=[0.0, -3.0])
    args = ap.parse_args()

    import gtsam

    from fgquad.config import load_config
    from fgquad.lidar.registration import PointMap, load_points, register
    from fgquad.sim.world import build_world

    world = build_world(load_config(args.scenario).sim.world)
    points = load_points(args.map)
    T0 = np.eye(4)
    T0[:2, 3] = args.start
    d = world.distance(points @ T0[:3, :3].T + T0[:3, 3])
    ref, _ = world.sample_surface(1_000_000, np.random.default_rng(0))
    r = register(points[::3], PointMap(ref, 0.1), T0, "gicp")
    xi = np.asarray(gtsam.Pose3.Logmap(gtsam.Pose3(np.linalg.inv(T0) @ r.target_T_source)))
    p50, p90, p99 = np.percentile(d, [50, 90, 99]) * 100
    print(f"{args.map}: {len(points)} points; distance to the true surfaces p50 {p50:.1f} cm, p90 {p90:.1f} cm, p99 {p99:.1f} cm; "
          f"rigid offset roll/pitch/yaw {np.rad2deg(xi[0]):.3f} / {np.rad2deg(xi[1]):.3f} / {np.rad2deg(xi[2]):.3f} deg, "
          f"translation {xi[3] * 100:.1f} / {xi[4] * 100:.1f} / {xi[5] * 100:.1f} cm")


if __name__ == "__main__":
    main()
