"""MCAP writer (ROS 2 profile, CDR) for simulator logs and estimator outputs.

Files open in rosbags, the mcap readers and Foxglove: every schema is a standard ROS 2
type except ``fgquad_msgs/msg/GaitPlan``, whose definition is embedded like the rest.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from fgquad import __version__
from fgquad.geometry import matrix_from_quat_xyzw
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
    PointCloud,
)

_NO_COV = [0.0] * 9
_ZERO_COV = [0.0] * 36
# sensor_msgs/PointField datatypes
_PC2_DATATYPES = {"i1": 1, "u1": 2, "i2": 3, "u2": 4, "i4": 5, "u4": 6, "f4": 7, "f8": 8}


def pack_points(cloud: PointCloud) -> tuple[list[dict[str, Any]], int, bytes]:
    """PointField list, point step and little-endian data of a cloud: x, y, z float32, then its fields packed in order.

    No padding: with the simulator's intensity, ring and time this is the ROS 2 Velodyne
    driver's XYZIRT layout (offsets 0, 4, 8, 12, 16, 18; 22 bytes a point).
    """
    columns = [("x", cloud.points_xyz[:, 0]), ("y", cloud.points_xyz[:, 1]), ("z", cloud.points_xyz[:, 2])]
    columns += [(name, np.asarray(v)) for name, v in cloud.fields.items()]
    kinds = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")] + [(n, "<" + v.dtype.str[1:]) for n, v in columns[3:]]
    packed = np.empty(len(cloud.points_xyz), dtype=np.dtype(kinds))  # numpy packs a plain list of fields without padding
    fields = []
    for (name, values), (_, kind) in zip(columns, kinds):
        if kind[1:] not in _PC2_DATATYPES:
            raise ValueError(f"point field '{name}' has dtype {kind}, which PointCloud2 cannot hold")
        packed[name] = values
        fields.append({"name": name, "offset": packed.dtype.fields[name][1], "datatype": _PC2_DATATYPES[kind[1:]], "count": 1})
    return fields, packed.dtype.itemsize, packed.tobytes()


def _stamp(stamp_s: float) -> dict[str, int]:
    ns = int(round(stamp_s * 1e9))
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def _header(stamp_s: float, frame_id: str) -> dict[str, Any]:
    return {"stamp": _stamp(stamp_s), "frame_id": frame_id}


def _vec(v: np.ndarray) -> dict[str, float]:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _quat(q_xyzw: np.ndarray) -> dict[str, float]:
    return {"x": float(q_xyzw[0]), "y": float(q_xyzw[1]), "z": float(q_xyzw[2]), "w": float(q_xyzw[3])}


class LogWriter:
    """Write typed measurements and odometry to an MCAP file; use as a context manager.

    Args:
        path: output file.
        compression: ``zstd`` (default), ``lz4`` or ``none``.
    """

    def __init__(self, path: str | Path, compression: str = "zstd") -> None:
        from mcap.writer import CompressionType
        from mcap.writer import Writer as McapWriter

        kind = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        self._writer = McapWriter(self._file, compression=kind)
        self._writer.start(profile="ros2", library=f"fgquad {__version__}")
        self._schemas: dict[str, int] = {}  # ROS type -> schema id
        self._encoders: dict[str, Callable[[Any], bytes]] = {}  # ROS type -> mcap_ros2's encoder of a message dict
        self._channels: dict[str, int] = {}  # topic -> channel id

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        if not self._file.closed:
            self._writer.finish()
            self._file.close()

    def _channel(self, topic: str, ros_type: str) -> int:
        channel = self._channels.get(topic)
        if channel is None:
            schema = self._schemas.get(ros_type)
            if schema is None:
                schema = self._schemas[ros_type] = self._writer.register_schema(ros_type, "ros2msg", schemas.msgdef(ros_type).encode())
            channel = self._channels[topic] = self._writer.register_channel(topic, "cdr", schema)
        return channel

    def write_encoded(self, topic: str, ros_type: str, data: bytes, stamp_s: float) -> None:
        """Write a message already encoded as CDR; log time = ``stamp_s``."""
        self._add(topic, ros_type, data, round(stamp_s * 1e9))

    def _add(self, topic: str, ros_type: str, data: bytes, ns: int) -> None:
        self._writer.add_message(self._channel(topic, ros_type), log_time=ns, data=data, publish_time=ns)

    def write_raw(self, topic: str, ros_type: str, message: dict[str, Any], stamp_s: float) -> None:
        """Write a ROS message given as a dict (encoded by mcap_ros2); log time = ``stamp_s``."""
        encoder = self._encoders.get(ros_type)
        if encoder is None:
            # the encoder mcap_ros2's own writer uses
            from mcap_ros2._dynamic import serialize_dynamic

            encoder = self._encoders[ros_type] = serialize_dynamic(ros_type, schemas.msgdef(ros_type))[ros_type]
        self.write_encoded(topic, ros_type, encoder(message), stamp_s)

    # ------------------------------------------------------------------ typed measurements

    def write_imu(self, topic: str, m: ImuSample, frame_id: str = "imu") -> None:
        msg = {
            "header": _header(m.stamp_s, frame_id),
            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
            "orientation_covariance": [-1.0] + [0.0] * 8,
            "angular_velocity": _vec(m.imu_omega),
            "angular_velocity_covariance": _NO_COV,
            "linear_acceleration": _vec(m.imu_f),
            "linear_acceleration_covariance": _NO_COV,
        }
        self.write_raw(topic, schemas.IMU, msg, m.stamp_s)

    def write_joint_state(self, topic: str, m: JointState) -> None:
        msg = {
            "header": _header(m.stamp_s, ""),
            "name": list(m.names),
            "position": [float(x) for x in m.positions],
            "velocity": [] if m.velocities is None else [float(x) for x in m.velocities],
            "effort": [] if m.efforts is None else [float(x) for x in m.efforts],
        }
        self.write_raw(topic, schemas.JOINT_STATE, msg, m.stamp_s)

    def write_foot_force(self, topic: str, m: FootForce) -> None:
        msg = {
            "header": _header(m.stamp_s, m.foot),
            "wrench": {"force": {"x": 0.0, "y": 0.0, "z": float(m.value)}, "torque": {"x": 0.0, "y": 0.0, "z": 0.0}},
        }
        self.write_raw(topic, schemas.WRENCH_STAMPED, msg, m.stamp_s)

    def write_gait_plan(self, topic: str, m: GaitPlan) -> None:
        msg = {
            "header": _header(m.stamp_s, ""),
            "feet": list(m.feet),
            "stance": [bool(s) for s in m.stance],
            "phase": [float(p) for p in m.phase],
        }
        self.write_raw(topic, schemas.GAIT_PLAN, msg, m.stamp_s)

    def write_ground_truth_contact(self, topic: str, m: GroundTruthContact) -> None:
        """True contact, stored as a GaitPlan message (phase left empty)."""
        msg = {"header": _header(m.stamp_s, ""), "feet": list(m.feet), "stance": [bool(s) for s in m.in_contact], "phase": []}
        self.write_raw(topic, schemas.GAIT_PLAN, msg, m.stamp_s)

    def write_ground_truth_pose(self, topic: str, m: GroundTruthPose, frame_id: str = "world") -> None:
        msg = {
            "header": _header(m.stamp_s, frame_id),
            "pose": {"position": _vec(m.world_p_body), "orientation": _quat(m.world_q_body_xyzw)},
        }
        self.write_raw(topic, schemas.POSE_STAMPED, msg, m.stamp_s)

    def write_ground_truth_twist(self, topic: str, m: GroundTruthTwist) -> None:
        msg = {
            "header": _header(m.stamp_s, m.frame_id),
            "twist": {"linear": _vec(m.linear), "angular": _vec(m.angular)},
        }
        self.write_raw(topic, schemas.TWIST_STAMPED, msg, m.stamp_s)

    def write_point_cloud(self, topic: str, cloud: PointCloud, log_time_s: float | None = None) -> None:
        """sensor_msgs/PointCloud2 (height 1, dense) of a cloud and its fields (:func:`pack_points`).

        Args:
            topic: the topic.
            cloud: points and per-point fields; header stamp ``cloud.stamp_s``.
            log_time_s: when the message was logged (a driver publishes a sweep at its end);
                defaults to the stamp.
        """
        fields, step, data = pack_points(cloud)
        n = len(cloud.points_xyz)
        msg = {
            "header": _header(cloud.stamp_s, cloud.frame_id),
            "height": 1,
            "width": n,
            "fields": fields,
            "is_bigendian": False,
            "point_step": step,
            "row_step": step * n,
            "data": data,
            "is_dense": True,
        }
        self.write_raw(topic, schemas.POINT_CLOUD2, msg, cloud.stamp_s if log_time_s is None else log_time_s)

    def write_image(self, topic: str, m: Image) -> None:
        """sensor_msgs/CompressedImage: ``m.data`` encoded as ``m.format`` (``png`` or ``jpeg``)."""
        msg = {"header": _header(m.stamp_s, m.frame_id), "format": m.format, "data": bytes(m.data)}
        self.write_raw(topic, schemas.COMPRESSED_IMAGE, msg, m.stamp_s)

    def write_camera_info(self, topic: str, m: CameraInfo, frame_id: str = "camera") -> None:
        """sensor_msgs/CameraInfo of an unrectified camera: R the identity, P = [K | 0], no binning or ROI."""
        K = np.asarray(m.K, float).reshape(3, 3)
        msg = {
            "header": _header(m.stamp_s, frame_id),
            "height": int(m.height),
            "width": int(m.width),
            "distortion_model": m.distortion_model,
            "d": [float(x) for x in m.D],
            "k": K.reshape(9).tolist(),
            "r": np.eye(3).reshape(9).tolist(),
            "p": np.c_[K, np.zeros(3)].reshape(12).tolist(),
            "binning_x": 0,
            "binning_y": 0,
            "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
        }
        self.write_raw(topic, schemas.CAMERA_INFO, msg, m.stamp_s)

    def write_odometry(
        self,
        topic: str,
        stamp_s: float,
        world_p_base: np.ndarray,
        world_q_base_xyzw: np.ndarray,
        world_v_base: np.ndarray | None = None,
        pose_covariance: np.ndarray | None = None,
        twist_covariance: np.ndarray | None = None,
        frame_id: str = "odom",
        child_frame_id: str = "base",
    ) -> None:
        """nav_msgs/Odometry. Pose covariance 6x6 in (x, y, z, rot x, rot y, rot z) order.

        ROS puts the twist in ``child_frame_id``; we write the base velocity rotated into
        the base frame so that the message follows the convention.
        """
        q = np.asarray(world_q_base_xyzw, float)
        v_base = [0.0, 0.0, 0.0] if world_v_base is None else (matrix_from_quat_xyzw(q).T @ np.asarray(world_v_base, float)).tolist()
        pcov = _ZERO_COV if pose_covariance is None else np.asarray(pose_covariance, float).reshape(36).tolist()
        tcov = _ZERO_COV if twist_covariance is None else np.asarray(twist_covariance, float).reshape(36).tolist()
        values = [float(x) for x in world_p_base[:3]] + q.tolist() + pcov + v_base + [0.0, 0.0, 0.0] + tcov
        ns = round(stamp_s * 1e9)
        self._add(topic, schemas.ODOMETRY, cdr.encode_odometry(ns, frame_id, child_frame_id, values), ns)
