"""Rig files: valid ones load, bad ones give one clear line naming the problem."""

from __future__ import annotations

import pytest

from usdemo.rig import build_rig, load_rig, simulated_config
from usdemo.errors import ConfigError

PAPER_RIG = '''
[rig]
name = "Deng 2021"

[video]
driver = "uvc"
device = 0
fourcc = "MJPG"
width = 1920
height = 1080
fps = 60
roi = [420, 90, 1080, 900]

[imu]
driver = "serial"
port = "/dev/ttyACM0"
baudrate = 921600
rate_hz = 200

[ft]
driver = "netft"
host = "192.168.1.1"
mode = "buffered"

[calibration]
video_lag_ms = 59.8
'''


def test_paper_rig_loads(tmp_path):
    path = tmp_path / "rig.toml"
    path.write_text(PAPER_RIG)
    cfg = load_rig(path)
    assert cfg.name == "Deng 2021"
    assert set(cfg.devices) == {"video", "imu", "ft"}
    assert cfg.lag_ms() == {"video": 59.8}
    assert not cfg.simulated


def test_docs_rig_example_loads():
    from pathlib import Path

    cfg = load_rig(Path(__file__).parents[2] / "docs" / "rig-paper.toml")
    assert set(cfg.devices) == {"video", "imu", "ft"}


@pytest.mark.parametrize(
    "text, message",
    [
        ("[video\n", "not valid TOML"),
        ("[rig]\nname='x'\n", "no device sections"),
        ("[imu]\ndriver = 'bluetooth'\n", "driver must be one of"),
        ("[camera]\ndriver = 'uvc'\n", "unknown section"),
        ("[imu]\ndriver = 'sim'\n[calibration]\nvideo_lag_ms = 'soon'\n", "must be a number"),
    ],
)
def test_bad_rig_files(tmp_path, text, message):
    path = tmp_path / "rig.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=message) as err:
        load_rig(path)
    assert "\n" not in str(err.value)
    assert str(path) in str(err.value)


def test_missing_rig_file(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_rig(tmp_path / "nope.toml")


def test_unknown_device_setting_is_refused():
    cfg = simulated_config()
    cfg.devices["imu"]["baud"] = 9600
    with pytest.raises(ConfigError, match="unknown setting"):
        build_rig(cfg)


def test_serial_needs_a_port(tmp_path):
    path = tmp_path / "rig.toml"
    path.write_text("[imu]\ndriver = 'serial'\n")
    with pytest.raises(ConfigError, match="needs port"):
        build_rig(load_rig(path))
