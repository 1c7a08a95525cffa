"""Compiled kernels of the leg velocity (numba, cached on disk).

The per-joint-sample steps of :class:`fgquad.frontend.leg_velocity.LegOdometry`: the
rolling travel, the differentiator's line, the per-foot velocities and their fusion, and
(``leg_sample_kernel``) all of them with the chain kinematics in one call. The arithmetic is
written in the order the float code it replaced had it. Shared helpers (cross product, 3x3
inverse, the information-weighted fusion) live in :mod:`fgquad.kernels`; the numpy twins the
tests hold these kernels to are in ``tests/test_compiled_kernels.py``, and
``tests/test_leg_odometry.py`` holds ``leg_sample_kernel`` to the Python path it replaces.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from fgquad.kernels import cross3, fuse_information
from fgquad.robot.kinematics import chain_kinematics


@njit(cache=True)
def roll_kernel(stance1, stance0, contact, J1, J0, q1, q0, cols, w0, w1, u0, u1, rolled, radius, dt):  # noqa: ANN001, ANN202
    """Rolling travel s of the feet in stance at both samples, and the anchors a = c − s: (anchors, s), both (F, 3).

    Foot rotation dφ = dθ + ½ (J_ω(k−1) + J_ω(k)) Δq, with dθ the base rotation; s ← s − dθ × s + r (dφ × u).
    """
    tx, ty, tz = 0.5 * (w0[0] + w1[0]) * dt, 0.5 * (w0[1] + w1[1]) * dt, 0.5 * (w0[2] + w1[2]) * dt  # base rotation, base axes
    ux, uy, uz = 0.5 * (u0[0] + u1[0]), 0.5 * (u0[1] + u1[1]), 0.5 * (u0[2] + u1[2])
    F, n = cols.shape
    anchors = contact.copy()
    out = np.zeros((F, 3))
    for i in range(F):
        if not (stance1[i] and stance0[i]):
            continue
        fx = fy = fz = 0.0
        for k in range(n):
            j = cols[i, k]
            dq = q1[j] - q0[j]
            fx += (J0[i, k, 3] + J1[i, k, 3]) * dq
            fy += (J0[i, k, 4] + J1[i, k, 4]) * dq
            fz += (J0[i, k, 5] + J1[i, k, 5]) * dq
        fx, fy, fz = tx + fx * 0.5, ty + fy * 0.5, tz + fz * 0.5
        sx, sy, sz = rolled[i, 0], rolled[i, 1], rolled[i, 2]
        r = radius[i]
        dx, dy, dz = cross3(tx, ty, tz, sx, sy, sz)  # dθ × s
        gx, gy, gz = cross3(fx, fy, fz, ux, uy, uz)  # dφ × u
        sx, sy, sz = sx - dx + r * gx, sy - dy + r * gy, sz - dz + r * gz
        out[i, 0], out[i, 1], out[i, 2] = sx, sy, sz
        anchors[i, 0], anchors[i, 1], anchors[i, 2] = contact[i, 0] - sx, contact[i, 1] - sy, contact[i, 2] - sz
    return anchors, out


@njit(cache=True)
def slope_derivative_kernel(stamps, q, last, n, lag):  # noqa: ANN001, ANN202
    """q̇ at sample ``last − lag`` from the line fitted to the ``n`` samples ending at ``last``, and Σ c_i².

    The first-order :meth:`fgquad.frontend.differentiator.LeastSquaresDifferentiator.weights`
    (c_i = d_i / Σ d_j², d_i the stamps' deviations from their mean, relative to the
    evaluation stamp) on rings: row ``k % len(stamps)`` of ``stamps`` (H,) and ``q`` (H, nq)
    holds sample k. Returns (q̇ (nq,), Σ c_i²), var(q̇_j) = σ_q² Σ c_i².
    """
    H, nq = q.shape
    first = last - n + 1
    ref = stamps[(last - lag) % H]
    mean = 0.0
    for i in range(n):
        mean += stamps[(first + i) % H] - ref
    mean /= n
    dd = 0.0
    for i in range(n):
        d = stamps[(first + i) % H] - ref - mean
        dd += d * d
    qd = np.zeros(nq)
    gain = 0.0
    for i in range(n):
        row = (first + i) % H
        c = (stamps[row] - ref - mean) / dd
        gain += c * c
        for j in range(nq):
            qd[j] += c * q[row, j]
    return qd, gain


@njit(cache=True)
def jacobian_velocity_kernel(feet, jac, contact, up, radius, rolling, cols, qd, omega, qd_var, floor, gyro_var):  # noqa: ANN001, ANN202
    """−(J_c q̇ + ω × c) and σ² J_c J_cᵀ per stance foot, fused (:func:`_fuse_kernel`): (v, cov, per_v, per_cov)."""
    m, n = feet.shape[0], cols.shape[1]
    per_v = np.empty((m, 3))
    per_enc = np.empty((m, 6))
    wx, wy, wz = omega[0], omega[1], omega[2]
    ux, uy, uz = up[0], up[1], up[2]
    for k in range(m):
        i = feet[k]
        r = radius[i]
        vx = vy = vz = s00 = s01 = s02 = s11 = s12 = s22 = 0.0
        for kk in range(n):
            c0, c1, c2, c3, c4, c5 = jac[i, kk, 0], jac[i, kk, 1], jac[i, kk, 2], jac[i, kk, 3], jac[i, kk, 4], jac[i, kk, 5]
            if rolling:  # J_c = J_p + r [u]× J_ω
                gx, gy, gz = cross3(ux, uy, uz, c3, c4, c5)
                x, y, z = c0 + r * gx, c1 + r * gy, c2 + r * gz
            else:
                x, y, z = c0, c1, c2
            qdj = qd[cols[i, kk]]
            vx += x * qdj
            vy += y * qdj
            vz += z * qdj
            s00 += x * x
            s01 += x * y
            s02 += x * z
            s11 += y * y
            s12 += y * z
            s22 += z * z
        lx, ly, lz = cross3(wx, wy, wz, contact[i, 0], contact[i, 1], contact[i, 2])  # ω × c
        per_v[k, 0], per_v[k, 1], per_v[k, 2] = -(vx + lx), -(vy + ly), -(vz + lz)
        e = per_enc[k]
        e[0], e[1], e[2], e[3], e[4], e[5] = qd_var * s00, qd_var * s01, qd_var * s02, qd_var * s11, qd_var * s12, qd_var * s22
    levers = np.empty((m, 3))
    for k in range(m):
        levers[k] = contact[feet[k]]
    v, cov, per_cov = fuse_kernel(per_v, per_enc, levers, gyro_var, floor)
    return v, cov, per_v, per_cov


@njit(cache=True)
def fuse_kernel(per_v, per_enc, levers, gyro_var, floor):  # noqa: ANN001, ANN202
    """Information-weighted mean over the feet; the common gyro noise (lever c × δω) added once: (v, cov, per_cov).

    With the per-foot covariances M_i (encoder terms and the floor), information I_i = M_i⁻¹
    and Σ = (Σ_i I_i)⁻¹: v = Σ Σ_i I_i v_i, and the gyro error δω moves v by
    −G δω with G = Σ Σ_i I_i [c_i]×, so Cov(v) = Σ + σ_ω² G Gᵀ. Each foot's own covariance
    is M_i + σ_ω² [c_i]× [c_i]×ᵀ.

    Args:
        per_v: (m, 3) per-foot base velocities; per_enc: (m, 6) their encoder covariances, as the six
        upper-triangle entries (00, 01, 02, 11, 12, 22); levers: (m, 3) the points the gyro
        error δω is crossed with; gyro_var: σ_ω²; floor: the per-axis floor variance.
    """
    gv = gyro_var
    m = per_v.shape[0]
    M = np.empty((m, 3, 3))  # M_i: the encoder terms and the floor
    per_cov = np.empty((m, 3, 3))
    for k in range(m):
        m00, m01, m02, m11, m12, m22 = per_enc[k, 0], per_enc[k, 1], per_enc[k, 2], per_enc[k, 3], per_enc[k, 4], per_enc[k, 5]
        m00, m11, m22 = m00 + floor, m11 + floor, m22 + floor
        Mk = M[k]
        Mk[0, 0], Mk[0, 1], Mk[0, 2], Mk[1, 0], Mk[1, 1], Mk[1, 2], Mk[2, 0], Mk[2, 1], Mk[2, 2] = m00, m01, m02, m01, m11, m12, m02, m12, m22
        # M + σ_ω² [c]× [c]×ᵀ
        lx, ly, lz = levers[k, 0], levers[k, 1], levers[k, 2]
        xy, xz, yz = m01 - gv * (ly * lx), m02 - gv * (lz * lx), m12 - gv * (lz * ly)
        xx, yy, zz = m00 + gv * (lz * lz + ly * ly), m11 + gv * (lz * lz + lx * lx), m22 + gv * (ly * ly + lx * lx)
        c = per_cov[k]
        c[0, 0], c[0, 1], c[0, 2], c[1, 0], c[1, 1], c[1, 2], c[2, 0], c[2, 1], c[2, 2] = xx, xy, xz, xy, yy, yz, xz, yz, zz
    # I_i = M_i⁻¹ (M_i symmetric, so I_i and Σ are exactly symmetric), Σ = (Σ I_i)⁻¹, v = Σ Σ_i I_i v_i
    (vx, vy, vz), (p00, p01, p02, _, p11, p12, _, _, p22), infos = fuse_information(per_v, M, m)
    a00 = a01 = a02 = a10 = a11 = a12 = a20 = a21 = a22 = 0.0  # Σ I_i [c_i]×: row j is Σ_i (I_i)_j × c_i
    for k in range(m):
        lx, ly, lz = levers[k, 0], levers[k, 1], levers[k, 2]
        info = infos[k]
        x, y, z = cross3(info[0, 0], info[0, 1], info[0, 2], lx, ly, lz)
        a00, a01, a02 = a00 + x, a01 + y, a02 + z
        x, y, z = cross3(info[0, 1], info[1, 1], info[1, 2], lx, ly, lz)
        a10, a11, a12 = a10 + x, a11 + y, a12 + z
        x, y, z = cross3(info[0, 2], info[1, 2], info[2, 2], lx, ly, lz)
        a20, a21, a22 = a20 + x, a21 + y, a22 + z
    v = np.empty(3)
    v[0], v[1], v[2] = vx, vy, vz
    # G = Σ Σ_i I_i [c_i]×, Cov(v) = Σ + σ_ω² G Gᵀ (both symmetric as computed)
    g00, g01, g02 = p00 * a00 + p01 * a10 + p02 * a20, p00 * a01 + p01 * a11 + p02 * a21, p00 * a02 + p01 * a12 + p02 * a22
    g10, g11, g12 = p01 * a00 + p11 * a10 + p12 * a20, p01 * a01 + p11 * a11 + p12 * a21, p01 * a02 + p11 * a12 + p12 * a22
    g20, g21, g22 = p02 * a00 + p12 * a10 + p22 * a20, p02 * a01 + p12 * a11 + p22 * a21, p02 * a02 + p12 * a12 + p22 * a22
    q01 = p01 + gv * (g00 * g10 + g01 * g11 + g02 * g12)
    q02 = p02 + gv * (g00 * g20 + g01 * g21 + g02 * g22)
    q12 = p12 + gv * (g10 * g20 + g11 * g21 + g12 * g22)
    cov = np.empty((3, 3))
    cov[0, 0], cov[0, 1], cov[0, 2] = p00 + gv * (g00 * g00 + g01 * g01 + g02 * g02), q01, q02
    cov[1, 0], cov[1, 1], cov[1, 2] = q01, p11 + gv * (g10 * g10 + g11 * g11 + g12 * g12), q12
    cov[2, 0], cov[2, 1], cov[2, 2] = q02, q12, p22 + gv * (g20 * g20 + g21 * g21 + g22 * g22)
    return v, cov, per_cov


@njit(cache=True)
def leg_sample_kernel(
    t, q, omega, up, stance, qd_logged, has_qd, restart, radius, rolling, q_index, joint_R, joint_t, axis_kind, axis,
    frame_R, frame_t, cols, ring_t, ring_q, ring_contact, ring_jac, ring_up, ring_omega, ring_stance, ring_qd, ring_has_qd,
    counts, run, rolled, guard, skip, n_diff, lag, qd_var_logged, encoder_var, floor, gyro_var,
):  # fmt: skip  # noqa: ANN001, ANN202
    """One joint sample of :class:`fgquad.frontend.leg_velocity.LegOdometry`'s Jacobian method, every step in one call.

    The steps its Python path takes one call each, in the same order and arithmetic: the foot chains' kinematics
    (:func:`fgquad.robot.kinematics.chain_kinematics`), the rolling travel against the previous sample
    (:func:`roll_kernel`), the stance runs, the sample into the history's rings (row ``k % H`` holds sample k,
    ``counts`` = [samples pushed, samples in the history]), then the velocity: q̇ logged with the sample or the
    differentiator's line over the rings (:func:`slope_derivative_kernel`), and :func:`jacobian_velocity_kernel`
    over the feet whose stance run is long enough. ``run`` and ``rolled`` are updated in place.

    Returns:
        (status: 0 a velocity, 1 the history too short, 2 no foot qualifies, 3 the sample the logged velocity
        would be read at has none; the anchors (F, 3); the stance flags a :class:`KinematicSample` of the sample
        ``guard`` back carries; the feet used; v, cov, per_v, per_cov; the delay of the velocity [s]).
    """
    H = ring_t.shape[0]
    F = cols.shape[0]
    pushed, count = counts[0], counts[1]
    contact, jac = chain_kinematics(q, up, radius, rolling, q_index, joint_R, joint_t, axis_kind, axis, frame_R, frame_t)
    if restart:
        count = 0
        for i in range(F):
            run[i] = 0
    anchors = contact
    prev = (pushed - 1) % H
    common = False
    if rolling and count > 0:
        for i in range(F):
            if stance[i] and ring_stance[prev, i]:
                common = True
    if common:
        anchors, out = roll_kernel(stance, ring_stance[prev], contact, jac, ring_jac[prev], q, ring_q[prev], cols,
                                   ring_omega[prev], omega, ring_up[prev], up, rolled, radius, t - ring_t[prev])  # fmt: skip
        rolled[:] = out
    else:
        rolled[:] = 0.0
    for i in range(F):
        run[i] = run[i] + 1 if stance[i] else 0
    row = pushed % H
    ring_t[row] = t
    ring_q[row] = q
    ring_contact[row] = contact
    ring_jac[row] = jac
    ring_up[row] = up
    ring_omega[row] = omega
    ring_stance[row] = stance
    ring_has_qd[row] = has_qd
    if has_qd:
        ring_qd[row] = qd_logged
    pushed += 1
    count = min(count + 1, H)
    counts[0], counts[1] = pushed, count
    stance_now = np.zeros(F, np.bool_)
    for i in range(F):
        stance_now[i] = run[i] > guard + skip
    feet = np.empty(0, np.int64)
    v, cov, per_v, per_cov = np.zeros(3), np.zeros((3, 3)), np.zeros((0, 3)), np.zeros((0, 3, 3))
    if has_qd:
        if count < 1 + guard:
            return 1, anchors, stance_now, feet, v, cov, per_v, per_cov, 0.0
        at = (pushed - 1 - guard) % H
        qd = ring_qd[at].copy()  # read below only if the sample had one (ring_has_qd)
        qd_var, need = qd_var_logged, 1
    else:
        if count < n_diff + guard:
            return 1, anchors, stance_now, feet, v, cov, per_v, per_cov, 0.0
        qd, gain = slope_derivative_kernel(ring_t, ring_q, pushed - 1 - guard, n_diff, lag)
        qd_var = encoder_var * gain
        at, need = (pushed - 1 - guard - lag) % H, n_diff
    min_run = need + guard + skip
    m = 0
    for i in range(F):
        if run[i] >= min_run:
            m += 1
    if m == 0:
        return 2, anchors, stance_now, feet, v, cov, per_v, per_cov, 0.0
    if has_qd and not ring_has_qd[at]:
        return 3, anchors, stance_now, feet, v, cov, per_v, per_cov, 0.0
    feet = np.empty(m, np.int64)
    m = 0
    for i in range(F):
        if run[i] >= min_run:
            feet[m] = i
            m += 1
    v, cov, per_v, per_cov = jacobian_velocity_kernel(feet, ring_jac[at], ring_contact[at], ring_up[at], radius, rolling, cols, qd,
                                                      ring_omega[at], qd_var, floor, gyro_var)  # fmt: skip
    return 0, anchors, stance_now, feet, v, cov, per_v, per_cov, t - ring_t[at]
