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
    ImageArrived,
    LegSample,
    LidarPose,
    LidarResult,
    LidarScan,
    TagPose,
    TagResult,
)
from fgquad.measurements import CameraInfo, FootForce, Image, Measurement, PointCloud

if TYPE_CHECKING:
    from fgquad.config import FgquadConfig
    from fgquad.estimators.base import StateEstimate
    from fgquad.estimators.ekf import EkfView, LegOdometryEkf
    from fgquad.frontend.frontend import FrontEnd
    from fgquad.frontend.lidar_stage import LidarStage
    from fgquad.frontend.tag_stage import TagStage
    from fgquad.robot import RobotModel


@dataclass(slots=True)
class FrontEndStep:
    """The front end's and the ekf's results for one raw measurement.

    Attributes:
        measurement: the raw measurement.
        sample: the front end's sample for it, or None.
        ekf_output: the ekf's output for that sample, or None.
        slipping_feet: for a leg sample, the stance feet the ekf's slip test left out.
        leg_rejected: for a leg sample, whether the ekf's χ² gate left out its velocity.
        lidar: scan results that became available by this measurement's stamp (the ekf
            has applied the scan-to-map poses at their scan times before this sample).
        tags: tag results that became available by this measurement's stamp (the ekf has
            applied the tag poses at their image times before this sample).
        ekf_view: the ekf's state after this measurement, by reference, when an estimator of
            the run reads it (:meth:`SharedFrontEnd.want_views`) and it may have changed
            (None on a foot-force reading, which the ekf does not see, and before the start).
    """

    measurement: Measurement
    sample: FrontendSample | None
    ekf_output: StateEstimate | None
    slipping_feet: frozenset[str] = frozenset()
    lidar: tuple[LidarResult, ...] = ()
    tags: tuple[TagResult, ...] = ()
    leg_rejected: bool = False
    ekf_view: EkfView | None = None


class SharedFrontEnd:
    """The front end and its ekf (and the LiDAR and tag stages), run once per measurement for every estimator of a run.

    Per measurement: 1. scan and tag results available by its stamp go to the ekf (applied
    at their measurement times) and into the step; 2. the front end's sample (a point cloud
    goes to the LiDAR stage, an image to the tag stage, which announce them; a camera_info
    to the tag stage); 3. the ekf consumes the sample; 4. the ekf's output is the LiDAR and
    tag stages' state history (deskewing, the prediction), which may run the registration
    of a scan whose sweep has now ended or the tag detection of an image now reached.
    """

    name = "frontend"

    def __init__(self, frontend: FrontEnd, ekf: LegOdometryEkf, lidar: LidarStage | None = None,
                 tags: TagStage | None = None) -> None:
        self.frontend = frontend
        self.ekf = ekf
        self.lidar = lidar
        self.tags = tags
        frontend.attach(ekf)
        if lidar is not None or tags is not None:
            ekf.defer_replay_history()  # until the first scan or image arrives
        self._last: FrontEndStep | None = None
        self._views = False  # whether the steps carry the ekf's state (want_views)
        self._retaining = False  # whether process() keeps its steps until release()
        self._retained: dict[int, FrontEndStep] = {}  # id(measurement) -> its step, while retaining
        self._tag_updates = {"tag_updates": 0, "tag_updates_rejected": 0}

    @property
    def chunkable(self) -> bool:
        """Whether the runner may step it through a chunk of measurements ahead of its estimators (:meth:`retain`):
        not with a LiDAR stage, whose worker process registers a scan while the estimators run in lockstep (a chunk
        ahead, the stage would wait for each result with nothing running beside it)."""
        return self.lidar is None

    def want_views(self) -> None:
        """An estimator reads the ekf's state: every step that may change it carries an :class:`EkfView`."""
        self._views = True

    def retain(self) -> None:
        """Keep the steps :meth:`process` makes until :meth:`release` (the runner steps a chunk of
        measurements first, then feeds them to the estimators, which ask for each step in turn)."""
        self._retaining = True

    def release(self) -> None:
        """Drop the retained steps."""
        self._retained.clear()

    def step(self, m: Measurement) -> FrontEndStep:
        """The results for ``m`` (computed now unless already computed for this very object)."""
        last = self._last
        if last is not None and last.measurement is m:
            return last
        kept = self._retained.get(id(m)) if self._retained else None
        if kept is not None and kept.measurement is m:
            return kept
        lidar, tags = self.lidar, self.tags
        if type(m) is FootForce and lidar is None and tags is None:  # the most frequent: the front end keeps it, no sample
            self.frontend.process(m)
            self._last = FrontEndStep(m, None, None)
            return self._last
        results: tuple[LidarResult, ...] = ()
        if lidar is not None:
            results = tuple(lidar.poll(m.stamp_s))  # 1.
            for r in results:
                if isinstance(r, LidarPose):
                    self.ekf.apply_pose(r.stamp_s, r.world_T_base, r.covariance)
        tag_results: tuple[TagResult, ...] = ()
        if tags is not None:
            tag_results = tuple(tags.poll(m.stamp_s))
            for r in tag_results:
                if isinstance(r, TagPose):
                    accepted = self.ekf.apply_pose(r.stamp_s, r.world_T_base, r.covariance)
                    self._tag_updates["tag_updates" if accepted else "tag_updates_rejected"] += 1
        if isinstance(m, PointCloud):  # 2.
            sample = lidar.on_cloud(m) if lidar is not None else None
        elif isinstance(m, Image):
            sample = tags.on_image(m) if tags is not None else None
        elif isinstance(m, CameraInfo):
            sample = None
            if tags is not None:
                tags.on_camera_info(m)
        else:
            sample = self.frontend.process(m)
        if isinstance(sample, (LidarScan, ImageArrived)):
            self.ekf.expect_late_poses()  # its results will come late: the ekf keeps a replay history from now
        out = None
        slipping: frozenset[str] = frozenset()
        rejected = False
        if sample is not None and not isinstance(sample, (LidarScan, ImageArrived)):
            out = self.ekf.process(sample)  # 3.
            if isinstance(sample, LegSample):
                slipping, rejected = self.ekf.latest_slipping_feet(), self.ekf.latest_leg_rejected()
            if out is not None:  # 4.
                if lidar is not None:
                    lidar.on_state(out)
                if tags is not None:
                    tags.on_state(out)
        view = self.ekf.view() if self._views else None
        self._last = FrontEndStep(m, sample, out, slipping, results, tag_results, rejected, view)
        return self._last

    def process(self, m: Measurement) -> None:
        """As a stage of the runner: compute the step (kept for the estimators while retaining), output nothing."""
        step = self.step(m)
        if self._retaining:
            self._retained[id(m)] = step

    def summary(self) -> dict[str, Any]:
        out = {**self.ekf.summary(), **self.frontend.summary()}
        if self.lidar is not None:
            out["lidar"] = self.lidar.summary()
        if self.tags is not None:
            out["tags"] = {**self.tags.summary(), **self._tag_updates}
        return out

    def close(self) -> None:
        """Stop the LiDAR stage's worker process, if any."""
        if self.lidar is not None:
            self.lidar.close()


class BuildContext:
    """Builds the shared parts of one run on first request.

    One shared front end per LiDAR and camera setting: the estimators that use the LiDAR share one,
    a variant without it (``variants: {graph_proprio: {base: graph, lidar: false}}``)
    another, with its own ekf, so that nothing of the LiDAR reaches it; the same for the
    camera's tags (``variants: {ekf_notags: {base: ekf, camera: false}}``).

    Args:
        config: the resolved configuration.
        robot: the robot model.
    """

    def __init__(self, config: FgquadConfig, robot: RobotModel) -> None:
        self.config = config
        self.robot = robot
        self._shared: dict[tuple[bool, bool], SharedFrontEnd] = {}
        self._dependents: dict[tuple[bool, bool], set[str]] = {}
        self.building: str | None = None  # the estimator whose factory is running
        self.lidar = True  # whether the estimator being built may use the LiDAR
        self.camera = True  # ... and the camera

    def shared_front_end(self) -> SharedFrontEnd:
        from fgquad.estimators.ekf import make_ekf_filter
        from fgquad.frontend.frontend import make_frontend

        c = self.config
        key = (self.lidar and c.lidar.enabled, self.camera and c.camera.enabled and (c.camera.tag_map is not None or c.camera.landmarks))
        if self.building is not None:
            self._dependents.setdefault(key, set()).add(self.building)
        if key not in self._shared:
            stage = tags = None
            if key[0]:
                from fgquad.frontend.lidar_stage import make_lidar_stage

                stage = make_lidar_stage(c, self.robot)
            if key[1]:
                from fgquad.frontend.tag_stage import make_tag_stage

                tags = make_tag_stage(c, self.robot)
            replay_s = max(c.lidar.replay_history_s if stage else 0.0, c.camera.replay_history_s if tags else 0.0)
            ekf = make_ekf_filter(c, self.robot, replay_history_s=replay_s)
            self._shared[key] = SharedFrontEnd(make_frontend(c, self.robot), ekf, stage, tags)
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
