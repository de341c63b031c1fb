"""Video capture: a UVC capture card through OpenCV (V4L2 on Linux), or a video file.

:class:`UvcCapture` configures the card (FOURCC first, then size and rate, each read
back: cards fall back silently), reads frames in its own thread, stamps each with
the host receive time (after ``grab()``, before decoding) and the driver's buffer
timestamp (``CAP_PROP_POS_MSEC``), counts dropped frames from timestamp gaps (OpenCV
does not expose the V4L2 sequence number), crops the region of interest and hands
out RGB frames. An unplugged card is re-opened every ``retry_s`` seconds.

The pieces that every video source shares live beside it, so the simulated source and
the OpenIGTLink source behave exactly like the real driver: the ROI in
:mod:`usdemo.acquire.roi`, frame-gap counting and the frame queue in
:mod:`usdemo.acquire.frame_queue`.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from typing import Sequence

import cv2
import numpy as np

from usdemo.acquire.device import Device, DeviceInfo, Sample
from usdemo.acquire.frame_queue import FrameGapDetector, SampleQueue
from usdemo.acquire.roi import Roi, RoiControl, RoiMixin
from usdemo.acquire.threads import DeviceThreads
from usdemo.errors import ConfigError, DeviceError

__all__ = ["BACKENDS", "FrameGapDetector", "Roi", "RoiControl", "RoiMixin", "SampleQueue", "UvcCapture",
           "configure_capture", "fourcc_text", "to_rgb"]

BACKENDS = {
    "auto": None,
    "v4l2": cv2.CAP_V4L2,
    "ffmpeg": cv2.CAP_FFMPEG,
    "any": cv2.CAP_ANY,
    "dshow": cv2.CAP_DSHOW,
    "msmf": cv2.CAP_MSMF,
    "avfoundation": cv2.CAP_AVFOUNDATION,
}


def fourcc_text(code: float | int) -> str:
    """The four characters of an OpenCV FOURCC property value ('' when unset)."""
    raw = int(code) & 0xFFFFFFFF
    if raw == 0:
        return ""
    chars = raw.to_bytes(4, "little")
    if all(32 <= c < 127 for c in chars):
        return chars.decode("ascii").strip()
    return f"0x{raw:08x}"


def configure_capture(cap, fourcc: str | None, size: tuple[int, int] | None, fps: float | None):
    """Ask a live capture for a format, then read back what it really gives.

    FOURCC goes first: on V4L2 the size and rate a card offers depend on the pixel
    format, and setting width before MJPG makes many cards settle on a YUYV mode.
    Returns (fourcc, (width, height), fps, warnings) as read back.
    """
    if fourcc:
        if len(fourcc) != 4:
            raise ConfigError(f"FOURCC {fourcc!r} must be four characters, e.g. MJPG or YUYV")
        cap.set(cv2.CAP_PROP_FOURCC, cv2.VideoWriter_fourcc(*fourcc))
    if size:
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, int(size[0]))
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, int(size[1]))
    if fps:
        cap.set(cv2.CAP_PROP_FPS, float(fps))
    got_fourcc = fourcc_text(cap.get(cv2.CAP_PROP_FOURCC))
    got_size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
    got_fps = float(cap.get(cv2.CAP_PROP_FPS))
    warnings = []
    if fourcc and got_fourcc.upper() != fourcc.upper():
        warnings.append(f"asked for pixel format {fourcc} but the device gives {got_fourcc or 'an unknown one'} (it fell back)")
    if size and got_size != (int(size[0]), int(size[1])):
        warnings.append(f"asked for {size[0]}x{size[1]} but the device gives {got_size[0]}x{got_size[1]} (it fell back)")
    if fps and (got_fps <= 0 or abs(got_fps / fps - 1.0) > 0.01):
        warnings.append(f"asked for {fps:g} fps but the device reports {got_fps:g} fps (it fell back)")
    if warnings:
        warnings.append("list the modes the card offers with `v4l2-ctl -d <device> --list-formats-ext` and ask for one of them")
    return got_fourcc, got_size, got_fps, warnings


def _resolve_source(source: int | str, backend: str):
    """(is_live, open_target, api, label) for a device index, /dev/video* path or file."""
    if backend not in BACKENDS:
        raise ConfigError(f"unknown video backend {backend!r}; use one of {', '.join(BACKENDS)}")
    if isinstance(source, str) and source.strip().isdigit():
        source = int(source.strip())
    linux = sys.platform.startswith("linux")
    if isinstance(source, int):
        api = BACKENDS[backend] if backend != "auto" else (cv2.CAP_V4L2 if linux else cv2.CAP_ANY)
        return True, source, api, f"uvc:/dev/video{source}" if linux else f"uvc:{source}"
    path = os.fspath(source)
    if path.startswith("/dev/"):
        api = BACKENDS[backend] if backend != "auto" else cv2.CAP_V4L2
        return True, path, api, f"uvc:{path}"
    if not os.path.isfile(path):
        raise ConfigError(f"video source {path!r} is neither a device (0, /dev/video0) nor an existing video file")
    api = BACKENDS[backend] if backend != "auto" else cv2.CAP_FFMPEG
    return False, path, api, f"file:{path}"


class _FrameSizeChanged(DeviceError):
    """The card now gives frames of another size: they cannot join the same recording."""


def to_rgb(frame: np.ndarray) -> np.ndarray:
    """A new contiguous RGB copy of an OpenCV frame (BGR, BGRA or grey)."""
    if frame.ndim == 2:
        return cv2.cvtColor(frame, cv2.COLOR_GRAY2RGB)
    if frame.shape[2] == 4:
        return cv2.cvtColor(frame, cv2.COLOR_BGRA2RGB)
    return cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)


class UvcCapture(RoiMixin, Device):
    """A UVC capture card (device index or /dev/video* path) or a video file for replay.

    ``size`` is (width, height). For a file, FOURCC, size and rate are the file's own;
    ``pace=True`` delivers frames at the file's presentation times (a replay behaves
    like a live card), ``pace=False`` as fast as they decode; ``loop=True`` replays the
    file forever, ``device_t`` running on past each end. ``DeviceInfo.warnings`` lists
    every setting the device did not honour; it may grow while streaming (unusable
    device timestamps, a real rate other than the reported one).
    """

    stream = "video"

    def __init__(
        self,
        source: int | str,
        fourcc: str | None = "MJPG",
        size: tuple[int, int] | None = (1920, 1080),
        fps: float | None = 60.0,
        roi: Sequence[int] | None = None,
        backend: str = "auto",
        *,
        pace: bool = True,
        loop: bool = False,
        retry_s: float = 1.0,
        max_buffer_mb: float = 256.0,
    ):
        super().__init__()
        self._live, self._target, self._api, self._label = _resolve_source(source, backend)
        self._want = (fourcc, size, fps)
        self._pace, self._loop, self._retry_s = pace, loop, retry_s
        self._roi_ctl = RoiControl(roi)
        self._info: DeviceInfo | None = None
        self._cap = None
        self._full_hw: tuple[int, int] | None = None
        self._queue = SampleQueue(self.stats, int(max_buffer_mb * 2**20))
        self._threads = DeviceThreads()
        self._halt = self._threads.halt
        self._fatal: DeviceError | None = None
        self.finished = threading.Event()  # a file (without loop) reached its end
        self._seq = 0
        self._gaps = FrameGapDetector(None)
        self._offset_ms = 0.0  # added to a file's times so device_t never runs backwards
        self._last_ms: float | None = None
        self._recv_clock = False  # device_t unusable: find gaps on host receive times
        self._anchor: tuple[int, float] | None = None  # (host ns, device ms) pacing origin
        self._rate_warned = False
        self._probe = None  # the frame read while (re)connecting, to learn the frame size
        # Where a Linux card appears when plugged in.
        self._dev_path = self._label[4:] if self._live and self._label.startswith("uvc:/dev/") else None

    @property
    def info(self) -> DeviceInfo | None:
        return self._info

    def _make_capture(self, target, api):
        """The OpenCV capture object, or None when the card is absent (tests substitute
        a scripted one). An absent Linux card is not handed to OpenCV, which would print
        a warning on every retry while it stays unplugged."""
        if self._dev_path is not None and not os.path.exists(self._dev_path):
            return None
        return cv2.VideoCapture(target, api)

    # -- life cycle ---------------------------------------------------------------
    def open(self) -> DeviceInfo:
        if self._info is None:
            self._cap, self._info = self._connect(first=True)
            self.stats.connected = True
        return self._info

    def start(self) -> None:
        self.open()
        if self._fatal is not None:
            raise self._fatal
        if self._threads.running:
            return
        if self.finished.is_set():  # replay the file again, device_t continuing
            self._cap.release()
            self._cap, _ = self._connect(first=False)
            self._offset_ms = self._next_offset()
            self.finished.clear()
        self._threads.stop()  # a reader that ended on its own (a file played to its end)
        self._queue.clear()
        self._gaps = FrameGapDetector(self._info.nominal_rate_hz)
        self._anchor = None
        self.stats.connected = True
        self._threads.start((f"video {self._label}", self._run))

    def read(self, timeout: float = 0.1) -> list[Sample]:
        if self._fatal is not None:
            # Hand out what arrived before the failure, then report it.
            samples = self._queue.get_all(0.0)
            if samples:
                return samples
            raise self._fatal
        return self._queue.get_all(timeout)

    def stop(self) -> None:
        self._threads.stop()

    def close(self) -> None:
        self.stop()
        if self._cap is not None:
            self._cap.release()
            self._cap = None
        self._info = None
        self.stats.connected = False

    # -- opening and configuring --------------------------------------------------
    def _connect(self, first: bool):
        """Open, configure and probe the source; return (capture, info).

        On a re-connect the card must come back with the frame size it had: frames of
        another size cannot join the same recording, which is worth stopping for.
        """
        cap = self._make_capture(self._target, self._api)
        if cap is None or not cap.isOpened():
            if cap is not None:
                cap.release()
            raise DeviceError(
                f"cannot open {self._label}; "
                + ("check the cable, `v4l2-ctl --list-devices`, and that no other program uses the card"
                   if self._live else "FFmpeg cannot read this file; convert it to .avi (MJPG) or .mp4")
            )
        try:
            info = self._configure(cap)
            if not self._live:
                # The probe consumed frame 0 and FFmpeg seeking is not frame-exact: re-open.
                cap.release()
                cap = self._make_capture(self._target, self._api)
            if not first and self._full_hw is not None and tuple(info.extra["frame_size"][::-1]) != self._full_hw:
                raise _FrameSizeChanged(
                    f"{self._label} came back with {info.extra['frame_size'][0]}x{info.extra['frame_size'][1]} frames "
                    f"instead of {self._full_hw[1]}x{self._full_hw[0]}; stop, then open the device again"
                )
        except BaseException:
            cap.release()
            raise
        self._full_hw = tuple(info.extra["frame_size"][::-1])
        if not first and self._info is not None:
            old = self._info.extra
            if (info.extra["fourcc"], info.nominal_rate_hz) != (old["fourcc"], self._info.nominal_rate_hz):
                self._info.warnings.append(
                    f"after re-connecting, {self._label} gives {info.extra['fourcc']} @ {info.nominal_rate_hz:g} fps "
                    f"instead of {old['fourcc']} @ {self._info.nominal_rate_hz:g} fps"
                )
        return cap, info

    def _configure(self, cap) -> DeviceInfo:
        fourcc, size, fps = self._want
        if self._live:
            got_fourcc, got_size, got_fps, warnings = configure_capture(cap, fourcc, size, fps)
            # Without a read timeout a card that stops delivering blocks grab() for 10 s.
            cap.set(cv2.CAP_PROP_READ_TIMEOUT_MSEC, 2000)
        else:
            got_fourcc = fourcc_text(cap.get(cv2.CAP_PROP_FOURCC))
            got_size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
            got_fps, warnings = float(cap.get(cv2.CAP_PROP_FPS)), []
        probe = self._grab(cap)
        if probe is None:
            raise DeviceError(
                f"{self._label} opened but gives no frames; "
                + ("is the ultrasound machine's video output connected and switched on?" if self._live
                   else "the file holds no decodable frame")
            )
        self._probe = probe
        frame = probe[2]
        full_hw = (int(frame.shape[0]), int(frame.shape[1]))
        if (full_hw[1], full_hw[0]) != got_size:
            warnings.append(f"frames are {full_hw[1]}x{full_hw[0]} although the device reports {got_size[0]}x{got_size[1]}")
        if got_fps <= 0:
            warnings.append("the source reports no frame rate; drop detection learns it from frame times")
        self._roi_ctl.bind(full_hw)
        backend = cap.getBackendName()
        if not self._live:
            clock = "ms_pts"
        elif backend == "V4L2":
            clock = "ms_monotonic"
        else:
            clock = f"ms_{backend.lower()}"
            warnings.append(f"the {backend} backend's frame times are not known to be on the host clock")
        return DeviceInfo(
            stream="video",
            source=self._label,
            nominal_rate_hz=max(got_fps, 0.0),
            units="RGB uint8",
            shape=self._roi_ctl.shape(),
            device_clock=clock,
            device_clock_hz=1000.0,
            warnings=warnings,
            extra={
                "fourcc": got_fourcc,
                "frame_size": [full_hw[1], full_hw[0]],
                "backend": backend,
                "requested": {"fourcc": fourcc, "size": list(size) if size else None, "fps": fps} if self._live else None,
                "roi": list(self._roi_ctl.current) if self._roi_ctl.current else None,
            },
        )

    def _next_offset(self) -> float:
        period_ms = 1000.0 / self._info.nominal_rate_hz if self._info.nominal_rate_hz > 0 else 1000.0 / 30.0
        return (self._last_ms if self._last_ms is not None else self._offset_ms - period_ms) + period_ms

    # -- the reader thread ----------------------------------------------------------
    def _run(self) -> None:
        try:
            while not self._halt.is_set():
                if self._cap is None and not self._reconnect():
                    continue
                if not self._read_one():
                    if not self._live:
                        if not self._loop:
                            self._at_end()
                            return
                        self._offset_ms = self._next_offset()
                        self._cap.release()
                        self._cap, _ = self._connect(first=False)
                        continue
                    self._unplugged()
        except DeviceError as exc:
            self._fail(exc)
        except Exception as exc:  # a bug or an OpenCV error must not end the stream silently
            self._fail(DeviceError(f"video reader of {self._label} stopped: {exc!r}; close and open the device again"))

    def _grab(self, cap):
        """(recv_ns, device_ms, BGR frame) of the next frame, or None when none came."""
        if not cap.grab():
            return None
        recv_ns = time.monotonic_ns()  # before decoding: MJPEG decode of 1080p takes ms
        device_ms = float(cap.get(cv2.CAP_PROP_POS_MSEC)) + self._offset_ms
        ok, frame = cap.retrieve()
        if not ok or frame is None:
            return None
        return recv_ns, device_ms, frame

    def _read_one(self) -> bool:
        got = self._grab(self._cap)
        if got is None:
            return False
        self._emit(*got)
        return True

    def _emit(self, recv_ns: int, device_ms: float, frame: np.ndarray) -> None:
        if (frame.shape[0], frame.shape[1]) != self._full_hw:
            raise _FrameSizeChanged(
                f"{self._label} switched to {frame.shape[1]}x{frame.shape[0]} frames mid-stream "
                f"(was {self._full_hw[1]}x{self._full_hw[0]}); stop, then open the device again"
            )
        if not self._live and self._pace:
            recv_ns = self._wait_presentation(device_ms, recv_ns)
            if recv_ns is None:
                return
        data = to_rgb(self._roi_ctl.apply(frame))
        lost = self._gaps.update(self._gap_time(device_ms, recv_ns))
        if self._gaps.rate_mismatch and not self._rate_warned:
            self._rate_warned = True
            self._info.warnings.append(
                f"the source delivers ~{1.0 / self._gaps.period_s:.1f} fps, not the {self._info.nominal_rate_hz:g} it "
                "reports; drops are counted against the measured rate"
            )
        self.stats.add(received=1, dropped=lost, gaps=1 if lost else 0)
        self._queue.put(Sample(data=data, recv_ns=recv_ns, device_t=device_ms, seq=self._seq))
        self._seq += 1
        self._last_ms = device_ms

    def _gap_time(self, device_ms: float, recv_ns: int) -> float:
        """Frame time for drop detection: the device's, unless it stops increasing."""
        if not self._recv_clock and self._last_ms is not None and device_ms <= self._last_ms:
            self._recv_clock = True
            self._gaps.reset()
            self._info.warnings.append(
                f"{self._label} gives no usable frame timestamps; drops are found from host receive times"
            )
        return recv_ns * 1e-9 if self._recv_clock else device_ms * 1e-3

    def _wait_presentation(self, device_ms: float, recv_ns: int) -> int | None:
        """Hold a replayed frame until its presentation time; None if stopped meanwhile."""
        if self._anchor is None:
            self._anchor = (time.monotonic_ns(), device_ms)
            return self._anchor[0]
        due_ns = self._anchor[0] + round((device_ms - self._anchor[1]) * 1e6)
        wait_s = (due_ns - time.monotonic_ns()) * 1e-9
        if wait_s > 0 and self._halt.wait(wait_s):
            return None
        return time.monotonic_ns()

    def _unplugged(self) -> None:
        self._cap.release()
        self._cap = None
        self.stats.connected = False
        self.stats.last_error = (
            f"no frame from {self._label} (unplugged or no signal); retrying every {self._retry_s:g} s"
        )

    def _reconnect(self) -> bool:
        if self._halt.wait(self._retry_s):
            return False
        try:
            self._cap, _ = self._connect(first=False)
        except _FrameSizeChanged:
            raise
        except (DeviceError, cv2.error):  # not back yet (a half-enumerated device can fail oddly)
            return False
        self.stats.add(reconnects=1)
        self.stats.connected = True
        self.stats.last_error = ""
        self._emit(*self._probe)  # the frame that proved the card is back is a real one
        return True

    def _at_end(self) -> None:
        self.stats.connected = False
        self.stats.last_error = f"end of {self._label}"
        self.finished.set()

    def _fail(self, exc: DeviceError) -> None:
        self._fatal = exc
        self.stats.connected = False
        self.stats.last_error = str(exc)
