"""The CLI as a user runs it, in a subprocess: --version, --debug, devices, simdev, record
stopped by Ctrl-C, calibrate-time, the short demo, and output into a closed pipe.

Every wait is on a condition (a line of output, samples in the file) with a generous
deadline, never on a fixed sleep.
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
import urllib.request
import xml.etree.ElementTree as ET

import pytest

import usdemo
from usdemo.errors import RecordingError
from usdemo.recording import Recording

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="signals and pipes as on POSIX")

ENV = dict(os.environ, PYTHONUNBUFFERED="1")


def usdemo_run(*args, timeout=300, **kw):
    return subprocess.run([sys.executable, "-m", "usdemo", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, env=ENV, **kw)


class Running:
    """A CLI process whose stdout lines are collected by a thread, so a test can wait on one."""

    def __init__(self, *args):
        self.proc = subprocess.Popen([sys.executable, "-m", "usdemo", *map(str, args)], stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True, env=ENV)
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def wait_for(self, condition, what, timeout=120.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            got = condition()
            if got:
                return got
            if self.proc.poll() is not None:
                self._reader.join(10)
                raise AssertionError(f"exited {self.proc.returncode} before {what}: {self.lines} {self.proc.stderr.read()}")
            time.sleep(0.05)
        raise AssertionError(f"no {what} within {timeout} s: {self.lines}")

    def line_matching(self, pattern, timeout=120.0):
        regex = re.compile(pattern)
        return self.wait_for(lambda: next((m for m in map(regex.search, list(self.lines)) if m), None),
                             f"line matching {pattern!r}", timeout)

    def interrupt(self, timeout=60.0) -> tuple[int, str]:
        self.proc.send_signal(signal.SIGINT)
        self.proc.wait(timeout)
        self._reader.join(10)
        return self.proc.returncode, self.proc.stderr.read()

    def kill(self):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(30)
        for stream in (self.proc.stdout, self.proc.stderr):
            stream.close()


@pytest.fixture(scope="module")
def small_recording(tmp_path_factory):
    from usdemo.cli import main

    path = tmp_path_factory.mktemp("cli") / "small.h5"
    assert main(["simulate", str(path), "--seconds", "2", "--size", "96x72"]) == 0
    return path


def test_version_is_the_package_version():
    out = usdemo_run("--version")
    assert out.returncode == 0 and out.stdout.strip() == f"usdemo {usdemo.__version__}"


def test_debug_shows_the_traceback_a_plain_run_keeps_to_one_line(tmp_path):
    missing = tmp_path / "missing.h5"
    plain = usdemo_run("info", missing)
    assert plain.returncode == 2 and plain.stderr == f"usdemo: {missing}: no such file: check the path\n"
    debug = usdemo_run("--debug", "info", missing)
    assert debug.returncode == 1
    assert "Traceback (most recent call last)" in debug.stderr
    assert "usdemo.errors.RecordingError" in debug.stderr and "no such file" in debug.stderr


def test_devices_lists_both_kinds():
    out = usdemo_run("devices")
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("serial ports (IMU):\n")
    assert "\ncameras / capture cards (video):\n" in out.stdout


@pytest.mark.parametrize("args", [("info", "--json", "FILE"), ("info", "FILE"), ("--help",), ("devices",)])
def test_output_into_a_closed_pipe_is_no_traceback(small_recording, args):
    """`usdemo info --json x | head -c1`: the reader went away; usdemo exits quietly."""
    read_end, write_end = os.pipe()
    os.close(read_end)  # nobody reads: the first write gets EPIPE
    try:
        out = subprocess.run([sys.executable, "-m", "usdemo", *(str(small_recording) if a == "FILE" else a for a in args)],
                             stdout=write_end, stderr=subprocess.PIPE, text=True, timeout=120, env=ENV)
    finally:
        os.close(write_end)
    assert out.stderr == "" and out.returncode == 0


def _rdt_records(port: int) -> bytes:
    """Ask for 10 records over RDT as any Net F/T client does (ATI's layout, packed here by hand)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(10)
        s.sendto(struct.pack(">HHI", 0x1234, 0x0002, 10), ("127.0.0.1", port))
        chunks = b""
        while len(chunks) < 10 * 36:
            chunks += s.recv(65536)
        s.sendto(struct.pack(">HHI", 0x1234, 0x0000, 0), ("127.0.0.1", port))
    return chunks


@pytest.mark.slow
def test_simdev_ft_speaks_rdt_and_ctrl_c_exits_130():
    run = Running("simdev", "ft", "--port", "0", "--http-port", "0", "--rate", "500")
    try:
        m = run.line_matching(r"RDT on udp 127\.0\.0\.1:(\d+), calibration at (http://\S+)")
        port, url = int(m.group(1)), m.group(2)
        root = ET.fromstring(urllib.request.urlopen(url, timeout=10).read())
        assert int(root.findtext("cfgcpf")) > 0 and int(root.findtext("comrdtrate")) == 500
        records = _rdt_records(port)
        assert len(records) % 36 == 0
        rdt_seq, ft_seq, status = struct.unpack_from(">III", records)
        assert status == 0
        code, err = run.interrupt()
    finally:
        run.kill()
    assert code == 130, err
    assert "Traceback" not in err


def _frames_in(path) -> int:
    try:
        with Recording.open(path) as rec:
            return len(rec.stream("video").t_ns)
    except (RecordingError, OSError, KeyError):
        return 0


@pytest.mark.slow
def test_ctrl_c_stops_record_cleanly_with_130_then_calibrate_time(tmp_path):
    path = tmp_path / "rocking.h5"
    run = Running("record", path, "--sim-motion", "periodic", "--video-size", "160x120", "--video-fps", "30", "--quiet")
    try:
        run.line_matching(r"^recording .*rocking\.h5 from the simulated rig \(Ctrl-C stops\)$")
        run.wait_for(lambda: _frames_in(path) >= 100, "100 frames in the file", timeout=180)  # > 3 rocking periods
        code, err = run.interrupt()
    finally:
        run.kill()
    assert code == 130, err
    assert any(line.startswith("stopped (stopped by user)") for line in run.lines), run.lines
    with Recording.open(path) as rec:
        assert rec.complete  # Ctrl-C closed the file properly
        assert [e.kind for e in rec.events][-2:] == ["stop", "closed"]
        frames = len(rec.stream("video").t_ns)

    out = usdemo_run("calibrate-time", path, "--json")
    assert out.returncode == 0, out.stderr

    def strict(text):  # standard JSON: NaN is not a value
        raise ValueError(f"non-standard JSON constant {text}")

    est = json.loads(out.stdout, parse_constant=strict)
    assert est["frames"] == frames and est["poses"] > 0
    assert abs(est["lag_ms"]) < 20.0 and est["correlation"] > 0.5  # the simulated rig has no lag to find
    assert est["uncertainty_ms"] is None or est["uncertainty_ms"] >= 0


@pytest.mark.slow
def test_demo_short_variant_builds_a_study(tmp_path):
    folder = tmp_path / "demo"
    out = usdemo_run("demo", folder, "--subjects", "1", "--seconds", "2", timeout=420)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip().splitlines()[-1].startswith("usdemo demo: done in")
    names = sorted(p.name for p in (folder / "recordings").glob("*.h5"))
    assert names == ["SIM-01_demo.h5", "SIM-01_live.h5"]
    with Recording.open(folder / "recordings" / "SIM-01_live.h5") as rec:
        assert rec.complete and all(len(rec.stream(n).t_ns) > 0 for n in ("video", "imu", "ft"))
    assert list((folder / "labels").rglob("merged.csv")), "the demo merges the labels"
    assert "Traceback" not in out.stderr
