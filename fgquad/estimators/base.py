"""The estimator interface and the registry.

An estimator consumes one measurement at a time, in stamp order, and may emit a state
estimate in response. It never sees ground truth and knows nothing of files or the CLI.
Factories ``(config, robot, context) -> Estimator`` unpack the config into constructor
arguments; the context (:class:`fgquad.estimators.context.BuildContext`) hands out what
the estimators of one run share (the front end and the ekf beside it). The registry
carries each estimator's metadata: online (causal, outputs as it streams) or offline,
and its place in reports.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from fgquad.errors import EstimatorError
from fgquad.measurements import Measurement

if TYPE_CHECKING:
    from fgquad.config import FgquadConfig
    from fgquad.estimators.context import BuildContext
    from fgquad.robot import RobotModel


@dataclass(slots=True)
class StateEstimate:
    """One output of an estimator.

    Attributes:
        stamp_s: time of the state [s].
        world_p_base: base position [m].
        world_q_base_xyzw: base orientation.
        world_v_base: base velocity in the world frame [m/s].
        pose_covariance: 6x6 covariance of (δp [m], δθ [rad], θ right-perturbation in base), or None.
        velocity_covariance: 3x3 covariance of world_v_base, or None.
    """

    stamp_s: float
    world_p_base: np.ndarray
    world_q_base_xyzw: np.ndarray
    world_v_base: np.ndarray
    pose_covariance: np.ndarray | None = None
    velocity_covariance: np.ndarray | None = None


class Estimator(Protocol):
    """What every estimator, ours or a peer's, implements."""

    name: str

    def process(self, measurement: Measurement) -> StateEstimate | None:
        """Consume one measurement; return a new state estimate or None."""
        ...

    def summary(self) -> dict[str, Any]:
        """Counters for the run summary (fallbacks, rejected updates, ...)."""
        ...


@runtime_checkable
class FinishingEstimator(Estimator, Protocol):
    """An estimator with outputs at the end of the stream (a batch optimisation, a smoothed trajectory)."""

    def finish(self) -> dict[str, list[StateEstimate]]:
        """Called once after the last measurement: trajectories by name. The estimator's own
        name extends its stream outputs; another name is a trajectory of its own (e.g.
        ``graph_keyframes``)."""
        ...


EstimatorFactory = Callable[["FgquadConfig", "RobotModel", "BuildContext"], Estimator]


@dataclass(frozen=True)
class EstimatorInfo:
    """A registry entry.

    Attributes:
        factory: builds the estimator.
        online: causal, one output per measurement as on the robot (else: outputs at the end).
        order: place in reports and default runs (lower first).
        requires: logical streams the log must have (``LogReader.has``), else it is not run.
    """

    factory: EstimatorFactory
    online: bool = True
    order: int = 50
    requires: tuple[str, ...] = ()


ESTIMATORS: dict[str, EstimatorInfo] = {}


def register(
    name: str, online: bool = True, order: int = 50, requires: tuple[str, ...] = ()
) -> Callable[[EstimatorFactory], EstimatorFactory]:
    """Decorator: add a factory to :data:`ESTIMATORS` under ``name``."""

    def wrap(factory: EstimatorFactory) -> EstimatorFactory:
        ESTIMATORS[name] = EstimatorInfo(factory, online, order, requires)
        return factory

    return wrap


def load_all() -> dict[str, EstimatorInfo]:
    """Import the estimator modules so that they register; return the registry in report order."""
    from fgquad.estimators import batch, dead_reckoning, ekf, graph, kin  # noqa: F401
    from fgquad.estimators.peers import gtsam_fls, gtsam_inekf, kiss_icp_peer  # noqa: F401

    return dict(sorted(ESTIMATORS.items(), key=lambda item: item[1].order))


def make_estimator(name: str, config: FgquadConfig, robot: RobotModel, context: BuildContext | None = None) -> Estimator:
    """Build the registered estimator ``name``, or the variant ``name`` of ``config.variants``
    (in ``context``, else in a context of its own).

    Raises:
        EstimatorError: unknown name.
    """
    from fgquad.estimators.context import BuildContext

    registry = load_all()
    variant = config.variants.get(name)
    base = variant.base if variant is not None else name
    if base not in registry:
        known = ", ".join([*registry, *config.variants])
        raise EstimatorError(f"unknown estimator '{base}' (registered: {known})")
    context = context or BuildContext(config, robot)
    context.building = name
    context.lidar = variant.lidar if variant is not None else True
    context.camera = variant.camera if variant is not None else True
    try:
        estimator = registry[base].factory(config, robot, context)
    finally:
        context.building = None
        context.lidar = True
        context.camera = True
    if variant is not None:
        estimator.name = name
    return estimator


def make_estimators(names: list[str], config: FgquadConfig, robot: RobotModel) -> tuple[dict[str, Estimator], BuildContext]:
    """Build ``names`` in one context: one front end and one ekf for all of them."""
    from fgquad.estimators.context import BuildContext

    context = BuildContext(config, robot)
    return {name: make_estimator(name, config, robot, context) for name in names}, context
