"""A rig file that mixes a real driver with simulated twins records, and says which
streams carry the phantom's truth; the Net F/T twin's netftapi2.xml reads as a box's."""

from __future__ import annotations

import json
import urllib.request
import xml.etree.ElementTree as ET

import numpy as np

from usdemo.acquire.recorder import Recorder
from usdemo.acquire.rig import load_rig
from usdemo.rig import build_rig
from usdemo.jobs import run_to_end
from usdemo.recording import Recording
from usdemo.sim import demonstrate, make_subject
from usdemo.sim.devices.netft import NetFTTwin
from usdemo.sim.devices.scan import SimulatedScan


def _scan(seconds=60.0):
    return SimulatedScan(demonstrate(make_subject(1), seconds, seed=3))


def test_twin_xml_counts_per_unit_are_integers_as_on_a_box():
    with NetFTTwin(_scan(), counts_per_force=2_000_000, counts_per_torque=3_500_000).start() as twin:
        payload = urllib.request.urlopen(twin.url, timeout=10).read()
    root = ET.fromstring(payload)
    # a client that parses with int() / atoi() must read the exact counts
    assert int(root.findtext("cfgcpf")) == 2_000_000
    assert int(root.findtext("cfgcpt")) == 3_500_000


def test_real_netft_driver_against_the_twin_next_to_sim_video_and_imu(tmp_path):
    """The lab without a capture card: a real Net F/T driver (here against the twin over
    UDP + HTTP, the box's protocol), simulated video and IMU. It records every stream;
    truth is stored for the simulated streams only, and the file names them."""
    with NetFTTwin(_scan(), rate_hz=500).start() as box:
        rig_file = tmp_path / "rig.toml"
        rig_file.write_text(
            '[rig]\nname = "mixed"\n'
            '[video]\ndriver = "sim"\nwidth = 96\nheight = 72\nfps = 20\n'
            '[imu]\ndriver = "sim"\nrate_hz = 100\n'
            f'[ft]\ndriver = "netft"\nhost = "127.0.0.1"\nudp_port = {box.udp_port}\nhttp_port = {box.http_port}\n'
            "[simulation]\nseed = 1\ndemonstration_s = 60\n"
        )
        cfg = load_rig(rig_file)
        assert not cfg.simulated
        path = tmp_path / "mixed.h5"
        with build_rig(cfg) as rig:
            assert set(rig.truth) == {"video", "imu"}
            rec = Recorder(path, rig.devices, subject="LAB-01", truth=rig.truth, preroll_s=0.3)
            status = run_to_end(rec.run(duration_s=1.5, status_interval_s=0.1))
    assert status.error == "", status.error
    assert status.stop_reason == "duration reached"
    with Recording.open(path) as r:
        assert r.complete
        truth = r.sim_truth()
        assert truth["attrs"]["truth_streams"] == ["video", "imu"]
        assert "ft" not in truth
        for name in ("video", "imu", "ft"):
            n = len(r.stream(name).t_ns)
            assert n > 0 and n == status.streams[name].written
        for name in ("video", "imu"):
            assert len(truth[name]["true_t_ns"]) == len(r.stream(name).t_ns)
            assert np.all(truth[name]["true_t_ns"] > 0)
        assert r.stream("ft").data.shape[1:] == (6,)
        assert r.attrs["rig"].count("=") == 3
    # `usdemo info` reads it like any recording
    from usdemo.recording.summary import summarize

    with Recording.open(path) as r:
        json.dumps(summarize(r), default=str)
