"""The front end's tag stage: camera images in, base poses from the mapped AprilTags out, late.

Per ``/camera/image/compressed`` message (DESIGN, "Data flow"):

    1. throttle   one image in ``1 / rate_hz`` s is used; the others are counted and dropped
    2. announce   an :class:`ImageArrived` at once (the graph puts a keyframe at its stamp)
    3. wait       until the state estimate has reached the image's stamp (the prediction)
    4. detect     decode, detect, ``camera_T_tag`` by IPPE per tag (``fgquad.camera``),
                  the ambiguous solutions decided by the predicted tag pose
    5. fit        every mapped tag of the image at once: ``camera_T_map`` by Gauss-Newton on
                  all their corners (``fgquad.frontend.tag_fit``), a tag reprojecting worse
                  than ``max_reprojection_px`` dropped; its covariance moved to the base
    6. localise   until ``map_T_world`` is known: the image goes into its estimate instead
    7. gate       the Mahalanobis distance of the measured ``world_T_base`` from the prediction
    8. deliver    :class:`TagPose` (and a :class:`TagSighting` per unmapped tag) becomes
                  available ``latency`` after the image stamp in log time: the measured wall
                  time of steps 4-7, or the configured latency if that is longer; ``poll(now)``
                  hands out what is available by ``now``

Frames: the estimators' world ``w`` is the frame the ekf starts in; the tag map's frame ``m``
is the surveyed one. ``map_T_world`` (x, y, z, yaw: both frames have z up) is found once, from
the first images that see mapped tags, by weighted least squares over
``map_T_base_measured · world_T_base_estimate⁻¹`` (``tag_fit.fit_map_T_world``: the images'
covariances at the corner noise their fits leave, one viewpoint's images weighed as one), and
then kept.
Without a camera_info yet, images are counted and skipped.
"""

from __future__ import annotations

import logging
import time
from collections import Counter, deque
from functools import cache
from typing import TYPE_CHECKING, Any

import numpy as np

from fgquad.errors import CameraError
from fgquad.frontend.late import (
    available_at,
    estimate_covariance,
    pose_from_estimate,
    pose_mahalanobis2,
)
from fgquad.frontend.samples import ImageArrived, TagPose, TagResult, TagSighting
from fgquad.frontend.tag_fit import (
    LocalisationImage,
    MappedTag,
    fit_camera_T_map,
    fit_map_T_world,
    interpolate_pose,
    load_tag_map,
)
from fgquad.geometry import invert_pose, pose_adjoint

if TYPE_CHECKING:
    from fgquad.camera.detect import TagDetector
    from fgquad.config import FgquadConfig
    from fgquad.estimators.base import StateEstimate
    from fgquad.measurements import CameraInfo, Image
    from fgquad.robot import RobotModel

log = logging.getLogger(__name__)


class TagStage:
    """Detect, fit, localise and gate the tags of each used image, and deliver the results late.

    Args:
        base_T_camera: (4, 4) the camera (optical frame) mount.
        tag_map: mapped tags by id, poses in the map frame.
        detector: a tag detector of the family (kept alive for the stage's life).
        default_size_m: size of an unmapped tag [m].
        sigma_px: corner noise per axis [px].
        rate_hz: images used per second.
        latency_s: processing latency in log time [s], a floor under the measured wall time; None: measured.
        gate_chi2: Mahalanobis gate of a pose against the prediction (6 dof).
        max_reprojection_px: a tag reprojecting worse in the joint fit is dropped [px].
        init_sigmas: (translation [m], yaw [rad]) standard deviations under which map_T_world is fixed.
        init_max_images: ... or after this many images with mapped tags.
        history_s: how long the state history is [s].
    """

    def __init__(self, base_T_camera: np.ndarray, tag_map: dict[int, MappedTag], detector: TagDetector,
                 default_size_m: float = 0.16, sigma_px: float = 1.0, rate_hz: float = 10.0,
                 latency_s: float | None = None, gate_chi2: float = 27.856, max_reprojection_px: float = 3.0,
                 init_sigmas: tuple[float, float] = (0.005, np.deg2rad(0.2)), init_max_images: int = 30,
                 history_s: float = 1.0) -> None:
        self.base_T_camera = np.asarray(base_T_camera, float)
        self.camera_T_base = invert_pose(self.base_T_camera)
        self.tag_map = tag_map
        self.detector = detector
        self.default_size_m = default_size_m
        self.sigma_px = sigma_px
        self.period_s = 1.0 / rate_hz
        self.latency_s = latency_s
        self.gate_chi2 = gate_chi2
        self.max_reprojection_px = max_reprojection_px
        self.init_sigmas = init_sigmas
        self.init_max_images = init_max_images
        self.history_s = history_s
        self.camera: CameraInfo | None = None
        self.map_T_world: np.ndarray | None = None
        self.map_T_world_sigmas: tuple[float, float] | None = None  # (translation [m], yaw [rad]) when found
        self._init: list[LocalisationImage] = []
        self._states: deque[tuple[float, StateEstimate]] = deque()  # (t, estimate): poses built only where predicted
        self._pending: deque[Image] = deque()
        self._ready: deque[TagResult] = deque()
        self._last_used_s = -np.inf
        self._last_available_s = -np.inf
        self.latencies_s: list[float] = []
        self.counters: Counter[str] = Counter()

    # ------------------------------------------------------------------ 1.-3.

    def on_camera_info(self, info: CameraInfo) -> None:
        """The intrinsics (kept from the first valid one on); a bad one is one warning and counted."""
        try:
            _check_camera_info(info)
        except CameraError as exc:
            self._skip("camera_info_bad", f"camera_info at t={info.stamp_s:.3f} s ignored: {exc}")
            return
        self.camera = info

    def on_image(self, image: Image) -> ImageArrived | None:
        """An image: queued until the state reaches its stamp and announced, if it is one to use."""
        self.counters["images"] += 1
        if image.stamp_s - self._last_used_s < 0.75 * self.period_s:
            self.counters["images_throttled"] += 1
            return None
        if self.camera is None:
            self._skip("images_without_camera_info", "images before any valid camera_info are skipped")
            return None
        self._last_used_s = image.stamp_s
        self._pending.append(image)
        return ImageArrived(image.stamp_s)

    def on_state(self, estimate: StateEstimate) -> None:
        """The state estimate at IMU rate (the ekf's output): the prediction's history, and the trigger of 4.-7."""
        t = estimate.stamp_s
        self._states.append((t, estimate))
        while t - self._states[0][0] > self.history_s:
            self._states.popleft()
        while self._pending and self._pending[0].stamp_s <= t + 1e-9:
            self._process(self._pending.popleft())

    def poll(self, now_s: float) -> list[TagResult]:
        """8. The results available by ``now_s``, in order."""
        out = []
        while self._ready and self._ready[0].available_s <= now_s + 1e-9:
            out.append(self._ready.popleft())
        return out

    def summary(self) -> dict[str, Any]:
        out: dict[str, Any] = dict(self.counters)
        if self.latencies_s:
            ms = np.asarray(self.latencies_s) * 1e3
            out["tag_latency_ms_p50"] = float(np.percentile(ms, 50))
            out["tag_latency_ms_p99"] = float(np.percentile(ms, 99))
        if self.map_T_world is not None:
            out["map_T_world"] = self.map_T_world.tolist()
        return out

    # ------------------------------------------------------------------ 4.-8.

    def _process(self, image: Image) -> None:
        t0 = time.perf_counter()
        predicted = self._prediction(image.stamp_s)
        if predicted is None:
            self.counters["images_without_state"] += 1
            return
        world_T_base, pose_cov = predicted
        gray = self._decode(image)
        if gray is None:
            return
        observations = self._observe(gray, world_T_base)
        mapped = [(self.tag_map[i], T, corners) for i, T, _, corners in observations if i in self.tag_map]
        results: list[TagResult] = [TagSighting(image.stamp_s, image.stamp_s, i, T, c) for i, T, c, _ in observations
                                    if i not in self.tag_map]
        if mapped:
            pose = self._pose(image.stamp_s, mapped, world_T_base, pose_cov)
            if pose is not None:
                results.append(pose)
        elapsed = time.perf_counter() - t0
        self.latencies_s.append(elapsed)
        available_s = self._last_available_s = available_at(image.stamp_s, elapsed, self.latency_s, self._last_available_s)
        for r in results:
            r.available_s = available_s
            self._ready.append(r)

    def _prediction(self, stamp_s: float) -> tuple[np.ndarray, np.ndarray | None] | None:
        states = self._states
        if not states or states[0][0] > stamp_s + 1e-9:
            return None
        k = next((i for i in range(len(states) - 1, -1, -1) if states[i][0] <= stamp_s + 1e-9), 0)
        t0, e0 = states[k]
        T0, cov0 = pose_from_estimate(e0), e0.pose_covariance
        if k + 1 < len(states) and states[k + 1][0] > t0:
            t1, e1 = states[k + 1]
            return interpolate_pose(T0, pose_from_estimate(e1), (stamp_s - t0) / (t1 - t0)), cov0
        return T0, cov0

    def _decode(self, image: Image) -> np.ndarray | None:
        import cv2

        gray = cv2.imdecode(np.frombuffer(image.data, np.uint8), cv2.IMREAD_GRAYSCALE) if len(image.data) else None
        if gray is None:
            self._skip("images_undecodable", f"image at t={image.stamp_s:.3f} s is not a decodable {image.format or 'image'}")
            return None
        c = self.camera
        if c.width and c.height and gray.shape != (c.height, c.width):
            self._skip("images_wrong_size", f"image at t={image.stamp_s:.3f} s is {gray.shape[1]}x{gray.shape[0]} px but "
                       f"the camera_info is for {c.width}x{c.height} px")
            return None
        return gray

    def _observe(self, gray: np.ndarray, world_T_base: np.ndarray) -> list[tuple[int, np.ndarray, np.ndarray, np.ndarray]]:
        """4. (id, camera_T_tag, its covariance, corners) per detected tag, ambiguities decided by the prediction."""
        from fgquad.camera.covariance import tag_pose_covariance
        from fgquad.camera.pose import solve_tag_pose

        c = self.camera
        camera_T_map = None
        if self.map_T_world is not None:
            camera_T_map = invert_pose(self.map_T_world @ world_T_base @ self.base_T_camera)
        out = []
        for d in self.detector.detect(gray):
            tag = self.tag_map.get(d.tag_id)
            size = tag.size_m if tag is not None else self.default_size_m
            prior = camera_T_map @ tag.map_T_tag if tag is not None and camera_T_map is not None else None
            try:
                pose = solve_tag_pose(d.corners_px, size, c.K, c.D, prior)
                cov = tag_pose_covariance(pose.camera_T_tag, size, c.K, c.D, self.sigma_px)
            except CameraError:
                self.counters["tags_degenerate"] += 1
                continue
            self.counters["tags_mapped" if tag is not None else "tags_unmapped"] += 1
            out.append((d.tag_id, pose.camera_T_tag, cov, d.corners_px))
        return out

    def _pose(self, stamp_s: float, mapped: list, world_T_base: np.ndarray, pose_cov: np.ndarray | None) -> TagPose | None:
        """5.-7. the base pose from every mapped tag of the image; None while localising or when rejected."""
        c = self.camera
        guess = None if self.map_T_world is None else invert_pose(self.map_T_world @ world_T_base @ self.base_T_camera)
        fit = fit_camera_T_map(mapped, c.K, c.D, self.sigma_px, self.max_reprojection_px, guess)
        if fit is None:
            self.counters["images_rejected_reprojection"] += 1
            return None
        camera_T_map, camera_cov, tag_ids, rms_px = fit
        base_T_map = self.base_T_camera @ camera_T_map
        map_T_base = invert_pose(base_T_map)
        Ad = pose_adjoint(base_T_map)  # camera_T_map · Exp(η) → map_T_base · Exp(−Ad(base_T_map) η)
        cov = Ad @ camera_cov @ Ad.T
        if self.map_T_world is None:  # 6.
            if pose_cov is not None:
                rotation_cov = estimate_covariance(world_T_base, pose_cov)[:3, :3]
                residual_px2 = rms_px**2 * 4 * len(tag_ids)
                self._localise(stamp_s, LocalisationImage(map_T_base, cov, world_T_base, rotation_cov, residual_px2, 4 * len(tag_ids)))
            return None
        measured = invert_pose(self.map_T_world) @ map_T_base
        if pose_cov is not None and pose_mahalanobis2(world_T_base, pose_cov, measured, cov) > self.gate_chi2:  # 7.
            self.counters["images_rejected_gate"] += 1
            return None
        self.counters["tag_poses"] += 1
        return TagPose(stamp_s, stamp_s, measured, cov, world_T_base, tag_ids, rms_px)

    def _localise(self, stamp_s: float, image: LocalisationImage) -> None:
        self._init.append(image)
        map_T_world, sigmas = fit_map_T_world(self._init, self.sigma_px)
        if (sigmas[0] <= self.init_sigmas[0] and sigmas[1] <= self.init_sigmas[1]) or len(self._init) >= self.init_max_images:
            self.map_T_world, self.map_T_world_sigmas = map_T_world, sigmas
            self._init.clear()
            log.info("tags: map_T_world found at t=%.2f s (sigma %.1f mm, %.2f deg)", stamp_s, sigmas[0] * 1e3, np.rad2deg(sigmas[1]))

    def _skip(self, counter: str, message: str) -> None:
        self.counters[counter] += 1
        if self.counters[counter] == 1:
            log.warning("tags: %s; further ones are counted (%s)", message, counter)


def _check_camera_info(info: CameraInfo) -> None:
    K, D = np.asarray(info.K, float), np.asarray(info.D, float)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]):
        raise CameraError("K must be [fx, s, cx, 0, fy, cy, 0, 0, 1] of finite numbers with fx, fy > 0")
    if not np.all(np.isfinite(D)) or D.size not in (0, 4, 5, 8, 12, 14):
        raise CameraError(f"D must hold 0, 4, 5, 8, 12 or 14 finite coefficients, got {D.size}")
    if info.width <= 0 or info.height <= 0:
        raise CameraError(f"image size {info.width}x{info.height} px")


@cache
def _detector(family: str) -> TagDetector:
    """One detector per family for the process, shared by the stages (each is freed safely:
    ``fgquad.camera.detect.release_pupil_detector``)."""
    from fgquad.camera.detect import make_detector

    return make_detector(family)


def make_tag_stage(config: FgquadConfig, robot: RobotModel) -> TagStage | None:
    """Unpack ``config.camera`` into a :class:`TagStage`; None when it is disabled, or has neither a tag
    map nor ``landmarks`` (without a map, every tag seen is a landmark: no pose, no map frame).

    Raises:
        ConfigError: a tag map file that is missing or malformed, a tag id in it twice, a non-rotation.
        CameraError: an unknown tag family.
    """
    c = config.camera
    if not c.enabled or (c.tag_map is None and not c.landmarks):
        return None
    tag_map = load_tag_map(c.tag_map, c.family, c.default_size_m) if c.tag_map is not None else {}
    return TagStage(
        robot.base_T_camera, tag_map, _detector(c.family), default_size_m=c.default_size_m, sigma_px=c.sigma_px,
        rate_hz=c.rate_hz, latency_s=c.latency_s, gate_chi2=c.gate_chi2, max_reprojection_px=c.max_reprojection_px,
        init_sigmas=(c.init_sigma_m, np.deg2rad(c.init_sigma_deg)), init_max_images=c.init_max_images,
        history_s=max(1.0, c.replay_history_s),
    )
