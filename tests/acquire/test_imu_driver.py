"""ImuSerial against its twin on a pty (and against socket:// and loop://).

The invariant checked under every fault: what the driver delivers is exactly what the
board sent for those samples, and ``dropped`` equals the board's samples in the span
that did not arrive, whatever the reason.
"""

import socket
import threading
import time
import types

import numpy as np
import pytest

from usdemo.acquire.device import Device
from usdemo.acquire.imu import ImuSerial
from usdemo.acquire.imu_protocol import encode_frame
from usdemo.errors import ConfigError, DeviceError
from usdemo.sim.devices.faults import Faults
from usdemo.sim.devices.imu import ImuTwin, run_twin
from usdemo.sim.devices.scan import SimulatedScan

pytestmark = pytest.mark.timeout(60)

WRAP_S = 2**32 / 1e6


class SwayingProbe:
    """A stand-in demonstration: the probe rocks about a tilted axis."""

    duration_s = 30.0

    def state_at(self, t_s):
        t = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
        angle = 0.4 * np.sin(2 * np.pi * 0.5 * t) + 0.1 * t
        axis = np.array([0.3, 0.5, 0.81])
        axis /= np.linalg.norm(axis)
        quat = np.concatenate([np.cos(angle / 2)[:, None], np.sin(angle / 2)[:, None] * axis], axis=1)
        n = len(t)
        return types.SimpleNamespace(quat_wxyz=quat, wrench=np.zeros((n, 6)), offset_mm=np.zeros((n, 2)))


def _scan():
    return SimulatedScan(SwayingProbe())


def _collect(dev, until, limit_s=20.0):
    got = []
    deadline = time.monotonic() + limit_s  # only a guard against hanging, never asserted
    while not until(got) and time.monotonic() < deadline:
        got += dev.read(0.05)
    return got


def _stop_and_drain(dev, got):
    dev.stop()
    return got + dev.read(0)


def _unreceived_in_span(twin, got):
    received = {twin.true_ns(s) for s in got}
    lo, hi = min(received), max(received)
    return [r for r in twin.records() if lo <= r.true_ns <= hi and r.true_ns not in received]


def _assert_generic_contract(dev, info, got):
    assert isinstance(dev, Device)
    assert info.stream == "imu" and info.shape == (4,) and info.nominal_rate_hz == 200.0
    assert info.device_clock_hz == 1e6 and info.device_clock_wrap == 2**32
    assert all(s.data.shape == info.shape for s in got)
    recv = np.array([s.recv_ns for s in got])
    assert np.all(np.diff(recv) > 0)
    seq = np.array([s.seq for s in got])
    assert np.all(np.diff(seq) > 0)
    assert all(s.true_ns is None for s in got)  # drivers never know the truth


def _assert_matches_twin(twin, got, atol):
    for s in got:
        rec = twin.truth(s)  # a KeyError here means true_ns() was not exact
        assert rec.fate in ("sent", "corrupted")
        assert s.recv_ns > rec.true_ns  # causality: received after it was acquired
        err = np.abs(s.data - rec.quat).max()
        assert err <= atol, (s.seq, s.data, rec.quat)


def test_clean_stream(tmp_path):
    with ImuTwin(_scan(), link=tmp_path / "imu") as twin:
        dev = ImuSerial(twin.port, protocol="frame")
        info = dev.open()
        assert info.source == f"serial:{twin.port}" and info.warnings == []
        dev.start()
        got = _stop_and_drain(dev, _collect(dev, lambda g: len(g) >= 80))
        dev.close()
        dev.close()
    _assert_generic_contract(dev, info, got)
    for s in got:
        np.testing.assert_array_equal(s.data, twin.truth(s).quat.astype(np.float32))
    assert np.all(np.diff([s.seq for s in got]) == 1)
    stats = dev.stats.as_dict()
    assert stats["received"] == len(got)
    assert (stats["dropped"], stats["crc_errors"], stats["reconnects"]) == (0, 0, 0)
    assert stats["connected"] is False  # closed


FAULTS = dict(
    garbage_rate=0.08,
    crc_error_rate=0.05,
    loss_rate=0.03,
    delay_min_ms=0.2,
    delay_max_ms=3.0,
    drift_ppm=80.0,
    clock_offset_s=WRAP_S - 0.6,  # the u32 microsecond clock wraps during the test
    seed=5,
)


@pytest.mark.parametrize(
    "protocol, atol",
    [("frame", 1e-7), ("frame-q30", 1e-6), ("csv", 1e-8)],
)
def test_every_fault_at_once(protocol, atol):
    with ImuTwin(_scan(), Faults(**FAULTS), protocol=protocol, csv_crc=True) as twin:
        dev = ImuSerial(twin.port, protocol="auto")
        info = dev.open()
        dev.start()
        got = _stop_and_drain(dev, _collect(dev, lambda g: len(g) >= 300))
        dev.close()
    _assert_generic_contract(dev, info, got)
    _assert_matches_twin(twin, got, atol)
    assert dev.detected_protocol == ("csv" if protocol == "csv" else "frame")
    stats = dev.stats
    assert stats.received == len(got)
    assert stats.dropped == len(_unreceived_in_span(twin, got))
    assert stats.dropped == got[-1].seq - got[0].seq + 1 - len(got)
    assert stats.dropped > 0 and stats.gaps > 0
    assert stats.crc_errors > 0 and stats.resyncs > 0
    wrapped = [s.device_t for s in got]
    assert max(wrapped) > 2**32 - 10**6 and min(wrapped) < 10**6  # the clock did wrap


def test_unplug_and_replug(tmp_path):
    faults = Faults(disconnect_at_s=0.5, reconnect_after_s=0.4, seed=2)
    scan = _scan()
    with ImuTwin(scan, faults, link=tmp_path / "imu") as twin:
        dev = ImuSerial(twin.port, protocol="frame", reconnect_interval_s=0.05)
        info = dev.open()
        dev.start()
        seen_down = []

        def back_and_streaming(g):
            seen_down.append(not dev.stats.connected)
            return dev.stats.reconnects == 1 and g and g[-1].recv_ns > scan.host_ns(1.2)

        got = _stop_and_drain(dev, _collect(dev, back_and_streaming))
        assert dev.stats.connected
        dev.close()
    _assert_generic_contract(dev, info, got)
    _assert_matches_twin(twin, got, 1e-7)
    assert twin.counts.disconnects == 1 and twin.counts.reconnects == 1
    stats = dev.stats
    assert stats.reconnects == 1
    assert "reconnected" in stats.last_error
    # The board kept running while unplugged: its counter tells exactly what was missed.
    assert stats.dropped == len(_unreceived_in_span(twin, got)) >= twin.counts.unplugged > 0
    assert dev.counters()["restarts"] == 0


def test_board_reboots_when_replugged():
    faults = Faults(disconnect_at_s=0.4, reconnect_after_s=0.3, clock_offset_s=1000.0, seed=3)
    with ImuTwin(_scan(), faults, reboot_on_reconnect=True) as twin:
        dev = ImuSerial(twin.port, protocol="auto", reconnect_interval_s=0.05)
        info = dev.open()
        dev.start()
        got = _stop_and_drain(dev, _collect(dev, lambda g: dev.counters()["restarts"] == 1 and len(g) >= 150))
        dev.close()
    _assert_generic_contract(dev, info, got)
    _assert_matches_twin(twin, got, 1e-7)
    assert dev.stats.reconnects == 1
    assert "restarted" in dev.stats.last_error
    epochs = [twin.truth(s).epoch for s in got]
    assert epochs[0] == 0 and epochs[-1] == 1
    new_boot = [s for s in got if twin.truth(s).epoch == 1]
    assert new_boot[0].device_t < 10**6  # its clock began again
    # The new boot's samples before the first that arrived are counted; the old boot's
    # last ones in flight at the unplug cannot be (no counter says how many there were).
    missing = _unreceived_in_span(twin, got)
    missing_new = [r for r in missing if r.epoch == 1]
    assert dev.stats.dropped == len(missing_new)
    last_old = max(twin.true_ns(s) for s in got if twin.truth(s).epoch == 0)
    assert all(r.true_ns > last_old for r in missing if r.epoch == 0)  # only the tail
    assert dev.stats.dropped == got[-1].seq - got[0].seq + 1 - len(got)


def test_csv_without_crc_loses_noisy_lines_but_never_guesses():
    faults = Faults(garbage_rate=0.15, seed=4)
    with ImuTwin(_scan(), faults, protocol="csv") as twin:
        dev = ImuSerial(twin.port, protocol="csv")
        dev.open()
        dev.start()
        got = _stop_and_drain(dev, _collect(dev, lambda g: len(g) >= 200))
        dev.close()
    _assert_matches_twin(twin, got, 1e-8)
    assert dev.stats.dropped == len(_unreceived_in_span(twin, got)) > 0
    assert dev.counters()["malformed_lines"] > 0


def test_board_that_reboots_soon_after_booting():
    # Clock offset 0: both boots start counter and clock from zero, 1.7 s apart. (Read
    # again only when the new boot had caught up with the old one, the two could not be
    # told apart: the old boot's 1.5 s lets the driver's reconnect be late by as much.)
    faults = Faults(disconnect_at_s=1.5, reconnect_after_s=0.2, seed=1)
    with ImuTwin(_scan(), faults, protocol="csv", reboot_on_reconnect=True) as twin:
        dev = ImuSerial(twin.port, protocol="csv", reconnect_interval_s=0.02)
        dev.open()
        dev.start()
        got = _stop_and_drain(dev, _collect(dev, lambda g: dev.counters()["restarts"] == 1 and len(g) > 100))
        dev.close()
    assert dev.counters()["restarts"] == 1
    _assert_matches_twin(twin, got, 1e-8)
    assert np.all(np.diff([s.seq for s in got]) > 0)


def test_wrong_protocol_is_reported():
    with ImuTwin(_scan(), protocol="csv") as twin:
        dev = ImuSerial(twin.port, protocol="frame")
        dev.open()
        dev.start()
        _collect(dev, lambda g: "no valid readings" in dev.stats.last_error)
        dev.close()
    assert "no valid readings" in dev.stats.last_error
    assert dev.stats.received == 0


def test_slow_consumer_overflow_is_counted():
    with ImuTwin(_scan()) as twin:
        dev = ImuSerial(twin.port, protocol="frame", max_queue_s=0.1)  # 20 samples
        dev.open()
        dev.start()
        deadline = time.monotonic() + 20
        while dev.counters()["queue_overflow"] == 0 and time.monotonic() < deadline:
            time.sleep(0.05)  # not reading
        got = _stop_and_drain(dev, [])
        dev.close()
    assert dev.counters()["queue_overflow"] > 0
    assert len(got) <= 20
    assert dev.stats.dropped == dev.counters()["queue_overflow"]
    assert "not read" in dev.stats.last_error


def test_stop_and_start_again():
    with ImuTwin(_scan()) as twin:
        dev = ImuSerial(twin.port)
        dev.open()
        assert dev.read(0.01) == []  # not started: nothing, at once
        dev.start()
        dev.start()  # already started: no second reader
        first = _stop_and_drain(dev, _collect(dev, lambda g: len(g) >= 10))
        time.sleep(0.1)
        dev.start()
        second = _stop_and_drain(dev, _collect(dev, lambda g: len(g) >= 10))
        dev.close()
    assert second[0].recv_ns > first[-1].recv_ns
    assert dev.stats.dropped == 0  # samples while stopped are not losses


def test_twin_busy_drops_when_nobody_reads():
    with ImuTwin(_scan(), rate_hz=4000, banner=False) as twin:
        deadline = time.monotonic() + 20
        while twin.counts.busy == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
    c = twin.counts
    assert c.busy > 0 and c.produced == c.sent + c.busy


# -- other transports --------------------------------------------------------------------


def _frame_server(listener, connections, per_connection):
    """A board behind a TCP bridge that hangs up after each burst; its counter runs on."""
    seq = 0
    try:
        for _ in range(connections):
            conn, _ = listener.accept()
            with conn:
                for _ in range(per_connection):
                    conn.sendall(encode_frame(seq, 5000 * seq, [1.0, 0.0, 0.0, 0.0]))
                    seq += 1
                    time.sleep(0.005)
    except OSError:
        pass  # the driver closed first: the test has what it needs
    finally:
        listener.close()


def test_boot_banner_is_kept_as_device_text():
    listener = socket.create_server(("127.0.0.1", 0))
    flushed = threading.Event()

    def serve():
        try:
            conn, _ = listener.accept()
            with conn:
                flushed.wait(30)  # after the driver's reader flushed what was waiting
                conn.sendall(b"usdemo-imu fw 1.3 ICM-20948\r\nseq,t_us,w,x,y,z\r\n")
                for k in range(20):
                    conn.sendall(b"%d,%d,1,0,0,0\n" % (k, 5000 * k))
                    time.sleep(0.005)
                time.sleep(0.5)
        except OSError:
            pass
        finally:
            listener.close()

    server = threading.Thread(target=serve, daemon=True)
    server.start()
    dev = ImuSerial(f"socket://127.0.0.1:{listener.getsockname()[1]}", protocol="auto")
    dev.open()
    reset = dev._serial.reset_input_buffer  # the reader drops stale bytes first: send after that, not after a guess

    def reset_then_tell():
        reset()
        flushed.set()

    dev._serial.reset_input_buffer = reset_then_tell
    dev.start()
    got = _stop_and_drain(dev, _collect(dev, lambda g: len(g) >= 20))
    dev.close()
    server.join(10)
    assert len(got) == 20 and dev.detected_protocol == "csv"
    assert dev.device_text == ["usdemo-imu fw 1.3 ICM-20948", "seq,t_us,w,x,y,z"]
    assert dev.counters()["text_lines"] == 2


def test_socket_url_and_reconnect_after_the_peer_hangs_up():
    listener = socket.create_server(("127.0.0.1", 0))
    port = listener.getsockname()[1]
    server = threading.Thread(target=_frame_server, args=(listener, 2, 40), daemon=True)
    server.start()
    dev = ImuSerial(f"socket://127.0.0.1:{port}", protocol="frame", reconnect_interval_s=0.05)
    dev.open()
    dev.start()
    got = _stop_and_drain(dev, _collect(dev, lambda g: g and g[-1].seq >= 70))
    dev.close()
    server.join(10)
    assert dev.stats.reconnects == 1
    assert got[-1].seq >= 70
    assert dev.stats.dropped == got[-1].seq - got[0].seq + 1 - len(got)


def test_loop_url_silence_is_reported():
    dev = ImuSerial("loop://", silence_s=0.1)
    info = dev.open()
    assert info.source == "serial:loop://"
    dev.start()
    _collect(dev, lambda g: "no data" in dev.stats.last_error)
    dev.close()
    assert "no data from the IMU" in dev.stats.last_error


# -- errors a user can cause ---------------------------------------------------------------


def test_missing_port_is_a_device_error(tmp_path):
    dev = ImuSerial(str(tmp_path / "ttyACM9"))
    with pytest.raises(DeviceError, match="cannot open the IMU port") as e:
        dev.open()
    assert "\n" not in str(e.value)
    with pytest.raises(DeviceError, match="open"):
        dev.start()
    dev.close()


@pytest.mark.parametrize(
    "kwargs, match",
    [({"protocol": "json"}, "protocol"), ({"nominal_rate_hz": 0}, "rate"), ({"baudrate": -1}, "baud")],
)
def test_bad_settings_are_config_errors(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        ImuSerial("loop://", **kwargs)


def test_bad_url_is_a_device_error():
    with pytest.raises(DeviceError, match="cannot open"):
        ImuSerial("nosuchscheme://x").open()


def test_low_baud_rate_warns():
    dev = ImuSerial("loop://", baudrate=9600, protocol="frame")
    (warning,) = dev.open().warnings
    assert "9600 baud" in warning
    dev.close()


def test_twin_settings_are_checked(tmp_path):
    with pytest.raises(ConfigError, match="protocol"):
        ImuTwin(_scan(), protocol="json")
    taken = tmp_path / "file"
    taken.write_text("")
    with pytest.raises(ConfigError, match="not a symlink"):
        ImuTwin(_scan(), link=taken)
    with pytest.raises(ConfigError, match="does not exist"):
        ImuTwin(_scan(), link=tmp_path / "no" / "imu")


def test_run_twin_until_stopped(tmp_path):
    stop, lines, result = threading.Event(), [], []
    link = str(tmp_path / "imu")
    t = threading.Thread(target=lambda: result.append(run_twin(_scan(), stop, link=link, out=lines.append)))
    t.start()
    deadline = time.monotonic() + 20
    while not lines and time.monotonic() < deadline:
        time.sleep(0.02)
    assert link in lines[0]
    dev = ImuSerial(link)
    dev.open()
    dev.start()
    got = _stop_and_drain(dev, _collect(dev, lambda g: len(g) >= 5))
    dev.close()
    stop.set()
    t.join(10)
    assert len(got) >= 5
    assert result[0].produced >= 5 and "stopped" in lines[-1]


def test_a_reader_bug_surfaces_in_read(monkeypatch):
    def broken(self, data):
        raise RuntimeError("parser bug")

    monkeypatch.setattr("usdemo.acquire.imu_protocol.FrameParser.feed", broken)
    with ImuTwin(_scan()) as twin:
        dev = ImuSerial(twin.port, protocol="frame")
        dev.open()
        dev.start()
        with pytest.raises(DeviceError, match="parser bug"):
            _collect(dev, lambda g: False)
        dev.close()
    assert not dev.stats.connected and "parser bug" in dev.stats.last_error


def test_a_twin_failure_is_not_silent():
    class Broken(SwayingProbe):
        def state_at(self, t_s):
            raise ValueError("phantom bug")

    twin = ImuTwin(SimulatedScan(Broken())).start()
    deadline = time.monotonic() + 20
    while twin.error is None and time.monotonic() < deadline:
        time.sleep(0.02)
    with pytest.raises(RuntimeError, match="phantom bug"):
        twin.close()


def test_with_the_phantoms_demonstration():
    from usdemo.sim import demonstrate, make_subject

    demo = demonstrate(make_subject(1), 5.0, seed=0)
    scan = SimulatedScan(demo)
    faults = Faults(delay_min_ms=0.5, delay_max_ms=2.0, drift_ppm=-40.0, clock_offset_s=3.0, seed=9)
    with ImuTwin(scan, faults, protocol="frame-q30") as twin:
        dev = ImuSerial(twin.port, protocol="frame")
        dev.open()
        dev.start()
        got = _stop_and_drain(dev, _collect(dev, lambda g: len(g) >= 60))
        dev.close()
    # The pose at each sample's true time is the pose the driver delivered.
    true_t = scan.scan_time_s(np.array([twin.true_ns(s) for s in got]))
    expected = demo.state_at(true_t).quat_wxyz
    np.testing.assert_allclose(np.array([s.data for s in got]), expected, atol=1e-6)
    assert dev.stats.dropped == 0
