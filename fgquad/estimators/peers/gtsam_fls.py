"""Peer adapter: GTSAM 4.3's ``LeggedFixedLagSmoother`` behind the Estimator protocol.

The adapter logic (IMU, contacts, kinematics, restarts, output) is shared with the
invariant-EKF peer in :mod:`.gtsam_legged`, whose docstring says which frames GTSAM
expects; they hold here too (the smoother's NavState is the IMU, body points are in the
base frame, ``body_P_imu`` maps them). What is particular to the smoother (GTSAM 4.3.0,
established with ``help()`` and experiments, see tests/test_gtsam_fls.py):

* Every ``processContacts`` with at least one foot down closes the preintegrated IMU
  interval with a new NavState node (ImuFactor2 to the previous one, one shared bias
  variable), adds a foothold landmark per touchdown (prior ``foothold_init_sigma_m``) and
  a contact factor per foot, and re-optimises the window of ``lag_s`` seconds (batch
  Levenberg-Marquardt). Between contact updates ``estimate()`` is the optimised node
  dead-reckoned with the pending IMU samples, so the output stays causal.
* Its clock is the sum of the ``dt`` given to ``predict``; the window is kept in that time.
* The bias is a graph variable under GTSAM's own tight prior around ``params.imuBias``
  (the static-init gyro bias): on the Go1 lap it moves by less than 1e-9, so in effect
  it stays fixed, as in the EKF. The summary reports the final estimate.
* The Python bindings give no covariance read-out, so the outputs carry none.
* ``footholdProcessSigma`` and ``marginalizeLeavingFoot`` are EKF parameters: a contact
  episode is one fixed landmark, and it leaves with its foot.
* The full-contact initialisation waits, like the EKF's, for all feet down, assumes
  terrain at z = 0 and throws on a start that disagrees with it (then: restart).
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


class GtsamFls(GtsamLeggedPeer):
    """Run ``gtsam.LeggedFixedLagSmoother`` on the fgquad measurement stream.

    Args:
        robot, initializer, detector: as :class:`GtsamLeggedPeer`.
        lag_s: length of the smoother's window [s].
        **options: the other :class:`GtsamLeggedPeer` arguments (noise, initial sigmas, ...).
    """

    name = "gtsam_fls"

    def __init__(
        self,
        robot: RobotModel,
        initializer: StaticInitializer,
        detector: ThresholdContactDetector,
        lag_s: float = 2.0,
        **options: Any,
    ) -> None:
        if lag_s <= 0.0:
            raise ValueError(f"lag_s must be positive, got {lag_s}")
        super().__init__(robot, initializer, detector, **options)
        self.lag_s = lag_s

    def _new_estimator(
        self, nav: gtsam.NavState, footholds: np.ndarray, base_cov: np.ndarray, params: gtsam.LeggedEstimatorParams
    ) -> gtsam.LeggedFixedLagSmoother:
        return gtsam.LeggedFixedLagSmoother(nav, footholds, base_cov, params, self.lag_s, self.foot_names)

    def _nav_covariance(self) -> None:
        return None

    def summary(self) -> dict[str, Any]:
        out = super().summary()
        if self.gtsam_estimator is not None:
            bias = self.gtsam_estimator.estimateBias()
            out["bias_accel_mps2"] = np.asarray(bias.accelerometer(), float).tolist()
            out["bias_gyro_radps"] = np.asarray(bias.gyroscope(), float).tolist()
        return out


@register("gtsam_fls", order=60)
def make_gtsam_fls(config: FgquadConfig, robot: RobotModel, context: BuildContext | None = None) -> GtsamFls:
    """Factory: unpack the config into :class:`GtsamFls` arguments."""
    c = config.estimators.gtsam_fls
    return GtsamFls(lag_s=c.lag_s, **legged_peer_options(config, c, robot))
