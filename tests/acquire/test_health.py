"""The rules behind the status lights (no Qt): what a sonographer sees for each stream state."""

from usdemo.acquire.acquisition import StreamStatus
from usdemo.acquire.health import Health, HealthTracker, format_offset_ms, overall


def status(**kw):
    base = dict(name="imu", connected=True, rate_hz=200.0, nominal_rate_hz=200.0, clock_ok=True)
    base.update(kw)
    return StreamStatus(**base)


def test_a_healthy_stream_is_green_ok():
    h = HealthTracker("imu")
    h.update(status(), now_s=0.0)
    got = h.update(status(), now_s=5.0)
    assert (got.level, got.word) == ("ok", "OK")
    assert got.detail == "200 readings/s · none lost · delay 0.0 ms"
    assert "rate 200.0 Hz of 200 Hz nominal" in got.figures  # the precise figures: the tooltip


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
    assert early.level == "ok" and "timing settling" in early.detail
    assert h.update(status(clock_ok=False), now_s=20.0).word == "CLOCK"


def test_clock_offsets_read_well():
    assert format_offset_ms(0.1234) == "+0.12 ms"
    assert format_offset_ms(-2_534_416.7) == "-2534.417 s"


def test_stopping_a_recording_that_lost_nothing_is_no_drop():
    # While recording the counters are the recording's (0); after Stop they are the session's again (7).
    h = HealthTracker("video")
    h.update(status(name="video", dropped=7), now_s=0.0)
    h.update(status(name="video", dropped=0), now_s=5.0, scope="S01.h5")
    during = h.update(status(name="video", dropped=0), now_s=10.0, scope="S01.h5")
    assert during.word == "OK" and "none lost" in during.detail
    after = h.update(status(name="video", dropped=7), now_s=10.2)
    assert (after.level, after.word) == ("ok", "OK")
    assert "lost 7 frames since connected" in after.detail
    # a new loss within one scope still turns it amber, and says so plainly
    new = h.update(status(name="video", dropped=8), now_s=10.4)
    assert new.word == "DROPPING" and new.summary == "video lost 8 frames"


def test_losses_in_a_recording_are_counted_as_the_recordings():
    h = HealthTracker("ft")
    h.update(status(name="ft", dropped=3), now_s=0.0, scope="S01.h5")
    got = h.update(status(name="ft", dropped=5), now_s=5.0, scope="S01.h5")
    assert got.word == "DROPPING" and "lost 5 force readings in this recording" in got.detail
    assert "2 by the device or its link" not in got.figures and "5 by the device or its link" in got.figures


def test_the_line_over_the_cards_says_all_ok_or_what_is_wrong():
    ok = Health("ok", "OK", "")
    assert overall({"video": ok, "imu": ok, "ft": ok}) == ("ok", "all devices OK")
    lost = Health("warn", "DROPPING", "", summary="video lost 7 frames")
    gone = Health("bad", "DISCONNECTED", "", summary="force sensor disconnected")
    assert overall({"video": lost, "imu": ok, "ft": gone}) == ("bad", "Video lost 7 frames; force sensor disconnected")


def test_the_clock_is_shown_as_its_residual_delay_not_a_boot_time():
    h = HealthTracker("imu")
    got = h.update(status(clock_offset_ms=1_363_269.0, clock_delay_ms=0.84, clock_drift_ppm=-0.1), now_s=20.0)
    assert "delay 0.8 ms" in got.detail and "1363" not in got.detail and "ppm" not in got.detail
    assert "+1363.269 s" in got.figures and "-0.1 ppm" in got.figures
