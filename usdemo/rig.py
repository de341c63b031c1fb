"""Builds a rig from its config: real drivers from usdemo.acquire, twins from usdemo.sim.

This sits above both device packages, so usdemo.acquire never imports the simulation
(tests/test_architecture.py checks it). With no rig file the simulated rig is used: the
phantom, a simulated sonographer and a twin per device that speaks the real protocol
(IMU frames into a pty, Net F/T RDT over loopback UDP + HTTP, a simulated capture card),
all driven by one simulated scan.
"""

from __future__ import annotations

import dataclasses
import tempfile
from pathlib import Path

from usdemo.acquire.device import Device
from usdemo.acquire.rig import DRIVERS, Rig, RigConfig, load_rig, simulated_config
from usdemo.errors import ConfigError

__all__ = ["DRIVERS", "Rig", "RigConfig", "build_rig", "load_rig", "simulated_config"]


def _faults(sim: dict, stream: str):
    from usdemo.sim.devices.faults import Faults

    given = dict(sim.get("faults", {}))
    given.update(sim.get(f"faults_{stream}", {}))
    names = {f.name for f in dataclasses.fields(Faults)}
    unknown = set(given) - names
    if unknown:
        raise ConfigError(f"[simulation] unknown fault setting(s) {', '.join(sorted(unknown))}; known: {', '.join(sorted(names))}")
    given.setdefault("seed", int(sim.get("seed", 0)) * 10 + list(DRIVERS).index(stream))
    return Faults(**given)


def build_rig(cfg: RigConfig) -> Rig:
    """Build the devices of a rig; simulated devices get their twins started here."""
    rig = Rig(config=cfg, devices={})
    try:
        if any(d.get("driver") == "sim" for d in cfg.devices.values()):
            _start_simulation(rig)
        for stream, section in cfg.devices.items():
            rig.devices[stream] = _make_device(rig, stream, dict(section))
    except BaseException:
        rig.close()
        raise
    return rig


def _start_simulation(rig: Rig) -> None:
    from usdemo.sim import Phantom, demonstrate, make_subject, periodic_motion
    from usdemo.sim.devices.scan import SimulatedScan

    sim = rig.config.simulation
    subject = make_subject(int(sim.get("subject", 1)))
    seed = int(sim.get("seed", 0))
    # The sonographer's whole session is planned before the twins start (she judges about
    # three rendered images per second of scan), so a long default makes every start
    # slow; the scan replays from its beginning when a recording outlasts it.
    length = float(sim.get("demonstration_s", 120.0))
    motion = sim.get("motion", "demonstration")
    if motion == "demonstration":
        demo = demonstrate(subject, length, seed=seed)
    elif motion == "periodic":  # rocking for temporal calibration (usdemo calibrate-time)
        demo = periodic_motion(subject, length, freq_hz=float(sim.get("freq_hz", 1.0)),
                               amplitude_deg=float(sim.get("amplitude_deg", 8.0)), seed=seed)
    else:
        raise ConfigError(f"[simulation] motion must be 'demonstration' or 'periodic', not {motion!r}")
    rig.scan = SimulatedScan(demo)
    rig.scan.phantom = Phantom(subject, seed=seed)
    rig.scan.subject = subject


def _roi(value) -> tuple[int, int, int, int] | None:
    """The ROI is applied by the acquisition (the preview shows the whole frame with the ROI
    drawn on it; the file holds the ROI), so devices always deliver full frames."""
    if value is None:
        return None
    try:
        x, y, w, h = (int(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(f"[video] roi must be [x, y, width, height] in pixels, not {value!r}") from None
    if w <= 0 or h <= 0 or x < 0 or y < 0:
        raise ConfigError(f"[video] roi {value!r}: x, y must be >= 0 and width, height > 0")
    return (x, y, w, h)


def _take(section: dict, stream: str, allowed: set[str]) -> dict:
    section.pop("driver", None)
    unknown = set(section) - allowed
    if unknown:
        raise ConfigError(f"[{stream}] unknown setting(s) {', '.join(sorted(unknown))}; known: {', '.join(sorted(allowed))}")
    return section


def _make_device(rig: Rig, stream: str, section: dict) -> Device:
    driver = section.get("driver")
    sim = rig.config.simulation
    if driver == "sim":
        faults = _faults(sim, stream)
        if stream == "video":
            from usdemo.sim.devices.video import SimVideoSource

            s = _take(section, stream, {"width", "height", "fps", "latency_ms", "render_width", "render_height", "roi"})
            size = (int(s.get("width", 640)), int(s.get("height", 480)))
            render = (int(s["render_width"]), int(s["render_height"])) if "render_width" in s else None
            rig.roi = _roi(s.get("roi"))
            dev = SimVideoSource(rig.scan, rig.scan.phantom, size=size, fps=float(s.get("fps", 60.0)), faults=faults,
                                 latency_ms=float(s.get("latency_ms", 0.0)), render_size=render)
            rig.truth[stream] = dev.true_ns
            return dev
        if stream == "imu":
            from usdemo.acquire.imu import ImuSerial
            from usdemo.sim.devices.imu import ImuTwin

            s = _take(section, stream, {"rate_hz", "protocol"})
            if rig._tmp is None:
                rig._tmp = tempfile.TemporaryDirectory(prefix="usdemo-rig-")
            twin = ImuTwin(rig.scan, faults, rate_hz=float(s.get("rate_hz", 200.0)),
                           protocol=s.get("protocol", "frame"), link=str(Path(rig._tmp.name) / "imu")).start()
            rig.twins.append(twin)
            rig.truth[stream] = twin.true_ns
            return ImuSerial(twin.port, protocol="auto", nominal_rate_hz=float(s.get("rate_hz", 200.0)))
        if stream == "ft":
            from usdemo.acquire.netft import NetFT
            from usdemo.sim.devices.netft import NetFTTwin

            s = _take(section, stream, {"rate_hz", "records_per_datagram", "mode"})
            twin = NetFTTwin(rig.scan, faults, rate_hz=float(s.get("rate_hz", 1000.0)),
                             records_per_datagram=int(s.get("records_per_datagram", 10))).start()
            rig.twins.append(twin)
            rig.truth[stream] = twin.true_ns
            return NetFT("127.0.0.1", udp_port=twin.udp_port, http_port=twin.http_port, mode=s.get("mode", "buffered"))
    if driver in ("uvc", "file"):
        from usdemo.acquire.video import UvcCapture

        s = _take(section, stream, {"device", "path", "fourcc", "width", "height", "fps", "roi", "backend", "pace", "loop"})
        source = s.get("device", 0) if driver == "uvc" else s.get("path")
        if source is None:
            raise ConfigError("[video] driver 'file' needs path = \"...\"")
        size = (int(s["width"]), int(s["height"])) if "width" in s and "height" in s else None
        rig.roi = _roi(s.get("roi"))
        return UvcCapture(source, fourcc=s.get("fourcc", "MJPG" if driver == "uvc" else None), size=size,
                          fps=s.get("fps"), backend=s.get("backend", "auto"),
                          pace=bool(s.get("pace", True)), loop=bool(s.get("loop", False)))
    if driver == "serial":
        from usdemo.acquire.imu import ImuSerial

        s = _take(section, stream, {"port", "baudrate", "protocol", "rate_hz"})
        if "port" not in s:
            raise ConfigError("[imu] driver 'serial' needs port = \"/dev/ttyACM0\" (see `usdemo devices`)")
        return ImuSerial(s["port"], baudrate=int(s.get("baudrate", 921600)), protocol=s.get("protocol", "auto"),
                         nominal_rate_hz=float(s.get("rate_hz", 200.0)))
    if driver == "netft":
        from usdemo.acquire.netft import NetFT
        from usdemo.acquire.netft_config import ProbeFrame

        s = _take(section, stream, {"host", "udp_port", "http_port", "mode", "rate_hz", "counts_per_force",
                                    "counts_per_torque", "sensor_to_probe"})
        if "host" not in s:
            raise ConfigError("[ft] driver 'netft' needs host = \"192.168.1.1\" (the Net F/T box's address)")
        probe = ProbeFrame.from_config(s["sensor_to_probe"]) if "sensor_to_probe" in s else None
        return NetFT(s["host"], udp_port=int(s.get("udp_port", 49152)), http_port=int(s.get("http_port", 80)),
                     mode=s.get("mode", "buffered"), counts_per_force=s.get("counts_per_force"),
                     counts_per_torque=s.get("counts_per_torque"), rate_hz=s.get("rate_hz"), probe_frame=probe)
    if driver == "igtl":
        return _igtl_device(rig, stream, section)
    raise ConfigError(f"[{stream}] driver {driver!r} is not available for this stream")


def _igtl_device(rig: Rig, stream: str, section: dict) -> Device:
    from usdemo.acquire.igtl import IgtlSource

    s = _take(section, stream, {"host", "port", "image_device", "transform_device"})
    key = (s.get("host", "127.0.0.1"), int(s.get("port", 18944)))
    # One OpenIGTLink connection carries both the image and the transform: share it.
    sources = rig._igtl_sources
    if key in sources:
        src = sources[key]
    else:
        src = sources[key] = IgtlSource(host=key[0], port=key[1], image_device=s.get("image_device", "Image"),
                                        transform_device=s.get("transform_device", "ProbeToReference"))
    return src.video_device() if stream == "video" else src.pose_device()
