"""The clock fit: offset, drift, jitter, wrap-around, and what breaks it.

Every stream here is synthetic and seeded: a device clock with an offset and a drift
(the model of usdemo.sim.devices.faults.Faults), a uniform transport delay per sample
or per datagram, then faults. Errors are corrected - true acquisition time.
"""

from __future__ import annotations

import numpy as np
import pytest

from usdemo.acquire.clock import (ClockMapper, ClockState, HostClock, NaiveClock, TimeMapper, Unwrapper,
                                  mapper_for)
from usdemo.acquire.device import DeviceInfo, Sample
from usdemo.errors import ConfigError
from usdemo.sim.devices.faults import Faults

T0 = 7_000_000_000_000  # host monotonic ns at the scan start
US_WRAP = 2**32


def synth(rate_hz=200.0, duration_s=40.0, *, drift_ppm=100.0, offset_s=1.0, delay_ms=(0.1, 8.0), per=1,
          clock="us", seq0=0, drift_change=None, seed=0):
    """(raw device_t, recv_ns, true_ns) in arrival order; see bench/clock.py for the model."""
    faults = Faults(clock_offset_s=offset_s, drift_ppm=drift_ppm, delay_min_ms=delay_ms[0],
                    delay_max_ms=delay_ms[1], seed=seed)
    n = int(rate_hz * duration_s)
    k = np.arange(n)
    device_s = offset_s + k / rate_hz
    true_s = faults.true_time_s(device_s)
    if drift_change is not None:
        at_s, new_ppm = drift_change
        at_dev = faults.device_time_s(at_s)
        late = device_s > at_dev
        true_s[late] = at_s + (device_s[late] - at_dev) / (1.0 + new_ppm * 1e-6)
    group = k // per
    sent = true_s[np.minimum((group + 1) * per - 1, n - 1)]
    if delay_ms[1] > 0:
        delay = faults.delay_s(faults.rng(1), int(group[-1]) + 1)[group]
    else:
        delay = np.full(n, delay_ms[0] * 1e-3)
    recv = T0 + np.rint((sent + delay) * 1e9).astype(np.int64)
    true = T0 + np.rint(true_s * 1e9).astype(np.int64)
    if clock == "us":
        raw = np.rint(device_s * 1e6).astype(np.int64) % US_WRAP
    else:
        raw = (seq0 + k) % US_WRAP
    order = np.argsort(recv, kind="stable")
    return raw[order], recv[order], true[order]


def run_scalar(mapper, raw, recv):
    return np.array([mapper.update(d, r) for d, r in zip(raw.tolist(), recv.tolist())], dtype=np.int64)


def run_batches(mapper, raw, recv, size=100):
    return np.concatenate([mapper.map_batch(raw[i:i + size], recv[i:i + size]) for i in range(0, raw.size, size)])


def err_ms(out, true):
    return np.abs(out - true) * 1e-6


def after(true, seconds):
    return (true - T0) * 1e-9 >= seconds


# -- unwrapping


def test_unwrapper_counts_through_several_wraps_and_small_backward_steps():
    wrap = 1000
    truth = np.concatenate([np.arange(0, 5000, 7), [4990, 4995, 4993, 5001]])  # 5 wraps, then reordering
    unwrap = Unwrapper(wrap)
    got = [unwrap(int(v) % wrap) for v in truth]
    assert got == truth.tolist()
    batch = Unwrapper(wrap)
    halves = [batch.batch(part % wrap) for part in np.array_split(truth, 3)]
    assert np.concatenate(halves).tolist() == truth.tolist()


def test_unwrapper_without_wrap_passes_values_through_and_rejects_a_bad_modulus():
    unwrap = Unwrapper(None)
    assert unwrap(12.5) == 12.5
    assert unwrap(2**61 + 1) == 2**61 + 1  # integers stay exact
    assert unwrap.batch(np.array([1, 2])).dtype == np.int64
    assert unwrap.batch(np.array([1.5])).dtype == np.float64
    with pytest.raises(ConfigError, match="device clock wrap 1 is invalid"):
        Unwrapper(1)
    valid = Unwrapper(256).valid(np.array([0.0, 255.0, 256.0, -1.0, 3.5, np.nan]))
    assert valid.tolist() == [True, True, False, False, False, False]


# -- accuracy against naive stamping


def test_corrected_time_beats_naive_with_offset_drift_and_delay():
    raw, recv, true = synth(200, 60, drift_ppm=100, offset_s=1.0, seed=1)
    out = run_scalar(ClockMapper(1e6, wrap=US_WRAP), raw, recv)
    naive = err_ms(recv, true)
    err = err_ms(out, true)
    steady = after(true, 2.0)
    assert np.percentile(naive, 99) > 7.0
    assert np.percentile(err[steady], 99) <= 0.3  # the 0.1 ms delay floor plus fit error
    assert np.percentile(err[steady], 99) < np.percentile(naive[steady], 99) / 20
    assert np.median(err) < 0.2
    assert err.max() <= naive.max()  # never worse than naive, even for the first sample


def test_u32_microsecond_counter_wrapping_mid_stream_does_not_disturb_the_fit():
    offset = US_WRAP / 1e6 - 20.0  # the 71.6-minute timer wraps 20 s into the stream
    raw, recv, true = synth(200, 40, offset_s=offset, seed=2)
    wraps = np.flatnonzero(np.diff(raw) < -(US_WRAP // 2))
    assert wraps.size == 1
    mapper = ClockMapper(1e6, wrap=US_WRAP)
    out = run_batches(mapper, raw, recv, 50)
    err = err_ms(out, true)
    near_wrap = slice(wraps[0] - 200, wraps[0] + 200)
    assert err[near_wrap].max() <= 0.3
    assert np.percentile(err[after(true, 2.0)], 99) <= 0.3
    assert mapper.state().resets == 0


def test_buffered_datagrams_sharing_one_receive_time_are_mapped_from_their_records():
    # Net F/T buffered mode: 10 records per datagram, one receive time for all of them;
    # the rdt_sequence clock wraps mid-stream.
    raw, recv, true = synth(1000, 30, per=10, clock="seq", seq0=US_WRAP - 12_000, seed=3)
    assert np.unique(recv).size == raw.size // 10
    mapper = ClockMapper(1000.0, wrap=US_WRAP)
    err = err_ms(run_batches(mapper, raw, recv, 40), true)
    naive = err_ms(recv, true)
    steady = after(true, 2.0)
    assert np.percentile(err[steady], 99) <= 0.5  # 100 envelope points/s: warm-up takes longer
    assert np.percentile(err[after(true, 5.0)], 99) <= 0.2
    assert np.percentile(naive[steady], 99) > 15.0  # the oldest record waits 9 ms for its datagram
    assert abs(mapper.state().drift_ppm - 100.0) < 2.0


def test_a_drift_change_is_followed_within_seconds():
    raw, recv, true = synth(200, 70, drift_change=(40.0, -100.0), seed=4)
    err = err_ms(run_batches(ClockMapper(1e6, wrap=US_WRAP), raw, recv), true)
    moon = err_ms(run_batches(ClockMapper(1e6, wrap=US_WRAP, track_s=1e9), raw, recv), true)
    t = (true - T0) * 1e-9
    settled = t >= 46.0
    assert err[(t >= 40.0) & (t < 46.0)].max() <= 0.8  # a 200 ppm step, caught within ~3 s
    assert err[settled].max() <= 0.3
    assert moon[settled].max() > 1.0  # the window-middle edge alone lags half a window


def test_delay_spikes_do_not_move_the_fit_and_get_their_true_time():
    raw, recv, true = synth(200, 40, seed=5)
    rng = np.random.default_rng(5)
    spiked = rng.random(raw.size) < 0.02
    recv = recv + np.where(spiked, 300_000_000, 0)  # a 300 ms stall of 2 % of the samples
    order = np.argsort(recv, kind="stable")
    raw, recv, true, spiked = raw[order], recv[order], true[order], spiked[order]
    mapper = ClockMapper(1e6, wrap=US_WRAP)
    err = err_ms(run_batches(mapper, raw, recv), true)
    steady = after(true, 2.0)
    assert err[steady & spiked].max() <= 0.3  # recovered from the device clock, not 300 ms late
    assert err[steady & ~spiked].max() <= 0.3
    assert mapper.state().resets == 0


def test_loss_duplicates_and_reordering_are_handled():
    raw, recv, true = synth(1000, 20, clock="seq", seed=6)
    rng = np.random.default_rng(6)
    keep = rng.random(raw.size) > 0.05  # 5 % lost: gaps in the sequence clock
    raw, recv, true = raw[keep], recv[keep], true[keep]
    dup = np.flatnonzero(rng.random(raw.size) < 0.01)  # duplicates arrive 2 ms later
    raw = np.concatenate([raw, raw[dup]])
    true = np.concatenate([true, true[dup]])
    recv = np.concatenate([recv, recv[dup] + 2_000_000])
    order = np.argsort(recv, kind="stable")
    raw, recv, true = raw[order], recv[order], true[order]
    mapper = ClockMapper(1000.0, wrap=US_WRAP)
    out = run_batches(mapper, raw, recv, 64)
    err = err_ms(out, true)
    assert np.percentile(err[after(true, 2.0)], 99) <= 0.3
    state = mapper.state()
    assert state.reordered > 100 and state.resets == 0
    # Samples that arrive in device-time order get non-decreasing times.
    in_order = raw >= np.maximum.accumulate(raw)
    assert np.all(np.diff(out[in_order]) >= 0)
    # And a late sample never lands after one with a later device time received before it.
    first_seen_max = np.maximum.accumulate(np.where(in_order, out, 0))
    assert np.all(out[~in_order] <= first_seen_max[~in_order])


def test_output_is_monotone_in_device_time():
    # 1000 Hz with 0.1-8 ms independent delays: most samples overtake one another.
    raw, recv, true = synth(1000, 20, clock="seq", seed=14)
    mapper = ClockMapper(1000.0, wrap=US_WRAP)
    out = run_batches(mapper, raw, recv, 50)
    assert mapper.state().reordered > raw.size // 4
    by_device = np.argsort(raw, kind="stable")
    settled = after(true[by_device][1:], 0.1)  # the first few samples can only be ordered by luck
    assert np.all(np.diff(out[by_device])[settled] >= 0)


def test_output_is_smooth_through_warmup_and_refits():
    raw, recv, true = synth(200, 20, drift_ppm=-300, seed=7)
    in_order = raw >= np.maximum.accumulate(raw)
    raw, recv, true = raw[in_order], recv[in_order], true[in_order]
    out = run_scalar(ClockMapper(1e6, wrap=US_WRAP), raw, recv)
    assert np.all(np.diff(out) >= 0)
    # No step when the drift fit takes over from the running minimum: consecutive
    # corrected intervals follow the true ones closely after the first samples.
    step_error = np.abs(np.diff(out) - np.diff(true)) * 1e-6
    assert step_error[20:].max() <= 0.5


def test_batch_and_single_updates_give_identical_times():
    raw, recv, true = synth(500, 30, clock="seq", seq0=US_WRAP - 5000, seed=8)
    raw = raw.astype(np.float64)
    rng = np.random.default_rng(8)
    recv = recv + np.where(rng.random(raw.size) < 0.01, 50_000_000, 0)  # spikes
    raw[rng.choice(raw.size, 20, replace=False)] = np.nan  # no device time
    raw[7000:] = (raw[7000:] - 4000) % US_WRAP  # the device restarts its counter: a reset
    single = ClockMapper(500.0, wrap=US_WRAP)
    expected = np.array([single.update(None if np.isnan(d) else d, r) for d, r in zip(raw.tolist(), recv.tolist())])
    batched = ClockMapper(500.0, wrap=US_WRAP)
    sizes = rng.integers(1, 400, size=raw.size)
    got, i = [], 0
    for size in sizes:
        if i >= raw.size:
            break
        got.append(batched.map_batch(raw[i:i + size], recv[i:i + size]))
        i += size
    assert np.array_equal(np.concatenate(got), expected)
    assert single.state() == batched.state()
    assert single.state().resets == 1 and single.state().fallbacks == 20


# -- resets and implausible clocks


def test_a_device_reboot_resets_the_fit_and_it_recovers():
    raw, recv, true = synth(200, 40, offset_s=600.0, seed=9)
    reboot = raw.size // 2
    raw = raw.copy()
    raw[reboot:] = (raw[reboot:] - raw[reboot] + 1000) % US_WRAP  # timer restarts near 0
    mapper = ClockMapper(1e6, wrap=US_WRAP)
    err = err_ms(run_batches(mapper, raw, recv), true)
    state = mapper.state()
    assert state.resets == 1 and "stepped back" in state.message
    t = (true - T0) * 1e-9
    assert np.percentile(err[t > t[reboot] + 2.0], 99) <= 0.3
    assert state.ok


def test_a_forward_jump_of_the_device_clock_resets_the_fit():
    raw, recv, true = synth(200, 20, seed=10)
    raw = raw.copy()
    raw[2000:] = (raw[2000:] + 5_000_000) % US_WRAP  # the clock leaps 5 s ahead
    mapper = ClockMapper(1e6, wrap=US_WRAP)
    err = err_ms(run_batches(mapper, raw, recv), true)
    assert mapper.state().resets == 1 and "ahead" in mapper.state().message
    assert np.percentile(err[2500:], 99) <= 0.3


def test_a_stalled_device_clock_resets_instead_of_freezing_time():
    mapper = ClockMapper(1000.0)
    recv = T0 + np.arange(0, 4000) * 1_000_000  # 4 s of samples, 1 ms apart
    device = np.minimum(np.arange(4000), 500).astype(np.float64)  # the clock stops after 0.5 s
    out = mapper.map_batch(device, recv)
    assert mapper.state().resets >= 1 and "stalled" in mapper.state().message
    assert out[-1] - out[600] > 2_000_000_000  # time goes on


def test_a_wrong_stated_rate_is_reported_not_silently_used():
    raw, recv, true = synth(1000, 10, clock="seq", drift_ppm=0, seed=11)
    mapper = ClockMapper(1100.0, wrap=US_WRAP)  # the box really sends 1000 records/s
    run_batches(mapper, raw, recv)
    state = mapper.state()
    assert not state.ok
    assert state.drift_ppm < -50_000 and "rate" in state.message


def test_constant_latency_is_invisible_to_the_fit():
    # Every sample is exactly 5 ms late: the envelope is 5 ms above the truth and no
    # clock fit can know it. Temporal calibration measures and removes it (docs/clock.md).
    raw, recv, true = synth(200, 20, delay_ms=(5.0, 0.0), seed=12)
    err = (run_batches(ClockMapper(1e6, wrap=US_WRAP), raw, recv) - true) * 1e-6
    assert np.allclose(err[after(true, 2.0)], 5.0, atol=0.01)


# -- fallbacks, state, other mappers


def test_missing_zero_and_out_of_range_device_times_fall_back_to_receive_time():
    mapper = ClockMapper(1.0, zero_means_unset=True)  # OpenIGTLink: header time 0 = unset
    assert mapper.update(0, 123) == 123
    assert mapper.update(None, 124) == 124
    assert mapper.update(float("nan"), 125) == 125
    assert mapper.state().fallbacks == 3 and mapper.state().samples == 0
    u32 = ClockMapper(1e6, wrap=US_WRAP)
    out = u32.map_batch(np.array([-1.0, 2.0**32, 1.5, 10.0]), np.array([1, 2, 3, 4]))
    assert out[:3].tolist() == [1, 2, 3]
    assert u32.state().fallbacks == 3 and u32.state().samples == 1


def test_state_reports_phase_offset_drift_and_delays():
    mapper = ClockMapper(1e6, wrap=US_WRAP)
    assert mapper.state().phase == "empty" and not mapper.state().ok
    raw, recv, true = synth(200, 40, offset_s=1.0, seed=13)
    run_batches(mapper, raw[:100], recv[:100])
    early = mapper.state()
    assert early.phase == "warmup" and not early.ok and "warming up" in early.message
    run_batches(mapper, raw[100:], recv[100:])
    state = mapper.state()
    assert isinstance(state, ClockState)
    assert state.phase == "tracking" and state.ok
    assert abs(state.drift_ppm - 100.0) < 2.0
    # host = device - 1 s (+ the device's 100 ppm): the offset the GUI shows
    device_s_last = (raw[np.argmax(recv)] / 1e6)
    assert state.offset_s == pytest.approx(T0 * 1e-9 - 1.0 - device_s_last * 1e-4 + 1e-4, abs=1e-3)
    assert 3.0 < state.delay_p50_ms < 5.0 and 7.0 < state.delay_p99_ms <= 8.1
    assert state.span_s == pytest.approx(30.0, abs=0.1)
    assert "drift +" in state.message and "ppm" in state.message


def test_map_samples_takes_driver_samples():
    mapper = ClockMapper(1e6, wrap=US_WRAP)
    samples = [Sample(np.zeros(4), recv_ns=T0 + i * 5_000_000 + 1_000_000, device_t=i * 5000) for i in range(50)]
    samples.append(Sample(np.zeros(4), recv_ns=T0 + 251_000_000, device_t=None))
    out = mapper.map_samples(samples)
    assert out.dtype == np.int64 and out.shape == (51,)
    assert out[-1] == T0 + 251_000_000  # no device time: receive time
    assert np.all(np.diff(out[:50]) == 5_000_000)  # constant delay: exact intervals
    assert mapper.state().fallbacks == 1


def test_integer_nanosecond_clocks_keep_every_digit():
    # OpenIGTLink from PLUS: integer ns of UTC (~1.7e18), beyond a float's 53 bits.
    mapper = ClockMapper(1e9)
    utc0 = 1_700_000_000_123_456_789
    samples = [Sample(np.zeros(4), recv_ns=T0 + i * 33_333_333 + 2_000_000, device_t=utc0 + i * 33_333_333)
               for i in range(300)]
    samples[5].device_t = None
    out = mapper.map_samples(samples)
    assert out[5] == samples[5].recv_ns and mapper.state().fallbacks == 1
    valid = np.arange(300) != 5
    assert np.all(np.diff(out[valid][10:]) % 33_333_333 == 0)  # exact intervals: no float rounding
    assert mapper.state().samples == 299


def test_host_clock_uses_plausible_device_times_and_falls_back_otherwise():
    clock = HostClock(hz=1000.0)
    recv = T0 + np.arange(6) * 33_000_000
    device_ms = (recv - 4_000_000) / 1e6  # V4L2 buffer times, 4 ms before receipt
    device_ms[1] = 0.0  # OpenCV before the first frame
    device_ms[2] = (recv[2] + 50_000_000) / 1e6  # in the future
    device_ms[3] = (recv[3] - 5_000_000_000) / 1e6  # five seconds old
    out = clock.map_batch(device_ms, recv)
    assert out[[0, 4, 5]].tolist() == (recv[[0, 4, 5]] - 4_000_000).tolist()
    assert out[[1, 2, 3]].tolist() == recv[[1, 2, 3]].tolist()
    assert clock.update(None, int(recv[5]) + 1) == int(recv[5]) + 1
    state = clock.state()
    assert state.kind == "host" and state.fallbacks == 4 and not state.ok and "implausible" in state.message


def test_naive_clock_is_the_receive_time():
    clock = NaiveClock()
    assert clock.update(123456, 42) == 42
    assert clock.map_batch([1.0, 2.0], [5, 6]).tolist() == [5, 6]
    assert clock.state().kind == "naive" and clock.state().fallbacks == 3


@pytest.mark.parametrize("clock, hz, wrap, kind", [
    (None, None, None, NaiveClock),
    ("us_u32", 1e6, 2**32, ClockMapper),
    ("seq_u32", 7000.0, 2**32, ClockMapper),
    ("seq_u32@1000", None, None, ClockMapper),
    ("ms_monotonic", 1000.0, None, HostClock),
    ("ms_pts", 1000.0, None, ClockMapper),
    ("igtl_s", None, None, ClockMapper),
    ("ns_igtl", 1e9, None, ClockMapper),
    ("ms_msmf", 1000.0, None, ClockMapper),  # a capture backend of unknown clock: fitted
])
def test_mapper_for_picks_a_mapper_per_device_clock(clock, hz, wrap, kind):
    info = DeviceInfo("imu", "test", 200.0, "", (4,), device_clock=clock, device_clock_hz=hz, device_clock_wrap=wrap)
    mapper = mapper_for(info)
    assert isinstance(mapper, kind) and isinstance(mapper, TimeMapper)
    if clock == "seq_u32@1000":
        assert mapper.hz == 1000.0 and mapper._unwrap.wrap == 2**32
    if clock in ("igtl_s", "ns_igtl"):
        assert mapper.hz == (1.0 if clock == "igtl_s" else 1e9) and mapper.zero_means_unset


@pytest.mark.parametrize("clock, hz", [("seq_u32", None), ("seq_u32@fast", None), ("gps_ns", 1e9)])
def test_mapper_for_rejects_unknown_or_incomplete_clocks(clock, hz):
    info = DeviceInfo("ft", "netft:10.0.0.1", 1000.0, "", (6,), device_clock=clock, device_clock_hz=hz)
    with pytest.raises(ConfigError, match="netft:10.0.0.1"):
        mapper_for(info)


@pytest.mark.parametrize("kwargs", [dict(hz=0), dict(hz=float("nan")), dict(hz="fast"), dict(hz=1e6, wrap=1),
                                    dict(hz=1e6, window_s=0), dict(hz=1e6, warmup_s=-1), dict(hz=1e6, track_n=True)])
def test_invalid_settings_raise_config_errors(kwargs):
    with pytest.raises(ConfigError, match=r"(is invalid|is not a number): give"):
        ClockMapper(**kwargs)


def test_mismatched_batch_lengths_are_a_programming_error():
    with pytest.raises(ValueError, match="must be 1-D arrays of one length"):
        ClockMapper(1e6).map_batch(np.zeros(3), np.zeros(2, dtype=np.int64))
