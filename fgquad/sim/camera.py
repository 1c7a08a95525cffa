"""A simulated pinhole camera with plumb_bob distortion, imaging the world's AprilTags.

Frames: the camera frame is the ROS optical frame (z along the optical axis, x right and
y down in the image); ``world_T_camera(t) = world_T_base(t) base_T_camera``. Pixels follow
OpenCV: the centre of pixel (u, v) is at (u, v), so ``cv2.projectPoints`` with K and D
gives where a point is seen. Each image is taken at one instant (global shutter, no
motion blur) from the true pose at its stamp, rendered by :class:`fgquad.sim.tags.TagScene`,
then exposed, blurred, given noise, amplified and encoded as PNG or JPEG.
"""

from __future__ import annotations

from typing import Protocol

import cv2
import numpy as np

from fgquad.config import CameraMountConfig, SimCameraConfig
from fgquad.errors import ConfigError, RobotError
from fgquad.geometry import rpy_matrix
from fgquad.measurements import CameraInfo, Image
from fgquad.robot import RobotModel
from fgquad.sim.motion import BaseMotion
from fgquad.sim.tags import TagScene

FULL_SCALE_GREY = 255.0  # grey level of radiance 1 at exposure 1


class Trajectory(Protocol):
    def evaluate(self, t: np.ndarray) -> BaseMotion: ...


def _between(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index of the grid point below each position and the float32 weight of the one above."""
    i = np.floor(x).astype(int)
    return i, (x - i).astype(np.float32)


class PinholeCamera:
    """Intrinsics, distortion and mount of a camera, and the rays of its pixels.

    Args:
        width, height: image size [px].
        K: camera matrix (3, 3) [px].
        D: plumb_bob coefficients (k1, k2, p1, p2, k3).
        base_T_camera: the mount (4, 4), camera = the optical frame.
    """

    def __init__(self, width: int, height: int, K: np.ndarray, D: np.ndarray, base_T_camera: np.ndarray) -> None:
        self.width, self.height = int(width), int(height)
        self.K = np.asarray(K, float).reshape(3, 3).copy()
        self.D = np.asarray(D, float).reshape(5).copy()
        self.base_T_camera = np.asarray(base_T_camera, float).copy()
        self._rays: dict[int, np.ndarray] = {}
        self._bounds: tuple[float, float, float, float] | None = None

    def project(self, camera_p: np.ndarray) -> np.ndarray:
        """Pixel coordinates (N, 2) [px] of points (N, 3) [m] in the camera frame (in front of it)."""
        pts = np.asarray(camera_p, float).reshape(-1, 1, 3)
        uv, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), self.K, self.D)
        return uv.reshape(-1, 2)

    def pixel_rays(self, supersample: int = 1) -> np.ndarray:
        """Undistorted rays (H s, W s, 2): normalised (x/z, y/z) of the sub-pixel centres.

        Sub-pixel (i, j) of an ``s`` times finer grid has its centre at pixel
        ((j + 0.5) / s - 0.5, (i + 0.5) / s - 0.5). The pixels' rays (and two beyond the
        border) are undistorted iteratively, the sub-pixels' interpolated between them
        (bilinearly: the map is smooth, the error far below a thousandth of a pixel).
        Computed once per ``s``.

        Raises:
            ConfigError: the distortion cannot be inverted over the image.
        """
        s = int(supersample)
        if s not in self._rays:
            pad = 2
            u, v = np.arange(-pad, self.width + pad, dtype=float), np.arange(-pad, self.height + pad, dtype=float)
            uv = np.stack(np.meshgrid(u, v), axis=-1).reshape(-1, 2)
            criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-9)
            xy = cv2.undistortPoints(uv.reshape(-1, 1, 2), self.K, self.D, None, None, None, criteria).reshape(-1, 2)
            if np.abs(self._distort(xy) - uv).max() > 1e-3:
                raise ConfigError("robot.camera: the distortion D cannot be inverted over the image (too strong)")
            grid = xy.reshape(len(v), len(u), 2).astype(np.float32)
            if s == 1:
                self._rays[s] = grid[pad:-pad, pad:-pad].copy()
            else:  # bilinear, rows then columns (cv2.remap would round positions to 1/32 px)
                i, wi = _between((np.arange(self.height * s) + 0.5) / s - 0.5 + pad)
                j, wj = _between((np.arange(self.width * s) + 0.5) / s - 0.5 + pad)
                rows = grid[i] * (1.0 - wi)[:, None, None] + grid[i + 1] * wi[:, None, None]
                self._rays[s] = rows[:, j] * (1.0 - wj)[None, :, None] + rows[:, j + 1] * wj[None, :, None]
        return self._rays[s]

    def ray_bounds(self) -> tuple[float, float, float, float]:
        """(x min, y min, x max, y max) of the pixels' normalised rays: the image's frustum."""
        if self._bounds is None:
            xy = self.pixel_rays(1).reshape(-1, 2)
            (x0, y0), (x1, y1) = xy.min(axis=0), xy.max(axis=0)
            self._bounds = (float(x0), float(y0), float(x1), float(y1))
        return self._bounds

    def _distort(self, xy: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) of normalised coordinates (N, 2): the plumb_bob model, as cv2.projectPoints."""
        k1, k2, p1, p2, k3 = self.D
        x, y = xy[:, 0], xy[:, 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return np.stack([xd, yd, np.ones_like(xd)], axis=1) @ self.K[:2].T

    def camera_info(self, stamp_s: float) -> CameraInfo:
        return CameraInfo(stamp_s, self.width, self.height, self.K.copy(), self.D.copy(), "plumb_bob")

    def world_T_camera(self, base: Trajectory, t: np.ndarray) -> np.ndarray:
        """True camera poses (N, 4, 4) at times ``t`` [s]."""
        m = base.evaluate(np.asarray(t, float))
        world_T_base = np.tile(np.eye(4), (len(m.stamps_s), 1, 1))
        world_T_base[:, :3, :3], world_T_base[:, :3, 3] = m.world_R_base, m.world_p_base
        return world_T_base @ self.base_T_camera


def base_T_camera(mount: CameraMountConfig, robot: RobotModel) -> np.ndarray:
    """The camera mount (4, 4): explicit pose if given, else the URDF frame (neutral pose), else the identity.

    Raises:
        RobotError: the frame is not in the URDF.
    """
    T = np.eye(4)
    if mount.base_p_camera is not None or mount.base_rpy_camera is not None:
        if mount.base_p_camera is not None:
            T[:3, 3] = mount.base_p_camera
        if mount.base_rpy_camera is not None:
            T[:3, :3] = rpy_matrix(np.asarray(mount.base_rpy_camera, float))
    elif mount.frame is not None:
        import pinocchio as pin

        if not robot.model.existFrame(mount.frame):
            raise RobotError(f"robot.camera: frame '{mount.frame}' not in URDF {robot.urdf_path.name}")
        data = robot.model.createData()
        pin.framesForwardKinematics(robot.model, data, robot.q_neutral)
        T = np.asarray(data.oMf[robot.model.getFrameId(mount.frame)].homogeneous, float).copy()
    return T


def make_pinhole_camera(mount: CameraMountConfig, robot: RobotModel) -> PinholeCamera:
    """A :class:`PinholeCamera` from ``robot.camera``."""
    return PinholeCamera(mount.width, mount.height, np.asarray(mount.K), np.asarray(mount.D), base_T_camera(mount, robot))


class SimCamera:
    """Takes and encodes images of a :class:`TagScene` with a :class:`PinholeCamera`.

    Args:
        camera: the camera.
        scene: the tags and background it sees.
        rate_hz: images per second.
        noise_grey: white noise standard deviation [grey levels].
        blur_px: Gaussian blur standard deviation [px] (optics); 0: none.
        exposure: scale of the scene's brightness.
        gain: amplification of the signal and its noise.
        image_format: ``png`` or ``jpeg``.
        jpeg_quality: 1-100.
        supersample: sub-pixels per pixel and axis where tags are.
        frame_id: header frame of the messages.
    """

    def __init__(
        self,
        camera: PinholeCamera,
        scene: TagScene,
        rate_hz: float = 30.0,
        noise_grey: float = 2.0,
        blur_px: float = 0.6,
        exposure: float = 1.0,
        gain: float = 1.0,
        image_format: str = "png",
        jpeg_quality: int = 90,
        supersample: int = 3,
        frame_id: str = "camera",
    ) -> None:
        self.camera, self.scene = camera, scene
        self.rate_hz = float(rate_hz)
        self.noise_grey, self.blur_px = float(noise_grey), float(blur_px)
        self.exposure, self.gain = float(exposure), float(gain)
        self.format, self.jpeg_quality = image_format, int(jpeg_quality)
        self.supersample = int(supersample)
        self.frame_id = frame_id

    def stamps(self, duration_s: float) -> np.ndarray:
        """Image times [s] within the log, the first at 1/rate (a zero stamp reads as missing)."""
        n = int(np.floor(duration_s * self.rate_hz + 1e-6))
        return np.arange(1, n + 1) / self.rate_hz

    def grey(self, world_T_camera: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        """The 8-bit grey image (H, W) seen from ``world_T_camera``; noise-free without ``rng``.

        The draws per image are fixed (one normal per pixel), whatever is in view.
        """
        radiance = self.scene.render(self.camera, world_T_camera, self.supersample)
        grey = (FULL_SCALE_GREY * self.exposure) * radiance
        if self.blur_px > 0.0:
            grey = cv2.GaussianBlur(grey, (0, 0), self.blur_px, borderType=cv2.BORDER_REFLECT)
        if rng is not None:
            grey = grey + self.noise_grey * rng.standard_normal(grey.shape, dtype=np.float32)
        return np.clip(np.rint(self.gain * grey), 0, 255).astype(np.uint8)

    def image(self, stamp_s: float, world_T_camera: np.ndarray, rng: np.random.Generator | None = None) -> Image:
        """The encoded image taken at ``stamp_s`` [s] from ``world_T_camera`` (4, 4)."""
        grey = self.grey(world_T_camera, rng)
        if self.format == "png":
            ok, data = cv2.imencode(".png", grey, [cv2.IMWRITE_PNG_COMPRESSION, 6])
        else:
            ok, data = cv2.imencode(".jpg", grey, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if not ok:
            raise RuntimeError(f"cv2 could not encode a {self.format} image")
        return Image(stamp_s, data.tobytes(), self.format, self.frame_id)


def make_sim_camera(cfg: SimCameraConfig, camera: PinholeCamera, scene: TagScene) -> SimCamera:
    """A :class:`SimCamera` from ``sim.camera``."""
    return SimCamera(
        camera,
        scene,
        rate_hz=cfg.rate_hz,
        noise_grey=cfg.noise_grey,
        blur_px=cfg.blur_px,
        exposure=cfg.exposure,
        gain=cfg.gain,
        image_format=cfg.format,
        jpeg_quality=cfg.jpeg_quality,
        supersample=cfg.supersample,
        frame_id=cfg.frame_id,
    )
