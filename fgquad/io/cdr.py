"""Fast CDR decoders for the high-rate message types (IMU, joint states, foot wrenches, poses).

The generic mcap_ros2 decoder builds Python objects field by field; these parse the
fixed layouts with ``struct`` straight into the typed measurements, several times faster.
Only little-endian plain CDR (encapsulation 0x0001) is handled; anything else returns
None and the caller falls back to the generic decoder.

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


FAST_TYPES: dict[str, Callable[..., object]] = {
    schemas.IMU: imu,
    schemas.WRENCH_STAMPED: wrench_force_z,
    schemas.POSE_STAMPED: pose,
    schemas.JOINT_STATE: joint_state,
}
