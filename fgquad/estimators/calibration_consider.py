"""What the robot's calibration leaves unknown, carried beside the ekf's and the graph's covariances.

Two constant errors of a real robot's model that no proprioceptive estimator can observe, and
whose effect grows with the distance walked and the angle turned:

- **the IMU's tilt against the base frame the legs measure in**, φ = (φ_x, φ_y) about the base's
  x and y axes (mounting, or the kinematics' own calibration). The IMU's roll and pitch are
  gravity's, so the base's attitude is off by φ, and every leg velocity is turned into the IMU's
  frame through the wrong tilt: walking forward at v, a pitch error φ_y moves the height by
  φ_y · v per second. On the real Go1 lap the ekf's height drifts 0.16 m in 12 m while its
  σ_z stays at 2 cm (docs/covariance.md). Its yaw part is no error here: it turns the legs'
  path and the heading together, and the first-pose alignment takes that out.
- **the gyro's scale error about gravity**, s: the heading is off by s · ψ after turning ψ,
  and the path with it.

Neither is in the filter's state, and nothing the legs or the IMU measure reduces them, so they
are Schmidt consider parameters whose effect is exactly linear in them (first order):

    δp(t) = A(t) φ + b(t) s,     δθ_base(t) = (φ_x, φ_y, 0) − ψ(t) (world z in base) s,
    δv(t) = [v]× (R e_x, R e_y) φ + ψ(t) e_z × v s,

with A(t) = ∫ [v]× (R e_x, R e_y) dt and b(t) = ∫ ψ e_z × v dt along the estimate (R = world_R_base,
v its world velocity, ψ the heading turned since the start), in fgquad's convention (δp = estimate −
truth, truth = estimate Exp(δθ)). An output adds A Σ Aᵀ and the rest to its covariance
(``calibration_apply_kernel``); the estimate itself does not move. A pose from a LiDAR or a tag
observes the position and the heading: it restarts A, b and ψ at zero (the tilt's part in the
attitude stays). The simulator's robot is its URDF exactly, so the simulated scenarios set both
σ to 0 (``calibration_uncertainty`` in configs/scenarios); ``sim.imu.mount_error_rpy_deg`` and
``sim.imu.gyro_scale_error`` give it a real robot's errors.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from fgquad.kernels import cross3, matmul


@njit(cache=True, inline="always")
def _v_cross_columns(v, R):
    """(v × R e_x, v × R e_y) as columns (3, 2): the world velocity's change per radian of tilt about base x and y."""
    out = np.empty((3, 2))
    for k in range(2):
        out[0, k], out[1, k], out[2, k] = cross3(v[0], v[1], v[2], R[0, k], R[1, k], R[2, k])
    return out


@njit(cache=True, inline="always")
def _unpack_A(state):
    """A (3, 2) from the packed state's first six floats (by columns)."""
    A = np.empty((3, 2))
    for k in range(2):
        for i in range(3):
            A[i, k] = state[3 * k + i]
    return A


@njit(cache=True)
def calibration_advance_kernel(A, b, psi, yaw_prev, dt, world_R_base, world_v_base):
    """One step of dt [s] along the estimate: new (A (3, 2), b (3,), ψ [rad], yaw [rad]); the inputs are not written."""
    R, v = world_R_base, world_v_base
    yaw = math.atan2(R[1, 0], R[0, 0])
    d = yaw - yaw_prev
    if d > math.pi:
        d -= 2.0 * math.pi
    elif d < -math.pi:
        d += 2.0 * math.pi
    psi_new = psi + d
    A_new = A + dt * _v_cross_columns(v, R)
    mid = 0.5 * (psi + psi_new)
    b_new = b.copy()
    b_new[0] -= dt * mid * v[1]  # ψ e_z × v
    b_new[1] += dt * mid * v[0]
    return A_new, b_new, psi_new, yaw


@njit(cache=True)
def calibration_apply_kernel(pose_cov, vel_cov, A, b, psi, world_R_base, world_v_base, tilt_var, scale_var):
    """An output's (δp, δθ base) pose covariance and world velocity covariance with both errors added."""
    R, v = world_R_base, world_v_base
    g = np.zeros(6)  # the gyro scale's column of (δp, δθ)
    g[0:3] = b
    for i in range(3):
        g[3 + i] = -psi * R[2, i]  # world z in base
    T = np.zeros((6, 2))  # the tilt's columns
    T[0:3, :] = A
    T[3, 0] = 1.0
    T[4, 1] = 1.0
    pose = pose_cov.copy()
    for i in range(6):
        for j in range(6):
            pose[i, j] += tilt_var * (T[i, 0] * T[j, 0] + T[i, 1] * T[j, 1]) + scale_var * g[i] * g[j]
    Vt = _v_cross_columns(v, R)
    gv = np.array((-psi * v[1], psi * v[0], 0.0))
    vel = vel_cov.copy()
    for i in range(3):
        for j in range(3):
            vel[i, j] += tilt_var * (Vt[i, 0] * Vt[j, 0] + Vt[i, 1] * Vt[j, 1]) + scale_var * gv[i] * gv[j]
    return pose, vel


@njit(cache=True)
def calibration_output_kernel(state, stamp, world_R_imu, imu_R_base, world_v_base, pose_cov, vel_cov, tilt_var, scale_var):
    """The ekf's step at an output, on the packed state (A by columns, b, ψ, yaw, stamp: 12 floats): advance to
    ``stamp`` (no time when it is not after the state's) along world_R_base = world_R_imu imu_R_base, then add
    to the output's covariances.

    Returns:
        the new packed state, the pose covariance, the velocity covariance.
    """
    R = matmul(world_R_imu, imu_R_base)
    A = _unpack_A(state)
    dt = stamp - state[11]
    if not dt > 0.0:
        dt = 0.0
        stamp = state[11]
    A_new, b_new, psi_new, yaw = calibration_advance_kernel(A, state[6:9], state[9], state[10], dt, R, world_v_base)
    pose, vel = calibration_apply_kernel(pose_cov, vel_cov, A_new, b_new, psi_new, R, world_v_base, tilt_var, scale_var)
    out = np.empty(12)
    for k in range(2):
        for i in range(3):
            out[3 * k + i] = A_new[i, k]
    out[6:9] = b_new
    out[9], out[10], out[11] = psi_new, yaw, stamp
    return out, pose, vel


@njit(cache=True)
def calibration_apply_packed_kernel(state, pose_cov, vel_cov, world_R_base, world_v_base, tilt_var, scale_var):
    """:func:`calibration_apply_kernel` on the packed state (the graph's outputs, at the ekf's latest sensitivities)."""
    return calibration_apply_kernel(pose_cov, vel_cov, _unpack_A(state), state[6:9], state[9], world_R_base, world_v_base, tilt_var, scale_var)


class CalibrationConsider(NamedTuple):
    """The sensitivities at one output, unpacked (the ekf keeps them packed: :meth:`packed`, replaced at every
    output, so views of the ekf hold the one they saw).

    Attributes:
        A: (3, 2) position per radian of tilt about base x and y [m/rad].
        b: (3,) position per unit of gyro scale error [m].
        psi: heading turned since the start (or the latest pose) [rad].
        yaw: the estimate's yaw at this output [rad].
        stamp_s: this output's time [s].
        tilt_var: σ² of each tilt angle [rad²]; scale_var: σ² of the scale error.
    """

    A: np.ndarray
    b: np.ndarray
    psi: float
    yaw: float
    stamp_s: float
    tilt_var: float
    scale_var: float

    @classmethod
    def start(cls, stamp_s: float, world_R_base: np.ndarray, tilt_sigma_rad: float, scale_sigma: float) -> CalibrationConsider:
        """Zero sensitivities at ``stamp_s``: the start (or a pose) defines the origin and the heading."""
        yaw = math.atan2(world_R_base[1, 0], world_R_base[0, 0])
        return cls(np.zeros((3, 2)), np.zeros(3), 0.0, yaw, stamp_s, tilt_sigma_rad**2, scale_sigma**2)

    def packed(self) -> np.ndarray:
        """The 12 floats of :func:`calibration_output_kernel`'s state."""
        return np.r_[self.A[:, 0], self.A[:, 1], self.b, self.psi, self.yaw, self.stamp_s]

    @classmethod
    def unpacked(cls, state: np.ndarray, tilt_var: float, scale_var: float) -> CalibrationConsider:
        return cls(np.stack([state[0:3], state[3:6]], axis=1), state[6:9].copy(), float(state[9]), float(state[10]),
                   float(state[11]), tilt_var, scale_var)

    def advanced(self, stamp_s: float, world_R_base: np.ndarray, world_v_base: np.ndarray) -> CalibrationConsider:
        """The sensitivities at the next output (``stamp_s`` not after the last: only the yaw is taken)."""
        dt = stamp_s - self.stamp_s
        if not dt > 0.0:
            dt = 0.0
        A, b, psi, yaw = calibration_advance_kernel(self.A, self.b, self.psi, self.yaw, dt, world_R_base, world_v_base)
        return CalibrationConsider(A, b, psi, yaw, max(stamp_s, self.stamp_s), self.tilt_var, self.scale_var)

    def restarted(self, stamp_s: float, world_R_base: np.ndarray) -> CalibrationConsider:
        """After a pose that observes the position and the heading: A, b and ψ from zero."""
        yaw = math.atan2(world_R_base[1, 0], world_R_base[0, 0])
        return CalibrationConsider(np.zeros((3, 2)), np.zeros(3), 0.0, yaw, stamp_s, self.tilt_var, self.scale_var)

    def apply(self, pose_cov: np.ndarray, vel_cov: np.ndarray, world_R_base: np.ndarray,
              world_v_base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """An output's covariances with what the calibration leaves unknown added."""
        return calibration_apply_kernel(pose_cov, vel_cov, self.A, self.b, self.psi, np.ascontiguousarray(world_R_base),
                                        np.asarray(world_v_base, float), self.tilt_var, self.scale_var)
