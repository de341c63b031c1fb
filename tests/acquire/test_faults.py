"""The one unplug schedule every twin follows (usdemo.sim.devices.faults.Faults)."""

from usdemo.sim.devices.faults import Faults

T0 = 5_000_000_000


def test_the_unplug_window_is_half_open_and_relative_to_the_scan_start():
    f = Faults(disconnect_at_s=1.5, reconnect_after_s=0.25)
    assert f.unplugged_window_ns(T0) == (T0 + 1_500_000_000, T0 + 1_750_000_000)
    assert not f.unplugged_at(T0 + 1_499_999_999, T0)
    assert f.unplugged_at(T0 + 1_500_000_000, T0) and f.unplugged_at(T0 + 1_749_999_999, T0)
    assert not f.unplugged_at(T0 + 1_750_000_000, T0)


def test_no_disconnect_means_never_unplugged():
    f = Faults()
    assert f.unplugged_window_ns(T0) is None and not f.unplugged_at(T0 + 10**12, T0)
