"""Tiny ROS bags written with rosbags' own writers (ROS 1 .bag and ROS 2 folders), as other tools make them."""

from pathlib import Path

import cv2
import numpy as np
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin, Writer as Writer2
from rosbags.typesys import Stores, get_typestore

BASE_NS = 1_600_000_000_000_000_000  # ROS time is Unix time


def _types(ros1: bool):
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    return ts, ts.types


def _header(T, ros1: bool, ns: int, seq: int):
    stamp = T["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
    if ros1:
        return T["std_msgs/msg/Header"](seq=seq, stamp=stamp, frame_id="probe")
    return T["std_msgs/msg/Header"](stamp=stamp, frame_id="probe")


def image_msg(T, ros1, ns, seq, pixels: np.ndarray, encoding: str, bigendian: bool = False, pad: int = 0):
    h, w = pixels.shape[:2]
    row = pixels.reshape(h, -1).view(np.uint8) if pixels.dtype != np.uint8 else pixels.reshape(h, -1)
    if pad:
        row = np.concatenate([row, np.zeros((h, pad), np.uint8)], axis=1)
    return T["sensor_msgs/msg/Image"](header=_header(T, ros1, ns, seq), height=h, width=w, encoding=encoding,
                                      is_bigendian=int(bigendian), step=row.shape[1], data=np.ascontiguousarray(row).reshape(-1))


def compressed_msg(T, ros1, ns, seq, rgb: np.ndarray, fmt: str):
    ok, data = cv2.imencode(".png" if fmt == "png" else ".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    assert ok
    return T["sensor_msgs/msg/CompressedImage"](header=_header(T, ros1, ns, seq), format=fmt, data=data.reshape(-1))


def imu_msg(T, ros1, ns, seq, wxyz, cov0: float = 0.0):
    Q, V = T["geometry_msgs/msg/Quaternion"], T["geometry_msgs/msg/Vector3"]
    cov = np.zeros(9)
    cov[0] = cov0
    return T["sensor_msgs/msg/Imu"](header=_header(T, ros1, ns, seq), orientation=Q(x=wxyz[1], y=wxyz[2], z=wxyz[3], w=wxyz[0]),
                                    orientation_covariance=cov, angular_velocity=V(x=0.0, y=0.0, z=0.0),
                                    angular_velocity_covariance=np.zeros(9), linear_acceleration=V(x=0.0, y=0.0, z=0.0),
                                    linear_acceleration_covariance=np.zeros(9))


def wrench(T, values):
    V = T["geometry_msgs/msg/Vector3"]
    return T["geometry_msgs/msg/Wrench"](force=V(x=values[0], y=values[1], z=values[2]), torque=V(x=values[3], y=values[4], z=values[5]))


def wrench_stamped_msg(T, ros1, ns, seq, values):
    return T["geometry_msgs/msg/WrenchStamped"](header=_header(T, ros1, ns, seq), wrench=wrench(T, values))


def write_bag(path: Path, ros1: bool, messages, storage: str = "sqlite3") -> Path:
    """``messages``: (topic, msgtype, log_time_ns, message) in log-time order."""
    ts, _ = _types(ros1)
    if ros1:
        writer = Writer1(path)
    else:
        writer = Writer2(path, version=9, storage_plugin=StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3)
    conns = {}
    with writer:
        for topic, msgtype, _, _ in messages:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=ts)
        for topic, msgtype, t, msg in messages:
            raw = ts.serialize_ros1(msg, msgtype) if ros1 else ts.serialize_cdr(msg, msgtype)
            writer.write(conns[topic], t, raw)
    return path
