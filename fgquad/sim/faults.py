"""Sensor faults injected into a log: rewrite it with one stream corrupted for a while.

Each helper reads a log with the :class:`~fgquad.io.reader.LogReader` (ground truth
included) and writes every measurement back with the :class:`~fgquad.io.writer.LogWriter`,
on the same topics and at the same stamps, changing only the faulty stream inside
``[start_s, start_s + duration_s)``. Times are on the log's clock [s].

* :func:`stuck_foot_sensor` - one foot sensor reads a constant (stuck on: a high value,
  stuck off: 0).
* :func:`frozen_encoders` - every joint holds the position (and velocity/effort) of the
  last joint state before the fault.
* :func:`imu_gap` - no IMU sample arrives during the fault (a driver stall, a USB reset).
* :func:`without_foot_sensors` - the log has no foot-sensor topics at all (a robot
  without them, or a recording that left them out).

The rewrite covers the types the writer knows (IMU, joint states, foot sensors, gait
plan and ground truth: everything the simulator writes); a log with other streams
(point clouds, images) raises :class:`~fgquad.errors.LogError` rather than losing them.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from fgquad.config import TopicsConfig
from fgquad.errors import LogError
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
    Measurement,
)

__all__ = ["frozen_encoders", "imu_gap", "rewrite_log", "stuck_foot_sensor", "without_foot_sensors"]


def stuck_foot_sensor(
    in_path: str | Path,
    out_path: str | Path,
    foot: str,
    start_s: float,
    duration_s: float,
    value: float,
    topics: TopicsConfig | None = None,
) -> int:
    """Copy a log with foot ``foot``'s sensor reading ``value`` during the fault.

    Args:
        in_path, out_path: source and destination MCAP files.
        foot: the foot name (its topic is ``topics.foot_force`` with ``{foot}``).
        start_s, duration_s: the fault interval [s].
        value: the stuck reading (raw units): high for stuck on, 0 for stuck off.
        topics: topic names; the defaults if None.

    Returns:
        How many readings were replaced.

    Raises:
        LogError: unreadable log, no such foot topic, or a stream the writer cannot write.
    """
    topics = topics or TopicsConfig()
    feet = _foot_names(Path(in_path), topics)
    if foot not in feet:
        raise LogError(f"{Path(in_path).name}: no foot sensor topic for '{foot}' (found: {', '.join(feet) or 'none'})")
    end_s = start_s + duration_s

    def fault(m: Measurement) -> Measurement:
        if isinstance(m, FootForce) and m.foot == foot and start_s <= m.stamp_s < end_s:
            return replace(m, value=float(value))
        return m

    return rewrite_log(in_path, out_path, fault, topics, feet)


def frozen_encoders(
    in_path: str | Path, out_path: str | Path, start_s: float, duration_s: float, topics: TopicsConfig | None = None
) -> int:
    """Copy a log with every joint state during the fault equal to the last one before it.

    A fault that starts before the first joint state holds the first one.

    Returns:
        How many joint states were replaced.
    """
    topics = topics or TopicsConfig()
    end_s = start_s + duration_s
    held: list[JointState] = []

    def fault(m: Measurement) -> Measurement:
        if not isinstance(m, JointState):
            return m
        if m.stamp_s < start_s or m.stamp_s >= end_s:
            if m.stamp_s < start_s:
                held[:] = [m]
            return m
        if not held:
            held.append(m)
        h = held[0]
        return JointState(
            m.stamp_s,
            h.names,
            h.positions.copy(),
            None if h.velocities is None else h.velocities.copy(),
            None if h.efforts is None else h.efforts.copy(),
        )

    return rewrite_log(in_path, out_path, fault, topics, _foot_names(Path(in_path), topics))


def imu_gap(in_path: str | Path, out_path: str | Path, start_s: float, duration_s: float, topics: TopicsConfig | None = None) -> int:
    """Copy a log without the IMU samples in ``[start_s, start_s + duration_s)``; return how many were dropped."""
    end_s = start_s + duration_s

    def fault(m: Measurement) -> Measurement | None:
        return None if isinstance(m, ImuSample) and start_s <= m.stamp_s < end_s else m

    return rewrite_log(in_path, out_path, fault, topics)


def without_foot_sensors(in_path: str | Path, out_path: str | Path, topics: TopicsConfig | None = None) -> int:
    """Copy a log without any foot-sensor reading (and without the gait plan); return how many were dropped."""

    def fault(m: Measurement) -> Measurement | None:
        return None if isinstance(m, (FootForce, GaitPlan)) else m

    return rewrite_log(in_path, out_path, fault, topics)


def rewrite_log(
    in_path: str | Path,
    out_path: str | Path,
    fault: Callable[[Measurement], Measurement | None],
    topics: TopicsConfig | None = None,
    feet: tuple[str, ...] | None = None,
) -> int:
    """Copy a log measurement by measurement through ``fault`` (None: drop it); return how many it changed or dropped.

    Raises:
        LogError: unreadable log, ``out_path`` equal to ``in_path``, or a stream the writer cannot write.
    """
    in_path, out_path = Path(in_path), Path(out_path)
    if in_path.resolve() == out_path.resolve():
        raise LogError(f"{in_path.name}: write the faulty log to another file")
    topics = topics or TopicsConfig()
    feet = _foot_names(in_path, topics) if feet is None else tuple(feet)
    reader = LogReader(in_path, topics, feet, required=(), ground_truth=True)
    changed = 0
    with LogWriter(out_path) as writer:
        for m in reader:
            out = fault(m)
            changed += out is not m
            if out is not None:
                _write(writer, topics, out)
    return changed


def _foot_names(path: Path, topics: TopicsConfig) -> tuple[str, ...]:
    """Feet whose force topics the log holds, from the ``{foot}`` pattern."""
    head, _, tail = topics.foot_force.partition("{foot}")
    pattern = re.compile(re.escape(head) + r"(.+)" + re.escape(tail) + r"$")
    names = []
    for topic in read_summary(path).topics:
        match = pattern.match(topic)
        if match:
            names.append(match.group(1))
    return tuple(sorted(names))


def _write(writer: LogWriter, topics: TopicsConfig, m: Measurement) -> None:
    if isinstance(m, ImuSample):
        writer.write_imu(topics.imu, m)
    elif isinstance(m, JointState):
        writer.write_joint_state(topics.joint_states, m)
    elif isinstance(m, FootForce):
        writer.write_foot_force(topics.foot_force.format(foot=m.foot), m)
    elif isinstance(m, GaitPlan):
        writer.write_gait_plan(topics.gait_plan, m)
    elif isinstance(m, GroundTruthContact):
        writer.write_ground_truth_contact(topics.ground_truth_contact, m)
    elif isinstance(m, GroundTruthPose):
        writer.write_ground_truth_pose(topics.ground_truth_pose, m)
    elif isinstance(m, GroundTruthTwist):
        writer.write_ground_truth_twist(topics.ground_truth_twist, m)
    else:
        raise LogError(f"faults: cannot rewrite a {type(m).__name__} stream (the log writer has no writer for it)")
