"""Net F/T protocol, sequence accounting and calibration, without sockets."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from usdemo.acquire.device import DeviceStats
from usdemo.acquire.netft_config import (
    NetFTCalibration,
    ProbeFrame,
    force_scale,
    load_calibration_file,
    parse_netftapi2,
    torque_scale,
)
from usdemo.acquire.netft_protocol import (
    CMD_START_BUFFERED,
    MalformedDatagram,
    decode_status,
    pack_records,
    pack_request,
    parse_datagram,
    seq_delta,
    unpack_request,
)
from usdemo.acquire.netft_sequence import RdtSequencer
from usdemo.errors import ConfigError, DeviceError

# ---- protocol ------------------------------------------------------------------------


def test_request_bytes_match_the_ati_layout():
    assert pack_request(0x0002) == b"\x12\x34\x00\x02\x00\x00\x00\x00"
    assert pack_request(0x0042, 7) == b"\x12\x34\x00\x42\x00\x00\x00\x07"
    assert unpack_request(pack_request(CMD_START_BUFFERED, 40)) == (CMD_START_BUFFERED, 40)
    with pytest.raises(ValueError, match="header must be 0x1234"):
        unpack_request(b"\x12\x35\x00\x02\x00\x00\x00\x00")
    with pytest.raises(ValueError, match="must be 8 bytes"):
        unpack_request(b"\x12\x34\x00\x02")


@pytest.mark.parametrize("n", [1, 7, 40])
def test_records_round_trip_through_the_struct_layout(n):
    rng = np.random.default_rng(n)
    counts = rng.integers(-(2**31), 2**31, size=(n, 6))
    rdt = np.arange(2**32 - 3, 2**32 - 3 + n) % 2**32
    payload = pack_records(rdt, rdt * 7, 0x80010000, counts)
    assert len(payload) == 36 * n
    first = struct.unpack(">III6i", payload[:36])
    assert first[:3] == (rdt[0], (rdt[0] * 7) % 2**32, 0x80010000)
    assert first[3:] == tuple(counts[0])
    records = parse_datagram(payload)
    assert records["rdt_sequence"].tolist() == rdt.tolist()
    np.testing.assert_array_equal(records["counts"], counts)


@pytest.mark.parametrize("size", [0, 1, 35, 37, 36 * 2 + 1, 36 * 41])
def test_malformed_datagrams_are_rejected(size):
    with pytest.raises(MalformedDatagram, match=r"^RDT datagram (of \d+ bytes is not a whole number|holds 41 records)"):
        parse_datagram(bytes(size))


def test_seq_delta_wraps_at_2_32():
    assert seq_delta(5, 3) == 2
    assert seq_delta(3, 5) == -2
    assert seq_delta(1, 2**32 - 1) == 2
    assert seq_delta(2**32 - 1, 1) == -2
    assert seq_delta(7, 7) == 0


def test_status_words_decode_to_named_flags_and_severity():
    assert decode_status(0).severity == "ok" and decode_status(0).message == ""
    warning = decode_status(0x80010000)
    assert warning.severity == "warning"
    assert warning.flags == ("error summary", "monitor condition")
    assert warning.message.startswith("warning: Net F/T status 0x80010000")
    saturated = decode_status(0x80020000)
    assert saturated.severity == "error" and "saturation or A/D error" in saturated.flags
    assert "reduce the load" in saturated.message
    assert decode_status(0x00100000).flags == ("RDT communication error",)
    assert decode_status(0x00100000).severity == "error"
    assert decode_status(0x4).flags == ("bit 2",)
    # The monitor condition together with anything else is no longer only a warning.
    assert decode_status(0x80030000).severity == "error"


# ---- sequence accounting -----------------------------------------------------------------


def oracle(arrivals):
    """Counters by set arithmetic, independent of RdtSequencer: one stream from record 1."""
    seen, hi, dup, late = set(), 0, 0, 0
    for s in arrivals:
        if s in seen:
            dup += 1
            continue
        late += s < hi
        seen.add(s)
        hi = max(hi, s)
    missing = sorted(set(range(1, hi + 1)) - seen)
    gaps = sum(1 for i, m in enumerate(missing) if i == 0 or missing[i - 1] != m - 1)
    return dict(dropped=len(missing), gaps=gaps, duplicates=dup, reordered=late, received=len(seen))


def feed(sequencer, arrivals, ratio=7, first_ft=0, recv_step_ns=1_000_000):
    out = []
    for i, s in enumerate(arrivals):
        device_t = sequencer.accept(s % 2**32, (first_ft + s * ratio) % 2**32, i * recv_step_ns)
        if device_t is not None:
            out.append(device_t)
    return out


def counters(stats):
    d = stats.as_dict()
    return {k: d[k] for k in ("dropped", "gaps", "duplicates", "reordered")}


def test_in_order_stream_is_clean():
    stats = DeviceStats()
    seqr = RdtSequencer(stats, 1000, ft_per_record=7)
    assert feed(seqr, range(1, 101)) == list(range(1, 101))
    assert counters(stats) == dict(dropped=0, gaps=0, duplicates=0, reordered=0)


@pytest.mark.parametrize(
    "arrivals",
    [
        [1, 2, 5, 6],  # a gap of 2
        [1, 2, 2, 3, 3, 3],  # duplicates
        [1, 2, 4, 3, 5],  # one swap: the gap opens and closes
        [1, 5, 3, 2, 4],  # a hole filled from the middle (it splits, then closes)
        [1, 6, 3, 3, 9, 2, 8],  # everything at once
        [3, 4, 1, 2],  # the first records arrive last
    ],
)
def test_counters_match_set_arithmetic(arrivals):
    stats = DeviceStats()
    delivered = feed(RdtSequencer(stats, 1000, ft_per_record=7), arrivals)
    expected = oracle(arrivals)
    assert counters(stats) == {k: expected[k] for k in ("dropped", "gaps", "duplicates", "reordered")}
    assert sorted(delivered) == sorted(set(arrivals))


@pytest.mark.parametrize("seed", range(5))
def test_random_loss_duplication_and_reordering(seed):
    rng = np.random.default_rng(seed)
    seqs = [s for s in range(1, 2001) if rng.random() > 0.05]
    seqs += [s for s in seqs if rng.random() < 0.03]  # duplicates, late
    arrivals = np.array(seqs)[np.argsort(np.arange(len(seqs)) + rng.normal(0, 3, len(seqs)))].tolist()
    stats = DeviceStats()
    feed(RdtSequencer(stats, 1000, ft_per_record=7), arrivals)
    expected = oracle(arrivals)
    assert counters(stats) == {k: expected[k] for k in ("dropped", "gaps", "duplicates", "reordered")}


def test_sequence_wrap_at_2_32_is_seamless():
    stats = DeviceStats()
    seqr = RdtSequencer(stats, 1000, ft_per_record=1)
    start = 2**32 - 5
    # Prime the stream as if it had run for 2^32 - 6 records, then cross the wrap.
    seqr.accept(1, 0, 0)
    seqr._last_raw, seqr._last_u, seqr._last_ft, seqr._ft_u = start - 1, start - 1, start - 1, start - 1
    out = [seqr.accept(s % 2**32, s % 2**32, 0) for s in range(start, start + 10) if s != start + 6]
    assert out == [s % 2**32 for s in range(start, start + 10) if s != start + 6]
    assert counters(stats) == dict(dropped=1, gaps=1, duplicates=0, reordered=0)


def test_restart_is_bridged_exactly_by_ft_sequence():
    stats = DeviceStats()
    seqr = RdtSequencer(stats, 1000, ft_per_record=7)
    for k in range(1, 501):
        seqr.accept(k, 7 * k, k * 1_000_000)
    seqr.expect_restart()
    # The box restarts rdt_sequence at 1; 300 record periods passed; records 1-2 lost.
    k0 = 500 + 300
    out = [seqr.accept(s, 7 * (k0 + s - 1), (k0 + s) * 1_000_000) for s in range(3, 10)]
    assert out == [k0 + s - 1 for s in range(3, 10)]
    assert seqr.streams == 2 and seqr.rebases == 0
    assert counters(stats)["dropped"] == (k0 + 2 - 1) - 500  # every device_t never delivered


def test_unannounced_restart_is_recognised():
    stats = DeviceStats()
    seqr = RdtSequencer(stats, 1000, ft_per_record=7)
    for k in range(1, 2001):
        seqr.accept(k, 7 * k, k * 1_000_000)
    assert seqr.accept(1, 7 * 2100, 2100 * 1_000_000) == 2100
    assert seqr.streams == 2


def test_stale_record_of_the_old_stream_is_not_taken_for_new_data():
    stats = DeviceStats()
    seqr = RdtSequencer(stats, 1000, ft_per_record=7)
    for k in range(1, 1001):
        seqr.accept(k, 7 * k, k * 1_000_000)
    seqr.expect_restart()
    assert seqr.accept(1, 7 * 1200, 1_200_000_000) == 1200
    assert seqr.accept(2, 7 * 1201, 1_201_000_000) == 1201
    assert seqr.accept(999, 7 * 999, 1_201_000_000) is None  # far ahead in rdt, behind in ft
    assert seqr.accept(1, 7 * 1, 1_201_000_000) is None  # the old record 1, not a duplicate of the new one
    assert seqr.stale == 2 and stats.duplicates == 0
    assert seqr.accept(3, 7 * 1202, 1_202_000_000) == 1202


def test_reboot_falls_back_to_host_time_and_says_so():
    stats = DeviceStats()
    seqr = RdtSequencer(stats, 1000, ft_per_record=7)
    for k in range(1, 1001):
        seqr.accept(k, 10**6 + 7 * k, k * 1_000_000)
    seqr.expect_restart()
    # The box was off for 2 s; its sample counter restarted near 0.
    device_t = seqr.accept(1, 50, 3_000_000_000)
    assert device_t == 3000
    assert seqr.rebases == 1


def test_first_records_lost_are_counted():
    stats = DeviceStats()
    assert feed(RdtSequencer(stats, 1000), [4, 5, 6]) == [4, 5, 6]
    assert counters(stats) == dict(dropped=3, gaps=1, duplicates=0, reordered=0)


def test_too_late_to_place_is_counted_not_delivered():
    stats = DeviceStats()
    seqr = RdtSequencer(stats, 1000, ft_per_record=1, window=64)
    feed(seqr, list(range(1, 5)) + list(range(6, 200)), ratio=1)
    assert seqr.accept(5, 5, 0) is None
    assert seqr.stale == 1 and stats.dropped == 1


# ---- calibration ---------------------------------------------------------------------

XML = b"""<?xml version="1.0"?><netft><setserial>FT1234</setserial><cfgcpf>1000000</cfgcpf>
<cfgcpt>1000</cfgcpt><scfgfu>lbf</scfgfu><scfgtu>lbf-in</scfgtu><comrdtrate>500</comrdtrate>
<runrate>7000</runrate><comrdtbsiz>4</comrdtbsiz></netft>"""


def test_netftapi2_is_parsed_into_si_scales():
    cal = parse_netftapi2(XML)
    assert (cal.counts_per_force, cal.counts_per_torque, cal.rate_hz) == (1e6, 1000.0, 500.0)
    assert (cal.internal_rate_hz, cal.buffer_size, cal.serial) == (7000.0, 4, "FT1234")
    np.testing.assert_allclose(cal.si_scale(), [4.4482216152605e-6] * 3 + [0.1129848290276167e-3] * 3)


def test_namespaced_xml_is_read_too():
    cal = parse_netftapi2(XML.replace(b"<netft>", b'<netft xmlns="urn:ati">'))
    assert cal.counts_per_torque == 1000.0


@pytest.mark.parametrize(
    "payload, words",
    [
        (XML.replace(b"<cfgcpt>1000</cfgcpt>", b""), "lacks cfgcpt"),
        (XML.replace(b"1000000", b"lots"), "not a number"),
        (XML.replace(b"1000000", b"0"), "positive"),
        (b"<netft><cfgcpf>", "not valid XML"),
        (XML.replace(b">lbf<", b">furlong<"), "force unit 'furlong'"),
    ],
)
def test_bad_calibration_is_a_one_line_device_error(payload, words):
    with pytest.raises(DeviceError, match=words) as info:
        parse_netftapi2(payload)
    assert "\n" not in str(info.value)


def test_units_convert_to_si():
    assert force_scale("N") == 1.0 and force_scale("kN") == 1000.0
    assert torque_scale("Nm") == torque_scale("N-m") == torque_scale("N·m") == 1.0
    assert torque_scale("Nmm") == pytest.approx(1e-3)
    assert torque_scale("lbf-ft") == pytest.approx(1.3558179483314004)
    with pytest.raises(DeviceError, match="torque unit"):
        torque_scale("N/m")


def test_calibration_file(tmp_path):
    path = tmp_path / "netftapi2.xml"
    path.write_bytes(XML)
    assert load_calibration_file(str(path)).rate_hz == 500.0
    with pytest.raises(ConfigError, match="cannot read"):
        load_calibration_file(str(tmp_path / "missing.xml"))


def test_calibration_rejects_the_impossible():
    with pytest.raises(ConfigError, match="counts_per_force"):
        NetFTCalibration(counts_per_force=-1, counts_per_torque=1, force_unit="N", torque_unit="Nm", rate_hz=1)


# ---- sensor-to-probe transform ---------------------------------------------------------


def test_probe_frame_from_config_forms_agree():
    by_euler = ProbeFrame.from_config({"euler_xyz_deg": [0, 0, 90], "sign": -1})
    by_quat = ProbeFrame.from_config({"quat_wxyz": [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], "sign": -1})
    by_matrix = ProbeFrame.from_config({"matrix": [[0, -1, 0], [1, 0, 0], [0, 0, 1]], "sign": -1})
    for frame in (by_quat, by_matrix):
        np.testing.assert_allclose(frame.rotation, by_euler.rotation, atol=1e-12)
    sensor = np.array([[1.0, 0, -5, 0.1, 0, 0]])
    # A 90 degree turn about z sends sensor x to probe y; the sign reports the probe's push.
    np.testing.assert_allclose(by_euler.apply(sensor), [[0, -1, 5, 0, -0.1, 0]], atol=1e-12)
    np.testing.assert_allclose(by_euler.invert(by_euler.apply(sensor)), sensor, atol=1e-12)
    assert ProbeFrame.from_config({}).is_identity


@pytest.mark.parametrize(
    "config",
    [
        {"matrix": [[1, 0, 0], [0, 1, 0], [0, 0, -1]]},  # a reflection, not a rotation
        {"matrix": [[2, 0, 0], [0, 1, 0], [0, 0, 1]]},
        {"euler_xyz_deg": [0, 0, 90], "matrix": np.eye(3).tolist()},
        {"sign": 0.5},
        {"rotation": [0, 0, 0]},
        {"quat_wxyz": [1, 0]},
    ],
)
def test_bad_probe_frames_are_config_errors(config):
    with pytest.raises(ConfigError, match=r"^Net F/T sensor.to.probe"):
        ProbeFrame.from_config(config)
