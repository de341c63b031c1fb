"""The preview backs off when the GUI takes too much CPU or the video loses frames (no Qt)."""

from usdemo.acquire.pacing import FAST_MS, SLOW_MS, PreviewPacer


def feed(pacer, seconds, cpu_share, lost=0, start=0.0, cpu_start=0.0):
    t, cpu = start, cpu_start
    for _ in range(int(seconds * 6)):
        t += 1 / 6
        cpu += cpu_share / 6
        pacer.update(t, cpu, lost)
    return t, cpu


def test_full_rate_while_the_gui_is_cheap():
    pacer = PreviewPacer()
    feed(pacer, 5, cpu_share=0.1)
    assert pacer.period_ms == FAST_MS and pacer.reason == ""


def test_a_busy_gui_thread_slows_the_preview_then_it_recovers():
    pacer = PreviewPacer()
    t, cpu = feed(pacer, 5, cpu_share=0.8)
    assert pacer.period_ms == SLOW_MS and "busy" in pacer.reason
    feed(pacer, 10, cpu_share=0.05, start=t, cpu_start=cpu)
    assert pacer.period_ms == FAST_MS and pacer.reason == ""


def test_lost_frames_slow_the_preview_even_when_the_gui_is_cheap():
    pacer = PreviewPacer()
    t, cpu = feed(pacer, 2, cpu_share=0.1)
    t, cpu = feed(pacer, 2, cpu_share=0.1, lost=1, start=t, cpu_start=cpu)
    assert pacer.period_ms == FAST_MS  # one stray loss is not worth a slower picture
    for k in range(3):
        t, cpu = feed(pacer, 1.2, cpu_share=0.1, lost=1 + 5 * (k + 1), start=t, cpu_start=cpu)
    assert pacer.period_ms > FAST_MS and "lost" in pacer.reason
    t, cpu = feed(pacer, 3, cpu_share=0.1, lost=16, start=t, cpu_start=cpu)
    assert pacer.period_ms > FAST_MS  # calm for less than CALM_S: not yet
    feed(pacer, 8, cpu_share=0.1, lost=16, start=t, cpu_start=cpu)
    assert pacer.period_ms == FAST_MS
