"""The simulator: a kinematic legged robot (trot, walk, pace or bound) written to an MCAP log with ground truth.

``simulate(config, out_path)`` builds the scenario (base path and time law, gait schedule
with jittered contact timing, footholds, swing arcs and slips), samples every sensor at
its rate (with ``sim.lidar``, LiDAR sweeps ray-cast into ``sim.world``; with ``sim.camera``,
images of ``sim.tags``) and writes the log
in the DESIGN schema. Same config and seed, same bytes:
all randomness comes from one numpy SeedSequence, one child stream per sensor.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from fgquad.config import FgquadConfig
from fgquad.errors import ConfigError, RobotError
from fgquad.geometry import rpy_matrix, so3_log
from fgquad.io.writer import LogWriter
from fgquad.measurements import (
    FootForce,
    GaitPlan,
    GroundTruthContact,
    GroundTruthPose,
    GroundTruthTwist,
    ImuSample,
    JointState,
)
from fgquad.robot import ReachError, RobotModel, load_robot
from fgquad.sim import sensors
from fgquad.sim.camera import make_pinhole_camera, make_sim_camera
from fgquad.sim.feet import AppliedSlip, FootTrajectories, plan_footholds, resolve_slips
from fgquad.sim.gait import GaitSchedule, phase_offsets
from fgquad.sim.lidar import make_lidar
from fgquad.sim.motion import SWAYS, BaseTrajectory
from fgquad.sim.path import TimeLaw, make_path
from fgquad.sim.smooth import step
from fgquad.sim.tags import TagScene, make_tags
from fgquad.sim.world import build_world

log = logging.getLogger(__name__)

RAMP_S = 1.0  # speed ramp at start and stop [s]
LOAD_RAMP_S = 0.03  # foot load rise/fall at touchdown/lift-off [s]


@dataclass
class SimSummary:
    """What a simulation wrote, for callers and tests.

    Attributes:
        path: the MCAP file.
        duration_s: log duration [s].
        path_length_m: distance travelled by the base (ground truth polyline) [m].
        message_counts: messages per topic.
        n_steps: swings over all feet.
        touchdown_offsets_s, liftoff_offsets_s: true minus planned time per step planned
            within the log, all feet [s].
        motion_end_s: when the base path comes to rest [s].
        gait_end_s: the last true touchdown [s].
        slips: slips as simulated.
        seed: the seed used.
    """

    path: Path
    duration_s: float
    path_length_m: float
    message_counts: dict[str, int]
    n_steps: int
    touchdown_offsets_s: np.ndarray
    liftoff_offsets_s: np.ndarray
    motion_end_s: float
    gait_end_s: float
    slips: list[AppliedSlip] = field(default_factory=list)
    seed: int = 0


def simulate(config: FgquadConfig, out_path: str | Path, seed: int | None = None) -> SimSummary:
    """Simulate the scenario in ``config.sim`` and write it as an MCAP log.

    Args:
        config: the root config (robot, topics, sim).
        out_path: the MCAP file to write.
        seed: overrides ``config.sim.seed``.

    Raises:
        ConfigError: an inconsistent scenario. RobotError: an unusable robot.
    """
    return Simulator(config, seed).run(out_path)


@dataclass
class Scenario:
    """The simulated world before sampling: base motion, true gait timing, feet and slips."""

    base: BaseTrajectory
    schedule: GaitSchedule
    feet: FootTrajectories
    slips: list[AppliedSlip]


@dataclass
class _Stream:
    """Messages of one topic: their stamps and a writer for message k."""

    topic: str
    stamps_s: np.ndarray
    write: Callable[[LogWriter, int], None]


def _stamps(rate_hz: float, duration_s: float) -> np.ndarray:
    if rate_hz <= 0.0:
        raise ConfigError("sim.rates: every rate must be positive")
    n = int(np.floor(duration_s * rate_hz + 1e-6)) + 1
    return np.arange(n) / rate_hz


class Simulator:
    """Builds a scenario from the config, samples the sensors and writes the log.

    Args:
        config: the root config.
        seed: overrides ``config.sim.seed``.
    """

    def __init__(self, config: FgquadConfig, seed: int | None = None) -> None:
        self.config = config
        self.cfg = config.sim
        self.seed = int(self.cfg.seed if seed is None else seed)
        self.robot: RobotModel = load_robot(config.robot)
        self.feet = self.robot.foot_names
        n = len(self.feet)
        fs = self.cfg.foot_sensors
        if len(fs.offsets) != n or len(fs.gains) != n:
            raise ConfigError(f"sim.foot_sensors: offsets and gains need one value per foot ({n})")
        # Children are spawned in this order: a new stream goes at the end, so the existing
        # streams keep their seeds (and logs without it their bytes).
        names = ("gait", "imu", "encoders", "feet", "lidar", "camera")
        self._seeds = dict(zip(names, np.random.SeedSequence(self.seed).spawn(len(names))))
        if self.cfg.lidar is not None and self.cfg.world is None:
            raise ConfigError("sim.lidar needs a sim.world to see (or a world_file)")

    def _rng(self, stream: str) -> np.random.Generator:
        """A fresh generator for one random stream: the same draws however often it is asked for."""
        return np.random.default_rng(self._seeds[stream])

    def run(self, out_path: str | Path) -> SimSummary:
        scenario = self.build_scenario()
        streams, gt_positions = self._sample(scenario)
        counts = self._write(streams, Path(out_path))
        return self._summary(scenario, counts, gt_positions, Path(out_path))

    # ------------------------------------------------------------------ scenario

    def nominal_base_p_feet(self) -> np.ndarray:
        """Nominal stance: each foot under its neutral-pose position, at standing height [m], (F, 3)."""
        nominal = self.robot.base_p_feet(self.robot.q_neutral)
        nominal[:, 2] = -self.config.robot.standing_height_m
        return nominal

    def build_scenario(self) -> Scenario:
        """The base motion, true gait timing, footholds and slips (deterministic for the seed)."""
        cfg, gait = self.cfg, self.cfg.gait
        # 1. base path and when the base moves along it
        path, rate = make_path(cfg.path)
        time_law = TimeLaw(cfg.standing_s, path.length, rate, RAMP_S)
        # 2. gait schedule from standing_s until all feet have landed after the stop
        nominal = self.nominal_base_p_feet()
        schedule = GaitSchedule.periodic(
            self.feet,
            phase_offsets(gait.pattern, nominal),
            start_s=cfg.standing_s,
            stop_s=time_law.end_s,
            swing_s=gait.swing_s,
            stance_s=gait.stance_s,
            touchdown_jitter_s=cfg.foot_sensors.touchdown_jitter_s,
            liftoff_jitter_s=cfg.foot_sensors.liftoff_jitter_s,
            duration_s=cfg.duration_s,
            rng=self._rng("gait"),
        )
        planned_end = max(float(s.planned_touchdown_s[-1]) for s in schedule.schedules)
        sway = SWAYS[gait.pattern](gait.swing_s + gait.stance_s, cfg.standing_s, planned_end)
        base = BaseTrajectory(path, time_law, self.config.robot.standing_height_m, sway)
        # 3. footholds, slips and foot trajectories
        footholds = plan_footholds(schedule, base, nominal)
        slips = resolve_slips(cfg.slips, schedule)
        feet = FootTrajectories(schedule, footholds, slips, gait.step_height_m)
        if cfg.duration_s < schedule.end_s:
            log.info("log ends at %.1f s while the robot walks (gait ends at %.1f s)", cfg.duration_s, schedule.end_s)
        return Scenario(base, schedule, feet, slips)

    # ------------------------------------------------------------------ sensors

    def _sample(self, sc: Scenario) -> tuple[list[_Stream], np.ndarray]:
        streams = [self._imu(sc), self._joints(sc), *self._foot_sensors(sc), self._gait_plan(sc)]
        if self.cfg.lidar is not None:
            streams.append(self._lidar(sc))
        if self.cfg.camera is not None:
            streams += self._camera(sc)
        truth, gt_positions = self._ground_truth(sc)
        return streams + truth, gt_positions

    def _imu(self, sc: Scenario) -> _Stream:
        rate = self.cfg.rates.imu_hz
        t = _stamps(rate, self.cfg.duration_s)
        imu = self.cfg.imu
        base_R_imu = rpy_matrix(np.radians(np.asarray(imu.mount_error_rpy_deg, float))) @ self.robot.base_R_imu  # the true mount
        omega, f = sensors.imu_exact(sc.base.evaluate(t), self.robot.base_p_imu, base_R_imu)
        omega, f, _, _ = sensors.imu_noisy((1.0 + imu.gyro_scale_error) * omega, f, rate, imu, self._rng("imu"))
        topic = self.config.topics.imu

        def write(w: LogWriter, k: int) -> None:
            w.write_imu(topic, ImuSample(float(t[k]), omega[k], f[k]))

        return _Stream(topic, t, write)

    def _joints(self, sc: Scenario) -> _Stream:
        t = _stamps(self.cfg.rates.joints_hz, self.cfg.duration_s)
        q = self.joint_positions(sc, t)
        enc = self.cfg.encoders
        q = sensors.encoder_readings(q, enc.noise_rad, enc.resolution_rad, self._rng("encoders"))
        # log names (inverse joint_map) in URDF-joint order, and where each sits in q
        to_log = {urdf: name for name, urdf in self.config.robot.joint_map.items()}
        names = tuple(to_log.get(n, n) for n in self.robot.joint_names)
        q_index = self.robot.q_from_named(names, np.arange(len(names), dtype=float)).astype(int)
        positions = np.empty_like(q)
        positions[:, q_index] = q
        topic = self.config.topics.joint_states

        def write(w: LogWriter, k: int) -> None:
            w.write_joint_state(topic, JointState(float(t[k]), names, positions[k]))

        return _Stream(topic, t, write)

    def joint_positions(self, sc: Scenario, t: np.ndarray) -> np.ndarray:
        """True joint positions (N, nq) in pinocchio order, by inverse kinematics of the feet.

        With ``sim.rolling_feet`` the foot links are the URDF's collision spheres (radius r)
        and roll without slipping in stance: the material contact point stays put, so the
        sphere's centre (the foot frame, which the IK places) moves by dc = r dφ × e_z with
        dφ the foot's world rotation between samples. Each sample's IK is solved twice: with
        the travel so far, then with this step's added (a one-step lag would be a slip of
        r ω dt, ~0.2 mm, per stance). The rolled offset is blended out over the next swing
        (smoothstep), so the foot lands on its planned foothold again.

        Raises:
            ReachError: a foot the legs cannot follow (too fast or too tight a turn); the
                message names the time, the foot, the joints at a limit and the leg's reach.
        """
        motion = sc.base.evaluate(t)
        world_p_feet = sc.feet.world_p_feet(t)
        rolling = self.cfg.rolling_feet and any(f.radius_m > 0.0 for f in self.robot.feet)
        if not rolling:
            base_p_feet = np.einsum("nji,nfj->nfi", motion.world_R_base, world_p_feet - motion.world_p_base[:, None, :])
        n_feet = len(self.feet)
        episodes = [sc.schedule.episodes(t, i) for i in range(n_feet)]
        radius = np.array([f.radius_m for f in self.robot.feet])
        rolled = np.zeros((n_feet, 3))  # the centre's rolling travel in the current stance (world)
        at_liftoff = np.zeros((n_feet, 3))  # ... at the last lift-off, blended out over the swing
        R_prev: list[np.ndarray] | None = None
        step_roll = np.zeros((n_feet, 3))  # this step's rolling travel (from the foot rotation since the previous step)
        q = np.empty((len(t), self.robot.nq))
        start = base_p_feet[0] if not rolling else (world_p_feet[0] - motion.world_p_base[0]) @ motion.world_R_base[0]
        q_prev = self._initial_ik(start)
        q_prev2 = q_prev
        for k in range(len(t)):
            guess = 2.0 * q_prev - q_prev2  # linear extrapolation: fewer Gauss-Newton steps
            for _ in range(2 if rolling else 1):  # rolling: once with the travel so far, again with this step's
                if rolling:
                    target = world_p_feet[k].copy()
                    for i, ep in enumerate(episodes):
                        if ep.in_swing[k]:
                            u = (t[k] - ep.start_s[k]) / (ep.end_s[k] - ep.start_s[k])
                            target[i] += at_liftoff[i] * (1.0 - float(step(np.array([u]))[0]))
                        else:
                            target[i] += rolled[i] + step_roll[i]
                    base_target = (target - motion.world_p_base[k]) @ motion.world_R_base[k]
                else:
                    base_target = base_p_feet[k]
                try:
                    q[k] = self.robot.inverse_kinematics(base_target, guess)
                except ReachError as exc:
                    raise ReachError(
                        f"sim: the legs cannot follow the feet at t = {t[k]:.2f} s ({exc}); lower the speed or yaw rate, "
                        "widen the corners or shorten the gait",
                        exc.limits,
                    ) from None
                guess = q[k]
                if rolling:
                    R_now = [motion.world_R_base[k] @ R for R in self.robot.base_R_feet(q[k])]
                    step_roll = self._roll_step(episodes, k, R_now, R_prev, radius)
            q_prev2, q_prev = q_prev, q[k]
            if rolling:
                for i, ep in enumerate(episodes):
                    stance_now = not ep.in_swing[k]
                    if stance_now and k > 0 and not ep.in_swing[k - 1] and ep.swing[k - 1] == ep.swing[k]:
                        rolled[i] += step_roll[i]
                    elif not stance_now and k > 0 and not ep.in_swing[k - 1]:
                        at_liftoff[i], rolled[i] = rolled[i].copy(), 0.0
                    elif stance_now:
                        rolled[i] = 0.0  # touchdown
                R_prev = R_now
                step_roll = np.zeros((n_feet, 3))
        return q

    @staticmethod
    def _roll_step(episodes: list, k: int, R_now: list[np.ndarray], R_prev: list[np.ndarray] | None, radius: np.ndarray) -> np.ndarray:
        """r dφ × e_z for each foot in the same stance at k − 1 and k (dφ: its world rotation between them)."""
        out = np.zeros((len(R_now), 3))
        if R_prev is None or k == 0:
            return out
        for i, ep in enumerate(episodes):
            if not ep.in_swing[k] and not ep.in_swing[k - 1] and ep.swing[k - 1] == ep.swing[k]:
                dphi = so3_log(R_now[i] @ R_prev[i].T)
                out[i] = radius[i] * np.array([dphi[1], -dphi[0], 0.0])  # dφ × e_z
        return out

    def _initial_ik(self, target: np.ndarray) -> np.ndarray:
        """IK of the first stance, approached in small steps from the neutral pose.

        The neutral pose is clipped to the joint limits; if its legs are straight
        (singular), the knees (last joint of each leg) are bent one way, then the other.
        """
        model = self.robot.model
        lo, hi = model.lowerPositionLimit, model.upperPositionLimit
        neutral = np.clip(self.robot.q_neutral, lo, hi)
        knees = np.zeros(model.nq)
        knees[[int(f.v_indices[-1]) for f in self.robot.feet]] = 1.0
        error: RobotError | None = None
        for bend in (0.0, -0.5, 0.5):
            q = np.clip(neutral + bend * knees, lo, hi)
            start = self.robot.base_p_feet(q)
            try:
                for a in np.linspace(0.2, 1.0, 5):
                    q = self.robot.inverse_kinematics(start + a * (target - start), q, max_iter=200)
                return q
            except RobotError as exc:
                error = exc
        raise RobotError(f"sim: no joint configuration reaches the nominal stance ({error})")

    def _foot_sensors(self, sc: Scenario) -> list[_Stream]:
        cfg = self.cfg.foot_sensors
        t = _stamps(self.cfg.rates.feet_hz, self.cfg.duration_s)
        loads = sensors.foot_loads(sc.schedule, t, cfg.full_scale, LOAD_RAMP_S)
        readings = sensors.foot_sensor_readings(loads, cfg, self._rng("feet"))
        streams = []
        for i, foot in enumerate(self.feet):
            topic = self.config.topics.foot_force.format(foot=foot)

            def write(w: LogWriter, k: int, topic: str = topic, foot: str = foot, i: int = i) -> None:
                w.write_foot_force(topic, FootForce(float(t[k]), foot, float(readings[k, i])))

            streams.append(_Stream(topic, t, write))
        return streams

    def _gait_plan(self, sc: Scenario) -> _Stream:
        t = _stamps(self.cfg.rates.gait_plan_hz, self.cfg.duration_s)
        stance, phase = sc.schedule.planned(t)
        topic = self.config.topics.gait_plan

        def write(w: LogWriter, k: int) -> None:
            w.write_gait_plan(topic, GaitPlan(float(t[k]), self.feet, stance[k], phase[k]))

        return _Stream(topic, t, write)

    def _lidar(self, sc: Scenario) -> _Stream:
        """Sweeps ray-cast into the world from the true pose at each ray's time.

        The header stamp is the sweep start, the log time its end (when a driver publishes
        it); scans are cast as the log is written, one at a time, so memory stays flat.
        """
        cfg = self.cfg.lidar
        assert cfg is not None and self.cfg.world is not None
        lidar = make_lidar(cfg, self.robot.base_T_lidar)
        world = build_world(self.cfg.world)
        starts = lidar.sweep_starts(self.cfg.duration_s)
        ends = starts + 1.0 / lidar.rate_hz
        rng = self._rng("lidar")
        topic = self.config.topics.points
        out = np.zeros(len(starts), bool)  # sweeps lost to an outage: cast all the same, so the others keep their bytes
        for start_s, duration_s in cfg.outages:
            out |= (starts >= start_s) & (starts < start_s + duration_s)
        kept = np.flatnonzero(~out)
        cast = {"next": 0}

        def write(w: LogWriter, j: int) -> None:
            k = int(kept[j])
            for skipped in range(cast["next"], k):
                lidar.scan(world, sc.base, float(starts[skipped]), rng, cfg.frame_id)
            cast["next"] = k + 1
            w.write_point_cloud(topic, lidar.scan(world, sc.base, float(starts[k]), rng, cfg.frame_id), log_time_s=float(ends[k]))

        return _Stream(topic, ends[kept], write)

    def _camera(self, sc: Scenario) -> list[_Stream]:
        """Camera info and images of ``sim.tags`` from the true pose at each stamp, rendered as the log is written."""
        assert self.cfg.camera is not None
        pinhole = make_pinhole_camera(self.config.robot.camera, self.robot)
        camera = make_sim_camera(self.cfg.camera, pinhole, TagScene(make_tags(self.cfg.tags)))
        t = camera.stamps(self.cfg.duration_s)
        world_T_camera = pinhole.world_T_camera(sc.base, t)
        rng = self._rng("camera")
        topics = self.config.topics

        def info(w: LogWriter, k: int) -> None:
            w.write_camera_info(topics.camera_info, pinhole.camera_info(float(t[k])), camera.frame_id)

        def image(w: LogWriter, k: int) -> None:
            w.write_image(topics.image, camera.image(float(t[k]), world_T_camera[k], rng))

        return [_Stream(topics.camera_info, t, info), _Stream(topics.image, t, image)]

    def _ground_truth(self, sc: Scenario) -> tuple[list[_Stream], np.ndarray]:
        t = _stamps(self.cfg.rates.ground_truth_hz, self.cfg.duration_s)
        motion = sc.base.evaluate(t)
        quats = Rotation.from_matrix(motion.world_R_base).as_quat()
        contact = sc.schedule.contact(t)
        topics = self.config.topics

        def pose(w: LogWriter, k: int) -> None:
            w.write_ground_truth_pose(topics.ground_truth_pose, GroundTruthPose(float(t[k]), motion.world_p_base[k], quats[k]))

        def twist(w: LogWriter, k: int) -> None:
            m = GroundTruthTwist(float(t[k]), motion.world_v_base[k], motion.world_omega_base[k], frame_id="world")
            w.write_ground_truth_twist(topics.ground_truth_twist, m)

        def in_contact(w: LogWriter, k: int) -> None:
            w.write_ground_truth_contact(topics.ground_truth_contact, GroundTruthContact(float(t[k]), self.feet, contact[k]))

        streams = [
            _Stream(topics.ground_truth_pose, t, pose),
            _Stream(topics.ground_truth_twist, t, twist),
            _Stream(topics.ground_truth_contact, t, in_contact),
        ]
        return streams, motion.world_p_base

    # ------------------------------------------------------------------ output

    def _write(self, streams: list[_Stream], out_path: Path) -> dict[str, int]:
        """Write every message in stamp order (ties in stream order)."""
        stamps_ns = np.concatenate([np.round(s.stamps_s * 1e9).astype(np.int64) for s in streams])
        which = np.concatenate([np.full(len(s.stamps_s), i) for i, s in enumerate(streams)])
        index = np.concatenate([np.arange(len(s.stamps_s)) for s in streams])
        order = np.lexsort((which, stamps_ns))
        with LogWriter(out_path) as writer:
            for m in order:
                streams[which[m]].write(writer, int(index[m]))
        return {s.topic: len(s.stamps_s) for s in streams}

    def _summary(self, sc: Scenario, counts: dict[str, int], gt_positions: np.ndarray, out_path: Path) -> SimSummary:
        return SimSummary(
            path=out_path,
            duration_s=float(self.cfg.duration_s),
            path_length_m=float(np.sum(np.linalg.norm(np.diff(gt_positions, axis=0), axis=1))),
            message_counts=counts,
            n_steps=sc.schedule.n_steps,
            touchdown_offsets_s=sc.schedule.touchdown_offsets_s(self.cfg.duration_s),
            liftoff_offsets_s=sc.schedule.liftoff_offsets_s(self.cfg.duration_s),
            motion_end_s=sc.base.time_law.end_s,
            gait_end_s=sc.schedule.end_s,
            slips=sc.slips,
            seed=self.seed,
        )
