"""The heading an IMU gap lost, carried beside the filter instead of in it.

Across an IMU gap the legs bridge the yaw, and the heading's variance grows by what they
leave unknown (degrees, for a 2 s stall in a turn). Without a LiDAR or a tag nothing left
can reduce it: a body-frame velocity or displacement carries no heading. Left in the
filter's covariance it does harm all the same. The heading is correlated with the velocity
(v = R v_imu) and, through it, with the position; a leg update cannot turn the heading (the
ekf keeps it a Schmidt consider state), but the gain on the velocity and position through
those correlations moves the position by centimetres at every leg update (on the real lap
after a 2 s stall at 8 s: up to 4 cm per update for the rest of the lap, against 4 mm
before), and a smoother handed a loose heading prior turns the heading to absorb its other
factors' residuals (1.9° at its first update after a stall on the simulated square).

So when the IMU is back, the variance the gap added is taken out of the covariance along
its regression direction (``split``: what the heading explains of every state goes with
it, leaving the conditional covariance, exactly positive semi-definite), and carried as
what it is: an unknown rotation δψ about gravity of everything after the gap, through a
pivot point q. An output then adds, for each such rotation (``apply``),

    δp = e_z × (p − q) δψ,   δθ_base = (world z in base) δψ,   δv = e_z × v δψ.

The pivot is where the position's regression on the heading says the rotation is about:
a_p = e_z × (p − q) at the split. Several gaps add up (independent rotations); their sums
Σ s_i, Σ s_i q_i, Σ s_i q_i q_iᵀ are all an output needs.
"""

from __future__ import annotations

import numpy as np

from fgquad.geometry import skew

_EZ_CROSS = skew(np.array([0.0, 0.0, 1.0]))  # e_z × ·


def heading_variance(theta_cov: np.ndarray, world_R_imu: np.ndarray) -> float:
    """The variance [rad²] of the rotation about gravity in a 3x3 attitude covariance (IMU-frame right perturbation)."""
    up = world_R_imu[2]  # world z in the IMU frame: the heading's direction in δθ
    return float(up @ theta_cov @ up)


def shrink_along(P: np.ndarray, e: np.ndarray, keep_variance: float) -> tuple[np.ndarray, float, np.ndarray]:
    """``P`` with the variance of eᵀδx brought down to ``keep_variance``, and what it explains of every state with it.

    With s = eᵀPe and the regression a = Pe / s (δx = a · eᵀδx + the rest), removing r = s − keep
    along a leaves P − (r / s²) Pe (Pe)ᵀ: between P and the conditional covariance, positive
    semi-definite. Returns (the new P, r, a); P itself and r = 0 when eᵀPe is not above ``keep_variance``.
    """
    Pe = P @ e
    s = float(e @ Pe)
    removed = s - keep_variance
    if removed <= 0.0 or s <= 0.0:
        return P, 0.0, Pe
    return P - (removed / (s * s)) * np.outer(Pe, Pe), removed, Pe / s


class HeadingConsider:
    """Rotations about gravity of unknown angle (variance s_i [rad²]) through pivots q_i [m]."""

    def __init__(self) -> None:
        self.variance = 0.0  # Σ s_i
        self._m = np.zeros(3)  # Σ s_i q_i
        self._M = np.zeros((3, 3))  # Σ s_i q_i q_iᵀ

    def copy(self) -> HeadingConsider:
        out = HeadingConsider()
        out.variance, out._m, out._M = self.variance, self._m.copy(), self._M.copy()
        return out

    def split(self, P: np.ndarray, world_R_imu: np.ndarray, world_p_imu: np.ndarray, keep_variance: float,
              theta: slice = slice(6, 9), position: slice = slice(0, 3)) -> np.ndarray:
        """Take the heading variance above ``keep_variance`` [rad²] out of the ESKF covariance ``P``.

        ``P``'s attitude error is the IMU-frame right perturbation at ``theta``, its world
        position error at ``position``. Returns the new covariance (``P`` itself when the
        heading variance is not above ``keep_variance``); the removed rotation is added here.
        """
        e = np.zeros(P.shape[0])
        e[theta] = world_R_imu[2]  # world z in the IMU frame: the heading's direction in δθ
        P_new, removed, a = shrink_along(P, e, keep_variance)
        if removed > 0.0:
            a_p = a[position]  # δp per δψ: e_z × (p − q)
            q = np.asarray(world_p_imu, float) - np.array([a_p[1], -a_p[0], 0.0])
            self.variance += removed
            self._m += removed * q
            self._M += removed * np.outer(q, q)
        return P_new

    def apply(self, pose_cov: np.ndarray, vel_cov: np.ndarray, world_p_base: np.ndarray, world_R_base: np.ndarray,
              world_v_base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """An output's covariances (pose: (δp, δθ right-perturbation in base); world velocity) with the rotations added."""
        s = self.variance
        if s <= 0.0:
            return pose_cov, vel_cov
        p = np.asarray(world_p_base, float)
        m = self._m
        Q = s * np.outer(p, p) - np.outer(p, m) - np.outer(m, p) + self._M  # Σ s_i (p − q_i)(p − q_i)ᵀ
        E = _EZ_CROSS
        up = world_R_base[2]  # world z in the base frame
        cross = np.outer(E @ (s * p - m), up)
        pose = pose_cov.copy()
        pose[0:3, 0:3] += E @ Q @ E.T
        pose[0:3, 3:6] += cross
        pose[3:6, 0:3] += cross.T
        pose[3:6, 3:6] += s * np.outer(up, up)
        ev = E @ np.asarray(world_v_base, float)
        return pose, vel_cov + s * np.outer(ev, ev)

    @property
    def degrees(self) -> float:
        """The σ of all the rotations together [°]."""
        return float(np.degrees(np.sqrt(self.variance)))
