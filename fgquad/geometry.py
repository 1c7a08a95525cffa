"""Small SO(3) and quaternion helpers on numpy arrays (no allocation-heavy wrappers).

Conventions: rotation matrices map the child frame into the parent (``world_R_base``
takes base vectors to world); quaternions are (x, y, z, w); yaw is the Z angle of a
Z-Y-X (yaw-pitch-roll) decomposition; perturbations are on the right, R·Exp(δθ).
"""

from __future__ import annotations

import numpy as np

from fgquad import kernels

# the compiled kernels' helpers, run as plain Python on floats (one definition, fgquad.kernels)
_so3_exp9 = kernels.so3_exp9.py_func
_inv33_checked = kernels.inv33_checked.py_func
_quat_xyzw_from_rows = kernels.quat_xyzw_from_rows.py_func


def skew(v: np.ndarray) -> np.ndarray:
    """The cross-product matrix [v]x, so that skew(a) @ b == cross(a, b)."""
    x, y, z = v.tolist() if type(v) is np.ndarray else v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def so3_exp_rows(x: float, y: float, z: float) -> list[list[float]]:
    """:func:`so3_exp` of the rotation vector (x, y, z) [rad] as nested lists (rows), on floats.

    For code that chains 3x3 products in plain Python, where numpy's per-call overhead
    exceeds the arithmetic.
    """
    e00, e01, e02, e10, e11, e12, e20, e21, e22 = _so3_exp9(x, y, z)
    return [[e00, e01, e02], [e10, e11, e12], [e20, e21, e22]]


def so3_exp(phi: np.ndarray) -> np.ndarray:
    """Rotation matrix of the rotation vector ``phi`` [rad] (Rodrigues)."""
    x, y, z = phi.tolist() if type(phi) is np.ndarray else phi
    return np.array(so3_exp_rows(float(x), float(y), float(z)))


def matmul33(A: list[list[float]], B: list[list[float]]) -> list[list[float]]:
    """A B for 3x3 matrices given as rows."""
    (b00, b01, b02), (b10, b11, b12), (b20, b21, b22) = B
    return [
        [a0 * b00 + a1 * b10 + a2 * b20, a0 * b01 + a1 * b11 + a2 * b21, a0 * b02 + a1 * b12 + a2 * b22] for a0, a1, a2 in A
    ]


def inv33(M: list[list[float]]) -> list[list[float]]:
    """Inverse of a 3x3 matrix given as rows (adjugate over determinant).

    Raises:
        numpy.linalg.LinAlgError: a singular matrix, as ``np.linalg.inv`` would.
    """
    (a, b, c), (d, e, f), (g, h, i) = M
    ok, i00, i01, i02, i10, i11, i12, i20, i21, i22 = _inv33_checked(a, b, c, d, e, f, g, h, i)
    if not ok:
        raise np.linalg.LinAlgError("Singular matrix")
    return [[i00, i01, i02], [i10, i11, i12], [i20, i21, i22]]


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector [rad] of the rotation matrix ``R`` (inverse of :func:`so3_exp`)."""
    cos_angle = np.clip((np.trace(R) - 1.0) * 0.5, -1.0, 1.0)
    angle = float(np.arccos(cos_angle))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if angle < 1e-8:
        return 0.5 * w
    if np.pi - angle < 1e-6:  # near pi: axis from the symmetric part
        axis = np.sqrt(np.maximum((np.diag(R) + 1.0) * 0.5, 0.0))
        i = int(np.argmax(axis))
        axis = (R[:, i] + np.eye(3)[i]) / np.sqrt(2.0 * (1.0 + R[i, i]))
        return angle * axis
    return angle / (2.0 * np.sin(angle)) * w


def rot_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def yaw_of(R: np.ndarray) -> float:
    """Yaw [rad] of a Z-Y-X decomposition R = Rz(yaw) Ry(pitch) Rx(roll)."""
    return float(np.arctan2(R[1, 0], R[0, 0]))


def roll_pitch_of(R: np.ndarray) -> tuple[float, float]:
    """Roll and pitch [rad] of a Z-Y-X decomposition."""
    return float(np.arctan2(R[2, 1], R[2, 2])), float(np.arcsin(np.clip(-R[2, 0], -1.0, 1.0)))


def remove_yaw(R: np.ndarray) -> np.ndarray:
    """``R`` with its Z-Y-X yaw set to zero (roll and pitch kept)."""
    return rot_z(-yaw_of(R)) @ R


def wrap_angle(angle: float | np.ndarray) -> float | np.ndarray:
    """Wrap to [-pi, pi)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def tilt_from_specific_force(sensor_f: np.ndarray) -> np.ndarray:
    """world_R_sensor with yaw 0 such that the sensor's specific force points up in the world.

    At rest an accelerometer reads +g along the world up axis, so ``world_R_sensor @
    sensor_f`` must be parallel to world z.

    Args:
        sensor_f: mean specific force in the sensor frame [m/s^2].
    """
    f = np.asarray(sensor_f, float)
    roll = np.arctan2(f[1], f[2])
    pitch = np.arctan2(-f[0], np.hypot(f[1], f[2]))
    return rot_y(pitch) @ rot_x(roll)


def quat_xyzw_from_matrix(R: np.ndarray | list[list[float]]) -> np.ndarray:
    """Unit quaternion (x, y, z, w), w >= 0, of a rotation matrix (an array or nested lists, rows)."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = R.tolist() if type(R) is np.ndarray else R
    return np.array(_quat_xyzw_from_rows(m00, m01, m02, m10, m11, m12, m20, m21, m22))


def matrix_from_quat_xyzw(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a quaternion (x, y, z, w); normalises the input."""
    x, y, z, w = np.asarray(q, float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def rpy_matrix(rpy: np.ndarray) -> np.ndarray:
    """The rotation of URDF roll-pitch-yaw angles [rad]: Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


# ----------------------------------------------------------------------------- poses as 4x4 matrices


def pose_matrix(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    """The 4x4 pose of rotation ``R`` and translation ``p``."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


def invert_pose(T: np.ndarray) -> np.ndarray:
    """a_T_b -> b_T_a."""
    R, t = T[:3, :3], T[:3, 3]
    return pose_matrix(R.T, -R.T @ t)


def pose_adjoint(T: np.ndarray) -> np.ndarray:
    """Ad(T) in GTSAM's [rotation, translation] tangent order: T Exp(ξ) = Exp(Ad ξ) T."""
    R, t = T[:3, :3], T[:3, 3]
    Ad = np.zeros((6, 6))
    Ad[0:3, 0:3] = R
    Ad[3:6, 3:6] = R
    Ad[3:6, 0:3] = skew(t) @ R
    return Ad


def pose_within(T: np.ndarray, max_m: float, max_rad: float) -> bool:
    """The pose (a relative one) moves by at most ``max_m`` and turns by at most ``max_rad``."""
    angle = np.arccos(np.clip((np.trace(T[:3, :3]) - 1.0) / 2.0, -1.0, 1.0))
    return bool(np.linalg.norm(T[:3, 3]) <= max_m and angle <= max_rad)


class DegenerateFitError(ValueError):
    """Points that do not determine a rotation (all on one point or one line)."""


def rigid_fit(source_xyz: np.ndarray, target_xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R, t minimising sum |target − (R source + t)|² (Umeyama 1991, no scale).

    As evo's ``umeyama_alignment``: means, cross-covariance, SVD, reflection fix.

    Args:
        source_xyz: (N, 3) points.
        target_xyz: (N, 3) the corresponding points.

    Returns:
        (3, 3) rotation and (3,) translation.

    Raises:
        DegenerateFitError: the points do not determine a rotation.
        ValueError: the arrays are not both (N, 3).
    """
    x = np.asarray(source_xyz, dtype=float)
    y = np.asarray(target_xyz, dtype=float)
    if x.shape != y.shape or x.ndim != 2 or x.shape[1] != 3:
        raise ValueError("source and target must both be (N, 3)")
    mean_x = x.mean(axis=0)
    mean_y = y.mean(axis=0)
    cov_xy = (y - mean_y).T @ (x - mean_x) / len(x)
    u, d, vt = np.linalg.svd(cov_xy)
    if np.count_nonzero(d > np.finfo(d.dtype).eps) < 2:
        raise DegenerateFitError("the points do not determine a rotation")
    s = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0.0:
        s[2, 2] = -1.0
    r = u @ s @ vt
    return r, mean_y - r @ mean_x
