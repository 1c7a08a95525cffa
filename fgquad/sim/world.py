"""The simulator's 3D world: triangle meshes of primitives (or a mesh file) for ray casting.

``build_world(config)`` turns a :class:`SimWorldConfig` into a :class:`World`: one
triangle soup with a reflectivity per triangle, an ``open3d.t.geometry.RaycastingScene``
over it, and ``sample_surface`` for reference point clouds. Primitive meshes are built
here in numpy (open3d only reads mesh files and casts rays), so the world is the same
triangles on every machine.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fgquad.config import (
    BoxConfig,
    CylinderConfig,
    FloorConfig,
    RampConfig,
    SimWorldConfig,
    WallConfig,
)
from fgquad.errors import ConfigError
from fgquad.lidar.open3d_loader import import_open3d

log = logging.getLogger(__name__)

CYLINDER_SEGMENTS = 48  # facets around a pillar: 2 mm chord error at r = 0.3 m, far below the 3 cm range noise

# unit cube [-0.5, 0.5]^3: 8 corners, 12 outward-wound triangles
_CUBE_V = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
_CUBE_F = np.array(
    [
        [0, 1, 3], [0, 3, 2],  # x = -0.5
        [4, 6, 7], [4, 7, 5],  # x = +0.5
        [0, 4, 5], [0, 5, 1],  # y = -0.5
        [2, 3, 7], [2, 7, 6],  # y = +0.5
        [0, 2, 6], [0, 6, 4],  # z = -0.5
        [1, 5, 7], [1, 7, 3],  # z = +0.5
    ]
)  # fmt: skip


@dataclass
class Mesh:
    """A triangle soup: (V, 3) vertices [m], (T, 3) vertex indices, (T,) reflectivity in [0, 1]."""

    vertices: np.ndarray
    triangles: np.ndarray
    reflectivity: np.ndarray

    @staticmethod
    def concatenate(parts: list[Mesh]) -> Mesh:
        offsets = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
        return Mesh(
            np.concatenate([p.vertices for p in parts]).astype(float),
            np.concatenate([p.triangles + o for p, o in zip(parts, offsets)]).astype(np.int64),
            np.concatenate([p.reflectivity for p in parts]).astype(float),
        )


def _rz(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _box(center: np.ndarray, size: np.ndarray, yaw: float, reflectivity: float) -> Mesh:
    vertices = (_CUBE_V * size) @ _rz(yaw).T + center
    return Mesh(vertices, _CUBE_F.copy(), np.full(len(_CUBE_F), reflectivity))


def _wall(cfg: WallConfig) -> Mesh:
    a, b = np.asarray(cfg.start_xy, float), np.asarray(cfg.end_xy, float)
    d = b - a
    length = float(np.hypot(*d))
    if length == 0.0:
        raise ConfigError("sim.world: a wall needs distinct start_xy and end_xy")
    mid = 0.5 * (a + b)
    return _box(np.array([mid[0], mid[1], 0.5 * cfg.height_m]), np.array([length, cfg.thickness_m, cfg.height_m]), float(np.arctan2(d[1], d[0])), cfg.reflectivity)


def _floor(cfg: FloorConfig) -> Mesh:
    cx, cy = cfg.center_xy
    hx, hy = 0.5 * cfg.size_xy[0], 0.5 * cfg.size_xy[1]
    v = np.array([[cx - hx, cy - hy, cfg.z_m], [cx + hx, cy - hy, cfg.z_m], [cx + hx, cy + hy, cfg.z_m], [cx - hx, cy + hy, cfg.z_m]])
    f = np.array([[0, 1, 2], [0, 2, 3]]) if cfg.kind == "floor" else np.array([[0, 2, 1], [0, 3, 2]])  # a ceiling faces down
    return Mesh(v, f, np.full(2, cfg.reflectivity))


def _cylinder(cfg: CylinderConfig) -> Mesh:
    n = CYLINDER_SEGMENTS
    a = 2.0 * np.pi * np.arange(n) / n
    ring = np.stack([cfg.center_xy[0] + cfg.radius_m * np.cos(a), cfg.center_xy[1] + cfg.radius_m * np.sin(a)], axis=1)
    z0, z1 = cfg.z0_m, cfg.z0_m + cfg.height_m
    v = np.vstack([np.c_[ring, np.full(n, z0)], np.c_[ring, np.full(n, z1)], [[*cfg.center_xy, z0], [*cfg.center_xy, z1]]])
    i = np.arange(n)
    j = (i + 1) % n
    sides = np.vstack([np.stack([i, j, j + n], 1), np.stack([i, j + n, i + n], 1)])
    caps = np.vstack([np.stack([np.full(n, 2 * n), j, i], 1), np.stack([np.full(n, 2 * n + 1), i + n, j + n], 1)])
    f = np.vstack([sides, caps])
    return Mesh(v, f, np.full(len(f), cfg.reflectivity))


def _ramp(cfg: RampConfig) -> Mesh:
    hx, hy = 0.5 * cfg.size_xy[0], 0.5 * cfg.size_xy[1]
    h = cfg.rise_m
    # wedge: bottom rectangle, top edge at +x raised by h
    v = np.array([[-hx, -hy, 0], [hx, -hy, 0], [hx, hy, 0], [-hx, hy, 0], [hx, -hy, h], [hx, hy, h]], float)
    f = np.array([[0, 2, 1], [0, 3, 2], [0, 4, 5], [0, 5, 3], [1, 2, 5], [1, 5, 4], [0, 1, 4], [3, 5, 2]])
    v = v @ _rz(cfg.yaw_rad).T + np.array([cfg.center_xy[0], cfg.center_xy[1], 0.0])
    return Mesh(v, f, np.full(len(f), cfg.reflectivity))


def _primitive(cfg: Any) -> Mesh:
    if isinstance(cfg, WallConfig):
        return _wall(cfg)
    if isinstance(cfg, FloorConfig):
        return _floor(cfg)
    if isinstance(cfg, BoxConfig):
        return _box(np.asarray(cfg.center, float), np.asarray(cfg.size, float), cfg.yaw_rad, cfg.reflectivity)
    if isinstance(cfg, CylinderConfig):
        return _cylinder(cfg)
    if isinstance(cfg, RampConfig):
        return _ramp(cfg)
    raise ConfigError(f"sim.world: unknown primitive {type(cfg).__name__}")


def _read_mesh(path: str, reflectivity: float) -> Mesh:
    o3d = import_open3d()
    if not Path(path).is_file():
        raise ConfigError(f"sim.world.mesh: no such file {path}")
    mesh = o3d.io.read_triangle_mesh(path)
    v, f = np.asarray(mesh.vertices, float), np.asarray(mesh.triangles, np.int64)
    if len(f) == 0:
        raise ConfigError(f"sim.world.mesh: {path} holds no triangles")
    return Mesh(v, f, np.full(len(f), reflectivity))


@dataclass
class World:
    """The world's triangles and a ray-casting scene over them.

    Attributes:
        mesh: all triangles in world coordinates.
        scene: ``open3d.t.geometry.RaycastingScene`` holding ``mesh`` as one geometry,
            so a hit's ``primitive_ids`` index ``mesh.triangles``.
    """

    mesh: Mesh
    scene: Any = field(repr=False)

    @staticmethod
    def from_mesh(mesh: Mesh) -> World:
        o3d = import_open3d()
        tmesh = o3d.t.geometry.TriangleMesh()
        tmesh.vertex.positions = o3d.core.Tensor(mesh.vertices.astype(np.float32))
        tmesh.triangle.indices = o3d.core.Tensor(mesh.triangles.astype(np.int32))
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(tmesh)
        return World(mesh, scene)

    def distance(self, world_p: np.ndarray) -> np.ndarray:
        """Unsigned distance [m] of (N, 3) points to the nearest surface."""
        o3d = import_open3d()
        query = o3d.core.Tensor(np.ascontiguousarray(world_p, dtype=np.float32))
        return self.scene.compute_distance(query).numpy().astype(float)

    def sample_surface(self, n_points: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Points spread uniformly by area over every surface, with their unit normals.

        Args:
            n_points: how many points.
            rng: the random source (same generator state, same points).

        Returns:
            (N, 3) points [m] and (N, 3) normals, float64.
        """
        tri = self.mesh.vertices[self.mesh.triangles]  # (T, 3, 3)
        cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        area = 0.5 * np.linalg.norm(cross, axis=1)
        which = rng.choice(len(tri), size=n_points, p=area / area.sum())
        u, v = rng.random(n_points), rng.random(n_points)
        flip = u + v > 1.0
        u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
        t = tri[which]
        points = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
        normals = cross[which] / np.linalg.norm(cross[which], axis=1, keepdims=True)
        return points, normals


def build_world(cfg: SimWorldConfig) -> World:
    """The world of ``cfg``: its primitives and mesh as one ray-casting scene.

    Raises:
        ConfigError: a missing or empty mesh file, a degenerate primitive.
    """
    parts = [_primitive(p) for p in cfg.primitives]
    if cfg.mesh is not None:
        parts.append(_read_mesh(cfg.mesh, cfg.mesh_reflectivity))
    mesh = Mesh.concatenate(parts)
    log.debug("world: %d triangles", len(mesh.triangles))
    return World.from_mesh(mesh)
