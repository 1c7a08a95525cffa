"""Compiled kernels of the ``ekf`` (numba, cached on disk): the IMU step, the output, the leg update, the leg NIS
and the velocity history.

Steps 1-3 (one IMU sample: ``imu_step_kernel``, which runs ``eskf_core``'s prediction) and 6-7 of
:mod:`fgquad.estimators.ekf` on the filter's IMU state, and the ring buffer of
:class:`fgquad.estimators.velocity_history.VelocityHistory`; shared helpers (cross product, 3x3 inverse,
quaternion from a matrix, information fusion) live in :mod:`fgquad.kernels`; ``tests/test_compiled_kernels.py``
holds each kernel to a numpy twin or to the calls it fuses. numba's disk cache does not follow calls into
another module: after editing ``eskf_core._predict_kernel``, clear ``__pycache__`` (a fresh clone has none).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from fgquad.estimators.eskf_core import _predict_kernel, _update3_kernel
from fgquad.kernels import (
    cross3,
    fuse_information,
    inv33,
    inv33_checked,
    matmul,
    quat_xyzw_from_rows,
)


@njit(cache=True)
def output_kernel(p, v, R, b_g, imu_omega, B, B_is_identity, base_p_imu, lever_skew_B, P):
    """Step 3: the base pose, velocity and covariances of the IMU state.

    world_R_base = R B ᵀ, world_p_base = p − world_R_base base_p_imu, world_v_base = v −
    world_R_base (ω × base_p_imu) with ω = B (imu_ω − b_g); the (δp, δθ) covariance moves
    to the base by J = [[I, world_R_base [r]× B], [0, B]] (δθ_b = B δθ_i, δp_b = δp_i + R_wb [r]× δθ_b).

    Returns:
        world_p_base, world_q_base_xyzw, world_v_base, the 6x6 pose covariance, the 3x3 velocity covariance.
    """
    wx, wy, wz = imu_omega[0] - b_g[0], imu_omega[1] - b_g[1], imu_omega[2] - b_g[2]
    ox = B[0, 0] * wx + B[0, 1] * wy + B[0, 2] * wz
    oy = B[1, 0] * wx + B[1, 1] * wy + B[1, 2] * wz
    oz = B[2, 0] * wx + B[2, 1] * wy + B[2, 2] * wz
    if B_is_identity:
        W = R
    else:
        W = np.empty((3, 3))
        for i in range(3):
            for j in range(3):
                W[i, j] = R[i, 0] * B[j, 0] + R[i, 1] * B[j, 1] + R[i, 2] * B[j, 2]
    rx, ry, rz = base_p_imu[0], base_p_imu[1], base_p_imu[2]
    lx, ly, lz = cross3(ox, oy, oz, rx, ry, rz)
    world_p, world_v = np.empty(3), np.empty(3)
    for i in range(3):
        world_p[i] = p[i] - (W[i, 0] * rx + W[i, 1] * ry + W[i, 2] * rz)
        world_v[i] = v[i] - (W[i, 0] * lx + W[i, 1] * ly + W[i, 2] * lz)
    J = np.zeros((6, 6))
    for i in range(3):
        J[i, i] = 1.0
        for j in range(3):
            J[i, 3 + j] = W[i, 0] * lever_skew_B[0, j] + W[i, 1] * lever_skew_B[1, j] + W[i, 2] * lever_skew_B[2, j]
            J[3 + i, 3 + j] = B[i, j]
    Pp = np.empty((6, 6))
    for i in range(6):
        for j in range(6):
            Pp[i, j] = P[i + 3 * (i // 3), j + 3 * (j // 3)]  # rows and columns 0-2, 6-8
    JP = np.zeros((6, 6))
    for i in range(6):
        for k in range(6):
            a = J[i, k]
            for j in range(6):
                JP[i, j] += a * Pp[k, j]
    pose_cov = np.zeros((6, 6))
    for i in range(6):
        for j in range(6):
            acc = 0.0
            for k in range(6):
                acc += JP[i, k] * J[j, k]
            pose_cov[i, j] = acc
    vel_cov = P[3:6, 3:6].copy()
    x, y, z, w = quat_xyzw_from_rows(W[0, 0], W[0, 1], W[0, 2], W[1, 0], W[1, 1], W[1, 2], W[2, 0], W[2, 1], W[2, 2])
    q = np.empty(4)
    q[0], q[1], q[2], q[3] = x, y, z, w
    return world_p, q, world_v, pose_cov, vel_cov


@njit(cache=True)
def imu_step_kernel(p, v, R, b_a, b_g, P, g, q, omega0, f0, omega1, f1, dt, remember, ring_t, ring_h, ring_w, ring_at,
                    stamp, history_s, gyro_sum, B, B_is_identity, base_p_imu, lever_skew_B):  # fmt: skip
    """One IMU sample's steps in one call: the prediction over the interval (``eskf_core._predict_kernel``),
    the state's velocity into the history (:func:`remember_kernel`, when ``remember``), the gyro sample
    added to ``gyro_sum`` (in place), and the output (:func:`output_kernel`) of the predicted state.

    Returns:
        the predicted p, v, R, P, whether they are finite, and :func:`output_kernel`'s five outputs.
    """
    p1, v1, R1, P1, finite = _predict_kernel(  # the samples as float64, as ``ErrorStateKalmanFilter.predict`` passes them
        p, v, R, b_a, b_g, P, g, q, float(omega0[0]), float(omega0[1]), float(omega0[2]), float(f0[0]), float(f0[1]),
        float(f0[2]), float(omega1[0]), float(omega1[1]), float(omega1[2]), float(f1[0]), float(f1[1]), float(f1[2]), dt,
    )
    if remember:
        remember_kernel(ring_t, ring_h, ring_w, ring_at, stamp, R1, v1, omega1, history_s)
    for i in range(3):
        gyro_sum[i] += omega1[i]
    world_p, world_q, world_v, pose_cov, vel_cov = output_kernel(p1, v1, R1, b_g, omega1, B, B_is_identity, base_p_imu, lever_skew_B, P1)
    return p1, v1, R1, P1, finite, world_p, world_q, world_v, pose_cov, vel_cov


ALL_SLIPPING = -1  # leg_update_kernel's status when every foot was left out


@njit(cache=True)
def leg_update_kernel(
    p, v, R, b_a, b_g, P, use_past, hx, hy, hz, lx, ly, lz, zs, covs, B, B_is_identity,
    scale, slip_speed, slip_handling, gate, gated, keep_yaw=False, nis_base_v=None, nis_base_cov=None,
):
    """Steps 6-7 of the module docstring for one leg velocity, on the IMU state of the filter.

    Args:
        p, v, R, b_a, b_g, P: the filter's state.
        use_past, (hx, hy, hz): h(x) from the history (else the current R̂ᵀ v̂).
        (lx, ly, lz): base ω × base_p_imu, added to every foot's base velocity.
        zs, covs: (m, 3) per-foot base velocities (base frame) and (m, 3, 3) covariances.
        B, B_is_identity: base_R_imu.
        scale, slip_speed, slip_handling, gate, gated: as :class:`LegOdometryEkf` has them.
        nis_base_v, nis_base_cov: the front end's fused base velocity (base frame) and its
            covariance, for step 7'' (:func:`velocity_nis_kernel` of it, on the prior state, its
            lever arm and the scale as above), or None.

    Returns:
        (status: an eskf_core ``UPDATE_*`` outcome or ``ALL_SLIPPING``, (m,) slipping flags,
        p, v, R, b_a, b_g, P, the NIS of step 7'' or NaN), the state unchanged unless accepted.
    """
    nis = math.nan
    if nis_base_v is not None and nis_base_cov is not None:
        zb = np.empty(3)
        zb[0], zb[1], zb[2] = nis_base_v[0] + lx, nis_base_v[1] + ly, nis_base_v[2] + lz
        if B_is_identity:
            nis = velocity_nis_kernel(v, R, P, use_past, hx, hy, hz, zb, nis_base_cov, scale)
        else:  # imu_R_base z and imu_R_base C base_R_imu
            Bt = B.T.copy()
            nis = velocity_nis_kernel(v, R, P, use_past, hx, hy, hz, matmul(Bt, zb.reshape(3, 1)).ravel(),
                                      matmul(Bt, matmul(nis_base_cov, B)), scale)
    # h(x) = R̂ᵀ v̂ and H = [0, Rᵀ, [v_body]×, 0, 0] (ErrorStateKalmanFilter.body_velocity_model)
    x = R[0, 0] * v[0] + R[1, 0] * v[1] + R[2, 0] * v[2]
    y = R[0, 1] * v[0] + R[1, 1] * v[1] + R[2, 1] * v[2]
    z = R[0, 2] * v[0] + R[1, 2] * v[1] + R[2, 2] * v[2]
    if not use_past:
        hx, hy, hz = x, y, z
    H = np.zeros((3, 15))
    for k in range(3):
        H[0, 3 + k], H[1, 3 + k], H[2, 3 + k] = R[k, 0], R[k, 1], R[k, 2]
    H[0, 7], H[0, 8], H[1, 6], H[1, 8], H[2, 6], H[2, 7] = -z, y, z, -x, -y, x
    HPHt = matmul(H, matmul(P, H.T.copy()))
    p00, p01, p02, p10, p11, p12, p20, p21, p22 = (HPHt[0, 0], HPHt[0, 1], HPHt[0, 2], HPHt[1, 0], HPHt[1, 1], HPHt[1, 2],
                                                   HPHt[2, 0], HPHt[2, 1], HPHt[2, 2])  # fmt: skip
    m = zs.shape[0]
    slipping = np.zeros(m, np.bool_)
    kept_z = np.empty((m, 3))
    kept_c = np.empty((m, 3, 3))
    n_kept = 0
    # 6. slip test per stance foot: world speed of the foot and its χ² consistency
    for k in range(m):
        zx, zy, zz = zs[k, 0] + lx, zs[k, 1] + ly, zs[k, 2] + lz
        c00, c01, c02, c10, c11, c12, c20, c21, c22 = (covs[k, 0, 0], covs[k, 0, 1], covs[k, 0, 2], covs[k, 1, 0], covs[k, 1, 1],
                                                       covs[k, 1, 2], covs[k, 2, 0], covs[k, 2, 1], covs[k, 2, 2])  # fmt: skip
        if not B_is_identity:  # imu_R_base z and imu_R_base C base_R_imu
            zx, zy, zz = (zx * B[0, 0] + zy * B[1, 0] + zz * B[2, 0], zx * B[0, 1] + zy * B[1, 1] + zz * B[2, 1],
                          zx * B[0, 2] + zy * B[1, 2] + zz * B[2, 2])  # fmt: skip
            C = np.empty((3, 3))
            C[0, 0], C[0, 1], C[0, 2], C[1, 0], C[1, 1], C[1, 2], C[2, 0], C[2, 1], C[2, 2] = c00, c01, c02, c10, c11, c12, c20, c21, c22
            CB = np.empty((3, 3))
            for i in range(3):
                for j in range(3):
                    CB[i, j] = C[i, 0] * B[0, j] + C[i, 1] * B[1, j] + C[i, 2] * B[2, j]
            BtCB = np.empty((3, 3))
            for i in range(3):
                for j in range(3):
                    BtCB[i, j] = B[0, i] * CB[0, j] + B[1, i] * CB[1, j] + B[2, i] * CB[2, j]
            c00, c01, c02, c10, c11, c12 = BtCB[0, 0], BtCB[0, 1], BtCB[0, 2], BtCB[1, 0], BtCB[1, 1], BtCB[1, 2]
            c20, c21, c22 = BtCB[2, 0], BtCB[2, 1], BtCB[2, 2]
        if scale != 1.0:
            c00, c01, c02, c10, c11, c12 = scale * c00, scale * c01, scale * c02, scale * c10, scale * c11, scale * c12
            c20, c21, c22 = scale * c20, scale * c21, scale * c22
        r0, r1, r2 = zx - hx, zy - hy, zz - hz
        slip = False
        if math.sqrt(r0 * r0 + r1 * r1 + r2 * r2) > slip_speed:  # |R r| = |r|
            a, b, c, d, e, g, kk, mm, n = inv33(p00 + c00, p01 + c01, p02 + c02, p10 + c10, p11 + c11, p12 + c12,
                                                p20 + c20, p21 + c21, p22 + c22)  # (H P Hᵀ + R_i)⁻¹  # fmt: skip
            slip = r0 * (a * r0 + b * r1 + c * r2) + r1 * (d * r0 + e * r1 + g * r2) + r2 * (kk * r0 + mm * r1 + n * r2) > gate
        if slip:
            slipping[k] = True
            if slip_handling:
                continue
        kept_z[n_kept, 0], kept_z[n_kept, 1], kept_z[n_kept, 2] = zx, zy, zz
        kc = kept_c[n_kept]
        kc[0, 0], kc[0, 1], kc[0, 2], kc[1, 0], kc[1, 1], kc[1, 2], kc[2, 0], kc[2, 1], kc[2, 2] = c00, c01, c02, c10, c11, c12, c20, c21, c22
        n_kept += 1
    if n_kept == 0:
        return ALL_SLIPPING, slipping, p, v, R, b_a, b_g, P, nis
    # 7. information-weighted fusion of the remaining feet, then one gated update
    (vx, vy, vz), (f00, f01, f02, f10, f11, f12, f20, f21, f22), _ = fuse_information(kept_z, kept_c, n_kept)
    Rn = np.empty((3, 3))
    Rn[0, 0], Rn[0, 1], Rn[0, 2], Rn[1, 0], Rn[1, 1], Rn[1, 2], Rn[2, 0], Rn[2, 1], Rn[2, 2] = f00, f01, f02, f10, f11, f12, f20, f21, f22
    r0, r1, r2 = vx - hx, vy - hy, vz - hz
    cx, cy, cz = (R[2, 0], R[2, 1], R[2, 2]) if keep_yaw else (0.0, 0.0, 0.0)  # world z in the IMU frame
    status, _, p1, v1, R1, ba1, bg1, P1 = _update3_kernel(p, v, R, b_a, b_g, P, H, Rn, r0, r1, r2, gate, gated, cx, cy, cz)
    return status, slipping, p1, v1, R1, ba1, bg1, P1, nis


@njit(cache=True)
def velocity_nis_kernel(v, R, P, use_past, hx, hy, hz, z, C, scale):
    """Step 7'': the normalised innovation squared rᵀ S⁻¹ r of one (fused) IMU-frame velocity.

    r = z − h, h = R̂ᵀ v̂ (or ``(hx, hy, hz)`` from the history), S = H P Hᵀ + scale · C with
    H = [0, Rᵀ, [R̂ᵀ v̂]×, 0, 0] (:meth:`ErrorStateKalmanFilter.body_velocity_model`). NaN when S is singular.
    """
    bx = R[0, 0] * v[0] + R[1, 0] * v[1] + R[2, 0] * v[2]
    by = R[0, 1] * v[0] + R[1, 1] * v[1] + R[2, 1] * v[2]
    bz = R[0, 2] * v[0] + R[1, 2] * v[1] + R[2, 2] * v[2]
    if not use_past:
        hx, hy, hz = bx, by, bz
    H = np.zeros((3, 6))  # the columns 3:9 of H, the others are zero
    for i in range(3):
        for j in range(3):
            H[i, j] = R[j, i]
    H[0, 4], H[0, 5] = -bz, by
    H[1, 3], H[1, 5] = bz, -bx
    H[2, 3], H[2, 4] = -by, bx
    S = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            s = 0.0
            for a in range(6):
                ha = H[i, a]
                if ha != 0.0:
                    for b in range(6):
                        s += ha * P[3 + a, 3 + b] * H[j, b]
            S[i, j] = s + scale * C[i, j]
    r0, r1, r2 = z[0] - hx, z[1] - hy, z[2] - hz
    ok, i00, i01, i02, i10, i11, i12, i20, i21, i22 = inv33_checked(
        S[0, 0], S[0, 1], S[0, 2], S[1, 0], S[1, 1], S[1, 2], S[2, 0], S[2, 1], S[2, 2]
    )
    if not ok:
        return math.nan
    return (r0 * (i00 * r0 + i01 * r1 + i02 * r2) + r1 * (i10 * r0 + i11 * r1 + i12 * r2)
            + r2 * (i20 * r0 + i21 * r1 + i22 * r2))


@njit(cache=True)
def remember_kernel(ring_t, ring_h, ring_w, at, stamp, R, v, omega, history_s):
    """Step 7's history (:class:`fgquad.estimators.velocity_history.VelocityHistory`): append (stamp, Rᵀ v, ω); drop the oldest while the second oldest is more than ``history_s`` old."""
    size = ring_t.shape[0]
    head, count = at[0], at[1]
    row = (head + count) % size
    ring_t[row] = stamp
    for i in range(3):
        ring_h[row, i] = R[0, i] * v[0] + R[1, i] * v[1] + R[2, i] * v[2]
        ring_w[row, i] = omega[i]
    count += 1
    while count > 2 and stamp - ring_t[(head + 1) % size] > history_s:
        head = (head + 1) % size
        count -= 1
    at[0], at[1] = head, count


@njit(cache=True)
def past_velocity_kernel(ring_t, ring_h, ring_w, at, stamp, b_g, lever):
    """The history's (found, h − (ω − b_g) × lever) at ``stamp``, h and ω interpolated between the samples around it."""
    size = ring_t.shape[0]
    head, count = at[0], at[1]
    if count == 0 or stamp >= ring_t[(head + count - 1) % size]:
        return False, 0.0, 0.0, 0.0
    lo, hi = 0, count  # the first sample at or after stamp (bisect_left)
    while lo < hi:
        mid = (lo + hi) // 2
        if ring_t[(head + mid) % size] < stamp:
            lo = mid + 1
        else:
            hi = mid
    r1 = (head + lo) % size
    if lo == 0:
        hx, hy, hz = ring_h[r1, 0], ring_h[r1, 1], ring_h[r1, 2]
        wx, wy, wz = ring_w[r1, 0], ring_w[r1, 1], ring_w[r1, 2]
    else:
        r0 = (head + lo - 1) % size
        w = (stamp - ring_t[r0]) / (ring_t[r1] - ring_t[r0])
        u = 1.0 - w
        hx, hy, hz = u * ring_h[r0, 0] + w * ring_h[r1, 0], u * ring_h[r0, 1] + w * ring_h[r1, 1], u * ring_h[r0, 2] + w * ring_h[r1, 2]
        wx, wy, wz = u * ring_w[r0, 0] + w * ring_w[r1, 0], u * ring_w[r0, 1] + w * ring_w[r1, 1], u * ring_w[r0, 2] + w * ring_w[r1, 2]
    wx, wy, wz = wx - b_g[0], wy - b_g[1], wz - b_g[2]
    rx, ry, rz = lever[0], lever[1], lever[2]
    return True, hx - (wy * rz - wz * ry), hy - (wz * rx - wx * rz), hz - (wx * ry - wy * rx)


@njit(cache=True)
def adapt_leg_noise_kernel(nis, dt, mean_nis, scale, window_s, nis_cap, nis_high):
    """``LegOdometryEkf._adapt_leg_noise``'s step for one finite NIS ``nis`` ``dt`` after the previous one (0 < dt < 1):
    the running mean NIS and the leg-noise factor, both new."""
    a = dt / window_s
    mean_nis += a * (min(nis, nis_cap) - mean_nis)
    # S ≈ scale · C when the legs dominate, so ν ∝ 1/scale. Dead band 3-9: a filter whose noise is about right (turns,
    # gait phases raise ν̄ for a while) is left alone; above it the scale relaxes towards scale · ν̄/9, below it back
    # towards 1.
    ratio = mean_nis / nis_high if mean_nis > nis_high else min(mean_nis / 3.0, 1.0)
    return mean_nis, min(max(scale * ratio**a, 1.0), 1.0e4)

