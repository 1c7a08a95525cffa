"""The small numba helpers the compiled kernels share, each written once.

3x3 inverse, SO(3) exponential, quaternion of a rotation matrix, cross product, a small
dense product and the information-weighted fusion of 3-vectors. Called from the kernels
in ``estimators/eskf_core.py``, ``estimators/ekf.py``, ``frontend/leg_velocity.py`` and
``robot/kinematics.py``; inlined there (``inline="always"``), so a kernel computes exactly
what it did with the arithmetic written out in place. Scalars go in and out as floats
(tuples, row-major for matrices): no allocation on the per-sample paths.
:mod:`fgquad.geometry` runs the same functions as plain Python (``.py_func``) for code on
floats outside the kernels. ``tests/test_compiled_kernels.py`` holds each to a numpy twin.
The kernels' ring buffers (rows ``(head + k) % C``, ``at`` = [head, count]) grow by :func:`grown_rings`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


def grown_rings(at: np.ndarray, *rings: np.ndarray) -> tuple[np.ndarray, ...]:
    """Ring buffers sharing one ``at`` = [head row, count], each copied oldest row first into one twice as long;
    ``at``'s head set to 0 to match."""
    head, count = int(at[0]), int(at[1])
    out = []
    for ring in rings:
        grown = np.zeros((2 * len(ring), *ring.shape[1:]), dtype=ring.dtype)
        grown[:count] = ring[(head + np.arange(count)) % len(ring)]
        out.append(grown)
    at[0] = 0
    return tuple(out)


@njit(cache=True, inline="always")
def cross3(ax, ay, az, bx, by, bz):  # noqa: ANN001, ANN201
    """a × b of two 3-vectors given by their components."""
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


@njit(cache=True, inline="always")
def inv33_checked(a, b, c, d, e, f, g, h, i):  # noqa: ANN001, ANN201
    """(invertible, the 9 entries of the inverse) of rows (a b c; d e f; g h i): adjugate over determinant.

    Zeros when the determinant is exactly zero. A symmetric input gives an exactly
    symmetric inverse (the mirrored cofactors are the same products).
    """
    A, B, C = e * i - f * h, f * g - d * i, d * h - e * g
    det = a * A + b * B + c * C
    if det == 0.0:
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    r = 1.0 / det
    return (True, A * r, (c * h - b * i) * r, (b * f - c * e) * r, B * r, (a * i - c * g) * r, (c * d - a * f) * r,
            C * r, (b * g - a * h) * r, (a * e - b * d) * r)  # fmt: skip


@njit(cache=True, inline="always")
def inv33(a, b, c, d, e, f, g, h, i):  # noqa: ANN001, ANN201
    """The 9 entries (row-major) of the inverse of rows (a b c; d e f; g h i).

    Raises:
        numpy.linalg.LinAlgError: a singular matrix, as ``np.linalg.inv`` would.
    """
    ok, i00, i01, i02, i10, i11, i12, i20, i21, i22 = inv33_checked(a, b, c, d, e, f, g, h, i)
    if not ok:
        raise np.linalg.LinAlgError("Singular matrix")
    return i00, i01, i02, i10, i11, i12, i20, i21, i22


@njit(cache=True, inline="always")
def so3_exp9(x, y, z):  # noqa: ANN001, ANN201
    """Exp of the rotation vector (x, y, z) [rad], the 9 entries row-major: I + a [φ]× + b [φ]×²

    with a = sin|φ|/|φ|, b = (1 − cos|φ|)/|φ|² (a = 1, b = ½ below 1e-8 rad).
    """
    angle = math.sqrt(x * x + y * y + z * z)
    if angle < 1e-8:
        a, b = 1.0, 0.5
    else:
        a, b = math.sin(angle) / angle, (1.0 - math.cos(angle)) / angle**2
    bx, by, bz = b * x, b * y, b * z  # (b [φ]×) [φ]×, the products in the order a 3x3 matmul takes them
    return (
        1.0 - (bz * z + by * y), by * x - a * z, bz * x + a * y,
        bx * y + a * z, 1.0 - (bz * z + bx * x), bz * y - a * x,
        bx * z - a * y, by * z + a * x, 1.0 - (by * y + bx * x),
    )  # fmt: skip


@njit(cache=True, inline="always")
def quat_xyzw_from_rows(m00, m01, m02, m10, m11, m12, m20, m21, m22):  # noqa: ANN001, ANN201
    """Unit quaternion (x, y, z, w), w ≥ 0, of a rotation matrix given by its rows.

    From the trace when it is positive, else from the largest diagonal entry; normalised.
    """
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        x, y, z, w = (m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        x, y, z, w = 0.25 * s, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        x, y, z, w = (m01 + m10) / s, 0.25 * s, (m12 + m21) / s, (m02 - m20) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        x, y, z, w = (m02 + m20) / s, (m12 + m21) / s, 0.25 * s, (m10 - m01) / s
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if w < 0.0:
        n = -n
    return x / n, y / n, z / n, w / n


@njit(cache=True)
def matmul(A, B):  # noqa: ANN001, ANN201
    """A B (dense, small), summing over the inner index in order."""
    n, m, k = A.shape[0], B.shape[1], A.shape[1]
    out = np.zeros((n, m))
    for i in range(n):
        for j in range(k):
            a = A[i, j]
            for c in range(m):
                out[i, c] += a * B[j, c]
    return out


@njit(cache=True, inline="always")
def fuse_information(zs, covs, n):  # noqa: ANN001, ANN201
    """Information-weighted mean of the first ``n`` 3-vectors z_i with covariances C_i.

    I_i = C_i⁻¹, Σ = (Σ_i I_i)⁻¹, z = Σ Σ_i I_i z_i.

    Args:
        zs: (≥n, 3) the vectors; covs: (≥n, 3, 3) their covariances.

    Returns:
        (z as 3 floats, Σ as 9 floats row-major, the (n, 3, 3) informations I_i).

    Raises:
        numpy.linalg.LinAlgError: a singular C_i or Σ_i I_i.
    """
    infos = np.empty((n, 3, 3))
    s00 = s01 = s02 = s10 = s11 = s12 = s20 = s21 = s22 = 0.0  # Σ I_i
    b0 = b1 = b2 = 0.0  # Σ I_i z_i
    for k in range(n):
        zx, zy, zz = zs[k, 0], zs[k, 1], zs[k, 2]
        c = covs[k]
        i00, i01, i02, i10, i11, i12, i20, i21, i22 = inv33(c[0, 0], c[0, 1], c[0, 2], c[1, 0], c[1, 1], c[1, 2], c[2, 0], c[2, 1], c[2, 2])
        s00, s01, s02, s10, s11, s12 = s00 + i00, s01 + i01, s02 + i02, s10 + i10, s11 + i11, s12 + i12
        s20, s21, s22 = s20 + i20, s21 + i21, s22 + i22
        b0 += i00 * zx + i01 * zy + i02 * zz
        b1 += i10 * zx + i11 * zy + i12 * zz
        b2 += i20 * zx + i21 * zy + i22 * zz
        info = infos[k]
        info[0, 0], info[0, 1], info[0, 2], info[1, 0], info[1, 1], info[1, 2] = i00, i01, i02, i10, i11, i12
        info[2, 0], info[2, 1], info[2, 2] = i20, i21, i22
    f00, f01, f02, f10, f11, f12, f20, f21, f22 = inv33(s00, s01, s02, s10, s11, s12, s20, s21, s22)
    z = (f00 * b0 + f01 * b1 + f02 * b2, f10 * b0 + f11 * b1 + f12 * b2, f20 * b0 + f21 * b1 + f22 * b2)
    return z, (f00, f01, f02, f10, f11, f12, f20, f21, f22), infos
