"""Compiled forward kinematics of the foot chains: contact points and foot Jacobians.

The per-joint-sample kinematics of :class:`fgquad.frontend.leg_velocity.LegOdometry`, in
numba (compiled on first use, cached on disk), on the chains of
:class:`fgquad.robot.model.FootChains`; ``tests/test_compiled_kernels.py`` holds it to
pinocchio.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from fgquad.kernels import cross3


@njit(cache=True)
def chain_kinematics(q, up, radius, rolling, q_index, joint_R, joint_t, axis_kind, axis, frame_R, frame_t):  # noqa: ANN001, ANN202
    """Foot contact points (F, 3) and LOCAL_WORLD_ALIGNED foot-frame Jacobians (F, n, 6) over the leg joints.

    Pinocchio's operations (``computeJointJacobians``, ``getFrameJacobian``,
    ``updateFramePlacement``) on the chains of :class:`fgquad.robot.model.FootChains`: the
    joint frame o_M_i = o_M_parent (placement · rotation(q)), the joint column (t_i × ω, ω)
    with ω = R_i axis, moved to the foot frame's origin p: linear −= p × ω. The contact
    point is p − r u for a rolling foot, else p.
    """
    F, n = q_index.shape
    contact = np.empty((F, 3))
    jac = np.empty((F, n, 6))
    L = np.empty((3, 3))
    R = np.empty((3, 3))
    Rn = np.empty((3, 3))
    t = np.empty(3)
    for f in range(F):
        R[:] = 0.0
        R[0, 0] = R[1, 1] = R[2, 2] = 1.0
        t[:] = 0.0
        for k in range(n):
            angle = q[q_index[f, k]]
            c, s = math.cos(angle), math.sin(angle)
            P = joint_R[f, k]
            kind = axis_kind[f, k]
            # L = placement rotation · joint rotation
            for i in range(3):
                p0, p1, p2 = P[i, 0], P[i, 1], P[i, 2]
                if kind == 0:  # [[1, 0, 0], [0, c, −s], [0, s, c]]
                    L[i, 0], L[i, 1], L[i, 2] = p0, p1 * c + p2 * s, p2 * c - p1 * s
                elif kind == 1:  # [[c, 0, s], [0, 1, 0], [−s, 0, c]]
                    L[i, 0], L[i, 1], L[i, 2] = p0 * c - p2 * s, p1, p0 * s + p2 * c
                elif kind == 2:  # [[c, −s, 0], [s, c, 0], [0, 0, 1]]
                    L[i, 0], L[i, 1], L[i, 2] = p0 * c + p1 * s, p1 * c - p0 * s, p2
                else:
                    ax, ay, az = axis[f, k, 0], axis[f, k, 1], axis[f, k, 2]
                    u = 1.0 - c
                    m00, m01, m02 = c + u * ax * ax, u * ax * ay - s * az, u * ax * az + s * ay
                    m10, m11, m12 = u * ax * ay + s * az, c + u * ay * ay, u * ay * az - s * ax
                    m20, m21, m22 = u * ax * az - s * ay, u * ay * az + s * ax, c + u * az * az
                    L[i, 0] = p0 * m00 + p1 * m10 + p2 * m20
                    L[i, 1] = p0 * m01 + p1 * m11 + p2 * m21
                    L[i, 2] = p0 * m02 + p1 * m12 + p2 * m22
            # o_M_i = o_M_parent · (placement translation, L)
            pt = joint_t[f, k]
            t0 = R[0, 0] * pt[0] + R[0, 1] * pt[1] + R[0, 2] * pt[2] + t[0]
            t1 = R[1, 0] * pt[0] + R[1, 1] * pt[1] + R[1, 2] * pt[2] + t[1]
            t2 = R[2, 0] * pt[0] + R[2, 1] * pt[1] + R[2, 2] * pt[2] + t[2]
            t[0], t[1], t[2] = t0, t1, t2
            for i in range(3):
                for j in range(3):
                    Rn[i, j] = R[i, 0] * L[0, j] + R[i, 1] * L[1, j] + R[i, 2] * L[2, j]
            R[:] = Rn
            ax, ay, az = axis[f, k, 0], axis[f, k, 1], axis[f, k, 2]
            wx = R[0, 0] * ax + R[0, 1] * ay + R[0, 2] * az
            wy = R[1, 0] * ax + R[1, 1] * ay + R[1, 2] * az
            wz = R[2, 0] * ax + R[2, 1] * ay + R[2, 2] * az
            col = jac[f, k]
            col[0], col[1], col[2] = cross3(t0, t1, t2, wx, wy, wz)  # t_i × ω
            col[3], col[4], col[5] = wx, wy, wz
        ft = frame_t[f]
        px = R[0, 0] * ft[0] + R[0, 1] * ft[1] + R[0, 2] * ft[2] + t[0]
        py = R[1, 0] * ft[0] + R[1, 1] * ft[1] + R[1, 2] * ft[2] + t[1]
        pz = R[2, 0] * ft[0] + R[2, 1] * ft[1] + R[2, 2] * ft[2] + t[2]
        for k in range(n):
            col = jac[f, k]
            x, y, z = cross3(px, py, pz, col[3], col[4], col[5])  # p × ω
            col[0], col[1], col[2] = col[0] - x, col[1] - y, col[2] - z
        if rolling:
            r = radius[f]
            contact[f, 0], contact[f, 1], contact[f, 2] = px - r * up[0], py - r * up[1], pz - r * up[2]
        else:
            contact[f, 0], contact[f, 1], contact[f, 2] = px, py, pz
    return contact, jac
