"""Peer adapter: GTSAM 4.3's ``LeggedInvariantEKF`` behind the Estimator protocol.

The adapter logic (IMU, contacts, kinematics, restarts, output) is shared with the other
GTSAM legged peer in :mod:`.gtsam_legged`, whose docstring says which frames GTSAM
expects. What is particular to the invariant EKF:

* the covariance is (9 + 3k) square in right-perturbation coordinates ordered
  (δθ, δp, δv, δf_1..k), δp and δv in the IMU frame; the initial foothold blocks are
  ``foothold_init_sigma_m`` squared;
* footholds in contact follow a random walk (``footholdProcessSigma``), and a foot that
  lifts off can be marginalised (``marginalizeLeavingFoot``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import gtsam
import numpy as np

from fgquad.estimators.base import register
from fgquad.estimators.peers.gtsam_legged import GtsamLeggedPeer, legged_peer_options
from fgquad.frontend.contact_threshold import ThresholdContactDetector
from fgquad.frontend.static_init import StaticInitializer

if TYPE_CHECKING:
    from fgquad.config import FgquadConfig
    from fgquad.estimators.context import BuildContext
    from fgquad.robot import RobotModel


class GtsamInekf(GtsamLeggedPeer):
    """Run ``gtsam.LeggedInvariantEKF`` on the fgquad measurement stream.

    Args:
        robot, initializer, detector: as :class:`GtsamLeggedPeer`.
        foothold_process_sigma_m: foothold random walk while in contact [m/sqrt(s)].
        marginalize_leaving_foot: GTSAM: marginalise a foothold when its foot lifts off.
        **options: the other :class:`GtsamLeggedPeer` arguments (noise, initial sigmas, ...).
    """

    name = "gtsam_inekf"

    def __init__(
        self,
        robot: RobotModel,
        initializer: StaticInitializer,
        detector: ThresholdContactDetector,
        foothold_process_sigma_m: float = 1.0e-4,
        marginalize_leaving_foot: bool = True,
        **options: Any,
    ) -> None:
        super().__init__(robot, initializer, detector, **options)
        self.foothold_process_sigma = foothold_process_sigma_m
        self.marginalize_leaving_foot = marginalize_leaving_foot

    def _new_estimator(
        self, nav: gtsam.NavState, footholds: np.ndarray, base_cov: np.ndarray, params: gtsam.LeggedEstimatorParams
    ) -> gtsam.LeggedInvariantEKF:
        k = len(self.foot_names)
        P0 = np.zeros((9 + 3 * k, 9 + 3 * k))
        P0[0:9, 0:9] = base_cov
        P0[9:, 9:] = np.eye(3 * k) * self.foothold_init_sigma**2
        return gtsam.LeggedInvariantEKF(nav, footholds, P0, params, self.foot_names)

    def _nav_covariance(self) -> np.ndarray:
        return np.asarray(self.gtsam_estimator.covariance(), float)[0:9, 0:9]

    def _add_params(self, params: gtsam.LeggedEstimatorParams) -> None:
        params.footholdProcessSigma = self.foothold_process_sigma
        params.marginalizeLeavingFoot = self.marginalize_leaving_foot


@register("gtsam_inekf", order=50)
def make_gtsam_inekf(config: FgquadConfig, robot: RobotModel, context: BuildContext | None = None) -> GtsamInekf:
    """Factory: unpack the config into :class:`GtsamInekf` arguments."""
    c = config.estimators.gtsam_inekf
    return GtsamInekf(
        foothold_process_sigma_m=c.foothold_process_sigma_m,
        marginalize_leaving_foot=c.marginalize_leaving_foot,
        **legged_peer_options(config, c, robot),
    )
