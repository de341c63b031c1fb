"""ROS messages as usdemo samples: images as RGB frames, Imu as a quaternion, wrenches.

The functions take messages deserialized by ``rosbags`` (ROS 1 and ROS 2 give the same
field names) and return numpy arrays in the recording's conventions
(docs/recording-format.md): frames (H, W, 3) uint8 RGB, quaternions w, x, y, z,
wrenches Fx, Fy, Fz, Tx, Ty, Tz. Anything they cannot turn into a sample raises
:class:`InteropError` with one line naming the topic and what to do.
"""

from __future__ import annotations

import cv2
import numpy as np

from usdemo.interop import InteropError

__all__ = ["InteropError", "compressed_to_rgb", "image_to_rgb", "imu_orientation", "wrench_values"]

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
IMU_TYPES = ("sensor_msgs/msg/Imu",)
WRENCH_TYPES = ("geometry_msgs/msg/WrenchStamped", "geometry_msgs/msg/Wrench")

# ROS Bayer names -> OpenCV codes. OpenCV names a pattern by the 2x2 block starting at
# the second row and column, so ROS's RGGB is OpenCV's BG (as cv_bridge maps them).
_BAYER = {
    "bayer_rggb8": cv2.COLOR_BayerBG2RGB,
    "bayer_bggr8": cv2.COLOR_BayerRG2RGB,
    "bayer_gbrg8": cv2.COLOR_BayerGR2RGB,
    "bayer_grbg8": cv2.COLOR_BayerGB2RGB,
}
_SIXTEEN = ("mono16", "16uc1")
ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8", "8uc1", "8uc3", "mono16", "16uc1") + tuple(_BAYER)


def to_ns(stamp) -> int:
    """A ROS time (sec, nanosec) as integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def header_stamp_ns(msg) -> int | None:
    """``header.stamp`` in ns, or None for messages without a header."""
    header = getattr(msg, "header", None)
    return None if header is None else to_ns(header.stamp)


def header_seq(msg) -> int | None:
    """ROS 1's ``header.seq`` (ROS 2 headers have none)."""
    header = getattr(msg, "header", None)
    seq = getattr(header, "seq", None)
    return None if seq is None else int(seq)


def raw_image_array(msg, topic: str) -> np.ndarray:
    """A sensor_msgs/Image as an array of its own type: (H, W) or (H, W, C), rows unpadded."""
    encoding = str(msg.encoding).lower()
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.asarray(msg.data, dtype=np.uint8)
    if encoding in _SIXTEEN:
        dtype, channels = np.dtype(">u2" if msg.is_bigendian else "<u2"), 1
    elif encoding in ("rgb8", "bgr8", "8uc3"):
        dtype, channels = np.dtype(np.uint8), 3
    elif encoding in ("rgba8", "bgra8"):
        dtype, channels = np.dtype(np.uint8), 4
    elif encoding in ("mono8", "8uc1") or encoding in _BAYER:
        dtype, channels = np.dtype(np.uint8), 1
    else:
        raise InteropError(
            f"{topic}: image encoding {msg.encoding!r} is not supported (usdemo reads {', '.join(ENCODINGS)}); "
            "convert the topic to rgb8 or mono8 first"
        )
    row_bytes = w * channels * dtype.itemsize
    if h <= 0 or w <= 0 or step < row_bytes or data.size < step * h:
        raise InteropError(f"{topic}: a {w}x{h} {msg.encoding} image with step {step} holds {data.size} bytes: the message is damaged")
    rows = data[: step * h].reshape(h, step)[:, :row_bytes]
    pixels = np.ascontiguousarray(rows).view(dtype).reshape(h, w, channels)
    return pixels[:, :, 0] if channels == 1 else pixels


def image_to_rgb(msg, topic: str, scale16: float = 1.0) -> np.ndarray:
    """A sensor_msgs/Image as (H, W, 3) uint8 RGB. 16-bit images are multiplied by ``scale16``."""
    encoding = str(msg.encoding).lower()
    pixels = raw_image_array(msg, topic)
    if encoding in _SIXTEEN:
        mono = np.clip(np.rint(pixels.astype(np.float32) * scale16), 0, 255).astype(np.uint8)
        return np.repeat(mono[:, :, None], 3, axis=2)
    if encoding in _BAYER:
        return cv2.cvtColor(pixels, _BAYER[encoding])
    if pixels.ndim == 2:
        return np.repeat(pixels[:, :, None], 3, axis=2)
    if encoding in ("bgr8", "bgra8"):
        return np.ascontiguousarray(pixels[:, :, 2::-1])
    return np.ascontiguousarray(pixels[:, :, :3])


def compressed_to_rgb(msg, topic: str) -> np.ndarray:
    """A sensor_msgs/CompressedImage (jpeg or png) as (H, W, 3) uint8 RGB."""
    fmt = str(msg.format).lower()
    if "compresseddepth" in fmt or not any(k in fmt for k in ("jpeg", "jpg", "png")):
        raise InteropError(f"{topic}: compressed image format {msg.format!r} is not supported: usdemo reads jpeg and png")
    image = cv2.imdecode(np.asarray(msg.data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise InteropError(f"{topic}: a {msg.format!r} image does not decode: the message is damaged")
    if image.dtype == np.uint16:
        image = (image >> 8).astype(np.uint8)
    if image.ndim == 2:
        return np.repeat(image[:, :, None], 3, axis=2)
    code = cv2.COLOR_BGRA2RGB if image.shape[2] == 4 else cv2.COLOR_BGR2RGB
    return cv2.cvtColor(image, code)


def imu_orientation(msg, topic: str, index: int) -> np.ndarray:
    """sensor_msgs/Imu orientation as w, x, y, z; refuses one the sender says it lacks."""
    q = msg.orientation
    wxyz = np.array([q.w, q.x, q.y, q.z], dtype=np.float64)
    cov = np.asarray(msg.orientation_covariance, dtype=np.float64)
    if cov.size and cov[0] == -1:
        raise InteropError(
            f"{topic}: message {index} says it has no orientation (orientation_covariance[0] = -1, the ROS "
            "convention for 'not provided'): use a topic from an orientation filter"
        )
    norm = float(np.linalg.norm(wxyz))
    if not np.isfinite(norm) or norm < 1e-6:
        raise InteropError(f"{topic}: message {index} has an all-zero orientation, which is no rotation: "
                           "the IMU driver does not fill it in; use a topic from an orientation filter")
    return wxyz


def wrench_values(msg) -> np.ndarray:
    """geometry_msgs/WrenchStamped or Wrench as Fx, Fy, Fz, Tx, Ty, Tz."""
    w = getattr(msg, "wrench", msg)
    f, t = w.force, w.torque
    return np.array([f.x, f.y, f.z, t.x, t.y, t.z], dtype=np.float64)
