"""What the estimators of one run share: the front end and the ekf beside it.

One :class:`SharedFrontEnd` per run (per :class:`BuildContext`): the front end turns each
raw measurement into a typed sample, the ekf consumes it (it is the front end's state
feedback, the ``ekf`` estimator's output, and the graph's fallback and prior source),
and every estimator built in the same context reads the same :class:`FrontEndStep`.
The step is computed once per measurement, by whoever asks first (the runner, or the
first estimator when one runs alone).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from fgquad.frontend.samples import FrontendSample, LegSample
from fgquad.measurements import Measurement

if TYPE_CHECKING:
    from fgquad.config import FgquadConfig
    from fgquad.estimators.base import StateEstimate
    from fgquad.estimators.ekf import LegOdometryEkf
    from fgquad.frontend.frontend import FrontEnd
    from fgquad.robot import RobotModel


@dataclass(slots=True)
class FrontEndStep:
    """The front end's and the ekf's results for one raw measurement.

    Attributes:
        measurement: the raw measurement.
        sample: the front end's sample for it, or None.
        ekf_output: the ekf's output for that sample, or None.
        slipping_feet: for a leg sample, the stance feet the ekf's slip test left out.
    """

    measurement: Measurement
    sample: FrontendSample | None
    ekf_output: StateEstimate | None
    slipping_feet: frozenset[str] = frozenset()


class SharedFrontEnd:
    """The front end and its ekf, run once per measurement for every estimator of a run."""

    name = "frontend"

    def __init__(self, frontend: FrontEnd, ekf: LegOdometryEkf) -> None:
        self.frontend = frontend
        self.ekf = ekf
        frontend.attach(ekf)
        self._last: FrontEndStep | None = None

    def step(self, m: Measurement) -> FrontEndStep:
        """The results for ``m`` (computed now unless already computed for this very object)."""
        last = self._last
        if last is not None and last.measurement is m:
            return last
        sample = self.frontend.process(m)
        out = None
        slipping: frozenset[str] = frozenset()
        if sample is not None:
            out = self.ekf.process(sample)
            if isinstance(sample, LegSample):
                slipping = self.ekf.latest_slipping_feet()
        self._last = FrontEndStep(m, sample, out, slipping)
        return self._last

    def process(self, m: Measurement) -> None:
        """As a stage of the runner: compute the step, output nothing."""
        self.step(m)

    def summary(self) -> dict[str, Any]:
        return {**self.ekf.summary(), **self.frontend.summary()}


class BuildContext:
    """Builds the shared parts of one run on first request.

    Args:
        config: the resolved configuration.
        robot: the robot model.
    """

    def __init__(self, config: FgquadConfig, robot: RobotModel) -> None:
        self.config = config
        self.robot = robot
        self._shared: SharedFrontEnd | None = None
        self.building: str | None = None  # the estimator whose factory is running
        self.dependents: set[str] = set()  # estimators that read the shared front end

    def shared_front_end(self) -> SharedFrontEnd:
        from fgquad.estimators.ekf import make_ekf_filter
        from fgquad.frontend.frontend import make_frontend

        if self.building is not None:
            self.dependents.add(self.building)
        if self._shared is None:
            self._shared = SharedFrontEnd(make_frontend(self.config, self.robot), make_ekf_filter(self.config, self.robot))
        return self._shared

    @property
    def shared(self) -> SharedFrontEnd | None:
        """The shared front end if some estimator asked for it."""
        return self._shared
