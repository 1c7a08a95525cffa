"""Run one estimator inside a robot process, and replay a log paced to the wall clock.

:class:`OnlineEstimator` is the API for a ROS 2 callback or a UDP loop: push each
measurement as it arrives (a typed :mod:`fgquad.measurements` object, or a ROS 2
message as CDR bytes with its topic and type), read the latest state at any time, and
be told when the estimator falls back. It steps exactly as ``fgquad run`` does
(:func:`fgquad.estimators.runner.run_estimators`: the shared front end first, then the
estimator), so its outputs are those of ``fgquad run``. Usage::

    from fgquad.online import make_online

    est = make_online("configs/go1_square.yaml", "graph",
                      on_fallback=lambda reason, stamp_s: print(f"fallback {reason} at {stamp_s:.3f} s"))

    def on_message(topic: str, ros_type: str, data: bytes) -> None:  # e.g. a raw ROS 2 subscription
        est.push_cdr(topic, ros_type, data)    # or est.push(ImuSample(...)) with typed objects

    state = est.latest()                       # StateEstimate | None, at any time
    if state is not None:
        print(state.stamp_s, state.world_p_base, state.pose_covariance)

:func:`replay_realtime` (``fgquad run --realtime``) feeds a log through it as on the
robot: each measurement when the wall clock reaches its time in the log, with the
latency from each IMU sample's arrival to its output.
"""

from __future__ import annotations

import logging
import struct
import time
from collections.abc import Callable, Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from fgquad.errors import EstimatorError, LogError
from fgquad.io import schemas
from fgquad.measurements import GROUND_TRUTH_TYPES, ImuSample, Measurement

if TYPE_CHECKING:
    from fgquad.config import FgquadConfig, TopicsConfig
    from fgquad.estimators.base import Estimator, StateEstimate
    from fgquad.estimators.context import SharedFrontEnd

log = logging.getLogger(__name__)

FallbackCallback = Callable[[str, float], None]


@dataclass(frozen=True)
class FallbackEvent:
    """The estimator fell back (the graph: its output switched to the ekf's).

    Attributes:
        reason: the estimator's reason (graph: ``exception``, ``nonfinite``, ``diverged``,
            ``behind``, ``imu_gap``).
        stamp_s: stamp of the measurement after which it was seen [s] (the graph's
            fallbacks show at its next IMU output, at most one IMU period after the
            measurement that caused them).
    """

    reason: str
    stamp_s: float


class OnlineEstimator:
    """One estimator fed one measurement at a time, as in a robot process.

    Args:
        estimator: the estimator (built with :func:`fgquad.estimators.base.make_estimators`).
        front_end: the shared front end it reads (stepped first on every measurement, as
            the runner does), or None if it reads none.
        decoder: turns ROS 2 CDR messages into measurements (for :meth:`push_cdr`).
        on_fallback: called with ``(reason, stamp_s)`` on every fallback.

    Fallbacks are read from the estimator's ``summary()["fallbacks_by_reason"]``: after
    an output that is the shared ekf's (what the graph outputs while it falls back), or
    after every output when there is no shared front end. An estimator whose summary
    has no such counter is not asked again. Push from one thread at a time; ``latest()``
    may be read from any.
    """

    def __init__(
        self,
        estimator: Estimator,
        front_end: SharedFrontEnd | None = None,
        decoder: CdrDecoder | None = None,
        on_fallback: FallbackCallback | None = None,
    ) -> None:
        self.estimator = estimator
        self.front_end = front_end
        self.decoder = decoder
        self.on_fallback = on_fallback
        self.fallbacks: list[FallbackEvent] = []
        self._latest: StateEstimate | None = None
        self._fallback_counts: dict[str, int] | None = {}  # None: the estimator has no fallback counters

    def push(self, m: Measurement) -> StateEstimate | None:
        """Consume one measurement (stamp order per stream); return the new state estimate, if any.

        Ground-truth measurements are ignored, as by the runner.
        """
        if isinstance(m, GROUND_TRUTH_TYPES):
            return None
        step = self.front_end.step(m) if self.front_end is not None else None
        out = self.estimator.process(m)
        if out is not None:
            self._latest = out
            if self._fallback_counts is not None and (step is None or out is step.ekf_output):
                self._check_fallbacks(m.stamp_s)
        return out

    def push_cdr(self, topic: str, ros_type: str, data: bytes, receive_time_s: float | None = None) -> StateEstimate | None:
        """Consume one ROS 2 message as CDR bytes, decoded and mapped to a stream as the log reader does.

        Args:
            topic: the message's topic (mapped by ``config.topics``; other topics are ignored).
            ros_type: its ROS type name, e.g. ``sensor_msgs/msg/Imu``.
            data: the serialized message (CDR with its 4-byte encapsulation header).
            receive_time_s: its stamp if the header's is zero (the reader uses the log time) [s].

        Raises:
            LogError: bytes that do not decode as ``ros_type``, or a header stamp of zero
                without ``receive_time_s``.
        """
        if self.decoder is None:
            raise EstimatorError("push_cdr needs a CdrDecoder (make_online builds one)")
        m = self.decoder.decode(topic, ros_type, data, receive_time_s)
        return None if m is None else self.push(m)

    def latest(self) -> StateEstimate | None:
        """The newest state estimate (with its covariance), or None before the first."""
        return self._latest

    def summary(self) -> dict[str, Any]:
        """The estimator's counters (as in ``summary.json``)."""
        return dict(self.estimator.summary())

    def _check_fallbacks(self, stamp_s: float) -> None:
        counts = self.estimator.summary().get("fallbacks_by_reason")
        if counts is None:
            self._fallback_counts = None
            return
        for reason, n in counts.items():
            for _ in range(n - self._fallback_counts.get(reason, 0)):
                event = FallbackEvent(reason, stamp_s)
                self.fallbacks.append(event)
                log.info("%s fell back (%s) at %.3f s", getattr(self.estimator, "name", "estimator"), reason, stamp_s)
                if self.on_fallback is not None:
                    self.on_fallback(reason, stamp_s)
        self._fallback_counts = dict(counts)


def make_online(config: FgquadConfig | str | Path, estimator: str = "graph", on_fallback: FallbackCallback | None = None) -> OnlineEstimator:
    """Build an online estimator from a config (a YAML path or a loaded one).

    Args:
        config: the configuration, or the path of its YAML.
        estimator: a registered online estimator (``ekf``, ``graph``, ...).
        on_fallback: called with ``(reason, stamp_s)`` on every fallback.

    Raises:
        EstimatorError: an unknown or offline estimator.
        ConfigError: a bad config file.
    """
    from fgquad.config import load_config
    from fgquad.estimators.base import load_all, make_estimators
    from fgquad.robot import load_robot

    if isinstance(config, (str, Path)):
        config = load_config(config)
    info = load_all().get(estimator)
    if info is not None and not info.online:
        raise EstimatorError(f"'{estimator}' is an offline estimator (it outputs at the end of the log)")
    robot = load_robot(config.robot)
    estimators, context = make_estimators([estimator], config, robot)
    front_end = context.shared if estimator in context.dependents else None  # the runner's rule
    return OnlineEstimator(estimators[estimator], front_end, CdrDecoder(config.topics, robot.foot_names), on_fallback)


class CdrDecoder:
    """ROS 2 CDR messages to measurements, by topic and type as :class:`fgquad.io.reader.LogReader` decodes them.

    The high-rate types go through :mod:`fgquad.io.cdr`, the rest through the mcap_ros2
    decoder with fgquad's message definitions (:mod:`fgquad.io.schemas`) and the
    reader's converters: the same :class:`fgquad.io.reader.MessageConverter` as ``LogReader``.

    Args:
        topics: topic names (``config.topics``).
        feet: foot names; their force topics come from ``topics.foot_force``.
    """

    def __init__(self, topics: TopicsConfig, feet: tuple[str, ...] | list[str]) -> None:
        from fgquad.io.reader import MessageConverter

        self.topics = topics
        self._convert = MessageConverter(topics, feet)
        self._wanted = self._convert.wanted_topics(ground_truth=True)
        self._generic: dict[str, Callable[[bytes], Any]] = {}

    def decode(self, topic: str, ros_type: str, data: bytes, receive_time_s: float | None = None) -> Measurement | None:
        """The measurement in ``data``, stamped from its header (else ``receive_time_s`` [s]); None for other topics or types.

        Raises:
            LogError: bytes that do not decode, or no stamp at all.
        """
        if topic not in self._wanted:
            return None
        try:
            decoded = self._convert.fast(ros_type, topic, data)
            if decoded is None:
                decoded = self._convert.generic(ros_type, topic, self._decoder(ros_type)(data))
        except (struct.error, IndexError, ValueError, TypeError, UnicodeDecodeError) as exc:
            raise LogError(f"cannot decode {ros_type} on {topic} ({exc.__class__.__name__})") from None
        if decoded is None:
            return None
        stamp_ns, m = decoded
        if stamp_ns > 0:
            m.stamp_s = stamp_ns * 1e-9
        elif receive_time_s is not None:
            m.stamp_s = receive_time_s
        else:
            raise LogError(f"{ros_type} on {topic}: header stamp is zero and no receive time was given")
        return m

    def _decoder(self, ros_type: str) -> Callable[[bytes], Any]:
        decoder = self._generic.get(ros_type)
        if decoder is None:
            from mcap.records import Schema
            from mcap_ros2.decoder import DecoderFactory

            try:
                text = schemas.msgdef(ros_type)
            except KeyError:
                raise LogError(f"no message definition for {ros_type} in fgquad.io.schemas") from None
            schema = Schema(id=len(self._generic) + 1, name=ros_type, encoding="ros2msg", data=text.encode())
            decoder = self._generic[ros_type] = DecoderFactory().decoder_for("cdr", schema)
        return decoder


# ----------------------------------------------------------------------------- real-time replay


@dataclass(frozen=True, slots=True)
class RawMessage:
    """A ROS 2 message as it arrives: CDR bytes with its topic, type and arrival (log) time [s]."""

    log_time_s: float
    topic: str
    ros_type: str
    data: bytes


@dataclass
class RealtimeReport:
    """One estimator's log replayed against the wall clock.

    Latency is from an IMU sample's arrival (its time in the log, on the wall clock) to the
    return of its output: decoding, the estimator, and any wait behind the messages before
    it. An output is late if it came after the next IMU sample arrived.

    Attributes:
        estimator: its name.
        speed: replay speed (1: real time; 10: ten times faster).
        log_s: arrival-time span of the replayed messages [s].
        wall_s: wall time of the replay [s].
        measurements: measurements pushed.
        imu_samples: IMU samples pushed.
        imu_outputs: IMU samples that produced an output (the latencies are theirs).
        latency_ms_p50: median latency [ms] (to within ~5 %, a constant-memory histogram).
        latency_ms_p99: 99th percentile latency [ms] (same).
        latency_ms_max: largest latency [ms] (exact).
        compute_ms_p99: 99th percentile of the time inside decode and push for those IMU
            samples [ms]: the latency without the waiting (a busy machine shows as latency
            well above this).
        compute_ms_max: its largest [ms].
        late_outputs: IMU samples whose output came after the next IMU sample arrived.
        late_stamps_s: stamps of the first late ones [s] (at most ``max_late_listed``).
        fallbacks: the estimator's fallbacks during the replay.
    """

    estimator: str
    speed: float
    log_s: float = 0.0
    wall_s: float = 0.0
    measurements: int = 0
    imu_samples: int = 0
    imu_outputs: int = 0
    latency_ms_p50: float = 0.0
    latency_ms_p99: float = 0.0
    latency_ms_max: float = 0.0
    compute_ms_p99: float = 0.0
    compute_ms_max: float = 0.0
    late_outputs: int = 0
    late_stamps_s: list[float] = field(default_factory=list)
    fallbacks: list[FallbackEvent] = field(default_factory=list)

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def replay(stream: Iterable[Measurement | RawMessage], online: OnlineEstimator, name: str, speed: float = 1.0,
           max_late_listed: int = 100) -> RealtimeReport:
    """Push each message when the wall clock reaches its time in the log (relative to the first), and time the IMU outputs.

    A message's time is its log time (a :class:`RawMessage`, decoded after it arrives,
    as in a ROS 2 callback) or its stamp (a measurement). A message already due when
    the previous one returns is pushed at once.

    Args:
        stream: messages in arrival order (e.g. :func:`read_raw`).
        online: the estimator to feed.
        name: its name, for the report.
        speed: replay speed factor (> 0; 1 is real time).
        max_late_listed: how many late stamps the report lists.
    """
    from fgquad.estimators.runner import LatencyHistogram

    if not speed > 0:
        raise EstimatorError(f"replay speed must be > 0, got {speed}")
    report = RealtimeReport(name, speed)
    latency, compute = LatencyHistogram(), LatencyHistogram()
    clock, sleep = time.perf_counter, time.sleep
    start_wall = first_s = last_s = None
    pending: tuple[float, float] | None = None  # the last IMU output: (its stamp, wall time of its return)
    for item in stream:
        arrival_s = item.log_time_s if isinstance(item, RawMessage) else item.stamp_s
        if first_s is None:
            first_s, start_wall = arrival_s, clock()
        last_s = arrival_s
        due = start_wall + (arrival_s - first_s) / speed
        wait = due - clock()
        if wait > 0:
            sleep(wait)
        t0 = clock()
        m = online.decoder.decode(item.topic, item.ros_type, item.data, item.log_time_s) if isinstance(item, RawMessage) else item
        if m is None:
            continue
        is_imu = isinstance(m, ImuSample)
        if is_imu and pending is not None:
            if pending[1] > due:
                report.late_outputs += 1
                if len(report.late_stamps_s) < max_late_listed:
                    report.late_stamps_s.append(pending[0])
            pending = None
        out = online.push(m)
        report.measurements += 1
        if is_imu:
            report.imu_samples += 1
            if out is not None:
                done = clock()
                latency.add(max(done - due, 0.0))
                compute.add(done - t0)
                report.latency_ms_max = max(report.latency_ms_max, (done - due) * 1e3)
                report.compute_ms_max = max(report.compute_ms_max, (done - t0) * 1e3)
                report.imu_outputs += 1
                pending = (m.stamp_s, done)
    if start_wall is not None:
        report.wall_s = clock() - start_wall
        report.log_s = last_s - first_s
    report.latency_ms_p50 = latency.percentile_s(50) * 1e3
    report.latency_ms_p99 = latency.percentile_s(99) * 1e3
    report.compute_ms_p99 = compute.percentile_s(99) * 1e3
    report.fallbacks = list(online.fallbacks)
    return report


def read_raw(log_path: str | Path, topics: TopicsConfig, feet: tuple[str, ...] | list[str]) -> list[RawMessage]:
    """The log's messages on the configured topics (but ground truth), as raw CDR in log-time order, in memory.

    In memory so that the MCAP's chunk decompression (tens of ms every few seconds) is
    not charged to the estimator being timed; the price is the log's size in memory.

    Raises:
        LogError: missing, unreadable or corrupt log.
    """
    from mcap.reader import make_reader

    path = Path(log_path)
    t = topics
    wanted = {t.imu, t.joint_states, t.gait_plan, t.points, t.image, t.camera_info, *(t.foot_force.format(foot=f) for f in feet)}
    if not path.is_file():
        raise LogError(f"log not found: {path}")
    try:
        with open(path, "rb") as f:
            return [RawMessage(message.log_time * 1e-9, channel.topic, schema.name, bytes(message.data))
                    for schema, channel, message in make_reader(f).iter_messages(topics=sorted(wanted), log_time_order=True)]
    except Exception as exc:  # noqa: BLE001 - mcap raises many types on bad input
        raise LogError(f"{path}: not a readable MCAP log ({exc.__class__.__name__}: {exc})") from None


def replay_realtime(log_path: str | Path, config: FgquadConfig, names: list[str], speed: float = 1.0) -> dict[str, RealtimeReport]:
    """Replay a log through each named estimator in turn, alone and paced to the wall clock, as on the robot.

    The log's raw messages (:func:`read_raw`) arrive at their log times and are decoded
    and pushed as in a ROS 2 callback. Each estimator gets a pass of its own (its own
    front end; nothing else runs beside it), so ``n`` estimators take ``n`` times the
    log's duration / ``speed``.

    Args:
        log_path: MCAP log in the DESIGN schema.
        config: resolved configuration.
        names: registered online estimator names.
        speed: replay speed factor (1 is real time).

    Returns:
        name -> report, in the order of ``names``.
    """
    from fgquad.robot import load_robot

    messages = read_raw(log_path, config.topics, load_robot(config.robot).foot_names)
    if not any(m.topic == config.topics.imu for m in messages):
        raise LogError(f"{Path(log_path).name}: no messages on {config.topics.imu}")
    return {name: replay(messages, make_online(config, name), name, speed) for name in names}
