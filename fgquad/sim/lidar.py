"""A simulated spinning multi-beam LiDAR (default: Velodyne VLP-16) ray-cast into a :class:`World`.

Every ray is cast at its own firing time from the true LiDAR pose at that time,
world_T_lidar(t) = world_T_base(t) base_T_lidar, so a scan taken while moving carries
the motion distortion a real one does. A point is reported as the raw driver gives it:
in the LiDAR frame at its own measurement time, with ``time`` [s] since the sweep start
(the scan's stamp). Per sweep the base trajectory is evaluated at all ray times in one
call and all rays are cast in one ``cast_rays`` call.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from fgquad.config import SimLidarConfig
from fgquad.errors import ConfigError
from fgquad.lidar.open3d_loader import import_open3d
from fgquad.measurements import PointCloud
from fgquad.sim.motion import BaseMotion
from fgquad.sim.world import World

DIFFUSE_FULL_SCALE = 100.0  # VLP-16 calibrated reflectivity: 0-100 for diffuse surfaces (101-255: retro-reflectors)


class Trajectory(Protocol):
    def evaluate(self, t: np.ndarray) -> BaseMotion: ...


def firing_order(rings: int) -> np.ndarray:
    """Ring index of each laser in firing order: the VLP-16's interleave (bottom half and top half alternating)."""
    half = (rings + 1) // 2
    order = np.empty(rings, dtype=int)
    order[0::2] = np.arange(half)
    order[1::2] = np.arange(half, rings)
    return order


class SpinningLidar:
    """A spinning LiDAR: its firing pattern in its own frame and a ray caster.

    Args:
        elevations_rad: beam elevations, lowest first (index = ring).
        azimuth_step_rad: head rotation per firing cycle [rad].
        rate_hz: sweeps per second.
        start_azimuth_rad: azimuth of the first firing of a sweep [rad] (x forward, y left).
        firing_interval_s: time between two lasers within a firing cycle [s].
        range_noise_m: range noise standard deviation [m].
        min_range_m, max_range_m: returns outside are dropped [m].
        dropout_probability: chance a return is lost.
        intensity_noise: intensity noise standard deviation.
        base_T_lidar: the mount (4x4).
    """

    def __init__(
        self,
        elevations_rad: np.ndarray,
        azimuth_step_rad: float,
        rate_hz: float,
        start_azimuth_rad: float,
        firing_interval_s: float,
        range_noise_m: float,
        min_range_m: float,
        max_range_m: float,
        dropout_probability: float,
        intensity_noise: float,
        base_T_lidar: np.ndarray,
    ) -> None:
        self.rate_hz = float(rate_hz)
        self.range_noise_m = float(range_noise_m)
        self.min_range_m, self.max_range_m = float(min_range_m), float(max_range_m)
        self.dropout_probability = float(dropout_probability)
        self.intensity_noise = float(intensity_noise)
        self.base_R_lidar = np.asarray(base_T_lidar, float)[:3, :3].copy()
        self.base_p_lidar = np.asarray(base_T_lidar, float)[:3, 3].copy()
        elevations = np.asarray(elevations_rad, float)
        rings = len(elevations)
        columns = round(2.0 * np.pi / azimuth_step_rad)
        cycle_s = 1.0 / (self.rate_hz * columns)
        if rings * firing_interval_s > cycle_s:
            raise ConfigError(f"sim.lidar: {rings} lasers {firing_interval_s} s apart do not fit a firing cycle of {cycle_s:.3g} s")
        # the pattern: column by column, lasers in firing order within a column
        ring = np.tile(firing_order(rings), columns)
        self.time_offsets_s = (np.repeat(np.arange(columns), rings) * cycle_s + np.tile(np.arange(rings), columns) * firing_interval_s)
        azimuth = start_azimuth_rad - 2.0 * np.pi * self.rate_hz * self.time_offsets_s  # clockwise, turning continuously
        el = elevations[ring]
        self.lidar_directions = np.stack([np.cos(el) * np.cos(azimuth), np.cos(el) * np.sin(azimuth), np.sin(el)], axis=1)
        self.ring = ring.astype(np.uint16)

    @property
    def rays_per_sweep(self) -> int:
        return len(self.ring)

    def sweep_starts(self, duration_s: float) -> np.ndarray:
        """Start times of the sweeps that end within the log, the first at 1/rate.

        (A sweep at 0 would carry a zero header stamp, which the log reader takes as missing.)
        """
        n = int(np.floor(duration_s * self.rate_hz + 1e-6))
        return np.arange(1, n) / self.rate_hz

    def scan(self, world: World, base: Trajectory, start_s: float, rng: np.random.Generator, frame_id: str = "lidar") -> PointCloud:
        """One sweep from ``start_s``: cast every ray from the true pose at its time.

        Returns:
            The scan stamped ``start_s``: (N, 3) float32 points [m] in the LiDAR frame at
            each point's own time; fields ``intensity`` (float32, 0-255), ``ring``
            (uint16, 0 = the lowest beam) and ``time`` (float32 [s] since the stamp).

        The draws per sweep are fixed (range noise, dropout, intensity noise for every
        ray, hit or not), so the random stream does not depend on the world.
        """
        o3d = import_open3d()
        n = self.rays_per_sweep
        # 1. true LiDAR pose at each ray's time
        t = start_s + self.time_offsets_s
        motion = base.evaluate(t)
        world_R_lidar = motion.world_R_base @ self.base_R_lidar
        world_p_lidar = motion.world_p_base + motion.world_R_base @ self.base_p_lidar
        world_d = np.einsum("nij,nj->ni", world_R_lidar, self.lidar_directions)
        # 2. cast all rays at once
        rays = np.concatenate([world_p_lidar, world_d], axis=1).astype(np.float32)
        hit = world.scene.cast_rays(o3d.core.Tensor(rays))
        r_true = hit["t_hit"].numpy().astype(float)
        # 3. noise, dropout and range gates
        r = r_true + self.range_noise_m * rng.standard_normal(n)
        lost = rng.random(n) < self.dropout_probability
        i_noise = self.intensity_noise * rng.standard_normal(n)
        keep = np.isfinite(r_true) & ~lost & (r >= self.min_range_m) & (r <= self.max_range_m)
        # 4. intensity: Lambertian, reflectivity times the cosine of the incidence angle
        tri = hit["primitive_ids"].numpy()[keep].astype(np.int64)
        normals = hit["primitive_normals"].numpy()[keep].astype(float)
        cos_inc = np.abs(np.einsum("ni,ni->n", normals, world_d[keep]))
        intensity = np.clip(DIFFUSE_FULL_SCALE * world.mesh.reflectivity[tri] * cos_inc + i_noise[keep], 0.0, 255.0)
        points = self.lidar_directions[keep] * r[keep, None]
        fields = {"intensity": intensity.astype(np.float32), "ring": self.ring[keep], "time": self.time_offsets_s[keep].astype(np.float32)}
        return PointCloud(float(start_s), points.astype(np.float32), frame_id, fields)


def make_lidar(cfg: SimLidarConfig, base_T_lidar: np.ndarray) -> SpinningLidar:
    """A :class:`SpinningLidar` from the config and the robot's mount."""
    return SpinningLidar(
        elevations_rad=np.deg2rad(np.linspace(cfg.elevation_min_deg, cfg.elevation_max_deg, cfg.rings)),
        azimuth_step_rad=np.deg2rad(cfg.azimuth_step_deg),
        rate_hz=cfg.rate_hz,
        start_azimuth_rad=np.deg2rad(cfg.start_azimuth_deg),
        firing_interval_s=cfg.firing_interval_s,
        range_noise_m=cfg.range_noise_m,
        min_range_m=cfg.min_range_m,
        max_range_m=cfg.max_range_m,
        dropout_probability=cfg.dropout_probability,
        intensity_noise=cfg.intensity_noise,
        base_T_lidar=base_T_lidar,
    )
