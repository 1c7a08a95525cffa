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
  ``map_T_world · world_T_base_estimated_i`` (residual ``Log(predicted⁻¹ · measured)``), each
  weighted by the measurement's and the estimate's covariance together: a far tag's pose has its
  rotation and translation nearly perfectly correlated, so an estimate's tilt taken as exact
  would move the fitted translation by its error times the distance to the tags.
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
    rot_z,
    rpy_matrix,
    so3_exp,
    so3_log,
    yaw_of,
)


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


def fit_map_T_world(entries: list[tuple[np.ndarray, np.ndarray, np.ndarray]],
                    iterations: int = 5) -> tuple[np.ndarray, tuple[float, float]]:
    """``map_T_world`` (x, y, z, yaw) from (map_T_base measured, the residual's covariance, world_T_base estimated).

    Returns:
        (map_T_world (4, 4), (the largest translation standard deviation [m], the yaw's [rad])).
    """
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
