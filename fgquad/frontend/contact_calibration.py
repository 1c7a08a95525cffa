"""Self-calibrating on/off thresholds for one foot sensor, from the two clusters of its readings.

Real foot sensors have per-foot offsets and gains (on the real Go1 log, FR reads ~90
standing and the other feet 230-320; every foot reads ~0 in swing), so a threshold must
be learnt per foot. While the robot walks, a foot's readings form two clusters: the
unloaded (swing) level, a narrow cluster, and the loaded readings, a wide one (on the
Go1 a trot stance reads anywhere from 90 to 1100). Every ``update_every_s`` the readings
of the last ``window_s`` are split in two at the threshold that maximises the
between-class variance (Otsu) of their logarithm, log(1 + (reading - p1) / min_noise):
on the raw scale the split would fall inside the wide loaded distribution and lump the
standing readings in with swing. The split is accepted when

* both clusters hold at least ``min_cluster_fraction`` of the window,
* the low cluster is compact: its 5 % quantile lies within 4 noise sigmas of its median
  (no second cluster hiding below it), and
* the loaded level lies at least ``min_separation_sigma`` noise sigmas above the
  unloaded level (the sigma is the low cluster's MAD, floored at ``min_noise``; a single
  noisy cluster split in two fails this by far).

The unloaded level is the low cluster's median; the loaded level is a low quantile of the
high cluster, or the standing level (the reading while all feet are loaded and the robot
stands, given by :meth:`ThresholdCalibrator.set_standing_level`) when that is lower, so
that standing still stays a contact. Then::

    span = loaded - unloaded
    on   = unloaded + max(on_fraction * span,  on_sigma * sigma)
    off  = unloaded + max(off_fraction * span, off_sigma * sigma)

Causal: only past readings are used; a window that no longer shows two clusters (the
robot stopped) keeps the last accepted thresholds.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, slots=True)
class Calibration:
    """One accepted calibration of a foot sensor [raw units]."""

    stamp_s: float
    unloaded: float
    loaded: float
    sigma: float
    threshold_on: float
    threshold_off: float


def otsu_split(values: np.ndarray) -> tuple[float, int]:
    """The threshold that splits sorted-able 1-D ``values`` into two classes of maximal between-class variance.

    Returns:
        (threshold, number of values at or below it). The threshold is the midpoint
        between the two values either side of the split.
    """
    v = np.sort(np.asarray(values, dtype=float))
    n = len(v)
    if n < 2 or v[0] == v[-1]:
        return float(v[-1]) if n else 0.0, n
    csum = np.cumsum(v)
    k = np.arange(1, n)  # size of the low class
    mean_low = csum[:-1] / k
    mean_high = (csum[-1] - csum[:-1]) / (n - k)
    between = k * (n - k) * (mean_high - mean_low) ** 2
    between[v[1:] == v[:-1]] = -1.0  # split only between distinct values
    i = int(np.argmax(between))
    return 0.5 * (v[i] + v[i + 1]), i + 1


class ThresholdCalibrator:
    """Online two-cluster threshold estimate for one foot (see the module docstring).

    Args:
        window_s: length of the window of readings [s].
        update_every_s: how often the window is re-split [s].
        on_fraction, off_fraction: thresholds as fractions of the unloaded-to-loaded span.
        on_sigma, off_sigma: lower bounds on the thresholds, in noise sigmas above the unloaded level.
        min_separation_sigma: the loaded level must be this many sigmas above the unloaded one.
        min_cluster_fraction: each cluster's minimum share of the window.
        loaded_quantile: the quantile of the high cluster taken as the loaded level.
        min_noise: floor of the noise sigma [raw units].
    """

    def __init__(
        self,
        window_s: float = 8.0,
        update_every_s: float = 0.5,
        on_fraction: float = 0.35,
        off_fraction: float = 0.2,
        on_sigma: float = 4.0,
        off_sigma: float = 2.5,
        min_separation_sigma: float = 8.0,
        min_cluster_fraction: float = 0.15,
        loaded_quantile: float = 0.1,
        min_noise: float = 1.0,
    ) -> None:
        self.window_s = float(window_s)
        self.update_every_s = float(update_every_s)
        self.on_fraction = float(on_fraction)
        self.off_fraction = float(off_fraction)
        self.on_sigma = float(on_sigma)
        self.off_sigma = float(off_sigma)
        self.min_separation_sigma = float(min_separation_sigma)
        self.min_cluster_fraction = float(min_cluster_fraction)
        self.loaded_quantile = float(loaded_quantile)
        self.min_noise = float(min_noise)
        self._stamps: deque[float] = deque()
        self._values: deque[float] = deque()
        self._next_update_s = -np.inf
        self.standing_level: float | None = None
        self.calibration: Calibration | None = None
        self.accepted = 0  # window splits accepted
        self.rejected = 0  # window splits that did not show two clusters

    @property
    def thresholds(self) -> tuple[float, float] | None:
        """(on, off) of the last accepted calibration, or None before the first."""
        c = self.calibration
        return None if c is None else (c.threshold_on, c.threshold_off)

    def add(self, stamp_s: float, value: float) -> bool:
        """Feed one finite reading; return True when this call accepted a new calibration."""
        self._stamps.append(stamp_s)
        self._values.append(value)
        while self._stamps and self._stamps[0] < stamp_s - self.window_s:
            self._stamps.popleft()
            self._values.popleft()
        if stamp_s < self._next_update_s:
            return False
        self._next_update_s = stamp_s + self.update_every_s
        if self._stamps[0] > stamp_s - 0.5 * self.window_s:
            return False  # less than half a window seen yet
        return self._recompute(stamp_s)

    def recent_median(self, since_s: float) -> float | None:
        """Median of the readings at or after ``since_s``, None if there are none."""
        recent = [v for t, v in zip(reversed(self._stamps), reversed(self._values)) if t >= since_s]
        return float(np.median(recent)) if recent else None

    def set_standing_level(self, level: float) -> None:
        """The reading while the robot stands on all feet: the loaded level is kept at or below it."""
        self.standing_level = float(level)

    def _recompute(self, stamp_s: float) -> bool:
        values = np.sort(np.fromiter(self._values, dtype=float, count=len(self._values)))
        n = len(values)
        compressed = np.log1p(np.maximum(values - values[int(0.01 * (n - 1))], 0.0) / self.min_noise)
        _, n_low = otsu_split(compressed)  # monotonic: the same order as the raw values
        if min(n_low, n - n_low) < self.min_cluster_fraction * n:
            self.rejected += 1
            return False
        low, high = values[:n_low], values[n_low:]
        unloaded = float(np.median(low))
        sigma = max(1.4826 * float(np.median(np.abs(low - unloaded))), self.min_noise)
        if low[int(0.05 * (n_low - 1))] < unloaded - 4.0 * sigma:
            self.rejected += 1
            return False
        loaded = float(np.quantile(high, self.loaded_quantile))
        if self.standing_level is not None and self.standing_level > unloaded:
            loaded = min(loaded, self.standing_level)
        span = loaded - unloaded
        if span < self.min_separation_sigma * sigma:
            self.rejected += 1
            return False
        on = unloaded + max(self.on_fraction * span, self.on_sigma * sigma)
        off = unloaded + max(self.off_fraction * span, self.off_sigma * sigma)
        self.calibration = Calibration(stamp_s, unloaded, loaded, sigma, on, min(off, on))
        self.accepted += 1
        return True
