"""Causal least-squares differentiation of sampled signals (joint encoders without velocities).

The derivative at sample k−m (``lag_samples`` = m) is read from a polynomial of order
``order`` fitted by least squares to the last N (``window``) samples on their own stamps:

    x(t) ≈ Σ_j b_j (t − t_{k−m})^j      over t_{k−N+1} … t_k
    ẋ(t_{k−m}) = b_1 = Σ_i c_i x_i,     c = row 1 of pinv(A),  A_ij = (t_i − t_{k−m})^j

so the estimate is a linear filter with weights c_i (irregular stamps are handled
exactly: the weights are recomputed from the stamps).

Noise gain: with white measurement noise of standard deviation σ, var(ẋ) = σ² Σ c_i².
For regular spacing h:

* order 1 (the slope of a line; equal for every point of the window):
  Σ c_i² = 12 / (h² N (N² − 1)); N = 5: 1 / (10 h²). It is exact for linear signals and,
  read at the window centre (m = (N − 1)/2), for quadratic ones. Its delay is
  (N − 1) h / 2: 5 ms at 400 Hz and 20 ms at 100 Hz for N = 5.
* order 2 read at the newest sample (m = 0): no delay for signals up to quadratic, at a
  noise gain 12× larger for N = 5 (Σ c_i² = 1.24 / h² vs 0.1 / h²; N = 7: 0.46 / h²) and
  a bias of the order of h² x''' from the cubic term.

The first-order filtered difference (ẋ_k = α ẋ_{k−1} + (1 − α)(x_k − x_{k−1})/h) is
not offered: its delay h α / (1 − α) is not a fixed sample, which makes the Jacobian,
foot position and gyro rate it must be combined with ambiguous.
"""

from __future__ import annotations

import numpy as np


class LeastSquaresDifferentiator:
    """Weights of a causal polynomial least-squares derivative.

    Args:
        window: number of samples N in the fit (>= order + 1).
        order: polynomial order (1 or 2).
        lag_samples: the derivative is evaluated at sample k − lag_samples of the window
            (0 = newest); None for the centre (N − 1) // 2 with order 1, 0 with order 2.

    Raises:
        ValueError: inconsistent window, order or lag.
    """

    def __init__(self, window: int = 5, order: int = 1, lag_samples: int | None = None) -> None:
        if order not in (1, 2):
            raise ValueError("differentiator order must be 1 or 2")
        if window < order + 1:
            raise ValueError(f"a polynomial of order {order} needs at least {order + 1} samples")
        if lag_samples is None:
            lag_samples = (window - 1) // 2 if order == 1 else 0
        if not 0 <= lag_samples < window:
            raise ValueError("lag_samples must lie inside the window")
        self.window = int(window)
        self.order = int(order)
        self.lag_samples = int(lag_samples)

    def weights(self, stamps_s: np.ndarray) -> np.ndarray:
        """Weights c (N,) such that ẋ(t_{k−m}) = Σ c_i x_i for the last N stamps.

        Args:
            stamps_s: (N,) strictly increasing stamps, oldest first [s].
        """
        if self.order == 1:  # on floats: for a handful of stamps numpy's call overhead dominates
            t = stamps_s if isinstance(stamps_s, list) else np.asarray(stamps_s, float).tolist()
            ref = t[len(t) - 1 - self.lag_samples]
            mean = 0.0
            for x in t:
                mean += x - ref
            mean /= len(t)
            d = [x - ref - mean for x in t]
            dd = 0.0
            for x in d:
                dd += x * x
            return np.array(d) / dd
        t = np.asarray(stamps_s, float)
        tau = t - t[len(t) - 1 - self.lag_samples]
        A = np.vander(tau, self.order + 1, increasing=True)
        return np.linalg.pinv(A)[1]

    def regular_noise_gain(self, dt_s: float) -> float:
        """Σ c_i² for regular spacing ``dt_s`` [1/s²] (var(ẋ) = σ² times this)."""
        c = self.weights(np.arange(self.window) * dt_s)
        return float(c @ c)
