"""The ekf's recent base velocities, for leg velocities that refer to an earlier time (step 7's delay compensation).

A leg velocity is that of a time a few samples back (the differentiator's lag, the lift-off
guard); the ekf compares it with the velocity it had then. :class:`VelocityHistory` keeps,
per IMU sample, the stamp, the nominal velocity in IMU axes R̂ᵀ v̂ and the raw gyro sample,
over ``history_s``, in a ring buffer that two compiled kernels of :mod:`fgquad.estimators.ekf_kernels` step and
read (one call each, instead of a deque of arrays and its Python lookup).
"""

from __future__ import annotations

import numpy as np

from fgquad.estimators.ekf_kernels import past_velocity_kernel, remember_kernel
from fgquad.kernels import grown_rings


class VelocityHistory:
    """(stamp, R̂ᵀ v̂, gyro sample) per IMU sample over the last ``history_s``.

    Args:
        history_s: how long a sample is kept [s]; the oldest kept is the newest at least that old.
        capacity: rows the ring starts with; it doubles when full.
    """

    def __init__(self, history_s: float, capacity: int = 64) -> None:
        self.history_s = float(history_s)
        self._t = np.zeros(capacity)
        self._h = np.zeros((capacity, 3))
        self._w = np.zeros((capacity, 3))
        self._at = np.zeros(2, dtype=np.int64)  # head row, count

    def __len__(self) -> int:
        return int(self._at[1])

    def remember(self, stamp_s: float, R: np.ndarray, v: np.ndarray, imu_omega: np.ndarray) -> None:
        """The sample at ``stamp_s``: R̂ᵀ v̂ of the state (R, v) and the gyro sample [rad/s]."""
        remember_kernel(*self.buffers(), stamp_s, R, v, imu_omega, self.history_s)

    def buffers(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The ring (stamps, R̂ᵀ v̂, gyro samples, [head, count]) with room for one more sample, for a kernel
        that appends to it (``remember_kernel``, which ``ekf_kernels.imu_step_kernel`` calls)."""
        if self._at[1] == len(self._t):
            self._t, self._h, self._w = grown_rings(self._at, self._t, self._h, self._w)
        return self._t, self._h, self._w, self._at

    def body_velocity_at(self, stamp_s: float, gyro_bias: np.ndarray, lever: np.ndarray) -> list[float] | None:
        """The base velocity in IMU axes at ``stamp_s``: R̂ᵀ v̂ − (ω − b_g) × lever, both interpolated
        linearly between the samples around it (the oldest's before it); None at or after the newest.

        Args:
            stamp_s: the time [s].
            gyro_bias: the gyro bias now [rad/s] (it moves slowly).
            lever: base_p_imu in IMU axes [m] (the IMU point's velocity about the base's).
        """
        found, hx, hy, hz = past_velocity_kernel(self._t, self._h, self._w, self._at, stamp_s, gyro_bias, lever)
        return [hx, hy, hz] if found else None

    def clear(self) -> None:
        self._at[:] = 0

    def copy(self) -> VelocityHistory:
        out = VelocityHistory.__new__(VelocityHistory)
        out.history_s = self.history_s
        out._t, out._h, out._w, out._at = self._t.copy(), self._h.copy(), self._w.copy(), self._at.copy()
        return out
