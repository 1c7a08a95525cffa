"""MCAP log reader: one time-ordered stream of typed measurements.

Stamps come from the message header; where a header stamp is missing or zero, from
the log time. Messages are re-ordered by stamp within a bounded window of log time
(the reader streams; memory stays flat on long logs). Per stream, a stamp that does not
increase is dropped and counted; a backward clock jump is warned about once and the
messages behind it are dropped and counted (``LogReader``); IMU samples with NaN/Inf
are dropped and counted; a point cloud that cannot be read (no x, y, z fields, an unknown
point datatype, data shorter than its layout, undecodable bytes, no finite point) is skipped,
warned about once and counted, and its NaN/Inf points are dropped and counted.
``request_stop()`` ends every stream early, as if the log ended there (a graceful stop on a
signal).
"""

from __future__ import annotations

import heapq
import logging
import struct
import threading
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from fgquad.config import TopicsConfig
from fgquad.errors import LogError
from fgquad.io import cdr, schemas
from fgquad.measurements import (
    CameraInfo,
    FootForce,
    GaitPlan,
    GroundTruthContact,
    GroundTruthPose,
    GroundTruthTwist,
    Image,
    ImuSample,
    JointState,
    Measurement,
    PointCloud,
)

log = logging.getLogger(__name__)


@dataclass
class TopicInfo:
    topic: str
    ros_type: str
    count: int
    first_s: float
    last_s: float

    @property
    def rate_hz(self) -> float:
        span = self.last_s - self.first_s
        return (self.count - 1) / span if span > 0 and self.count > 1 else 0.0


@dataclass
class LogSummary:
    path: str
    topics: dict[str, TopicInfo]
    start_s: float
    end_s: float

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self.topics.values())


@dataclass
class ReadStats:
    """What the reader dropped or repaired, for the run summary.

    Attributes:
        messages: messages decoded into a measurement (messages of types the reader
            does not know are skipped and not counted).
        dropped_nonfinite_imu: IMU samples with a NaN/Inf reading, dropped.
        dropped_non_monotonic: per stream, messages stamped before the stream's last
            emitted stamp (out of order beyond the reorder window), dropped; not those
            after a clock jump.
        dropped_duplicate: per stream, messages with the stamp of the stream's last
            emitted one, dropped.
        clock_jumps_back: per stream, backward jumps of the stamps by more than the
            reader's ``clock_jump_s``.
        dropped_clock_jump: per stream, messages dropped after a backward clock jump
            because their stamps were behind the time already emitted.
        stamp_from_log_time: messages without a header stamp, stamped with their log time.
        reordered: messages emitted ahead of a message read before them (moved earlier
            into stamp order by the reorder window: a point cloud logged at its sweep's
            end and stamped at its start counts once, not the 0.1 s of samples it passes).
        stopped_at_s: the stamp of the last message emitted when ``request_stop()``
            ended the stream early; None if the stream ran to the end of the log.
        skipped_point_clouds: point clouds that could not be read, skipped, by reason.
        dropped_nonfinite_points: NaN/Inf points dropped from the point clouds read.
    """

    messages: int = 0
    dropped_nonfinite_imu: int = 0
    dropped_non_monotonic: Counter[str] = field(default_factory=Counter)
    dropped_duplicate: Counter[str] = field(default_factory=Counter)
    clock_jumps_back: Counter[str] = field(default_factory=Counter)
    dropped_clock_jump: Counter[str] = field(default_factory=Counter)
    stamp_from_log_time: int = 0
    reordered: int = 0
    stopped_at_s: float | None = None
    skipped_point_clouds: Counter[str] = field(default_factory=Counter)
    dropped_nonfinite_points: int = 0

    def as_dict(self) -> dict[str, Any]:
        return {
            "messages": self.messages,
            "dropped_nonfinite_imu": self.dropped_nonfinite_imu,
            "dropped_non_monotonic": dict(self.dropped_non_monotonic),
            "dropped_duplicate": dict(self.dropped_duplicate),
            "clock_jumps_back": dict(self.clock_jumps_back),
            "dropped_clock_jump": dict(self.dropped_clock_jump),
            "stamp_from_log_time": self.stamp_from_log_time,
            "reordered": self.reordered,
            "stopped_at_s": self.stopped_at_s,
            "skipped_point_clouds": dict(self.skipped_point_clouds),
            "dropped_nonfinite_points": self.dropped_nonfinite_points,
        }


_stop = threading.Event()


def request_stop() -> None:
    """End every LogReader stream at its next message, as if the log ended there.

    Safe to call from a signal handler. The messages already read are still emitted
    (in order); ``ReadStats.stopped_at_s`` records where the stream ended.
    """
    _stop.set()


def clear_stop() -> None:
    """Undo ``request_stop()``: readers iterated from now on read to the end again."""
    _stop.clear()


def _open_reader(path: Path) -> tuple[Any, Any]:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    if path.is_dir():
        raise LogError(f"{path}: is a directory, not an MCAP log file")
    if not path.is_file():
        raise LogError(f"log not found: {path}")
    f = open(path, "rb")
    try:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
    except Exception as exc:  # noqa: BLE001 - mcap raises many types on bad input
        f.close()
        raise LogError(f"{path}: not a readable MCAP file ({exc.__class__.__name__}: {exc})") from None
    return f, reader


def read_summary(path: str | Path, exact_times: bool = False) -> LogSummary:
    """Topics, types, counts, rates and duration of an MCAP log (from its summary section).

    Args:
        path: the MCAP file.
        exact_times: scan every message for each topic's first and last log time
            (and so verify the data); otherwise bound them by the chunk index.

    Raises:
        LogError: missing, truncated or corrupt file.
    """
    path = Path(path)
    f, reader = _open_reader(path)
    try:
        try:
            summary = reader.get_summary()
        except Exception as exc:  # noqa: BLE001
            raise LogError(f"{path}: corrupt MCAP summary ({exc.__class__.__name__})") from None
        if summary is None or summary.statistics is None:
            raise LogError(f"{path}: MCAP file has no summary section (truncated or still being written?)")
        stats = summary.statistics
        topics: dict[str, TopicInfo] = {}
        first: dict[int, int] = {}
        last: dict[int, int] = {}
        if exact_times:
            try:
                for _, channel, message in reader.iter_messages():
                    first.setdefault(channel.id, message.log_time)
                    last[channel.id] = message.log_time
            except Exception as exc:  # noqa: BLE001
                raise LogError(f"{path}: corrupt or truncated MCAP data ({exc.__class__.__name__})") from None
        else:
            for chunk in summary.chunk_indexes:
                for cid in chunk.message_index_offsets:
                    first[cid] = min(first.get(cid, chunk.message_start_time), chunk.message_start_time)
                    last[cid] = max(last.get(cid, chunk.message_end_time), chunk.message_end_time)
        for cid, channel in summary.channels.items():
            schema = summary.schemas.get(channel.schema_id)
            topics[channel.topic] = TopicInfo(
                topic=channel.topic,
                ros_type=schema.name if schema else "?",
                count=int(stats.channel_message_counts.get(cid, 0)),
                first_s=first.get(cid, 0) * 1e-9,
                last_s=last.get(cid, 0) * 1e-9,
            )
        return LogSummary(str(path), topics, stats.message_start_time * 1e-9, stats.message_end_time * 1e-9)
    finally:
        f.close()


# ----------------------------------------------------------------------------- decoders


def _stamp_s(header: Any) -> float:
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def _vec3(v: Any) -> np.ndarray:
    return np.array((v.x, v.y, v.z))


def _dec_imu(msg: Any, topic: str) -> ImuSample:
    return ImuSample(0.0, _vec3(msg.angular_velocity), _vec3(msg.linear_acceleration))


def _dec_joint_state(msg: Any, topic: str) -> JointState:
    n = len(msg.name)
    vel = np.asarray(msg.velocity, float) if len(msg.velocity) == n and n else None
    eff = np.asarray(msg.effort, float) if len(msg.effort) == n and n else None
    return JointState(0.0, tuple(msg.name), np.asarray(msg.position, float), vel, eff)


def _dec_gait_plan(msg: Any, topic: str) -> GaitPlan:
    return GaitPlan(0.0, tuple(msg.feet), np.asarray(msg.stance, bool), np.asarray(msg.phase, float))


def _dec_pose(msg: Any, topic: str) -> GroundTruthPose:
    p, q = msg.pose.position, msg.pose.orientation
    return GroundTruthPose(0.0, np.array((p.x, p.y, p.z)), np.array((q.x, q.y, q.z, q.w)))


def _dec_twist(msg: Any, topic: str) -> GroundTruthTwist:
    return GroundTruthTwist(0.0, _vec3(msg.twist.linear), _vec3(msg.twist.angular), msg.header.frame_id)


_PC2_DTYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


class UnreadablePointCloud(ValueError):
    """A PointCloud2 whose points cannot be read (the reader skips and counts it).

    Attributes:
        kind: the reason's counter key (``no_xyz_fields``, ``unknown_datatype``, ``empty``,
            ``truncated_data``, ``bad_layout``, ``no_finite_points``).
    """

    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(detail)
        self.kind = kind


def _dec_points(msg: Any, topic: str) -> PointCloud:
    """The finite points of a PointCloud2 (x, y, z as float32) and its other fields.

    Raises:
        UnreadablePointCloud: no x, y, z fields, an unknown datatype, a layout that does not
            fit ``point_step`` or the data, no finite point.
    """
    endian = ">" if msg.is_bigendian else "<"
    n = msg.width * msg.height
    if n == 0:
        raise UnreadablePointCloud("empty", "no points")
    names = [f.name for f in msg.fields]
    missing = [c for c in ("x", "y", "z") if c not in names]
    if missing:
        raise UnreadablePointCloud("no_xyz_fields", f"no {', '.join(missing)} field (fields: {', '.join(names) or 'none'})")
    unknown = [f"{f.name}: {f.datatype}" for f in msg.fields if f.datatype not in _PC2_DTYPES]
    if unknown:
        raise UnreadablePointCloud("unknown_datatype", f"unknown point datatype ({', '.join(unknown)})")
    if len(msg.data) < n * msg.point_step:
        raise UnreadablePointCloud("truncated_data", f"{len(msg.data)} bytes of data for {n} points of {msg.point_step} bytes")
    formats = [endian + _PC2_DTYPES[f.datatype] for f in msg.fields]
    offsets = [f.offset for f in msg.fields]
    try:
        dtype = np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": msg.point_step})
    except (ValueError, TypeError) as exc:  # overlapping or duplicate fields, fields beyond point_step
        raise UnreadablePointCloud("bad_layout", f"inconsistent point layout ({exc})") from None
    arr = np.frombuffer(bytes(msg.data), dtype=dtype, count=n)
    xyz = np.stack([arr["x"], arr["y"], arr["z"]], axis=1).astype(np.float32)
    extra = {n: np.array(arr[n]) for n in names if n not in ("x", "y", "z")}
    keep = np.all(np.isfinite(xyz), axis=1)
    if not keep.any():
        raise UnreadablePointCloud("no_finite_points", f"no finite point (all {n} NaN/Inf)")
    return PointCloud(0.0, xyz[keep], msg.header.frame_id, {k: v[keep] for k, v in extra.items()})


def _dec_image(msg: Any, topic: str) -> Image:
    return Image(0.0, bytes(msg.data), msg.format, msg.header.frame_id)


def _dec_camera_info(msg: Any, topic: str) -> CameraInfo:
    return CameraInfo(0.0, msg.width, msg.height, np.asarray(msg.k, float).reshape(3, 3), np.asarray(msg.d, float), msg.distortion_model)


_DECODERS: dict[str, Callable[[Any, str], Measurement]] = {
    schemas.IMU: _dec_imu,
    schemas.JOINT_STATE: _dec_joint_state,
    schemas.GAIT_PLAN: _dec_gait_plan,
    schemas.POSE_STAMPED: _dec_pose,
    schemas.TWIST_STAMPED: _dec_twist,
    schemas.POINT_CLOUD2: _dec_points,
    schemas.COMPRESSED_IMAGE: _dec_image,
    schemas.CAMERA_INFO: _dec_camera_info,
}


class LogReader:
    """Stream an MCAP log in the DESIGN schema as typed measurements, ordered by stamp.

    Args:
        path: the MCAP file.
        topics: topic names (from the config).
        feet: foot names; their force topics come from ``topics.foot_force``.
        required: logical streams that must be present: any of ``imu``, ``joint_states``,
            ``foot_force``, ``ground_truth_pose``.
        ground_truth: also emit ground-truth measurements.
        reorder_window_s: how far (in log time) a header stamp may run behind the
            log time and still be put in order.
        clock_jump_s: a stamp this far [s] or more behind its stream's last emitted
            stamp is a backward clock jump, not a late message.

    A backward clock jump (the sender's clock reset or stepped back) is dropped with a
    loud count, not re-segmented: the first one is logged as a warning, and every
    message of a stream stamped at or before the time that stream already emitted is
    dropped (``stats.dropped_clock_jump``) until its stamps pass that time again. The
    stream stays causal and time-ordered, and no stamp is invented; the price is the
    data of the repeated interval (the jump's length, per stream).
    """

    def __init__(
        self,
        path: str | Path,
        topics: TopicsConfig | None = None,
        feet: tuple[str, ...] | list[str] = (),
        required: tuple[str, ...] = ("imu",),
        ground_truth: bool = True,
        reorder_window_s: float = 0.2,
        clock_jump_s: float = 0.5,
    ) -> None:
        self.path = Path(path)
        self.topics = topics or TopicsConfig()
        self.feet = tuple(feet)
        self.summary = read_summary(self.path)
        self.stats = ReadStats()
        self._window_ns = int(reorder_window_s * 1e9)
        self._jump_ns = int(clock_jump_s * 1e9)
        self.converter = MessageConverter(self.topics, self.feet, self.stats)
        self._foot_of_topic = self.converter.foot_of_topic
        self._wanted = self.converter.wanted_topics(ground_truth) & set(self.summary.topics)
        self._check_required(required)
        self.absent_feet = tuple(f for tp, f in self._foot_of_topic.items() if tp not in self.summary.topics)
        if self.absent_feet:
            log.warning("%s: no foot-sensor topic for %s (%s): contact from the kinematics for %s",
                        self.path.name, ", ".join(self.absent_feet), self.topics.foot_force,
                        "them" if len(self.absent_feet) > 1 else "it")

    def _check_required(self, required: tuple[str, ...]) -> None:
        present = self.summary.topics
        for name in required:
            if name == "foot_force":
                missing = [tp for tp in self._foot_of_topic if tp not in present]
                if missing:
                    raise LogError(f"{self.path.name}: missing required topic {missing[0]}")
                continue
            topic = getattr(self.topics, name)
            if topic not in present or present[topic].count == 0:
                raise LogError(f"{self.path.name}: missing required topic {topic}")

    def has(self, stream: str) -> bool:
        """True if the log holds the logical stream (e.g. ``gait_plan``, ``points``)."""
        topic = getattr(self.topics, stream)
        return topic in self.summary.topics and self.summary.topics[topic].count > 0

    def __iter__(self) -> Iterator[Measurement]:
        heap: list[tuple[int, int, Measurement, str, bool]] = []
        state = _StreamState()
        seq = 0
        for log_ns, stamp_ns, topic, m in self._decoded():
            key = _stream_key(m)
            heapq.heappush(heap, (stamp_ns, seq, m, key, self._after_clock_jump(key, stamp_ns, state)))
            seq += 1
            while heap and heap[0][0] <= log_ns - self._window_ns:
                out = self._accept(heapq.heappop(heap), state)
                if out is not None:
                    yield out
            if _stop.is_set():
                break
        while heap:
            out = self._accept(heapq.heappop(heap), state)
            if out is not None:
                yield out
        if _stop.is_set():
            self.stats.stopped_at_s = state.last_stamp_s
            log.warning("%s: stopped on request at %s s", self.path.name, state.last_stamp_s)

    def _after_clock_jump(self, key: str, stamp_ns: int, state: _StreamState) -> bool:
        """Detect a backward jump of the stream's stamps as it is read; True while the stream is behind one."""
        recent = state.recent_ns.get(key)
        jumped = recent is not None and recent - stamp_ns >= self._jump_ns
        state.recent_ns[key] = stamp_ns if recent is None or jumped else max(recent, stamp_ns)
        if jumped:
            self.stats.clock_jumps_back[key] += 1
            state.jump_until_ns[key] = max(state.jump_until_ns.get(key, recent), recent)
            if not state.warned_jump:
                state.warned_jump = True
                log.warning(
                    "%s: clock jumped back %.3f s on %s (from %.3f s to %.3f s); its messages stamped up to %.3f s "
                    "again are dropped (reader stats: clock_jumps_back, dropped_clock_jump)",
                    self.path.name, (recent - stamp_ns) * 1e-9, key, recent * 1e-9, stamp_ns * 1e-9, recent * 1e-9,
                )
        until = state.jump_until_ns.get(key)
        if until is not None and stamp_ns > until:
            del state.jump_until_ns[key]
            return False
        return until is not None

    def _accept(self, item: tuple[int, int, Measurement, str, bool], state: _StreamState) -> Measurement | None:
        stamp_ns, seq, m, key, after_jump = item
        ahead = seq > state.done_below  # a message read before this one is still waiting
        state.done(seq)
        prev = state.last_ns.get(key)
        if prev is not None and stamp_ns <= prev:
            if after_jump:
                self.stats.dropped_clock_jump[key] += 1
            elif stamp_ns == prev:
                self.stats.dropped_duplicate[key] += 1
            else:
                self.stats.dropped_non_monotonic[key] += 1
            return None
        state.last_ns[key] = stamp_ns
        if ahead:
            self.stats.reordered += 1
        state.last_stamp_s = m.stamp_s
        return m

    def _decoded(self) -> Iterator[tuple[int, int, str, Measurement]]:
        from mcap_ros2.decoder import DecoderFactory

        f, reader = _open_reader(self.path)
        generic: dict[int, Callable[[bytes], Any]] = {}
        factory = DecoderFactory()
        convert = self.converter
        try:
            it = reader.iter_messages(topics=sorted(self._wanted), log_time_order=True)
            while True:
                try:
                    schema, channel, message = next(it)
                except StopIteration:
                    return
                except Exception as exc:  # noqa: BLE001 - mcap raises many types on bad data
                    raise LogError(f"{self.path.name}: corrupt or truncated MCAP data ({exc.__class__.__name__})") from None
                try:
                    decoded = convert.fast(schema.name, channel.topic, message.data)
                    if decoded is None:
                        decoder = generic.get(schema.id)
                        if decoder is None:
                            decoder = generic[schema.id] = factory.decoder_for(channel.message_encoding, schema)
                        decoded = convert.generic(schema.name, channel.topic, decoder(message.data))
                except (struct.error, IndexError, ValueError, TypeError, UnicodeDecodeError) as exc:
                    if schema.name == schemas.POINT_CLOUD2:  # one bad scan does not end the run
                        convert.skip_point_cloud(channel.topic, "undecodable", f"undecodable message ({exc.__class__.__name__})")
                        continue
                    raise LogError(f"{self.path.name}: cannot decode {schema.name} on {channel.topic} ({exc.__class__.__name__})") from None
                if decoded is None:
                    continue
                stamp_ns, m = decoded
                if stamp_ns <= 0:
                    stamp_ns = message.log_time
                    self.stats.stamp_from_log_time += 1
                m.stamp_s = stamp_ns * 1e-9
                self.stats.messages += 1
                if isinstance(m, ImuSample) and not (np.all(np.isfinite(m.imu_omega)) and np.all(np.isfinite(m.imu_f))):
                    self.stats.dropped_nonfinite_imu += 1
                    continue
                yield message.log_time, stamp_ns, channel.topic, m
        finally:
            f.close()


class MessageConverter:
    """ROS 2 messages on the configured topics to measurements, stamped in ns from their header.

    Shared by :class:`LogReader` and :class:`fgquad.online.CdrDecoder`. The high-rate types
    are read straight from their CDR bytes (:mod:`fgquad.io.cdr`, :meth:`fast`); the rest
    are converted from messages the mcap_ros2 decoder made (:meth:`generic`).

    A point cloud that cannot be read is skipped: the first is warned about, every one is
    counted in ``stats.skipped_point_clouds`` by reason; NaN/Inf points are dropped and
    counted in ``stats.dropped_nonfinite_points``.

    Args:
        topics: topic names (``config.topics``).
        feet: foot names; their force topics come from ``topics.foot_force``.
        stats: where the skipped clouds and dropped points are counted (a new one if None).
    """

    def __init__(self, topics: TopicsConfig, feet: tuple[str, ...] | list[str], stats: ReadStats | None = None) -> None:
        self.topics = topics
        self.foot_of_topic = {topics.foot_force.format(foot=f): f for f in feet}
        self._names_cache: dict[bytes, tuple[str, ...]] = {}
        self.stats = stats if stats is not None else ReadStats()

    def wanted_topics(self, ground_truth: bool) -> set[str]:
        """The topics that become measurements (ground truth too, if asked)."""
        t = self.topics
        wanted = {t.imu, t.joint_states, t.gait_plan, t.points, t.image, t.camera_info, *self.foot_of_topic}
        if ground_truth:
            wanted |= {t.ground_truth_pose, t.ground_truth_twist, t.ground_truth_contact}
        return wanted

    def fast(self, ros_type: str, topic: str, data: bytes) -> tuple[int, Measurement] | None:
        """(stamp [ns], measurement) straight from the CDR bytes; None for the types that need a decoder."""
        if topic in self.foot_of_topic and ros_type == schemas.WRENCH_STAMPED:
            out = cdr.wrench_force_z(data)
            return None if out is None else (out[0], FootForce(0.0, self.foot_of_topic[topic], out[1]))
        if ros_type == schemas.JOINT_STATE:
            return cdr.joint_state(data, self._names_cache)
        if ros_type in (schemas.IMU, schemas.POSE_STAMPED):
            return cdr.FAST_TYPES[ros_type](data)  # type: ignore[return-value]
        return None

    def generic(self, ros_type: str, topic: str, msg: Any) -> tuple[int, Measurement] | None:
        """(stamp [ns], measurement) from a decoded message; None for a type fgquad does not read."""
        header = getattr(msg, "header", None)
        stamp_ns = header.stamp.sec * 1_000_000_000 + header.stamp.nanosec if header is not None else 0
        m = self._convert(ros_type, topic, msg)
        return None if m is None else (stamp_ns, m)

    def _convert(self, ros_type: str, topic: str, msg: Any) -> Measurement | None:
        if topic in self.foot_of_topic:
            return FootForce(0.0, self.foot_of_topic[topic], float(msg.wrench.force.z))
        if topic == self.topics.ground_truth_contact:
            return GroundTruthContact(0.0, tuple(msg.feet), np.asarray(msg.stance, bool))
        if ros_type == schemas.POINT_CLOUD2:
            return self._points(msg, topic)
        decoder = _DECODERS.get(ros_type)
        if decoder is None:
            log.debug("no decoder for %s on %s", ros_type, topic)
            return None
        return decoder(msg, topic)

    def _points(self, msg: Any, topic: str) -> PointCloud | None:
        try:
            cloud = _dec_points(msg, topic)
        except UnreadablePointCloud as exc:
            self.skip_point_cloud(topic, exc.kind, str(exc))
            return None
        self.stats.dropped_nonfinite_points += msg.width * msg.height - len(cloud.points_xyz)
        return cloud

    def skip_point_cloud(self, topic: str, kind: str, detail: str) -> None:
        """Count a point cloud that cannot be read under ``kind`` (and warn about the first)."""
        stats = self.stats.skipped_point_clouds
        if not stats:
            log.warning("point cloud on %s skipped: %s; further unreadable clouds are skipped and counted "
                        "(reader stats: skipped_point_clouds)", topic, detail)
        stats[kind] += 1


@dataclass
class _StreamState:
    """What ``LogReader.__iter__`` remembers of the stamps it read and emitted, per stream."""

    last_ns: dict[str, int] = field(default_factory=dict)  # the last stamp emitted
    recent_ns: dict[str, int] = field(default_factory=dict)  # the newest stamp read since the last clock jump
    jump_until_ns: dict[str, int] = field(default_factory=dict)  # behind a clock jump until the stamps pass this
    done_below: int = 0  # every message read before this position has left the reorder window (any stream)
    done_above: set[int] = field(default_factory=set)  # positions at or after done_below that have left it
    last_stamp_s: float | None = None
    warned_jump: bool = False

    def done(self, seq: int) -> None:
        """The message read at position ``seq`` left the reorder window (emitted or dropped)."""
        if seq != self.done_below:
            self.done_above.add(seq)
            return
        self.done_below += 1
        while self.done_below in self.done_above:
            self.done_above.remove(self.done_below)
            self.done_below += 1


def _stream_key(m: Measurement) -> str:
    if isinstance(m, FootForce):
        return f"FootForce/{m.foot}"
    return type(m).__name__
