"""The Net F/T driver against its twin on loopback: every fault, counted exactly.

Counters are checked against the twin's ledger (what it put on the wire, in order):
loopback delivers datagrams in the order they were sent, so the driver has seen a
prefix of the ledger, and set arithmetic on that prefix gives the exact expected
counts. Waits poll a condition with a generous deadline; nothing asserts on speed.
Where an exact count of resyncs or reconnects is asserted, the driver's silence timeout
(restart_after_s) is long enough that only a thread stalled for most of a second, not a
busy machine's usual scheduling delays, could start a spurious one.
"""

from __future__ import annotations

import collections
import contextlib
import socket
import struct
import threading
import time
import urllib.error
import urllib.request

import numpy as np
import pytest

from usdemo.acquire.device import DeviceInfo
from usdemo.acquire.netft import NetFT, NetFTSample
from usdemo.acquire.netft_config import ProbeFrame, parse_netftapi2
from usdemo.errors import ConfigError, DeviceError
from usdemo.sim.devices.faults import Faults
from usdemo.sim.devices.netft import NetFTTwin, run_twin
from usdemo.sim.devices.scan import SimulatedScan

pytestmark = pytest.mark.timeout(60)

ProbeState = collections.namedtuple("ProbeState", "quat_wxyz wrench offset_mm")


class Trajectory:
    """Stand-in for usdemo.sim's Demonstration: a smooth wrench with a known formula."""

    duration_s = 60.0

    def __init__(self, wrench=None):
        self.constant = None if wrench is None else np.asarray(wrench, dtype=np.float64)

    def state_at(self, t):
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        if self.constant is not None:
            w = np.tile(self.constant, (len(t), 1))
        else:
            w = np.stack([3 * np.sin(t), 2 * np.cos(t), 5 + t, 0.1 * np.sin(2 * t), 0.2 + 0 * t, -0.05 * t], axis=1)
        return ProbeState(np.tile([1.0, 0, 0, 0], (len(t), 1)), w, np.zeros((len(t), 2)))


def truth(twin, samples):
    """The probe-frame wrench at each sample's true acquisition time."""
    t = twin.scan.scan_time_s(np.array([twin.true_ns(s) for s in samples]))
    return twin.scan.demonstration.state_at(t).wrench


def wait_for(condition, timeout=30.0, dev=None, into=None):
    """Poll (reading the device, if given) until condition() holds; False on timeout."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if dev is not None:
            got = dev.read(0.02)
            if into is not None:
                into.extend(got)
        else:
            time.sleep(0.01)
        if condition():
            return True
    return False


@contextlib.contextmanager
def rig(faults=None, trajectory=None, twin_kw=None, **driver_kw):
    scan = SimulatedScan(trajectory or Trajectory())
    with NetFTTwin(scan, faults, **(twin_kw or {})) as twin:
        dev = NetFT("127.0.0.1", udp_port=twin.udp_port, http_port=twin.http_port, **driver_kw)
        try:
            yield twin, dev
        finally:
            dev.close()


def expected_counters(twin, addr, n_datagrams):
    """Counters by set arithmetic over the ledger prefix the driver has seen (one stream)."""
    sent = [e for e in twin.ledger if e.addr == addr and e.kind != "lost"][:n_datagrams]
    seen, hi, dup, late, junk = set(), 0, 0, 0, 0
    for entry in sent:
        junk += entry.kind == "junk"
        for s in entry.rdt:
            if s in seen:
                dup += 1
                continue
            late += s < hi
            seen.add(s)
            hi = max(hi, s)
    missing = sorted(set(range(1, hi + 1)) - seen)
    gaps = sum(1 for i, m in enumerate(missing) if i == 0 or missing[i - 1] != m - 1)
    return dict(received=len(seen), dropped=len(missing), gaps=gaps, duplicates=dup, reordered=late, crc_errors=junk)


def record(dev, n):
    dev.open()
    dev.start()
    got: list = []
    assert wait_for(lambda: len(got) >= n, dev=dev, into=got)
    dev.stop()
    got += dev.read(0.01)
    return got


def offsets(twin, samples):
    """device_t minus the twin's record index: constant while the device clock is unbroken."""
    return {(s.device_t - twin.slot_of(s)[1]) % 2**32 for s in samples}


# ---- the contract every device keeps ------------------------------------------------


def test_generic_device_contract():
    with rig() as (twin, dev):
        info = dev.open()
        assert isinstance(info, DeviceInfo)
        assert (info.stream, info.shape, info.nominal_rate_hz) == ("ft", (6,), 1000.0)
        assert (info.device_clock, info.device_clock_hz, info.device_clock_wrap) == ("seq_u32", 1000.0, 2**32)
        dev.start()
        got: list = []
        assert wait_for(lambda: len(got) >= 50, dev=dev, into=got)
        assert all(isinstance(s, NetFTSample) and s.data.shape == info.shape for s in got)
        recv = np.array([s.recv_ns for s in got])
        assert np.all(np.diff(recv) >= 0)  # records of one datagram share their arrival time
        assert [s.device_t for s in got] == list(range(1, len(got) + 1))
        assert all(s.true_ns is None for s in got)
        dev.stop()
        dev.close()
        dev.close()
    NetFT("127.0.0.1").close()  # never opened: still safe


@pytest.mark.parametrize("mode, per_datagram", [("realtime", 1), ("buffered", 10)])
def test_values_are_the_scan_wrench_in_si(mode, per_datagram):
    with rig(mode=mode) as (twin, dev):
        got = record(dev, 300)
        info = dev.info
        assert (info.extra["counts_per_force"], info.extra["counts_per_torque"]) == (2_000_000, 3_500_000)
        np.testing.assert_allclose(np.array([s.data for s in got]), truth(twin, got), atol=1e-6)
        sizes = {len(e.rdt) for e in twin.ledger if e.kind == "data"}
        assert sizes == {per_datagram}
        recv = np.array([s.recv_ns for s in got])
        true = np.array([twin.true_ns(s) for s in got])
        assert np.all(true <= recv)


def test_units_and_sensor_to_probe_transform():
    frame = ProbeFrame.from_config({"euler_xyz_deg": [0, 0, 90], "sign": -1})
    twin_kw = dict(force_unit="lbf", torque_unit="lbf-in", sensor_to_probe=frame)
    with rig(twin_kw=twin_kw, probe_frame=frame) as (twin, dev):
        got = record(dev, 100)
        np.testing.assert_allclose(np.array([s.data for s in got]), truth(twin, got), atol=1e-5)
    with rig(twin_kw=twin_kw) as (twin, dev):  # no transform: the sensor's own axes
        got = record(dev, 100)
        np.testing.assert_allclose(np.array([s.data for s in got]), frame.invert(truth(twin, got)), atol=1e-5)


# ---- faults, counted exactly -----------------------------------------------------------

FAULTS = {
    "loss": Faults(loss_rate=0.1, seed=1),
    "duplication": Faults(duplicate_rate=0.1, seed=2),
    "reordering": Faults(reorder_rate=0.15, seed=3),
    "junk": Faults(garbage_rate=0.1, seed=4),
    "jitter": Faults(delay_min_ms=0.0, delay_max_ms=4.0, seed=5),
    "everything": Faults(loss_rate=0.05, duplicate_rate=0.05, reorder_rate=0.05, garbage_rate=0.05, delay_max_ms=3, seed=6),
}


@pytest.mark.parametrize("mode", ["realtime", "buffered"])
@pytest.mark.parametrize("name", list(FAULTS))
def test_fault_counters_match_the_ledger(name, mode):
    with rig(FAULTS[name], twin_kw=dict(records_per_datagram=5), mode=mode, restart_after_s=30) as (twin, dev):
        got = record(dev, 400)
        health = dev.health()
        expected = expected_counters(twin, dev.local_address, health["datagrams"])
        assert {k: health[k] for k in expected} == expected
        device_t = [s.device_t for s in got]
        assert len(set(device_t)) == len(device_t) == health["received"]
        assert len(offsets(twin, got)) == 1
        np.testing.assert_allclose(np.array([s.data for s in got]), truth(twin, got), atol=1e-6)


def test_sustains_7000_records_per_second_buffered():
    with rig(twin_kw=dict(rate_hz=7000, records_per_datagram=7), restart_after_s=30) as (twin, dev):
        got = record(dev, 3500)
        health = dev.health()
        assert health["dropped"] == 0 and health["duplicates"] == 0
        assert expected_counters(twin, dev.local_address, health["datagrams"])["received"] == health["received"]
        assert {len(e.rdt) for e in twin.ledger if e.kind == "data"} == {7}
        assert dev.info.nominal_rate_hz == 7000.0 and dev.info.extra["internal_rate_hz"] == 7000.0
        assert len(offsets(twin, got)) == 1


def test_device_clock_drift_offset_and_counter_wrap():
    # The box has been up 7.1 days: ft_sequence wraps at 2^32 during the test; its clock runs 200 ppm fast.
    faults = Faults(clock_offset_s=(2**32 - 2000) / 7000, drift_ppm=200.0)
    with rig(faults) as (twin, dev):
        got = record(dev, 600)
        ft = np.array([s.ft_sequence for s in got])
        assert ft.max() > 2**32 - 3000 and ft.min() < 3000
        true = np.array([twin.true_ns(s) for s in got])
        device_t = np.array([s.device_t for s in got])
        assert np.all(np.diff(device_t) == 1)
        np.testing.assert_allclose(np.diff(true), 1e9 / (1000 * (1 + 200e-6)), atol=1.0)
        assert np.all(true <= np.array([s.recv_ns for s in got]))


def test_reader_that_falls_behind_is_reported_not_silent():
    with rig(twin_kw=dict(rate_hz=7000, records_per_datagram=7), max_pending_s=1e-6, restart_after_s=30) as (twin, dev):
        dev.open()
        dev.start()
        assert wait_for(lambda: dev.health()["received"] >= 2500)
        got = dev.read(0.0)
        health = dev.health()
        assert len(got) <= 1000
        assert health["overflowed"] > 0 and health["dropped"] >= health["overflowed"]
        assert "not keeping up" in health["last_error"]


# ---- start, stop, bias, ownership ------------------------------------------------------


def test_lost_start_is_resent():
    with rig(twin_kw=dict(lose_commands=1), restart_after_s=1.0) as (twin, dev):
        got = record(dev, 50)
        health = dev.health()
        assert health["resyncs"] >= 1 and health["reconnects"] == 0
        assert health["dropped"] == 0 and health["streams"] == 1
        assert got[0].device_t == 1


def test_stop_is_sent_on_close_and_the_stream_ends():
    with rig() as (twin, dev):
        record(dev, 20)
        addr = dev.local_address
        dev.close()
        stops = [c for c in twin.commands if c[0] == 0x0000 and c[2] == addr]
        assert len(stops) >= 1
        assert twin.client is None


def test_restart_after_stop_keeps_one_device_clock():
    with rig() as (twin, dev):
        first = record(dev, 100)
        time.sleep(0.05)
        dev.start()
        second: list = []
        assert wait_for(lambda: len(second) >= 100, dev=dev, into=second)
        dev.stop()
        assert second[0].seq <= 3  # the box restarted rdt_sequence...
        assert second[0].device_t > first[-1].device_t + 40  # ...the device clock did not
        assert len(offsets(twin, first + second)) == 1
        assert dev.health()["streams"] == 2


def test_bias_zeroes_the_readings():
    wrench = [1.5, -2.0, 30.0, 0.1, 0.2, -0.3]
    with rig(trajectory=Trajectory(wrench)) as (twin, dev):
        before = record(dev, 20)
        np.testing.assert_allclose(before[-1].data, wrench, atol=1e-6)
        dev.start()
        dev.bias()
        got: list = []
        assert wait_for(lambda: got and np.abs(got[-1].data).max() < 1e-6, dev=dev, into=got)
        after: list = []
        assert wait_for(lambda: len(after) >= 20, dev=dev, into=after)
        assert np.abs(np.array([s.data for s in after])).max() < 1e-6
        assert any(c[0] == 0x0042 for c in twin.commands)


def test_only_one_client_gets_the_stream():
    with rig(restart_after_s=1.0) as (twin, dev):
        record(dev, 20)
        dev.start()
        assert wait_for(lambda: twin.client == dev.local_address, dev=dev)
        other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        other.bind(("127.0.0.1", 0))
        other.settimeout(5.0)
        try:
            other.sendto(struct.pack(">HHI", 0x1234, 2, 0), (twin.host, twin.udp_port))
            other.recv(2048)
            # the box streamed to the other client (its ledger says so, whoever holds it now)
            mine = other.getsockname()
            assert wait_for(lambda: any(e.addr == mine and e.kind == "data" for e in twin.ledger))
            # The driver hears nothing, resends its start and takes the stream back.
            assert wait_for(lambda: twin.client == dev.local_address, dev=dev)
            assert dev.health()["resyncs"] >= 1
        finally:
            other.close()


def test_status_words_reach_last_error_with_severity():
    with rig() as (twin, dev):
        dev.open()
        dev.start()
        got: list = []
        twin.status = 0x80010000
        assert wait_for(lambda: dev.stats.last_error.startswith("warning:"), dev=dev, into=got)
        assert "monitor condition" in dev.stats.last_error
        twin.status = 0x80020000
        assert wait_for(lambda: dev.stats.last_error.startswith("error:"), dev=dev, into=got)
        assert "saturation" in dev.stats.last_error
        twin.status = 0
        assert wait_for(lambda: dev.stats.last_error == "", dev=dev, into=got)
        health = dev.health()
        assert health["status_warnings"] > 0 and health["status_errors"] > 0
        assert {s.status for s in got} >= {0x80010000, 0x80020000, 0}


def test_saturated_counts_are_flagged():
    # 1200 N at 2e6 counts/N does not fit an int32: the box clips and sets the saturation bit.
    with rig(trajectory=Trajectory([0, 0, 1200.0, 0, 0, 0])) as (twin, dev):
        got = record(dev, 20)
        assert all(s.status == 0x80020000 for s in got)
        assert dev.stats.last_error.startswith("error:") and "saturation" in dev.stats.last_error


# ---- the box going away ----------------------------------------------------------------


OUTAGE_AT_S, OUTAGE_S, SILENCE_S = 0.4, 1.5, 0.6  # the silence timeout well inside the outage


def run_through_outage(mode):
    faults = Faults(disconnect_at_s=OUTAGE_AT_S, reconnect_after_s=OUTAGE_S)
    with rig(faults, twin_kw=dict(disconnect_mode=mode), restart_after_s=SILENCE_S) as (twin, dev):
        dev.open()
        dev.start()
        got: list = []
        disconnected = []
        down_ns = twin.scan.t0_ns + int(OUTAGE_AT_S * 1e9)
        back_ns = down_ns + int(OUTAGE_S * 1e9)

        def seen_back():
            if not dev.stats.connected and time.monotonic_ns() > down_ns + 50_000_000:
                disconnected.append(dev.stats.last_error)
            return got and got[-1].recv_ns > back_ns + 200_000_000

        assert wait_for(seen_back, dev=dev, into=got)
        dev.stop()
        got += dev.read(0.01)
        return twin, dev, got, disconnected


def test_box_unreachable_then_back():
    twin, dev, got, disconnected = run_through_outage("unreachable")
    health = dev.health()
    assert disconnected and "no data from Net F/T" in disconnected[0]
    assert health["reconnects"] == 1 and health["resyncs"] >= 1 and health["rebases"] == 0
    assert len(offsets(twin, got)) == 1  # one unbroken device clock through the outage
    device_t = [s.device_t for s in got]
    assert health["dropped"] == max(device_t) - len(set(device_t)) > 300
    assert health["connected"] is False and health["last_error"] == ""


def test_box_reboots_then_streams_again():
    twin, dev, got, disconnected = run_through_outage("reboot")
    health = dev.health()
    assert disconnected
    assert health["reconnects"] == 1 and health["rebases"] == 1 and health["streams"] == 2
    assert "restarted" in health["last_error"]
    boots = np.array([twin.slot_of(s)[0] for s in got])
    assert set(boots) == {0, 1}
    # Within a power-up the device clock is exact; across the reboot it is re-anchored on
    # host time, so device_t still maps to the true time closely (bounded loosely: load).
    device_t = np.array([s.device_t for s in got], dtype=np.float64)
    true = np.array([twin.true_ns(s) for s in got], dtype=np.float64)
    for boot in (0, 1):
        assert len(offsets(twin, [s for s, b in zip(got, boots) if b == boot])) == 1
    residual = true - (true[0] + (device_t - device_t[0]) * 1e6)
    assert np.abs(residual[boots == 1]).max() < 0.5e9


# ---- calibration over HTTP -------------------------------------------------------------


def _closed_port():
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_twin_serves_netftapi2_and_nothing_else():
    with NetFTTwin(SimulatedScan(Trajectory())) as twin:
        with urllib.request.urlopen(twin.url, timeout=5) as response:
            cal = parse_netftapi2(response.read())
        assert (cal.counts_per_force, cal.counts_per_torque) == (2_000_000, 3_500_000)
        assert (cal.rate_hz, cal.internal_rate_hz, cal.buffer_size) == (1000, 7000, 10)
        with pytest.raises(urllib.error.HTTPError, match="404"):
            urllib.request.urlopen(twin.url.replace("netftapi2.xml", "other.xml"), timeout=5)


def test_without_calibration_the_user_must_give_counts():
    with NetFTTwin(SimulatedScan(Trajectory())) as twin:
        dev = NetFT("127.0.0.1", udp_port=twin.udp_port, http_port=_closed_port(), http_timeout_s=1)
        with pytest.raises(DeviceError, match="counts_per_force") as info:
            dev.open()
        assert "\n" not in str(info.value)
        dev.close()


def test_user_counts_are_used_when_the_box_cannot_be_asked():
    with NetFTTwin(SimulatedScan(Trajectory())).start() as twin:
        dev = NetFT(
            "127.0.0.1",
            udp_port=twin.udp_port,
            http_port=_closed_port(),
            counts_per_force=2_000_000,
            counts_per_torque=3_500_000,
            rate_hz=1000,
            torque_unit="Nm",
        )
        try:
            got = record(dev, 50)
            assert dev.info.extra["calibration_source"] == "user"
            assert any("not read from the box" in w for w in dev.info.warnings)
            np.testing.assert_allclose(np.array([s.data for s in got]), truth(twin, got), atol=1e-6)
        finally:
            dev.close()


def test_box_calibration_beats_a_placeholder_in_the_rig_file():
    with rig(counts_per_force=1_000_000, counts_per_torque=1_000_000) as (twin, dev):
        got = record(dev, 50)
        assert any("counts_per_force=1e+06 from the rig file ignored" in w for w in dev.info.warnings)
        np.testing.assert_allclose(np.array([s.data for s in got]), truth(twin, got), atol=1e-6)


def test_unreachable_box_fails_http_too():
    faults = Faults(disconnect_at_s=0.0, reconnect_after_s=30.0)
    with NetFTTwin(SimulatedScan(Trajectory()), faults) as twin:
        dev = NetFT("127.0.0.1", udp_port=twin.udp_port, http_port=twin.http_port, http_timeout_s=1)
        with pytest.raises(DeviceError, match="cannot read"):
            dev.open()


def test_bad_driver_settings_are_config_errors():
    with pytest.raises(ConfigError, match="mode must be .realtime. or .buffered."):
        NetFT("127.0.0.1", mode="fast")
    with pytest.raises(ConfigError, match="restart_after_s must be positive"):
        NetFT("127.0.0.1", restart_after_s=0)
    dev = NetFT("127.0.0.1")
    for call in (dev.start, dev.read, dev.bias):
        with pytest.raises(DeviceError, match="not open"):
            call()
    with pytest.raises(DeviceError, match="cannot resolve"):
        NetFT("no-such-host.invalid", counts_per_force=1, counts_per_torque=1, rate_hz=1, http_timeout_s=0.5).open()


# ---- other clients and the standalone twin -------------------------------------------


def test_a_plain_realtime_client_like_pypi_netft_works():
    with NetFTTwin(SimulatedScan(Trajectory())) as twin:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.settimeout(5.0)
        try:
            sock.sendto(struct.pack("!HHI", 0x1234, 2, 0), (twin.host, twin.udp_port))
            records = [struct.unpack("!IIIiiiiii", sock.recv(1024)) for _ in range(5)]
            assert [r[0] for r in records] == [1, 2, 3, 4, 5]
            sock.sendto(struct.pack("!HHI", 0x1234, 0, 0), (twin.host, twin.udp_port))
            # A finite request: exactly 25 records, then the box goes quiet.
            sock.sendto(struct.pack("!HHI", 0x1234, 2, 25), (twin.host, twin.udp_port))
            assert wait_for(lambda: twin.ledger and twin.client is None)
            sent = [e for e in twin.ledger if e.kind == "data"]
            assert [e.rdt[0] for e in sent[-25:]] == list(range(1, 26))
        finally:
            sock.close()


def test_run_twin_serves_until_stopped():
    lines: list[str] = []
    stop = threading.Event()
    scan = SimulatedScan(Trajectory())
    kwargs = dict(udp_port=0, http_port=0, out=lines.append)
    thread = threading.Thread(target=run_twin, args=(scan, stop), kwargs=kwargs, daemon=True)
    thread.start()
    try:
        assert wait_for(lambda: lines)
        words = lines[0].split()
        udp = words[words.index("udp") + 1].rstrip(",")
        url = words[words.index("at") + 1]
        dev = NetFT("127.0.0.1", udp_port=int(udp.rsplit(":", 1)[1]), http_port=int(url.split(":")[2].split("/")[0]))
        try:
            assert len(record(dev, 20)) >= 20
        finally:
            dev.close()
    finally:
        stop.set()
        thread.join(5)
    assert not thread.is_alive()



def test_the_twins_ledger_keeps_the_newest_datagrams_only(monkeypatch):
    """A twin that runs for hours inside the window keeps a bounded ledger and lag record (the newest LEDGER_SIZE)."""
    from usdemo.sim.devices import netft

    monkeypatch.setattr(netft, "LEDGER_SIZE", 20)
    with rig() as (twin, dev):
        record(dev, 400)  # 40 datagrams of 10 records at least
        assert wait_for(lambda: twin.lateness_ns().size == 20)
        assert len(twin.ledger) <= 20
