"""Fast CDR decoders for the high-rate message types (IMU, joint states, foot wrenches, poses),
and a fast encoder for the estimators' output (``nav_msgs/Odometry``).

The generic mcap_ros2 decoder builds Python objects field by field; these parse the
fixed layouts with ``struct`` straight into the typed measurements, several times faster.
Only little-endian plain CDR (encapsulation 0x0001) is handled; anything else returns
None and the caller falls back to the generic decoder. The odometry encoder writes the
bytes mcap_ros2's generic encoder writes for the same message (tested), ~20x faster.

CDR aligns each primitive to its own size, counted from the end of the 4-byte
encapsulation header.
"""

from __future__ import annotations

import struct
from collections.abc import Callable

import numpy as np

from fgquad.io import schemas
from fgquad.measurements import GroundTruthPose, ImuSample, JointState

_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")
_D3 = struct.Struct("<3d")
_D7 = struct.Struct("<7d")
_D6 = struct.Struct("<6d")


def _header(buf: bytes) -> tuple[int, int] | None:
    """Parse encapsulation + std_msgs/Header; return (stamp_ns, offset after frame_id)."""
    if buf[0:2] != b"\x00\x01":
        return None
    sec, nsec = _STAMP.unpack_from(buf, 4)
    (n,) = _U32.unpack_from(buf, 12)
    return sec * 1_000_000_000 + nsec, 16 + n


def _align(offset: int, size: int) -> int:
    pos = offset - 4
    return offset + (-pos % size)


def imu(buf: bytes) -> tuple[int, ImuSample] | None:
    h = _header(buf)
    if h is None:
        return None
    stamp_ns, off = h
    off = _align(off, 8) + 8 * (4 + 9)  # orientation, orientation_covariance
    omega = np.array(_D3.unpack_from(buf, off))
    off += 8 * (3 + 9)
    f = np.array(_D3.unpack_from(buf, off))
    return stamp_ns, ImuSample(0.0, omega, f)


def wrench_force_z(buf: bytes) -> tuple[int, float] | None:
    h = _header(buf)
    if h is None:
        return None
    stamp_ns, off = h
    return stamp_ns, _D6.unpack_from(buf, _align(off, 8))[2]


def pose(buf: bytes) -> tuple[int, GroundTruthPose] | None:
    h = _header(buf)
    if h is None:
        return None
    stamp_ns, off = h
    v = _D7.unpack_from(buf, _align(off, 8))
    return stamp_ns, GroundTruthPose(0.0, np.array(v[:3]), np.array(v[3:]))


def _doubles(buf: bytes, off: int) -> tuple[np.ndarray, int]:
    off = _align(off, 4)
    (n,) = _U32.unpack_from(buf, off)
    off += 4
    if n == 0:
        return np.empty(0), off
    off = _align(off, 8)
    return np.frombuffer(buf, dtype="<f8", count=n, offset=off).copy(), off + 8 * n


def joint_state(buf: bytes, names_cache: dict[bytes, tuple[str, ...]]) -> tuple[int, JointState] | None:
    h = _header(buf)
    if h is None:
        return None
    stamp_ns, off = h
    start = off = _align(off, 4)
    (count,) = _U32.unpack_from(buf, off)
    off += 4
    for _ in range(count):
        off = _align(off, 4)
        (n,) = _U32.unpack_from(buf, off)
        off += 4 + n
    key = buf[start:off]
    names = names_cache.get(key)
    if names is None:
        names, o = [], start + 4
        for _ in range(count):
            o = _align(o, 4)
            (n,) = _U32.unpack_from(buf, o)
            names.append(buf[o + 4 : o + 4 + n - 1].decode())
            o += 4 + n
        names = names_cache.setdefault(key, tuple(names))
    pos, off = _doubles(buf, off)
    vel, off = _doubles(buf, off)
    eff, off = _doubles(buf, off)
    return stamp_ns, JointState(0.0, names, pos, vel if len(vel) == count and count else None, eff if len(eff) == count and count else None)


def _string(text: str, off: int) -> tuple[bytes, int]:
    """A CDR string at ``off`` (aligned to 4 first): its bytes with the padding before it, and the offset after it."""
    pad = _align(off, 4) - off
    data = text.encode() + b"\x00"
    return b"\x00" * pad + _U32.pack(len(data)) + data, off + pad + 4 + len(data)


_ODOMETRY_DOUBLES = struct.Struct("<85d")  # position 3, orientation 4, covariance 36, linear 3, angular 3, covariance 36
_odometry_prefixes: dict[tuple[str, str], tuple[bytes, bytes]] = {}


def encode_odometry(stamp_ns: int, frame_id: str, child_frame_id: str, values: list[float]) -> bytes:
    """``nav_msgs/Odometry`` in little-endian plain CDR.

    Args:
        stamp_ns: the header stamp [ns] (sec, nanosec as ``builtin_interfaces/Time``).
        frame_id, child_frame_id: the header's frame and the twist's.
        values: the 85 doubles in message order: position, orientation (x, y, z, w), pose
            covariance (36), linear and angular velocity, twist covariance (36).
    """
    key = (frame_id, child_frame_id)
    parts = _odometry_prefixes.get(key)
    if parts is None:  # the frame strings and the padding up to the first double depend on the names only
        frame, off = _string(frame_id, 12)
        child, off = _string(child_frame_id, off)
        parts = _odometry_prefixes.setdefault(key, (frame, child + b"\x00" * (_align(off, 8) - off)))
    return b"\x00\x01\x00\x00" + _STAMP.pack(stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000) + parts[0] + parts[1] + _ODOMETRY_DOUBLES.pack(*values)


FAST_TYPES: dict[str, Callable[..., object]] = {
    schemas.IMU: imu,
    schemas.WRENCH_STAMPED: wrench_force_z,
    schemas.POSE_STAMPED: pose,
    schemas.JOINT_STATE: joint_state,
}
