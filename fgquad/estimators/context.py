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

from fgquad.frontend.samples import (
    FrontendSample,
    LegSample,
    LidarPose,
    LidarResult,
    LidarScan,
)
from fgquad.measurements import Measurement, PointCloud

if TYPE_CHECKING:
    from fgquad.config import FgquadConfig
    from fgquad.estimators.base import StateEstimate
    from fgquad.estimators.ekf import LegOdometryEkf
    from fgquad.frontend.frontend import FrontEnd
    from fgquad.frontend.lidar_stage import LidarStage
    from fgquad.robot import RobotModel


@dataclass(slots=True)
class FrontEndStep:
    """The front end's and the ekf's results for one raw measurement.

    Attributes:
        measurement: the raw measurement.
        sample: the front end's sample for it, or None.
        ekf_output: the ekf's output for that sample, or None.
        slipping_feet: for a leg sample, the stance feet the ekf's slip test left out.
        lidar: scan results that became available by this measurement's stamp (the ekf
            has applied the scan-to-map poses at their scan times before this sample).
    """

    measurement: Measurement
    sample: FrontendSample | None
    ekf_output: StateEstimate | None
    slipping_feet: frozenset[str] = frozenset()
    lidar: tuple[LidarResult, ...] = ()


class SharedFrontEnd:
    """The front end and its ekf (and the LiDAR stage), run once per measurement for every estimator of a run.

    Per measurement: 1. scan results available by its stamp go to the ekf (applied at
    their scan times) and into the step; 2. the front end's sample (a point cloud goes to
    the LiDAR stage, which announces it); 3. the ekf consumes the sample; 4. the ekf's
    output is the LiDAR stage's state history (deskewing, the prediction to register
    from), which may run the registration of a scan whose sweep has now ended.
    """

    name = "frontend"

    def __init__(self, frontend: FrontEnd, ekf: LegOdometryEkf, lidar: LidarStage | None = None) -> None:
        self.frontend = frontend
        self.ekf = ekf
        self.lidar = lidar
        frontend.attach(ekf)
        self._last: FrontEndStep | None = None

    def step(self, m: Measurement) -> FrontEndStep:
        """The results for ``m`` (computed now unless already computed for this very object)."""
        last = self._last
        if last is not None and last.measurement is m:
            return last
        results: tuple[LidarResult, ...] = ()
        lidar = self.lidar
        if lidar is not None:
            results = tuple(lidar.poll(m.stamp_s))  # 1.
            for r in results:
                if isinstance(r, LidarPose):
                    self.ekf.apply_pose(r.stamp_s, r.world_T_base, r.covariance)
        if isinstance(m, PointCloud):  # 2.
            sample = lidar.on_cloud(m) if lidar is not None else None
        else:
            sample = self.frontend.process(m)
        out = None
        slipping: frozenset[str] = frozenset()
        if sample is not None and not isinstance(sample, LidarScan):
            out = self.ekf.process(sample)  # 3.
            if isinstance(sample, LegSample):
                slipping = self.ekf.latest_slipping_feet()
            if out is not None and lidar is not None:
                lidar.on_state(out)  # 4.
        self._last = FrontEndStep(m, sample, out, slipping, results)
        return self._last

    def process(self, m: Measurement) -> None:
        """As a stage of the runner: compute the step, output nothing."""
        self.step(m)

    def summary(self) -> dict[str, Any]:
        out = {**self.ekf.summary(), **self.frontend.summary()}
        if self.lidar is not None:
            out["lidar"] = self.lidar.summary()
        return out

    def close(self) -> None:
        """Stop the LiDAR stage's worker process, if any."""
        if self.lidar is not None:
            self.lidar.close()


class BuildContext:
    """Builds the shared parts of one run on first request.

    One shared front end per LiDAR setting: the estimators that use the LiDAR share one,
    a variant without it (``variants: {graph_proprio: {base: graph, lidar: false}}``)
    another, with its own ekf, so that nothing of the LiDAR reaches it.

    Args:
        config: the resolved configuration.
        robot: the robot model.
    """

    def __init__(self, config: FgquadConfig, robot: RobotModel) -> None:
        self.config = config
        self.robot = robot
        self._shared: dict[bool, SharedFrontEnd] = {}
        self._dependents: dict[bool, set[str]] = {}
        self.building: str | None = None  # the estimator whose factory is running
        self.lidar = True  # whether the estimator being built may use the LiDAR

    def shared_front_end(self) -> SharedFrontEnd:
        from fgquad.estimators.ekf import make_ekf_filter
        from fgquad.frontend.frontend import make_frontend

        key = self.lidar and self.config.lidar.enabled
        if self.building is not None:
            self._dependents.setdefault(key, set()).add(self.building)
        if key not in self._shared:
            stage = None
            if key:
                from fgquad.frontend.lidar_stage import make_lidar_stage

                stage = make_lidar_stage(self.config, self.robot)
            ekf = make_ekf_filter(self.config, self.robot, replay_history_s=self.config.lidar.replay_history_s if stage else 0.0)
            self._shared[key] = SharedFrontEnd(make_frontend(self.config, self.robot), ekf, stage)
        return self._shared[key]

    def close(self) -> None:
        """Stop what the shared front ends started (the LiDAR worker processes)."""
        for shared in self._shared.values():
            shared.close()

    def front_ends(self) -> list[tuple[SharedFrontEnd, set[str]]]:
        """Every shared front end built, with the estimators that read it."""
        return [(shared, self._dependents.get(key, set())) for key, shared in self._shared.items()]

    @property
    def shared(self) -> SharedFrontEnd | None:
        """The first shared front end if some estimator asked for one."""
        return next(iter(self._shared.values()), None)

    @property
    def dependents(self) -> set[str]:
        """The estimators that read a shared front end."""
        return set().union(*self._dependents.values()) if self._dependents else set()
