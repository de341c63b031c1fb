"""A recording as MCAP with ROS 2 messages, for Foxglove, ROS 2 (``ros2 bag play``) and rosbags.

Topics (every message's log time, publish time and ``header.stamp`` are the sample's
time on the recording clock in UTC, ``t0_utc_ns + t_ns``):

- ``/usdemo/image/compressed`` ``sensor_msgs/msg/CompressedImage`` (png, lossless, the
  default; or jpeg), or ``/usdemo/image`` ``sensor_msgs/msg/Image`` rgb8 (``images="raw"``);
- ``/usdemo/imu`` ``sensor_msgs/msg/Imu``: the orientation only (angular velocity and
  acceleration covariances [0] = -1, ROS's "not provided");
- ``/tf`` ``tf2_msgs/msg/TFMessage``: the same orientation as the transform ``world`` ->
  ``probe`` (zero translation), so Foxglove's 3D panel and RViz show the probe turning;
- ``/usdemo/wrench`` ``geometry_msgs/msg/WrenchStamped`` (N, N*m, frame ``probe``);
- ``/usdemo/labels`` ``std_msgs/msg/String``: per frame, JSON ``{"frame", "merged",
  "annotators": {name: label}}`` where the recording has labels;
- ``/usdemo/events`` ``std_msgs/msg/String``: the recording's events as ``kind: detail``.

Message definitions come from rosbags' ROS 2 Humble typestore; ``mcap-ros2-support``
encodes them as CDR; only the schemas of topics the file has are registered. A metadata
record ``usdemo`` names the session and subject (never the file: its name may be the patient's).
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

import usdemo
from usdemo.interop._output import new_file
from usdemo.interop.csv_export import recording_labels
from usdemo.interop.ros_messages import InteropError
from usdemo.jobs import Job, Progress, should_stop

IMAGE_MODES = ("png", "jpeg", "raw")
TOPICS = {"image": "/usdemo/image", "imu": "/usdemo/imu", "tf": "/tf", "ft": "/usdemo/wrench", "labels": "/usdemo/labels",
          "events": "/usdemo/events"}
_TYPES = {"raw": "sensor_msgs/msg/Image", "compressed": "sensor_msgs/msg/CompressedImage", "imu": "sensor_msgs/msg/Imu",
          "tf": "tf2_msgs/msg/TFMessage", "ft": "geometry_msgs/msg/WrenchStamped", "text": "std_msgs/msg/String"}
TF_PARENT, TF_CHILD = "world", "probe"  # the IMU's reference frame, and the probe it turns with


def _stamp(ns: int, frame_id: str) -> dict:
    return {"stamp": {"sec": int(ns // 1_000_000_000), "nanosec": int(ns % 1_000_000_000)}, "frame_id": frame_id}


def _image_message(frame: np.ndarray, ns: int, mode: str, quality: int) -> dict:
    header = _stamp(ns, "ultrasound")
    if mode == "raw":
        h, w = frame.shape[:2]
        return {"header": header, "height": h, "width": w, "encoding": "rgb8", "is_bigendian": 0, "step": w * 3,
                "data": np.ascontiguousarray(frame).tobytes()}
    bgr = cv2.cvtColor(frame, cv2.COLOR_RGB2BGR)
    params = [cv2.IMWRITE_JPEG_QUALITY, quality] if mode == "jpeg" else [cv2.IMWRITE_PNG_COMPRESSION, 1]
    ok, data = cv2.imencode(".jpg" if mode == "jpeg" else ".png", bgr, params)
    if not ok:
        raise InteropError(f"OpenCV could not encode a frame as {mode}")
    return {"header": header, "format": mode, "data": data.tobytes()}


def _imu_message(q: np.ndarray, ns: int) -> dict:
    none = [-1.0] + [0.0] * 8
    return {"header": _stamp(ns, "probe"), "orientation": {"w": float(q[0]), "x": float(q[1]), "y": float(q[2]), "z": float(q[3])},
            "orientation_covariance": [0.0] * 9, "angular_velocity": {"x": 0.0, "y": 0.0, "z": 0.0},
            "angular_velocity_covariance": none, "linear_acceleration": {"x": 0.0, "y": 0.0, "z": 0.0},
            "linear_acceleration_covariance": none}


def _tf_message(q: np.ndarray, ns: int) -> dict:
    rotation = {"x": float(q[1]), "y": float(q[2]), "z": float(q[3]), "w": float(q[0])}
    return {"transforms": [{"header": _stamp(ns, TF_PARENT), "child_frame_id": TF_CHILD,
                            "transform": {"translation": {"x": 0.0, "y": 0.0, "z": 0.0}, "rotation": rotation}}]}


def _wrench_message(w: np.ndarray, ns: int) -> dict:
    v = [float(x) for x in w]
    return {"header": _stamp(ns, "probe"), "wrench": {"force": dict(zip("xyz", v[:3])), "torque": dict(zip("xyz", v[3:]))}}


def _schedule(rec, labelled: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t_ns, kind, index) of every message, in time order (kind 0 frame, 1 imu, 2 ft, 3 label, 4 event)."""
    parts = [(rec.stream("video").t_ns, 0)]
    for name, kind in (("imu", 1), ("ft", 2)):
        if name in rec.streams:
            parts.append((rec.stream(name).t_ns, kind))
    if labelled:
        parts.append((rec.stream("video").t_ns, 3))
    parts.append((np.array([e.t_ns for e in rec.events], dtype=np.int64), 4))
    t = np.concatenate([p[0] for p in parts]).astype(np.int64)
    kind = np.concatenate([np.full(len(p[0]), p[1], np.int8) for p in parts])
    index = np.concatenate([np.arange(len(p[0])) for p in parts])
    order = np.lexsort((kind, t))
    return t[order], kind[order], index[order]


def export_mcap(recording, out, *, images: str = "png", jpeg_quality: int = 90, study=None, stop=None) -> Job[Path]:
    """Job: write ``recording`` as the MCAP file ``out``."""
    from mcap_ros2.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    from usdemo.recording import Recording

    if images not in IMAGE_MODES:
        raise InteropError(f"unknown image mode {images!r}: choose one of {', '.join(IMAGE_MODES)}")
    if Path(out).suffix.lower() != ".mcap":
        raise InteropError(f"{out}: an MCAP file's name ends in .mcap")
    merged, names, matrix = recording_labels(recording, study)
    labelled = merged is not None or len(names) > 0
    typestore = get_typestore(Stores.ROS2_HUMBLE)
    with Recording.open(recording) as rec:
        if rec.n_frames == 0:
            raise InteropError(f"{recording}: has no video frames to export")
        t0 = rec.t0_utc_ns
        pose = rec.stream("imu").values() if "imu" in rec.streams else None
        force = rec.stream("ft").values() if "ft" in rec.streams else None
        events = rec.events
        t, kind, index = _schedule(rec, labelled)
        total = len(t)
        counts = np.bincount(kind, minlength=5)
        try:
            with new_file(out) as tmp, open(tmp, "wb") as fh:
                writer = Writer(fh)
                used = ["raw" if images == "raw" else "compressed"]
                used += ["imu", "tf"] if counts[1] else []
                used += ["ft"] if counts[2] else []
                used += ["text"] if counts[3] or counts[4] else []
                # Only what the file uses: a reader lists every registered schema as if it had data.
                schemas = {key: writer.register_msgdef(_TYPES[key], typestore.generate_msgdef(_TYPES[key], ros_version=2)[0])
                           for key in used}
                # No file name or path: a file named after the patient would carry the name along;
                # the session id says which recording this is.
                writer.add_metadata("usdemo", {
                    "session_id": str(rec.session_id), "subject": str(rec.subject), "t0_utc_ns": str(t0),
                    "software": f"usdemo {usdemo.__version__}"})
                image_topic = TOPICS["image"] if images == "raw" else TOPICS["image"] + "/compressed"
                image_schema = schemas["raw" if images == "raw" else "compressed"]
                block_start, block = -1, None
                for j in range(total):
                    ns = t0 + int(t[j])
                    k, i = int(kind[j]), int(index[j])
                    if k == 0:
                        if block is None or not block_start <= i < block_start + len(block):
                            block_start = i
                            block = rec.frames(np.arange(i, min(rec.n_frames, i + 32)))
                        writer.write_message(image_topic, image_schema, _image_message(block[i - block_start], ns, images, jpeg_quality), ns, ns)
                    elif k == 1:
                        writer.write_message(TOPICS["imu"], schemas["imu"], _imu_message(pose[i], ns), ns, ns)
                        writer.write_message(TOPICS["tf"], schemas["tf"], _tf_message(pose[i], ns), ns, ns)
                    elif k == 2:
                        writer.write_message(TOPICS["ft"], schemas["ft"], _wrench_message(force[i], ns), ns, ns)
                    elif k == 3:
                        text = json.dumps({"frame": i, "merged": None if merged is None else int(merged[i]),
                                           "annotators": {n: int(v) for n, v in zip(names, matrix[i]) if v >= 0}})
                        writer.write_message(TOPICS["labels"], schemas["text"], {"data": text}, ns, ns)
                    else:
                        e = events[i]
                        writer.write_message(TOPICS["events"], schemas["text"], {"data": f"{e.kind}: {e.detail}"}, ns, ns)
                    if (j + 1) % 500 == 0 or j + 1 == total:
                        yield Progress("step", stage="messages", step=j + 1, steps=total)
                        if should_stop(stop):
                            raise _Stopped()
                writer.finish()
        except _Stopped:
            yield Progress("stopped", message=f"export stopped; {out} was not written")
            return None
    told = ", ".join(f"{n} {what}" for n, what in zip(counts, ("frames", "poses", "wrenches", "label rows", "events")) if n)
    message = f"wrote {out}: {told} (images {images})"
    yield Progress("done", message=message, result=Path(out))
    return Path(out)


class _Stopped(Exception):
    pass
