"""Base position from the stance legs: the paper's Algorithms 1 (incremental) and 2 (footholds).

Used by ``kin``; both consume the front end's :class:`fgquad.frontend.leg_velocity.KinematicSample`.
"""

from __future__ import annotations

import math

import numpy as np

from fgquad.frontend.leg_velocity import KinematicSample


class _Coasting:
    """Moves a position on a given velocity over steps no foot supports, for a bounded time."""

    def __init__(self, max_coast_s: float) -> None:
        self.max_coast_s = float(max_coast_s)
        self._coasted_s = 0.0
        self._stamp: float | None = None
        self.unsupported = 0  # samples no foot supported
        self.coasted = 0  # of those, samples moved on the velocity

    def step_s(self, stamp_s: float) -> float:
        dt = 0.0 if self._stamp is None else stamp_s - self._stamp
        self._stamp = stamp_s
        return dt

    def supported(self) -> None:
        self._coasted_s = 0.0

    def coast(self, dt: float, world_v_base: np.ndarray | None) -> np.ndarray:
        """Displacement for an unsupported step of ``dt``: on the velocity up to the limit, then none."""
        self.unsupported += 1
        used = min(dt, self.max_coast_s - self._coasted_s)
        if world_v_base is None or used <= 0.0:
            return np.zeros(3)
        self._coasted_s += used
        self.coasted += 1
        return np.asarray(world_v_base, float) * used


class IncrementalLegPosition:
    """Paper Algorithm 1: base displacement from the per-sample change of the stance feet.

    Over the feet in stance at both k−1 and k (and a contiguous history):

        Δworld_p_base = −mean_i(world_R_base(k) a_i(k) − world_R_base(k−1) a_i(k−1))

    with a_i the world-fixed foot points in the base frame (``LegOdometry.base_p_feet``).
    A step no foot supports (a flight phase, a restart) moves the base on the velocity
    given to :meth:`update`, for at most ``max_coast_s`` in a row, else holds it.

    Args:
        world_p_base0: start position [m].
        max_coast_s: longest run of unsupported steps moved on the velocity [s].
    """

    def __init__(self, world_p_base0: np.ndarray, max_coast_s: float = 0.2) -> None:
        self.world_p_base = np.asarray(world_p_base0, float).copy()
        self._prev: tuple[np.ndarray, np.ndarray] | None = None  # (world-rotated feet, stance)
        self.coasting = _Coasting(max_coast_s)

    def update(self, world_R_base: np.ndarray, sample: KinematicSample, world_v_base: np.ndarray | None = None) -> bool:
        """Advance by one joint sample; False when no foot supports the step.

        Args:
            world_R_base: base orientation at the sample.
            sample: ``LegOdometry.last_sample``.
            world_v_base: velocity to coast on if no foot supports the step [m/s].
        """
        dt = self.coasting.step_s(sample.stamp_s)
        rotated = (sample.base_p_feet @ np.asarray(world_R_base, float).T).tolist()
        stance = np.asarray(sample.stance, bool).tolist()
        prev, self._prev = self._prev, (rotated, stance)
        # mean over the feet in stance at both samples of the change of the world-rotated foot point (on floats)
        n = 0
        dx = dy = dz = 0.0
        if prev is not None and sample.contiguous:
            for (x1, y1, z1), (x0, y0, z0), on, was_on in zip(rotated, prev[0], stance, prev[1]):
                if on and was_on:
                    dx, dy, dz = dx + (x1 - x0), dy + (y1 - y0), dz + (z1 - z0)
                    n += 1
        if n == 0:
            if prev is not None:
                self.world_p_base = self.world_p_base + self.coasting.coast(dt, world_v_base)
            return False
        self.coasting.supported()
        px, py, pz = self.world_p_base.tolist()
        self.world_p_base = np.array((px - dx / n, py - dy / n, pz - dz / n))
        return True


class FootholdLegPosition:
    """Paper Algorithm 2: base position relative to each leg's footholds.

    At a touchdown the foothold world_p_foot_i = world_p_base + world_R_base a_i is
    registered from the current estimate; while feet stand,

        world_p_base = mean_i(world_p_foot_i − world_R_base a_i)

    over the stance feet that already have a foothold; new footholds are registered after
    the position is computed, and a lifted foot forgets its foothold. Unsupported steps
    coast as in :class:`IncrementalLegPosition`.

    Args:
        world_p_base0: start position [m].
        n_feet: number of feet.
        max_coast_s: longest run of unsupported steps moved on the velocity [s].
    """

    def __init__(self, world_p_base0: np.ndarray, n_feet: int, max_coast_s: float = 0.2) -> None:
        self.world_p_base = np.asarray(world_p_base0, float).copy()
        self.footholds = np.full((n_feet, 3), np.nan)
        self.coasting = _Coasting(max_coast_s)

    def update(self, world_R_base: np.ndarray, sample: KinematicSample, world_v_base: np.ndarray | None = None) -> bool:
        """Advance by one joint sample; False when no stance foot has a foothold yet."""
        dt = self.coasting.step_s(sample.stamp_s)
        R = np.asarray(world_R_base, float)
        if not sample.contiguous:
            self.footholds[:] = np.nan
        rotated = (sample.base_p_feet @ R.T).tolist()
        stance = np.asarray(sample.stance, bool).tolist()
        footholds = self.footholds
        # on floats: forget the footholds of lifted feet, average the known ones
        n = 0
        sx = sy = sz = 0.0
        known = []
        for i, (on, (fx, fy, fz), (rx, ry, rz)) in enumerate(zip(stance, footholds.tolist(), rotated)):
            finite = math.isfinite(fx) and math.isfinite(fy) and math.isfinite(fz)
            if not on:
                if not (math.isnan(fx) and math.isnan(fy) and math.isnan(fz)):
                    footholds[i] = np.nan
                known.append(False)
            elif finite:
                sx, sy, sz = sx + (fx - rx), sy + (fy - ry), sz + (fz - rz)
                n += 1
                known.append(True)
            else:
                known.append(False)
        supported = n > 0
        if supported:
            self.coasting.supported()
            self.world_p_base = np.array((sx / n, sy / n, sz / n))
        elif dt > 0.0:
            self.world_p_base = self.world_p_base + self.coasting.coast(dt, world_v_base)
        px, py, pz = self.world_p_base.tolist()
        for i, (on, k, (rx, ry, rz)) in enumerate(zip(stance, known, rotated)):
            if on and not k:
                footholds[i] = (px + rx, py + ry, pz + rz)
        return supported
