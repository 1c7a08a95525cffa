"""Camera calibration files: a ROS ``camera_info`` YAML (the output of ``camera_calibration``) to CameraInfo.

The format::

    image_width: 640
    image_height: 480
    camera_name: front
    camera_matrix: {rows: 3, cols: 3, data: [fx, 0, cx, 0, fy, cy, 0, 0, 1]}
    distortion_model: plumb_bob
    distortion_coefficients: {rows: 1, cols: 5, data: [k1, k2, p1, p2, k3]}
    rectification_matrix: {rows: 3, cols: 3, data: [...]}
    projection_matrix: {rows: 3, cols: 4, data: [...]}

``plumb_bob`` and ``rational_polynomial`` coefficients are OpenCV's (k1, k2, p1, p2, k3[, k4, k5, k6]);
``equidistant`` (fisheye) is refused, as the pose solver takes OpenCV's standard model only.
Rectification and projection matrices are read for their shape only: the corners are those of the raw
(unrectified) image, described by K and D.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from fgquad.errors import CameraError
from fgquad.measurements import CameraInfo

# distortion model: the numbers of coefficients allowed
_MODELS = {"plumb_bob": (4, 5), "rational_polynomial": (8,), "none": (0,), "": (0, 4, 5, 8)}


def read_camera_info(path: str | Path) -> CameraInfo:
    """The calibration in a ROS ``camera_info`` YAML file.

    Args:
        path: the YAML file.

    Returns:
        CameraInfo with ``stamp_s`` 0, K (3x3) and D (OpenCV's order, possibly empty).

    Raises:
        CameraError: a missing or unparsable file, a missing key, a camera matrix that is not 3x3 of
            finite numbers with positive focal lengths, or an unsupported distortion model.
    """
    import yaml

    path = Path(path)
    if not path.is_file():
        raise CameraError(f"--camera {path}: no such file")
    try:
        data = yaml.safe_load(path.read_text())
    except (yaml.YAMLError, UnicodeDecodeError) as exc:
        raise CameraError(f"--camera {path}: not valid YAML ({str(exc).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise CameraError(f"--camera {path}: expected a ROS camera_info mapping (image_width, camera_matrix, ...)")
    K = _matrix(data, "camera_matrix", (3, 3), path)
    if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0.0, 0.0, 1.0]):
        raise CameraError(f"--camera {path}: camera_matrix must be [fx, s, cx, 0, fy, cy, 0, 0, 1] with fx, fy > 0")
    model = str(data.get("distortion_model") or "")
    if model not in _MODELS:
        raise CameraError(f"--camera {path}: unsupported distortion_model {model!r} (plumb_bob, rational_polynomial)")
    D = _numbers(data.get("distortion_coefficients", {"data": []}), "distortion_coefficients", path)
    if D.size not in _MODELS[model]:
        raise CameraError(f"--camera {path}: {model or 'the distortion model'} takes {_MODELS[model]} coefficients, got {D.size}")
    for key, shape in (("rectification_matrix", (3, 3)), ("projection_matrix", (3, 4))):
        if key in data:
            _matrix(data, key, shape, path)
    return CameraInfo(stamp_s=0.0, width=_size(data, "image_width", path), height=_size(data, "image_height", path),
                      K=K, D=D, distortion_model=model)


def _numbers(node: Any, key: str, path: Path) -> np.ndarray:
    values = node.get("data") if isinstance(node, dict) else node
    try:
        array = np.asarray(values if values is not None else [], dtype=np.float64).ravel()
    except (TypeError, ValueError):
        raise CameraError(f"--camera {path}: {key} must be a list of numbers") from None
    if not np.all(np.isfinite(array)):
        raise CameraError(f"--camera {path}: {key} holds non-finite numbers")
    return array


def _matrix(data: dict[str, Any], key: str, shape: tuple[int, int], path: Path) -> np.ndarray:
    if key not in data:
        raise CameraError(f"--camera {path}: no {key}")
    values = _numbers(data[key], key, path)
    if values.size != shape[0] * shape[1]:
        raise CameraError(f"--camera {path}: {key} must hold {shape[0]}x{shape[1]} numbers, got {values.size}")
    return values.reshape(shape)


def _size(data: dict[str, Any], key: str, path: Path) -> int:
    value = data.get(key, 0)
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise CameraError(f"--camera {path}: {key} must be a non-negative integer, got {value!r}")
    return value
