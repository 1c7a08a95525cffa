"""Covariances to GTSAM noise models, and robust kernels."""

from __future__ import annotations

from collections.abc import Callable

import gtsam
import numpy as np

KERNELS = {
    "huber": gtsam.noiseModel.mEstimator.Huber.Create,
    "cauchy": gtsam.noiseModel.mEstimator.Cauchy.Create,
}


def gaussian(covariance: np.ndarray | float, dim: int | None = None) -> gtsam.noiseModel.Base:
    """A Gaussian noise model from a full covariance, a vector of variances or one variance.

    Args:
        covariance: (n, n) covariance, (n,) variances, or a scalar variance (then ``dim``).
        dim: the dimension when ``covariance`` is a scalar.
    """
    c = np.asarray(covariance, float)
    if c.ndim == 0:
        if dim is None:
            raise ValueError("a scalar variance needs dim")
        return gtsam.noiseModel.Isotropic.Variance(dim, float(c))
    if c.ndim == 1:
        return gtsam.noiseModel.Diagonal.Variances(c)
    if c.shape[0] != c.shape[1] or not np.all(np.isfinite(c)):
        raise ValueError(f"covariance must be square and finite, got shape {c.shape}")
    return gtsam.noiseModel.Gaussian.Covariance(0.5 * (c + c.T))


def bind_custom(
    keys: tuple[int, int],
    model: gtsam.noiseModel.Base,
    residual: Callable[..., tuple[np.ndarray, np.ndarray | None, np.ndarray | None]],
    read_second: Callable[[gtsam.Values, int], np.ndarray],
    measured: np.ndarray,
) -> gtsam.CustomFactor:
    """A ``CustomFactor`` on (Pose3, second variable) from a pure residual
    ``residual(pose, second, measured, jacobians) -> (r, ∂r/∂pose, ∂r/∂second)``;
    ``read_second(values, key)`` reads the second variable (a Point3, a Vector)."""

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list[np.ndarray] | None) -> np.ndarray:
        k = this.keys()
        r, H_pose, H_second = residual(values.atPose3(k[0]), read_second(values, k[1]), measured, H is not None)
        if H is not None:
            H[0], H[1] = H_pose, H_second
        return r

    return gtsam.CustomFactor(model, list(keys), error)


def robust(base: gtsam.noiseModel.Base, kernel: str | None, k: float) -> gtsam.noiseModel.Base:
    """Wrap ``base`` in a robust kernel (``huber``, ``cauchy``) with threshold ``k``
    (in whitened units, i.e. standard deviations); None returns ``base``."""
    if kernel is None:
        return base
    try:
        make = KERNELS[kernel]
    except KeyError:
        raise ValueError(f"unknown robust kernel '{kernel}' (known: {', '.join(KERNELS)})") from None
    return gtsam.noiseModel.Robust.Create(make(k), base)
