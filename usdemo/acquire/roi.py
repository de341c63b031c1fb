"""The region of interest of a video source: which part of the frame is recorded.

:class:`RoiControl` is safe to change from any thread and is held still while a
recording runs (a change then waits for its end); :class:`RoiMixin` gives a video
Device ``set_roi`` / ``hold_roi`` / ``release_roi`` over one. Every video source (the
capture card, the OpenIGTLink source, the simulated card) uses these, so all behave
alike.
"""

from __future__ import annotations

import threading
from typing import Sequence

import numpy as np

from usdemo.acquire.device import DeviceInfo
from usdemo.errors import ConfigError, DeviceError

Roi = tuple[int, int, int, int]  # x, y, width, height in pixels of the full frame


class RoiControl:
    """The region of interest of a video source, safe to change from any thread.

    The rule that keeps recordings consistent: while a recording *holds* the ROI
    (:meth:`hold`), :meth:`set` does not change it; the new ROI is kept pending and
    applied when the recording releases it. Outside a recording a new ROI applies to
    the next frame, so the preview follows the user's edits live.
    """

    def __init__(self, roi: Sequence[int] | None = None):
        self._lock = threading.Lock()
        self._roi = _check_roi(roi)
        self._pending: Roi | None = None
        self.has_pending = False  # a new ROI waits for the recording to end (it may be None: full frame)
        self.held = False
        self._frame_hw: tuple[int, int] | None = None

    def bind(self, frame_hw: tuple[int, int]) -> None:
        """Tell the control the full frame size; the current ROI must fit in it."""
        with self._lock:
            _fit_roi(self._roi, frame_hw)
            self._frame_hw = frame_hw

    def set(self, roi: Sequence[int] | None) -> bool:
        """Ask for a new ROI (None = full frame). True if it applies now, False if pending."""
        checked = _check_roi(roi)
        with self._lock:
            if self._frame_hw is not None:
                _fit_roi(checked, self._frame_hw)
            if self.held:
                self._pending, self.has_pending = checked, True
                return False
            self._roi = checked
            return True

    def hold(self) -> Roi | None:
        """Freeze the ROI (a recording starts); returns the ROI in force."""
        with self._lock:
            self.held = True
            return self._roi

    def release(self) -> Roi | None:
        """Unfreeze (the recording ended) and apply a pending ROI; returns the ROI in force."""
        with self._lock:
            self.held = False
            if self.has_pending:
                self._roi, self._pending, self.has_pending = self._pending, None, False
            return self._roi

    @property
    def current(self) -> Roi | None:
        return self._roi

    @property
    def pending(self) -> Roi | None:
        """The ROI that will apply after the recording (see ``has_pending``)."""
        return self._pending

    def shape(self) -> tuple[int, int, int]:
        """Shape of a cropped RGB frame."""
        with self._lock:
            if self._roi is not None:
                return (self._roi[3], self._roi[2], 3)
            if self._frame_hw is None:
                raise DeviceError("the video frame size is not known until the source is open; open it first")
            return (self._frame_hw[0], self._frame_hw[1], 3)

    def apply(self, frame: np.ndarray) -> np.ndarray:
        """Crop ``frame`` (a view, no copy)."""
        roi = self._roi  # one read of the reference: a concurrent set() cannot tear it
        if roi is None:
            return frame
        x, y, w, h = roi
        return frame[y : y + h, x : x + w]


def _check_roi(roi: Sequence[int] | None) -> Roi | None:
    if roi is None:
        return None
    try:
        values = tuple(int(v) for v in roi)
    except (TypeError, ValueError):
        raise ConfigError(f"ROI {roi!r} is not four integers; give it as x, y, width, height in pixels") from None
    if len(values) != 4 or values[0] < 0 or values[1] < 0 or values[2] <= 0 or values[3] <= 0:
        raise ConfigError(f"ROI {roi!r} is invalid; give x, y >= 0 and width, height > 0 in pixels")
    return values  # type: ignore[return-value]


def _fit_roi(roi: Roi | None, frame_hw: tuple[int, int]) -> None:
    if roi is None:
        return
    x, y, w, h = roi
    if x + w > frame_hw[1] or y + h > frame_hw[0]:
        raise ConfigError(
            f"ROI x={x} y={y} w={w} h={h} does not fit in the {frame_hw[1]}x{frame_hw[0]} frame; "
            "pick a region inside the frame"
        )


class RoiMixin:
    """``set_roi`` / ``hold_roi`` / ``release_roi`` for a video Device with a :class:`RoiControl`."""

    _roi_ctl: RoiControl
    _info: DeviceInfo | None

    @property
    def roi(self) -> Roi | None:
        return self._roi_ctl.current

    @property
    def roi_control(self) -> RoiControl:
        """The ROI state itself: ``held``, ``has_pending``, ``pending``."""
        return self._roi_ctl

    def set_roi(self, roi: Sequence[int] | None) -> bool:
        """Change the ROI from any thread. True: applies from the next frame (and
        ``info.shape`` follows). False: a recording holds the ROI; it applies when the
        recording calls :meth:`release_roi`. Raises ConfigError if it does not fit the frame."""
        applied = self._roi_ctl.set(roi)
        if applied:
            self._refresh_shape()
        return applied

    def hold_roi(self) -> Roi | None:
        """Freeze the ROI for a recording; frames keep one shape until :meth:`release_roi`."""
        return self._roi_ctl.hold()

    def release_roi(self) -> Roi | None:
        roi = self._roi_ctl.release()
        self._refresh_shape()
        return roi

    def _refresh_shape(self) -> None:
        if self._info is not None:
            self._info.shape = self._roi_ctl.shape()
