"""Contact factors: one foothold variable per contact episode.

While a foot stays in contact every keyframe sees the same world-fixed foothold f_e
through a leg kinematic factor (``factors.leg_kinematic``), here under a robust kernel
so that a foot that moves without being flagged costs at most linearly. When the front
end flags a slip, the episode is split: a new foothold f_e' starts, tied to the old one
by a loose zero-mean ``BetweenFactorPoint3`` (the foot moved by an unknown, small
amount). A touchdown starts a new episode with no tie at all.

    r_contact(X, f_e)  = eq. (3) of leg_kinematic, robust (Huber / Cauchy)
    r_slip(f_e, f_e')  = f_e' − f_e                       (built-in BetweenFactorPoint3)
    r_prior(f_e)       = f_e − f̂                          (built-in PriorFactorPoint3)
    r_terrain(f_e)     = z(f_e) − h                        (built-in PriorFactorPoint3, x and y free)

The terrain factor is for ground known to be flat and level (a lab floor): every
foothold at the same height h, within a robust ``sigma_m``.
"""

from __future__ import annotations

import gtsam
import numpy as np

from factors.leg_kinematic import make_leg_kinematic_factor
from factors.noise import gaussian, robust


def make_contact_factor(
    keys: tuple[int, int],
    imu_p_foot: np.ndarray,
    covariance: np.ndarray,
    kernel: str | None = "huber",
    k: float = 1.345,
) -> gtsam.CustomFactor:
    """Kinematic factor of a stance foot on its episode's foothold, robustified.

    Args:
        keys: (X pose, foothold of the episode).
        imu_p_foot: the foot contact point in the IMU frame from forward kinematics [m].
        covariance: its 3x3 covariance [m²].
        kernel, k: robust kernel and threshold (standard deviations); None: Gaussian.
    """
    return make_leg_kinematic_factor(keys, imu_p_foot, robust(gaussian(covariance), kernel, k))


def make_slip_factor(keys: tuple[int, int], sigma_m: float) -> gtsam.BetweenFactorPoint3:
    """Tie a slipped foot's new foothold to the old one: f_new − f_old ~ N(0, σ² I)."""
    return gtsam.BetweenFactorPoint3(keys[0], keys[1], np.zeros(3), gaussian(sigma_m**2, 3))


def make_foothold_prior(key: int, world_p_foot: np.ndarray, sigma_m: float) -> gtsam.PriorFactorPoint3:
    """A prior on a foothold (e.g. terrain height known, or a rebuilt smoother's start)."""
    return gtsam.PriorFactorPoint3(key, np.asarray(world_p_foot, float), gaussian(sigma_m**2, 3))


_FREE_M = 1.0e3  # the standard deviation that leaves a foothold's x and y to the other factors [m]


def make_terrain_height_factor(
    key: int, height_m: float, sigma_m: float, kernel: str | None = "huber", k: float = 1.345
) -> gtsam.PriorFactorPoint3:
    """A flat-ground prior: the foothold's world z at ``height_m``, its x and y free."""
    noise = robust(gtsam.noiseModel.Diagonal.Sigmas(np.array([_FREE_M, _FREE_M, sigma_m])), kernel, k)
    return gtsam.PriorFactorPoint3(key, np.array([0.0, 0.0, height_m]), noise)
