"""MCAP writer/reader round trips, stream ordering, bad input, and the real Go1 log."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from fgquad.config import TopicsConfig
from fgquad.errors import LogError
from fgquad.io import schemas
from fgquad.io.reader import LogReader, read_summary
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

FEET = ("FL", "FR", "RL", "RR")
JOINTS = ("FL_hip_joint", "FL_thigh_joint", "FL_calf_joint")


def _write_small_log(path: Path, rng: np.random.Generator, n: int = 40) -> list:
    """Write n steps of every stream at 400 Hz; return what was written, in write order."""
    written = []
    with LogWriter(path) as w:
        for i in range(n):
            t = 10.0 + i * 0.0025
            imu = ImuSample(t, rng.normal(size=3), rng.normal(size=3) + [0, 0, 9.81])
            js = JointState(t, JOINTS, rng.normal(size=3), rng.normal(size=3), None)
            w.write_imu("/imu", imu)
            w.write_joint_state("/joint_states", js)
            written += [imu, js]
            for foot in FEET:
                ff = FootForce(t, foot, float(rng.uniform(0, 500)))
                w.write_foot_force(f"/feet/{foot}/force", ff)
                written.append(ff)
            plan = GaitPlan(t, FEET, rng.uniform(size=4) > 0.5, rng.uniform(size=4))
            w.write_gait_plan("/gait/plan", plan)
            gt = GroundTruthPose(t, rng.normal(size=3), np.array([0, 0, np.sin(0.1 * i), np.cos(0.1 * i)]))
            tw = GroundTruthTwist(t, rng.normal(size=3), rng.normal(size=3), "world")
            gc = GroundTruthContact(t, FEET, plan.stance.copy())
            w.write_ground_truth_pose("/ground_truth/pose", gt)
            w.write_ground_truth_twist("/ground_truth/twist", tw)
            w.write_ground_truth_contact("/ground_truth/contact", gc)
            written += [plan, gt, tw, gc]
    return written


def test_round_trip_every_measurement_type(tmp_path, rng):
    path = tmp_path / "log.mcap"
    written = _write_small_log(path, rng)
    got = list(LogReader(path, TopicsConfig(), FEET, required=("imu", "joint_states", "foot_force")))
    assert len(got) == len(written)
    by_type_w: dict[str, list] = {}
    by_type_r: dict[str, list] = {}
    for m in written:
        by_type_w.setdefault(type(m).__name__, []).append(m)
    for m in got:
        by_type_r.setdefault(type(m).__name__, []).append(m)
    assert by_type_w.keys() == by_type_r.keys()
    for name, ws in by_type_w.items():
        rs = by_type_r[name]
        assert len(rs) == len(ws), name
        for a, b in zip(sorted(ws, key=lambda m: (m.stamp_s, getattr(m, "foot", ""))), sorted(rs, key=lambda m: (m.stamp_s, getattr(m, "foot", "")))):
            assert abs(a.stamp_s - b.stamp_s) < 1e-9
            for field in a.__slots__:
                va, vb = getattr(a, field), getattr(b, field)
                if isinstance(va, np.ndarray):
                    np.testing.assert_array_equal(va, vb)
                elif field != "stamp_s":
                    assert va == vb, (name, field)
    stamps = [m.stamp_s for m in got]
    assert stamps == sorted(stamps)


def test_rosbags_opens_everything_we_write(tmp_path, rng):
    from rosbags.highlevel import AnyReader

    path = tmp_path / "log.mcap"
    _write_small_log(path, rng, n=5)
    with LogWriter(tmp_path / "est.mcap") as w:
        w.write_odometry("/fgquad/ekf/odometry", 1.0, np.ones(3), np.array([0, 0, 0, 1.0]), np.ones(3), np.eye(6), np.eye(6))
    for p in (path, tmp_path / "est.mcap"):
        counts: Counter[str] = Counter()
        with AnyReader([p]) as reader:
            for conn, _, raw in reader.messages():
                msg = reader.deserialize(raw, conn.msgtype)
                counts[conn.msgtype] += 1
                if conn.msgtype == "nav_msgs/msg/Odometry":
                    assert msg.pose.covariance[0] == 1.0 and msg.child_frame_id == "base"
        assert sum(counts.values()) > 0
    assert "fgquad_msgs/msg/GaitPlan" in {c.msgtype for c in AnyReader([path]).__enter__().connections}


def test_stamps_from_header_then_log_time_and_reordering(tmp_path):
    from fgquad.io import schemas

    path = tmp_path / "log.mcap"
    imu_msg = lambda sec, ns: {  # noqa: E731
        "header": {"stamp": {"sec": sec, "nanosec": ns}, "frame_id": "imu"},
        "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}, "orientation_covariance": [0.0] * 9,
        "angular_velocity": {"x": 0.0, "y": 0.0, "z": 0.0}, "angular_velocity_covariance": [0.0] * 9,
        "linear_acceleration": {"x": 0.0, "y": 0.0, "z": 9.81}, "linear_acceleration_covariance": [0.0] * 9,
    }
    with LogWriter(path) as w:
        # header stamps lag the log time by 50 ms and arrive out of order; one has no stamp
        w.write_raw("/imu", schemas.IMU, imu_msg(1, 20_000_000), 1.07)
        w.write_raw("/imu", schemas.IMU, imu_msg(1, 10_000_000), 1.08)
        w.write_raw("/imu", schemas.IMU, imu_msg(0, 0), 1.09)
        w.write_raw("/imu", schemas.IMU, imu_msg(1, 10_000_000), 1.10)  # duplicate stamp
        w.write_raw("/imu", schemas.IMU, imu_msg(1, 500_000_000), 1.50)
        w.write_raw("/imu", schemas.IMU, imu_msg(1, 5_000_000), 1.80)  # behind the window: non-monotonic
    reader = LogReader(path, reorder_window_s=0.2)
    stamps = [m.stamp_s for m in reader]
    assert stamps == pytest.approx([1.01, 1.02, 1.09, 1.5])
    assert reader.stats.stamp_from_log_time == 1
    assert reader.stats.dropped_duplicate["ImuSample"] == 1
    assert reader.stats.dropped_non_monotonic["ImuSample"] == 1
    assert reader.stats.reordered == 1  # 1.02 was read before 1.01 and emitted after it
    assert not reader.stats.clock_jumps_back and not reader.stats.dropped_clock_jump


def _imu_msg(stamp_ns: int) -> dict:
    return {
        "header": {"stamp": {"sec": stamp_ns // 1_000_000_000, "nanosec": stamp_ns % 1_000_000_000}, "frame_id": "imu"},
        "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}, "orientation_covariance": [0.0] * 9,
        "angular_velocity": {"x": 0.0, "y": 0.0, "z": 0.0}, "angular_velocity_covariance": [0.0] * 9,
        "linear_acceleration": {"x": 0.0, "y": 0.0, "z": 9.81}, "linear_acceleration_covariance": [0.0] * 9,
    }


def _joint_msg(stamp_ns: int) -> dict:
    return {"header": {"stamp": {"sec": stamp_ns // 1_000_000_000, "nanosec": stamp_ns % 1_000_000_000}, "frame_id": ""},
            "name": list(JOINTS), "position": [0.1, 0.2, 0.3], "velocity": [], "effort": []}


def test_backward_clock_jump_is_warned_once_counted_and_dropped(tmp_path, caplog):
    """The sender's clock steps back 1 s at 2.00 s (the recorder's log time runs on): the repeated
    second is dropped and counted per stream, the rest is emitted in order, one warning."""
    from fgquad.io import schemas

    path = tmp_path / "jump.mcap"
    stamps_ns = [1_000_000_000 + 10_000_000 * i for i in range(101)]  # 1.00 .. 2.00 s
    stamps_ns += [1_010_000_000 + 10_000_000 * i for i in range(200)]  # the clock steps back: 1.01 .. 3.00 s
    with LogWriter(path) as w:
        for i, ns in enumerate(stamps_ns):
            log_s = 1.0 + 0.01 * i  # the recorder's clock does not jump
            w.write_raw("/imu", schemas.IMU, _imu_msg(ns), log_s)
            w.write_raw("/joint_states", schemas.JOINT_STATE, _joint_msg(ns), log_s)
    reader = LogReader(path, required=("imu", "joint_states"))
    with caplog.at_level("WARNING", logger="fgquad.io.reader"):
        got = list(reader)
    jump_warnings = [r for r in caplog.records if "clock jumped back" in r.getMessage()]
    assert len(jump_warnings) == 1
    assert "from 2.000 s to 1.010 s" in jump_warnings[0].getMessage()
    expected = pytest.approx([1.0 + 0.01 * i for i in range(101)] + [2.01 + 0.01 * i for i in range(100)])
    for kind in ("ImuSample", "JointState"):
        assert [m.stamp_s for m in got if type(m).__name__ == kind] == expected
    s = reader.stats
    assert s.clock_jumps_back == {"ImuSample": 1, "JointState": 1}
    assert s.dropped_clock_jump == {"ImuSample": 100, "JointState": 100}  # 1.01 .. 2.00 s, the repeated second
    assert not s.dropped_non_monotonic and not s.dropped_duplicate
    assert s.messages == 2 * len(stamps_ns) and s.reordered == 0 and s.stopped_at_s is None
    assert s.as_dict()["dropped_clock_jump"] == {"ImuSample": 100, "JointState": 100}


def test_a_late_logged_message_counts_once_as_reordered(tmp_path):
    """A scan logged at its sweep's end (3 x 0.1 s) and stamped at its start passes the 0.1 s of IMU
    samples logged before it: the reorder window puts it back in stamp order, and that is one message
    reordered per scan, not ten (the counter used to count every sample it passed)."""
    path = tmp_path / "late.mcap"
    with LogWriter(path) as w:
        for i in range(31):
            t = 1.0 + 0.01 * i
            w.write_imu("/imu", ImuSample(t, np.zeros(3), np.array([0.0, 0.0, 9.81])))
            if i in (10, 20, 30):  # the "scan" of [t - 0.1, t], stamped at its start
                w.write_raw("/joint_states", schemas.JOINT_STATE, _joint_msg(round((t - 0.095) * 1e9)), t)
    reader = LogReader(path, required=("imu", "joint_states"), reorder_window_s=0.2)
    got = list(reader)
    stamps = [m.stamp_s for m in got]
    assert stamps == sorted(stamps) and len(got) == 34
    assert reader.stats.reordered == 3


def test_request_stop_ends_the_stream_early(tmp_path, rng):
    from fgquad.io.reader import clear_stop, request_stop

    path = tmp_path / "log.mcap"
    _write_small_log(path, rng, n=400)
    reader = LogReader(path, TopicsConfig(), FEET)
    got = []
    try:
        for m in reader:
            got.append(m)
            if m.stamp_s >= 10.5:
                request_stop()
    finally:
        clear_stop()
    assert 10.5 <= got[-1].stamp_s < 10.5 + 0.2 + 0.01  # what was read within the reorder window still comes
    assert reader.stats.stopped_at_s == got[-1].stamp_s
    again = LogReader(path, TopicsConfig(), FEET)
    assert len(list(again)) == 400 * 10 and again.stats.stopped_at_s is None
    assert again.stats.reordered == 0  # stamps equal across streams keep their read order


def test_a_directory_is_not_a_log(tmp_path):
    with pytest.raises(LogError, match="is a directory"):
        read_summary(tmp_path)


def test_nonfinite_imu_samples_are_dropped_and_counted(tmp_path):
    path = tmp_path / "log.mcap"
    with LogWriter(path) as w:
        for i, bad in enumerate([None, np.nan, None, np.inf, None]):
            omega = np.zeros(3) if bad is None else np.array([bad, 0.0, 0.0])
            w.write_imu("/imu", ImuSample(1.0 + 0.01 * i, omega, np.array([0, 0, 9.81])))
    reader = LogReader(path)
    got = list(reader)
    assert len(got) == 3
    assert all(np.all(np.isfinite(m.imu_omega)) for m in got)
    assert reader.stats.dropped_nonfinite_imu == 2


def test_missing_required_topic(tmp_path, rng):
    path = tmp_path / "log.mcap"
    with LogWriter(path) as w:
        w.write_imu("/imu", ImuSample(1.0, np.zeros(3), np.zeros(3)))
    with pytest.raises(LogError, match="missing required topic /joint_states"):
        LogReader(path, required=("imu", "joint_states"))
    with pytest.raises(LogError, match="missing required topic /feet/FL/force"):
        LogReader(path, feet=FEET, required=("foot_force",))


def test_truncated_and_corrupt_files_raise_log_error(tmp_path, rng):
    good = tmp_path / "good.mcap"
    _write_small_log(good, rng, n=400)
    data = good.read_bytes()
    truncated = tmp_path / "truncated.mcap"
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(LogError):
        list(LogReader(truncated))
    corrupt = tmp_path / "corrupt.mcap"
    corrupt.write_bytes(data[:100] + bytes(rng.integers(0, 256, size=2000, dtype=np.uint8)) + data[2100:])
    with pytest.raises(LogError):
        list(LogReader(corrupt))
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(b"not an mcap file at all")
    with pytest.raises(LogError):
        read_summary(garbage)
    with pytest.raises(LogError, match="not found"):
        read_summary(tmp_path / "absent.mcap")


def test_real_go1_log_summary_and_stream(go1_log):
    summary = read_summary(go1_log, exact_times=True)
    assert summary.topics["/imu"].count == 10148
    assert summary.topics["/imu"].rate_hz == pytest.approx(400, rel=0.01)
    assert summary.topics["/ground_truth/pose"].count == 1610
    assert summary.duration_s == pytest.approx(26.4, abs=0.1)
    reader = LogReader(go1_log, TopicsConfig(), FEET, required=("imu", "joint_states", "foot_force", "ground_truth_pose"))
    counts = Counter(type(m).__name__ for m in reader)
    assert counts == {"ImuSample": 10148, "JointState": 10148, "FootForce": 4 * 10148, "GroundTruthPose": 1610}
    assert reader.stats.dropped_nonfinite_imu == 0


def test_fast_cdr_decoders_agree_with_the_generic_decoder(go1_log, tmp_path, rng):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    from fgquad.io import cdr

    small = tmp_path / "small.mcap"
    _write_small_log(small, rng, n=20)  # joint states with velocities, odd-length frame ids
    checked: Counter[str] = Counter()
    for path in (go1_log, small):
        with open(path, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for schema, channel, message, msg in reader.iter_decoded_messages():
                if checked[channel.topic] >= 300:
                    continue
                checked[channel.topic] += 1
                stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
                if schema.name == "sensor_msgs/msg/Imu":
                    ns, m = cdr.imu(message.data)
                    np.testing.assert_array_equal(m.imu_omega, [msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z])
                    np.testing.assert_array_equal(m.imu_f, [msg.linear_acceleration.x, msg.linear_acceleration.y, msg.linear_acceleration.z])
                elif schema.name == "sensor_msgs/msg/JointState":
                    ns, m = cdr.joint_state(message.data, {})
                    assert m.names == tuple(msg.name)
                    np.testing.assert_array_equal(m.positions, msg.position)
                    if len(msg.velocity):
                        np.testing.assert_array_equal(m.velocities, msg.velocity)
                elif schema.name == "geometry_msgs/msg/WrenchStamped":
                    ns, z = cdr.wrench_force_z(message.data)
                    assert z == msg.wrench.force.z
                elif schema.name == "geometry_msgs/msg/PoseStamped":
                    ns, m = cdr.pose(message.data)
                    p, q = msg.pose.position, msg.pose.orientation
                    np.testing.assert_array_equal(np.r_[m.world_p_body, m.world_q_body_xyzw], [p.x, p.y, p.z, q.x, q.y, q.z, q.w])
                else:
                    continue
                assert ns == stamp
    assert checked["/imu"] == 300 and checked["/joint_states"] == 300 and checked["/ground_truth/pose"] == 300


@pytest.mark.parametrize("frames", [("odom", "base"), ("map", "base_link"), ("", "b"), ("world_frame_x", "")])
def test_the_odometry_encoder_writes_what_mcap_ros2_writes(rng, frames):
    """cdr.encode_odometry against mcap_ros2's generic encoder, byte for byte (string padding, alignment, stamp)."""
    from mcap_ros2._dynamic import serialize_dynamic

    from fgquad.io import cdr

    generic = serialize_dynamic(schemas.ODOMETRY, schemas.msgdef(schemas.ODOMETRY))[schemas.ODOMETRY]
    values = rng.normal(size=85).tolist()
    stamp_ns = 1_734_000_123_456_789_012
    msg = {
        "header": {"stamp": {"sec": stamp_ns // 10**9, "nanosec": stamp_ns % 10**9}, "frame_id": frames[0]},
        "child_frame_id": frames[1],
        "pose": {"pose": {"position": dict(zip("xyz", values[0:3])), "orientation": dict(zip("xyzw", values[3:7]))},
                 "covariance": values[7:43]},
        "twist": {"twist": {"linear": dict(zip("xyz", values[43:46])), "angular": dict(zip("xyz", values[46:49]))},
                  "covariance": values[49:85]},
    }
    assert cdr.encode_odometry(stamp_ns, frames[0], frames[1], values) == bytes(generic(msg))
