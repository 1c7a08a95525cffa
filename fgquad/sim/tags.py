"""AprilTags in the world and their rendering by ray casting through the camera's pixels.

A tag is its tag36h11 bit pattern as ``cv2.aruco`` draws it (DICT_APRILTAG_36h11,
``generateImageMarker``): the black border square of edge ``size_m`` (the AprilTag tag size,
8 bits: border and 6 x 6 data) inside a white quiet zone one bit wide. Tag frame (OpenCV's
SOLVEPNP_IPPE_SQUARE and ArUco frame, and :mod:`fgquad.camera`'s): origin at the centre, x
right and y up on OpenCV's marker image as a viewer facing the tag sees it, z out of the
face towards the viewer; the border's corners are (-s/2, s/2, 0), (s/2, s/2, 0),
(s/2, -s/2, 0), (-s/2, -s/2, 0) (top left first, clockwise in the image), cv2.aruco's
order. OpenCV's AprilTag markers are turned by 180 deg from the AprilTag library's images
(opencv-python issue 1195), so pupil-apriltags lists the same corners as its [1, 0, 3, 2],
0.5 px further right and down (its pixel centres are at +0.5, OpenCV's and ours at
integers), and gives its pose in a frame turned by 180 deg about our y:
camera_R_tag = pose_R diag(-1, 1, -1), camera_p_tag = pose_t.

Rendering: every sub-pixel ray (the pixel's undistorted direction, so the lens distortion
is exact and computed once) is intersected with the plane of each tag in view; the hit
point picks the bit it falls in, the nearest hit wins (a z-buffer). Tags are cast at
``supersample`` x the resolution, only within the pixel box of their part inside the view
frustum (the tag square clipped against the near plane and the frustum, then projected),
and averaged down to pixels: edges are anti-aliased as a real sensor integrates them. The
rest of a pixel sees the background, a fixed smooth-noise panorama looked up by the pixel
ray's world direction (a distant room: it turns with the camera, with no parallax). Tags
seen from behind or edge-on are not drawn (they hang on walls).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import TYPE_CHECKING

import cv2
import numpy as np

from fgquad.config import TagConfig
from fgquad.errors import ConfigError
from fgquad.geometry import invert_pose, rpy_matrix

if TYPE_CHECKING:
    from fgquad.sim.camera import PinholeCamera

TAG_BITS = 8  # tag36h11: black border and 6 x 6 data bits across
CELLS = TAG_BITS + 2  # with the white quiet zone
BLACK, WHITE = 0.08, 0.85  # radiance of printed black and white paper
NEAR_M = 0.01  # nothing nearer to the camera is drawn [m]
PANORAMA_SHAPE = (1024, 2048)  # background: elevation x azimuth texels
PANORAMA_SEED = 12  # the background is fixed, whatever the simulation's seed
EDGE_SAMPLES = 16  # per edge of the clipped tag, to bound its distorted image
BACKGROUND_STEP = 4  # the smooth background is looked up every 4 px and interpolated


@dataclass(frozen=True)
class WorldTag:
    """A tag in the world.

    Attributes:
        tag_id: tag36h11 code.
        size_m: edge of the black border square [m].
        world_T_tag: pose of the tag frame (4, 4).
        cells: radiance of the (CELLS, CELLS) cells, row 0 at the top as a viewer sees it.
        mapped: whether the tag is in the estimator's map.
    """

    tag_id: int
    size_m: float
    world_T_tag: np.ndarray
    cells: np.ndarray
    mapped: bool = True

    def corners_tag(self) -> np.ndarray:
        """The border square's corners (4, 3) in the tag frame [m], in IPPE_SQUARE order."""
        h = 0.5 * self.size_m
        return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


def tag_cells(tag_id: int) -> np.ndarray:
    """Radiance (CELLS, CELLS) of a tag36h11 code with its quiet zone, row 0 at the top."""
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    px = 10
    marker = cv2.aruco.generateImageMarker(dictionary, int(tag_id), TAG_BITS * px, borderBits=1)
    white = np.ones((CELLS, CELLS), bool)
    white[1:-1, 1:-1] = marker[px // 2 :: px, px // 2 :: px] > 127
    return np.where(white, WHITE, BLACK).astype(np.float32)


def make_tags(cfgs: list[TagConfig]) -> list[WorldTag]:
    """The tags of ``sim.tags``.

    Raises:
        ConfigError: two tags with one id.
    """
    ids = [c.id for c in cfgs]
    if len(set(ids)) < len(ids):
        raise ConfigError(f"sim.tags: tag ids must differ (ids: {ids})")
    tags = []
    for c in cfgs:
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = rpy_matrix(np.asarray(c.world_T_tag[3:], float)), c.world_T_tag[:3]
        tags.append(WorldTag(c.id, c.size_m, T, tag_cells(c.id), c.mapped))
    return tags


@lru_cache(maxsize=1)
def panorama() -> np.ndarray:
    """The background (PANORAMA_SHAPE) float32 radiance: smooth noise over all scales, periodic."""
    rng = np.random.default_rng(PANORAMA_SEED)
    h, w = PANORAMA_SHAPE
    fy, fx = np.fft.fftfreq(h)[:, None] * h, np.fft.rfftfreq(w)[None, :] * w
    f = np.hypot(fx, 2.0 * fy)  # cycles per turn of azimuth (elevation spans half a turn)
    amplitude = np.where((f >= 2.0) & (f <= 120.0), 1.0 / np.maximum(f, 1.0), 0.0)
    spectrum = amplitude * (rng.standard_normal(f.shape) + 1j * rng.standard_normal(f.shape))
    noise = np.fft.irfft2(spectrum, s=(h, w))
    lo, hi = np.percentile(noise, [1.0, 99.0])
    return np.clip(0.15 + 0.6 * (noise - lo) / (hi - lo), 0.05, 0.95).astype(np.float32)


def clip_polygon(points: np.ndarray, planes: np.ndarray) -> np.ndarray:
    """Sutherland-Hodgman: the convex polygon (N, 3) where n . p >= 0 for every plane normal n (M, 3)."""
    poly = np.asarray(points, float)
    for n in planes:
        if len(poly) == 0:
            break
        d = poly @ n
        nxt = np.roll(poly, -1, axis=0)
        d_nxt = np.roll(d, -1)
        out = []
        for p, q, dp, dq in zip(poly, nxt, d, d_nxt):
            if dp >= 0.0:
                out.append(p)
            if (dp >= 0.0) != (dq >= 0.0):
                out.append(p + (q - p) * (dp / (dp - dq)))
        poly = np.array(out).reshape(-1, 3)
    return poly


def _clusters(views: list) -> list[tuple[tuple[int, int, int, int], list]]:
    """The views grouped by overlapping pixel boxes: (union box (u0, v0, u1, v1), views) per group."""
    groups = [(v[2], [v]) for v in views]
    merged = True
    while merged:
        merged = False
        for i in range(len(groups)):
            for j in range(i + 1, len(groups)):
                (a, ga), (b, gb) = groups[i], groups[j]
                if a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]:
                    box = (min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3]))
                    groups[i] = (box, ga + gb)
                    del groups[j]
                    merged = True
                    break
            if merged:
                break
    return groups


class TagScene:
    """The tags a camera sees, over the background.

    Args:
        tags: the tags.
    """

    def __init__(self, tags: list[WorldTag]) -> None:
        self.tags = list(tags)
        self._panorama = panorama()

    def render(self, camera: PinholeCamera, world_T_camera: np.ndarray, supersample: int = 3) -> np.ndarray:
        """Noise-free radiance (H, W) float32 of the view from ``world_T_camera`` (4, 4)."""
        image = self._background(camera, np.asarray(world_T_camera, float)[:3, :3])
        camera_T_world = invert_pose(np.asarray(world_T_camera, float))
        views = [v for v in (self._view(camera, tag, camera_T_world @ tag.world_T_tag) for tag in self.tags) if v is not None]
        s = int(supersample)
        for (u0, v0, u1, v1), group in _clusters(views):
            # cast the group's tags at s x over its box, nearest hit first; blend by sub-pixel coverage
            rays = camera.pixel_rays(s)[v0 * s : v1 * s, u0 * s : u1 * s]
            value = np.zeros(rays.shape[:2], np.float32)
            depth = np.full(rays.shape[:2], np.inf)
            for tag, camera_T_tag, (a0, b0, a1, b1) in group:
                box = np.s_[(b0 - v0) * s : (b1 - v0) * s, (a0 - u0) * s : (a1 - u0) * s]
                self._cast(tag, camera_T_tag, rays[box], value[box], depth[box])
            size = (u1 - u0, v1 - v0)
            covered = cv2.resize(np.isfinite(depth).astype(np.float32), size, interpolation=cv2.INTER_AREA)
            tags = cv2.resize(value, size, interpolation=cv2.INTER_AREA)
            image[v0:v1, u0:u1] = image[v0:v1, u0:u1] * (1.0 - covered) + tags
        return image

    def _background(self, camera: PinholeCamera, world_R_camera: np.ndarray) -> np.ndarray:
        """Panorama radiance (H, W) along the pixels' rays, looked up every BACKGROUND_STEP px and interpolated."""
        rays = camera.pixel_rays(1)[BACKGROUND_STEP // 2 :: BACKGROUND_STEP, BACKGROUND_STEP // 2 :: BACKGROUND_STEP]
        R = world_R_camera.astype(np.float32)
        x, y = rays[..., 0], rays[..., 1]
        d = [R[i, 0] * x + R[i, 1] * y + R[i, 2] for i in range(3)]
        azimuth = np.arctan2(d[1], d[0])
        elevation = np.arctan2(d[2], np.hypot(d[0], d[1]))
        h, w = self._panorama.shape
        map_x = ((azimuth + np.pi) * (w / (2.0 * np.pi))).astype(np.float32)
        map_y = np.clip((0.5 * np.pi - elevation) * (h / np.pi), 0.0, h - 1.0).astype(np.float32)
        coarse = cv2.remap(self._panorama, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        return cv2.resize(coarse, (camera.width, camera.height), interpolation=cv2.INTER_LINEAR)

    @staticmethod
    def _view(camera: PinholeCamera, tag: WorldTag, camera_T_tag: np.ndarray) -> tuple[WorldTag, np.ndarray, tuple[int, int, int, int]] | None:
        """(tag, camera_T_tag, pixel box (u0, v0, u1, v1)) of a tag facing the camera and in view, else None."""
        if invert_pose(camera_T_tag)[2, 3] <= 0.0:  # the camera is behind the tag's face (or in its plane)
            return None
        h = 0.5 * tag.size_m * CELLS / TAG_BITS
        outline_tag = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
        outline = outline_tag @ camera_T_tag[:3, :3].T + camera_T_tag[:3, 3]
        # the part inside the near plane and the frustum of the image's rays (5 % wider)
        x0, y0, x1, y1 = camera.ray_bounds()
        mx, my = 0.05 * (x1 - x0), 0.05 * (y1 - y0)
        x0, x1, y0, y1 = x0 - mx, x1 + mx, y0 - my, y1 + my
        planes = np.array([[-1.0, 0.0, x1], [1.0, 0.0, -x0], [0.0, -1.0, y1], [0.0, 1.0, -y0]])
        near = np.array([0.0, 0.0, 1.0])
        shifted = clip_polygon(outline - NEAR_M * near, near[None, :]) + NEAR_M * near
        inside = clip_polygon(shifted, planes)
        if len(inside) < 3:
            return None
        a = np.linspace(0.0, 1.0, EDGE_SAMPLES, endpoint=False)[:, None, None]
        edges = (inside[None] + a * (np.roll(inside, -1, axis=0) - inside)[None]).reshape(-1, 3)
        uv = camera.project(edges)
        u0, v0 = np.floor(uv.min(axis=0)).astype(int) - 1
        u1, v1 = np.ceil(uv.max(axis=0)).astype(int) + 2
        u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, camera.width), min(v1, camera.height)
        if u0 >= u1 or v0 >= v1:
            return None
        return tag, camera_T_tag, (int(u0), int(v0), int(u1), int(v1))

    @staticmethod
    def _cast(tag: WorldTag, camera_T_tag: np.ndarray, rays: np.ndarray, value: np.ndarray, depth: np.ndarray) -> None:
        """Draw the tag into ``value`` where its plane is hit nearer than ``depth`` (both updated in place)."""
        tag_T_camera = invert_pose(camera_T_tag)
        R, o = tag_T_camera[:3, :3], tag_T_camera[:3, 3]
        x, y = rays[..., 0].astype(float), rays[..., 1].astype(float)
        dz = R[2, 0] * x + R[2, 1] * y + R[2, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = -o[2] / dz  # camera depth of the hit (the rays have z = 1)
        hx = o[0] + t * (R[0, 0] * x + R[0, 1] * y + R[0, 2])
        hy = o[1] + t * (R[1, 0] * x + R[1, 1] * y + R[1, 2])
        bit = tag.size_m / TAG_BITS
        col = np.floor(hx / bit + 0.5 * CELLS)
        row = np.floor(0.5 * CELLS - hy / bit)
        hit = (t > NEAR_M) & (t < depth) & (col >= 0) & (col < CELLS) & (row >= 0) & (row < CELLS)
        value[hit] = tag.cells[row[hit].astype(int), col[hit].astype(int)]
        depth[hit] = t[hit]
