"""The tag stage's geometry: the tag map, the joint fit of an image's mapped tags, the map-to-world fit.

Poses are 4x4 matrices; covariances 6x6 in GTSAM's Pose3 order [δθ, δt] with right perturbations
(``T · Exp(ξ)``), as in ``fgquad.camera``.

- :func:`fit_camera_T_map`: every mapped tag's four corners at once. With ``camera_T_tag_j =
  camera_T_map · map_T_tag_j``, a right perturbation η of ``camera_T_map`` is the perturbation
  ``Ad(tag_j_T_map) η`` of ``camera_T_tag_j``, so each tag's corner Jacobian
  (``fgquad.camera.projection.corner_jacobian``) times that adjoint is its block; Gauss-Newton on the
  stacked corners, covariance σ² (Σ JᵀJ)⁻¹ (``fgquad.camera.covariance``, for several tags).
- :func:`fit_map_T_world`: the estimators' world and the map both have z up, so ``map_T_world`` is
  x, y, z and yaw, fitted by weighted least squares to ``map_T_base_measured_i`` against
  ``map_T_world · world_T_base_estimated_i`` (residual ``Log(predicted⁻¹ · measured)``). Each
  residual's covariance is the measurement's plus the estimate's rotation part: a far tag's pose
  has its rotation and translation nearly perfectly correlated (only ``z + d·pitch`` and ``y +
  d·yaw`` are well determined, d the distance to the tags), so the estimate's tilt sets the fitted
  z, and an estimate's tilt taken as exact would move it by the tilt's error times d. The
  estimate's position covariance is left out: it is the uncertainty of its start in its own world,
  the same offset in every image, which ``map_T_world`` absorbs (per image it would weigh as
  independent noise of ~1 cm and drown the ridge). The measurements' covariances, computed at the
  configured corner noise, are rescaled to the corner noise the window's fits leave (the pooled
  a-posteriori variance). Images taken from one viewpoint (the estimate moved less than
  ``SAME_VIEWPOINT_M`` and turned less than ``SAME_VIEWPOINT_RAD`` since the first of them) share
  their errors, so k of them weigh as one: each with its covariance times k.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gtsam
import numpy as np
from pydantic import ValidationError

from fgquad.camera.projection import corner_jacobian, project_corners
from fgquad.errors import ConfigError
from fgquad.geometry import (
    invert_pose,
    pose_adjoint,
    pose_matrix,
    pose_within,
    rot_z,
    rpy_matrix,
    so3_exp,
    so3_log,
    yaw_of,
)

# A run of images whose estimated base pose stays this close to the run's first is one viewpoint:
# standing, their errors agree to a few mm where their covariance allows ~10 cm (the corner
# errors are set by the geometry, not by the pixel noise; docs/camera.md, "In the estimators").
# Standing moves the estimate by < 1 mm between images, walking at 0.5 m/s by 5 cm.
SAME_VIEWPOINT_M = 0.01
SAME_VIEWPOINT_RAD = np.deg2rad(0.5)


@dataclass(frozen=True)
class MappedTag:
    """A tag of the map: its id, ``map_T_tag`` (4, 4) and black-square edge [m]."""

    id: int
    map_T_tag: np.ndarray
    size_m: float


def load_tag_map(tag_map: list[Any] | str, family: str, default_size_m: float) -> dict[int, MappedTag]:
    """The tag map of ``camera.tag_map``: a list of ``MappedTagConfig``, or a YAML file holding one.

    Raises:
        ConfigError: a missing or malformed file, a tag id twice, a pose that is not rigid, a tag of
            another family than the camera's.
    """
    from fgquad.config import MappedTagConfig

    source = "camera.tag_map"
    if isinstance(tag_map, str):
        import yaml

        source = tag_map
        try:
            data = yaml.safe_load(Path(tag_map).read_text())
        except (OSError, yaml.YAMLError) as exc:
            raise ConfigError(f"tag map {tag_map}: cannot be read ({exc.__class__.__name__})") from None
        data = data.get("tags") if isinstance(data, dict) else data
        if not isinstance(data, list):
            raise ConfigError(f"tag map {tag_map}: expected a list of tags (id, size_m, world_T_tag)")
        try:
            tag_map = [MappedTagConfig.model_validate(t) for t in data]
        except ValidationError as exc:
            err = exc.errors()[0]
            raise ConfigError(f"tag map {tag_map}: {'.'.join(map(str, err['loc']))}: {err['msg']}") from None
    out: dict[int, MappedTag] = {}
    for t in tag_map:
        if t.id in out:
            raise ConfigError(f"{source}: tag id {t.id} is in the tag map twice")
        if t.family is not None and t.family != family:
            raise ConfigError(f"{source}: tag {t.id} is a {t.family} but the camera detects {family} (camera.family)")
        v = np.asarray(t.world_T_tag, float)
        T = v.reshape(4, 4) if v.size == 16 else pose_matrix(rpy_matrix(v[3:6]), v[:3])
        out[t.id] = MappedTag(t.id, T, t.size_m or default_size_m)
    return out


def fit_camera_T_map(mapped: list[tuple[MappedTag, np.ndarray, np.ndarray]], K: np.ndarray, D: np.ndarray,
                     sigma_px: float, max_rms_px: float, guess: np.ndarray | None = None,
                     iterations: int = 10) -> tuple[np.ndarray, np.ndarray, tuple[int, ...], float] | None:
    """``camera_T_map`` from every mapped tag's corners (module docstring).

    Args:
        mapped: (tag, its IPPE ``camera_T_tag``, its (4, 2) corners [px]) per mapped tag seen.
        K, D: intrinsics.
        sigma_px: corner noise per axis [px].
        max_rms_px: the tag reprojecting worst is dropped while its RMS error is above this [px].
        guess: a predicted ``camera_T_map``, a start beside each tag's own.
        iterations: at most this many Gauss-Newton steps.

    Returns:
        (camera_T_map, its covariance, the tag ids used, the RMS corner error [px]), or None when no
        tag is left or the corners do not determine the pose.
    """
    tags = list(mapped)
    starts = [T @ invert_pose(tag.map_T_tag) for tag, T, _ in tags] + ([guess] if guess is not None else [])
    T = min(starts, key=lambda s: float(np.sum(_residuals(s, tags, K, D) ** 2)))
    while tags:
        T = _gauss_newton(T, tags, K, D, iterations)
        per_tag = np.sqrt(np.mean(_residuals(T, tags, K, D).reshape(len(tags), 4, 2) ** 2 * 2, axis=(1, 2)))
        worst = int(np.argmax(per_tag))
        if per_tag[worst] <= max_rms_px:
            break
        del tags[worst]
    if not tags:
        return None
    J = _jacobian(T, tags, K, D)
    information = J.T @ J
    if np.linalg.cond(information) > 1e14:
        return None
    cov = sigma_px**2 * np.linalg.inv(information)
    rms = float(np.sqrt(np.mean(np.sum(_residuals(T, tags, K, D).reshape(-1, 2) ** 2, axis=1))))
    return T, 0.5 * (cov + cov.T), tuple(tag.id for tag, _, _ in tags), rms


def _residuals(camera_T_map: np.ndarray, tags: list, K: np.ndarray, D: np.ndarray) -> np.ndarray:
    return np.concatenate([(np.asarray(corners, float) - project_corners(camera_T_map @ tag.map_T_tag, tag.size_m, K, D)).ravel()
                           for tag, _, corners in tags])


def _jacobian(camera_T_map: np.ndarray, tags: list, K: np.ndarray, D: np.ndarray) -> np.ndarray:
    return np.vstack([corner_jacobian(camera_T_map @ tag.map_T_tag, tag.size_m, K, D) @ pose_adjoint(invert_pose(tag.map_T_tag))
                      for tag, _, _ in tags])


def _gauss_newton(T: np.ndarray, tags: list, K: np.ndarray, D: np.ndarray, iterations: int) -> np.ndarray:
    for _ in range(iterations):
        step = np.linalg.lstsq(_jacobian(T, tags, K, D), _residuals(T, tags, K, D), rcond=None)[0]
        T = pose_matrix(T[:3, :3] @ so3_exp(step[:3]), T[:3, 3] + T[:3, :3] @ step[3:])
        if np.linalg.norm(step) < 1e-10:
            break
    return T


@dataclass(frozen=True)
class LocalisationImage:
    """One image of the map-to-world fit.

    Attributes:
        map_T_base: (4, 4) the base pose measured from the image's mapped tags.
        covariance: (6, 6) its covariance [δθ, δt] at the configured corner noise ``sigma_px``.
        world_T_base: (4, 4) the state estimate at the image's stamp.
        rotation_covariance: (3, 3) the estimate's rotation covariance [δθ, base frame, rad²].
        residual_px2: the sum of the squared corner residuals of the image's fit [px²].
        corners: how many corners that fit used.
    """

    map_T_base: np.ndarray
    covariance: np.ndarray
    world_T_base: np.ndarray
    rotation_covariance: np.ndarray
    residual_px2: float
    corners: int


def fit_map_T_world(images: list[LocalisationImage], sigma_px: float,
                    iterations: int = 5) -> tuple[np.ndarray, tuple[float, float]]:
    """``map_T_world`` (x, y, z, yaw) from the first images' measured and estimated base poses (module docstring).

    Args:
        images: the images so far, in time order.
        sigma_px: the corner noise their covariances were computed with [px].
        iterations: at most this many Gauss-Newton steps.

    Returns:
        (map_T_world (4, 4), (the largest translation standard deviation [m], the yaw's [rad])).
    """
    variance = corner_variance(images)
    scale = max(variance / sigma_px**2, 1e-4) if np.isfinite(variance) and variance > 0 else 1.0
    shared = _viewpoint_counts([im.world_T_base for im in images])
    entries = []
    for im, k in zip(images, shared):
        cov = scale * im.covariance
        cov[:3, :3] += im.rotation_covariance
        entries.append((im.map_T_base, k * cov, im.world_T_base))
    return _fit_xyz_yaw(entries, iterations)


def corner_variance(images: list[LocalisationImage]) -> float:
    """The pooled a-posteriori corner variance per axis [px²]: squared residuals over degrees of freedom."""
    dof = sum(2 * im.corners - 6 for im in images)
    return sum(im.residual_px2 for im in images) / dof if dof > 0 else np.nan


def _viewpoint_counts(world_T_base: list[np.ndarray]) -> list[int]:
    """Per image, how many images share its viewpoint (a run near the run's first pose)."""
    runs: list[int] = []
    first = None
    for T in world_T_base:
        if first is None or not pose_within(invert_pose(first) @ T, SAME_VIEWPOINT_M, SAME_VIEWPOINT_RAD):
            first = T
            runs.append(0)
        runs[-1] += 1
    return [n for n in runs for _ in range(n)]


def _fit_xyz_yaw(entries: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
                 iterations: int) -> tuple[np.ndarray, tuple[float, float]]:
    """Weighted least squares over (map_T_base measured, the residual's covariance, world_T_base estimated)."""
    first = entries[0][0] @ invert_pose(entries[0][2])
    x = np.r_[first[:3, 3], yaw_of(first[:3, :3])]
    weights = [np.linalg.inv(cov) for _, cov, _ in entries]
    for _ in range(iterations):
        r, J = _world_residuals(x, entries)
        H = sum(Ji.T @ W @ Ji for Ji, W in zip(J, weights))
        g = sum(Ji.T @ W @ ri for Ji, ri, W in zip(J, r, weights))
        step = np.linalg.solve(H, -g)
        x = x + step
        if np.linalg.norm(step) < 1e-12:
            break
    _, J = _world_residuals(x, entries)
    cov = np.linalg.inv(sum(Ji.T @ W @ Ji for Ji, W in zip(J, weights)))
    return _xyz_yaw(x), (float(np.sqrt(np.max(np.diag(cov)[:3]))), float(np.sqrt(cov[3, 3])))


def _xyz_yaw(x: np.ndarray) -> np.ndarray:
    return pose_matrix(rot_z(float(x[3])), x[:3])


def _world_residuals(x: np.ndarray, entries: list) -> tuple[list[np.ndarray], list[np.ndarray]]:
    def residual(xx: np.ndarray, measured: np.ndarray, estimated: np.ndarray) -> np.ndarray:
        return np.asarray(gtsam.Pose3.Logmap(gtsam.Pose3(invert_pose(_xyz_yaw(xx) @ estimated) @ measured)), float)

    rs, Js = [], []
    eps = 1e-6
    for measured, _, estimated in entries:
        rs.append(residual(x, measured, estimated))
        Js.append(np.column_stack([(residual(x + eps * e, measured, estimated) - residual(x - eps * e, measured, estimated)) / (2 * eps)
                                   for e in np.eye(4)]))
    return rs, Js


def interpolate_pose(T0: np.ndarray, T1: np.ndarray, a: float) -> np.ndarray:
    """The pose a fraction ``a`` of the way from T0 to T1 (position linear, rotation along the geodesic)."""
    R = T0[:3, :3] @ so3_exp(a * so3_log(T0[:3, :3].T @ T1[:3, :3]))
    return pose_matrix(R, (1.0 - a) * T0[:3, 3] + a * T1[:3, 3])
