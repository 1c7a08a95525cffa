"""Peer: KISS-ICP's own LiDAR-only odometry, scored like the other estimators.

Each ``/points`` scan goes to ``KissICP.register_frame`` as it is, with its per-point times
normalised to [0, 1] for KISS-ICP's constant-velocity deskew (which refers the scan to the
middle of the sweep, ``mid_pose_timestamp = 0.5`` in its C++ preprocessing). Nothing else
of the log is used: no IMU, no legs. The output, one per scan at the sweep's middle, is
the base pose in the frame of the base at the first scan:
``world_T_base = base_T_lidar · odom_T_lidar · lidar_T_base``.
"""

from __future__ import annotations

from collections import Counter
from typing import TYPE_CHECKING, Any

import numpy as np

from fgquad.estimators.base import StateEstimate, register
from fgquad.geometry import quat_xyzw_from_matrix
from fgquad.measurements import Measurement, PointCloud

if TYPE_CHECKING:
    from fgquad.config import FgquadConfig
    from fgquad.estimators.context import BuildContext
    from fgquad.robot import RobotModel


class KissIcpPeer:
    """KISS-ICP LiDAR odometry (its defaults, the voxel size from the maximum range, as its pipeline does).

    Args:
        base_T_lidar: (4, 4) the LiDAR mount.
        max_range_m, min_range_m: KISS-ICP's range limits [m]; 30 m indoors (its 100 m default
            makes 1 m voxels, too coarse for a room: 41 cm ATE on lidar_room).
        deskew: KISS-ICP's constant-velocity deskew (needs per-point times).
    """

    name = "kiss_icp"

    def __init__(self, base_T_lidar: np.ndarray, max_range_m: float = 30.0, min_range_m: float = 0.5, deskew: bool = True) -> None:
        from kiss_icp.config import KISSConfig
        from kiss_icp.kiss_icp import KissICP

        config = KISSConfig()
        config.data.max_range, config.data.min_range, config.data.deskew = max_range_m, min_range_m, deskew
        config.mapping.voxel_size = max_range_m / 100.0
        self.kiss = KissICP(config)
        self.base_T_lidar = np.asarray(base_T_lidar, float)
        self.lidar_T_base = np.linalg.inv(self.base_T_lidar)
        self._previous: tuple[float, np.ndarray] | None = None
        self._counters: Counter[str] = Counter()

    def process(self, m: Measurement) -> StateEstimate | None:
        if not isinstance(m, PointCloud):
            return None
        points = np.asarray(m.points_xyz, dtype=np.float64)
        if len(points) < 100:
            self._counters["scans_skipped"] += 1
            return None
        times = m.fields.get("time")
        if times is not None and len(times) == len(points):
            t = np.asarray(times, dtype=np.float64)
            span = float(t.max() - t.min())
            stamps = (t - t.min()) / span if span > 0 else np.full(len(t), 0.5)
            stamp_s = m.stamp_s + float(t.min()) + 0.5 * span
        else:
            stamps, stamp_s = np.full(len(points), 0.5), m.stamp_s
        self.kiss.register_frame(points, stamps)
        self._counters["scans"] += 1
        T = self.base_T_lidar @ self.kiss.last_pose @ self.lidar_T_base
        velocity = np.zeros(3)
        if self._previous is not None and stamp_s > self._previous[0]:
            velocity = (T[:3, 3] - self._previous[1]) / (stamp_s - self._previous[0])
        self._previous = (stamp_s, T[:3, 3].copy())
        return StateEstimate(stamp_s, T[:3, 3].copy(), quat_xyzw_from_matrix(T[:3, :3]), velocity)

    def summary(self) -> dict[str, Any]:
        return dict(self._counters)


@register("kiss_icp", order=80, requires=("points",))
def make_kiss_icp(config: FgquadConfig, robot: RobotModel, context: BuildContext) -> KissIcpPeer:
    """Factory: KISS-ICP on the raw scans."""
    return KissIcpPeer(robot.base_T_lidar)
