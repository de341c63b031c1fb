"""Guidance on live frames from the rig, each proposal also sent over OpenIGTLink.

The rig is built from its file (or the simulated rig) and run by the acquisition of
usdemo.acquire, which reads every device in its own thread; this job takes the newest
frame (cropped to the rig's ROI, as a recording would be), the pose and wrench sampled
nearest that frame's time, decides, and sends the proposal. One decision per new frame,
at most ``max_rate_hz``, each ``step`` record carrying its Decision as ``result``; it ends after ``decisions`` proposals, ``duration_s`` seconds,
or when the stop flag is set. :func:`guide_acquisition` is that loop on an acquisition
already running (the Model tab runs it on the Acquire tab's, so guidance reads the frames
the recorder writes and never disturbs it); :func:`guide_live` builds the rig around it.
"""

from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np

from usdemo.errors import DeviceError
from usdemo.guide.decision import Decision, Guide
from usdemo.jobs import Progress, should_stop


def rig_api():
    """The rig builder: the one place guidance imports it from."""
    from usdemo.acquire.rig import load_rig, simulated_config
    from usdemo.rig import build_rig

    return build_rig, load_rig, simulated_config


def rig_config(rig_file: str | None = None, *, sim_subject: int = 1, sim_seed: int = 0,
               video_size=(320, 240), video_fps: float = 30.0, **simulation):
    """The rig file's configuration, or the simulated rig's when no file is given
    (``simulation``: further [simulation] settings, e.g. ``demonstration_s``)."""
    _, load_rig, simulated_config = rig_api()
    if rig_file:
        return load_rig(rig_file)
    return simulated_config(video_size=tuple(video_size), video_fps=video_fps, subject=int(sim_subject),
                            seed=int(sim_seed), **simulation)


def newest_observation(acq, last_t):
    """The newest video frame after ``last_t`` with the pose and force nearest to it, as
    ``(t_ns, image in the recorded ROI, quat, wrench)``; None while there is none yet."""
    frame = acq.latest("video")
    if frame is None or frame[0] == last_t or not {"imu", "ft"} <= set(acq.workers):
        return None
    t_frame, image = frame
    quat = _nearest(acq.preview("imu"), t_frame)
    wrench = _nearest(acq.preview("ft"), t_frame)
    if quat is None or wrench is None:
        return None
    return t_frame, acq.roi.apply(image), quat, wrench


def _nearest(window, t_ns: int):
    times, data = window
    if len(times) == 0:
        return None
    i = int(np.clip(np.searchsorted(times, t_ns), 1, len(times) - 1)) if len(times) > 1 else 0
    if len(times) > 1 and abs(int(times[i - 1]) - t_ns) < abs(int(times[i]) - t_ns):
        i -= 1
    return data[i]


@dataclasses.dataclass
class LiveRun:
    decisions: list[Decision]
    sent: int  # proposals sent over OpenIGTLink
    address: tuple[str, int] | None
    count: int = 0  # decisions made (``decisions`` holds them only when the loop was asked to keep them)

    def to_dict(self) -> dict:
        return {"decisions": [d.to_dict() for d in self.decisions], "count": self.count, "igtl_sent": self.sent,
                "igtl_address": list(self.address) if self.address else None}


def guide_live(guide: Guide, rig_cfg, sender=None, decisions: int | None = None, duration_s: float | None = None,
               max_rate_hz: float = 10.0, stop=None, startup_timeout_s: float = 20.0):
    """The live loop as a job (see the module docstring) on a rig it builds; returns a :class:`LiveRun`."""
    from usdemo.acquire.acquisition import Acquisition

    build_rig = rig_api()[0]
    yield Progress("prepare", message=f"starting {rig_cfg.name}")
    with build_rig(rig_cfg) as rig:
        acq = Acquisition(rig.devices, truth=rig.truth, lag_ms=rig_cfg.lag_ms(), roi=rig.roi)
        acq.start()
        try:
            return (yield from guide_acquisition(
                guide, acq, sender, decisions=decisions, duration_s=duration_s, max_rate_hz=max_rate_hz, stop=stop,
                startup_timeout_s=startup_timeout_s,
                no_frames=f"{rig_cfg.name}: check the rig with `usdemo record --duration 5`"))
        finally:
            acq.stop()


def guide_acquisition(guide: Guide, acquisition, sender=None, decisions: int | None = None,
                      duration_s: float | None = None, max_rate_hz: float = 10.0, stop=None,
                      startup_timeout_s: float = 20.0, no_frames: str = "the rig: check the devices in the Acquire tab",
                      keep: bool = True):
    """Decide on each new frame of a running acquisition (at most ``max_rate_hz``); returns a :class:`LiveRun`.

    The one live loop, for the command line (:func:`guide_live`) and the Model tab: each
    ``step`` record carries its Decision as ``result`` and the frame it saw as ``detail``.
    ``no_frames`` ends the error raised when nothing arrives within ``startup_timeout_s``.
    ``keep=False`` keeps no decision in the result, only their count: a window that guides
    for an hour must not hold every candidate of every decision (88 kB each at N=1000).
    ``sender`` may be a :class:`usdemo.guide.igtl_out.SenderSwitch`, switched on and off
    while the loop runs.
    """
    pace = threading.Event()  # never set: its wait() paces the loop without a bare sleep
    made: list[Decision] = []
    count = 0
    t0 = time.monotonic()
    last_t = None
    yield Progress("prepare", message="waiting for live frames")
    while not should_stop(stop) and (duration_s is None or time.monotonic() - t0 < duration_s):
        if decisions is not None and count >= decisions:
            break
        seen = newest_observation(acquisition, last_t)
        if seen is None:
            if not count and time.monotonic() - t0 > startup_timeout_s:
                raise DeviceError(f"no frame, pose and force within {startup_timeout_s:g} s from {no_frames}")
            pace.wait(0.005)
            continue
        last_t, image, quat, wrench = seen
        d = guide.decide(image, quat, wrench, frame=count)
        count += 1
        if keep:
            made.append(d)
        if sender is not None:
            sender.send(d)
        yield Progress("step", stage="live", step=count, steps=decisions or 0,
                       metrics={"q": d.current.q, "q_proposed": d.proposed.q},
                       message=f"Q {d.current.q:.2f} -> {d.proposed.q:.2f}", result=d, detail=image)
        pace.wait(max(0.0, 1.0 / max_rate_hz - d.seconds))
    result = LiveRun(made, sender.sent if sender is not None else 0, sender.address if sender is not None else None,
                     count)
    yield Progress("done", result=result, message=f"{count} live proposals")
    return result
