"""Typed measurements: what the log reader emits and every estimator consumes.

All stamps are seconds (float64) on the log's clock. Vectors are numpy arrays in the
frame their name or docstring gives.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


def all_finite(a: np.ndarray) -> bool:
    """np.all(np.isfinite(a)), without the ufunc overhead for the usual small 1-D array (a reading's vector)."""
    if type(a) is np.ndarray and a.ndim == 1:
        values = a.tolist()
        # a NaN or an infinity makes the sum non-finite; a finite sum can overflow only for values near 1e308
        return math.isfinite(sum(values)) or all(map(math.isfinite, values))
    return bool(np.all(np.isfinite(a)))


@dataclass(slots=True)
class ImuSample:
    """One IMU reading in the IMU frame.

    Attributes:
        stamp_s: time [s].
        imu_omega: angular rate [rad/s], shape (3,).
        imu_f: specific force [m/s^2] (reads +9.81 up at rest), shape (3,).
    """

    stamp_s: float
    imu_omega: np.ndarray
    imu_f: np.ndarray


@dataclass(slots=True)
class JointState:
    """Joint encoder reading, positions by name [rad]; velocities [rad/s] optional."""

    stamp_s: float
    names: tuple[str, ...]
    positions: np.ndarray
    velocities: np.ndarray | None = None
    efforts: np.ndarray | None = None


@dataclass(slots=True)
class FootForce:
    """One foot sensor reading (pressure or force, raw units allowed)."""

    stamp_s: float
    foot: str
    value: float


@dataclass(slots=True)
class GaitPlan:
    """Planned contact per foot from the controller."""

    stamp_s: float
    feet: tuple[str, ...]
    stance: np.ndarray  # bool per foot
    phase: np.ndarray  # [0, 1) within the current stance or swing


@dataclass(slots=True)
class GroundTruthPose:
    """Reference pose (mocap or simulator): world_T_body. Never read by estimators."""

    stamp_s: float
    world_p_body: np.ndarray
    world_q_body_xyzw: np.ndarray


@dataclass(slots=True)
class GroundTruthContact:
    """True contact per foot (simulator only), for scoring contact detection."""

    stamp_s: float
    feet: tuple[str, ...]
    in_contact: np.ndarray  # bool per foot


@dataclass(slots=True)
class GroundTruthTwist:
    """Reference twist: linear [m/s] and angular [rad/s] velocity, in the frame of ``frame_id``."""

    stamp_s: float
    linear: np.ndarray
    angular: np.ndarray
    frame_id: str = ""


@dataclass(slots=True)
class PointCloud:
    """A LiDAR scan in the LiDAR frame: (N, 3) float32 points, optional per-point fields."""

    stamp_s: float
    points_xyz: np.ndarray
    frame_id: str = ""
    fields: dict[str, np.ndarray] = field(default_factory=dict)


@dataclass(slots=True)
class Image:
    """A compressed camera image (PNG or JPEG bytes)."""

    stamp_s: float
    data: bytes
    format: str
    frame_id: str = ""


@dataclass(slots=True)
class CameraInfo:
    """Camera intrinsics: K (3x3), distortion coefficients, image size."""

    stamp_s: float
    width: int
    height: int
    K: np.ndarray
    D: np.ndarray
    distortion_model: str = ""


Measurement = (
    ImuSample
    | JointState
    | FootForce
    | GaitPlan
    | GroundTruthPose
    | GroundTruthTwist
    | GroundTruthContact
    | PointCloud
    | Image
    | CameraInfo
)

GROUND_TRUTH_TYPES = (GroundTruthPose, GroundTruthTwist, GroundTruthContact)
