"""Rig configuration (a TOML file) and the opened rig it describes.

A rig file names one device per stream and its settings; docs/rig.md shows the paper's
rig. :func:`usdemo.rig.build_rig`, above this package and usdemo.sim, turns a config into
a :class:`Rig` of real drivers or simulated twins; nothing here knows the simulation.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import Any, Callable

from usdemo.acquire.device import Device, Sample
from usdemo.errors import ConfigError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

DRIVERS = {
    "video": ("uvc", "file", "igtl", "sim"),
    "imu": ("serial", "igtl", "sim"),
    "ft": ("netft", "sim"),
}


@dataclasses.dataclass
class RigConfig:
    name: str = "simulated rig"
    devices: dict[str, dict[str, Any]] = dataclasses.field(default_factory=dict)
    calibration: dict[str, float] = dataclasses.field(default_factory=dict)  # e.g. video_lag_ms
    simulation: dict[str, Any] = dataclasses.field(default_factory=dict)
    path: Path | None = None

    @property
    def simulated(self) -> bool:
        return all(d.get("driver") == "sim" for d in self.devices.values())

    def lag_ms(self) -> dict[str, float]:
        """Per-stream temporal calibration (ms to subtract from each stream's times)."""
        return {s: float(self.calibration[f"{s}_lag_ms"]) for s in DRIVERS if f"{s}_lag_ms" in self.calibration}


def load_rig(path: str | Path) -> RigConfig:
    """Read and check a rig TOML file; a ConfigError names the file and the problem."""
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{path}: rig file not found; see docs/rig.md for an example") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc}); fix the file (docs/rig.md)") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read the rig file ({exc})") from None
    cfg = RigConfig(name=str(raw.get("rig", {}).get("name", path.stem)), path=path)
    unknown = set(raw) - {"rig", "calibration", "simulation", *DRIVERS}
    if unknown:
        raise ConfigError(f"{path}: unknown section(s) {', '.join(sorted(unknown))}; known: rig, video, imu, ft, calibration, simulation")
    for stream, drivers in DRIVERS.items():
        if stream not in raw:
            continue
        section = dict(raw[stream])
        driver = section.get("driver")
        if driver not in drivers:
            raise ConfigError(f"{path}: [{stream}] driver must be one of {', '.join(drivers)}, not {driver!r}")
        cfg.devices[stream] = section
    if not cfg.devices:
        raise ConfigError(f"{path}: no device sections ([video], [imu], [ft]); see docs/rig.md")
    for key, value in raw.get("calibration", {}).items():
        if not isinstance(value, (int, float)):
            raise ConfigError(f"{path}: [calibration] {key} must be a number, not {value!r}")
        cfg.calibration[key] = float(value)
    cfg.simulation = dict(raw.get("simulation", {}))
    return cfg


def simulated_config(video_size=(640, 480), video_fps=60.0, imu_hz=200.0, ft_hz=1000.0, **simulation) -> RigConfig:
    """The default rig: every device simulated, at the paper's rates."""
    return RigConfig(
        name="simulated rig",
        devices={
            "video": {"driver": "sim", "width": video_size[0], "height": video_size[1], "fps": video_fps},
            "imu": {"driver": "sim", "rate_hz": imu_hz},
            "ft": {"driver": "sim", "rate_hz": ft_hz},
        },
        simulation=simulation,
    )


@dataclasses.dataclass
class Rig:
    """Opened-for-use devices (not yet ``open()``ed: the recorder does that) and their twins."""

    config: RigConfig
    devices: dict[str, Device]
    truth: dict[str, Callable[[Sample], int]] = dataclasses.field(default_factory=dict)
    twins: list[Any] = dataclasses.field(default_factory=list)
    scan: Any = None
    roi: tuple[int, int, int, int] | None = None  # recorded part of the video frame (x, y, w, h)
    _tmp: Any = None
    _igtl_sources: dict = dataclasses.field(default_factory=dict)  # (host, port) -> one shared connection

    def close(self) -> None:
        for dev in self.devices.values():
            try:
                dev.close()
            except Exception:
                pass
        for twin in self.twins:
            try:
                twin.close()
            except Exception:
                pass
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def __enter__(self) -> "Rig":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
