"""The rules behind the status lights (no Qt): what a sonographer sees for each stream state."""

from usdemo.acquire.acquisition import StreamStatus
from usdemo.acquire.health import HealthTracker, format_offset_ms


def status(**kw):
    base = dict(name="imu", connected=True, rate_hz=200.0, nominal_rate_hz=200.0, clock_ok=True)
    base.update(kw)
    return StreamStatus(**base)


def test_a_healthy_stream_is_green_ok():
    h = HealthTracker("imu")
    h.update(status(), now_s=0.0)
    got = h.update(status(), now_s=5.0)
    assert (got.level, got.word) == ("ok", "OK")
    assert "200.0 / 200 Hz" in got.detail and "drops 0" in got.detail


def test_disconnected_is_red_with_the_devices_error():
    got = HealthTracker("imu").update(status(connected=False, last_error="port vanished"), now_s=1.0)
    assert (got.level, got.word, got.error) == ("bad", "DISCONNECTED", "port vanished")


def test_a_device_that_never_opened_is_red_not_connected():
    got = HealthTracker("ft").update(None, failed="no answer from 192.168.1.1", now_s=0.0)
    assert (got.level, got.word) == ("bad", "NOT CONNECTED")
    assert "192.168.1.1" in got.error


def test_a_drop_keeps_the_light_amber_for_a_few_seconds_then_green():
    h = HealthTracker("ft")
    h.update(status(), now_s=0.0)
    h.update(status(), now_s=3.0)
    assert h.update(status(dropped=2), now_s=3.1).word == "DROPPING"
    assert h.update(status(dropped=2), now_s=5.0).word == "DROPPING"
    assert h.update(status(dropped=2), now_s=7.0).word == "OK"


def test_queue_drops_blame_the_recorder_not_the_device():
    h = HealthTracker("video")
    h.update(status(), now_s=0.0)
    h.update(status(), now_s=3.0)
    got = h.update(status(queue_drops=5), now_s=3.5)
    assert got.word == "DROPPING" and "recorder fell behind" in got.error


def test_low_rate_is_amber_but_only_after_the_start_up():
    h = HealthTracker("video")
    assert h.update(status(rate_hz=10.0, nominal_rate_hz=60.0), now_s=0.0).word == "STARTING"
    assert h.update(status(rate_hz=40.0, nominal_rate_hz=60.0), now_s=3.0).word == "LOW RATE"
    assert h.update(status(rate_hz=0.0, nominal_rate_hz=60.0), now_s=4.0).level == "bad"


def test_the_clock_settles_quietly_then_a_bad_clock_is_flagged():
    h = HealthTracker("imu")
    early = h.update(status(clock_ok=False), now_s=0.0)
    assert early.level == "ok" and "clock settling" in early.detail
    assert h.update(status(clock_ok=False), now_s=20.0).word == "CLOCK"


def test_clock_offsets_read_well():
    assert format_offset_ms(0.1234) == "+0.12 ms"
    assert format_offset_ms(-2_534_416.7) == "-2534.417 s"
