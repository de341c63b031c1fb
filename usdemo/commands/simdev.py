"""``usdemo simdev imu|ft|video|igtl``: one simulated device on its own.

The twin speaks the real device's protocol, so a real rig configuration (or somebody
else's client: PLUS, 3D Slicer, the PyPI ``netft`` package) can be tested against it.
"""

from __future__ import annotations

import signal
import threading

from usdemo.errors import ConfigError

DEMONSTRATION_S = 600.0  # the twins replay a 10-minute demonstration in a loop


def _faults(args):
    from usdemo.sim.devices.faults import Faults

    for name in ("loss", "duplicate", "reorder", "garbage", "crc_errors"):
        value = getattr(args, name)
        if not 0.0 <= value < 1.0:
            raise ConfigError(f"--{name.replace('_', '-')} is a probability in [0, 1), not {value}")
    lo, hi = args.delay_ms
    if lo < 0 or hi < lo:
        raise ConfigError(f"--delay-ms MIN MAX needs 0 <= MIN <= MAX, not {lo} {hi}")
    return Faults(garbage_rate=args.garbage, crc_error_rate=args.crc_errors, loss_rate=args.loss,
                  duplicate_rate=args.duplicate, reorder_rate=args.reorder, disconnect_at_s=args.disconnect_at,
                  reconnect_after_s=args.reconnect_after, clock_offset_s=args.clock_offset, drift_ppm=args.drift_ppm,
                  delay_min_ms=lo, delay_max_ms=hi, seed=args.seed)


def run(args) -> int:
    from usdemo.sim import Phantom, demonstrate, make_subject
    from usdemo.sim.devices.scan import SimulatedScan

    subject = make_subject(args.subject)
    demo = demonstrate(subject, DEMONSTRATION_S if args.kind != "video" else args.duration, seed=args.seed)
    faults = _faults(args)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        if args.kind == "imu":
            from usdemo.sim.devices.imu import run_twin

            run_twin(SimulatedScan(demo), stop, faults=faults, rate_hz=args.rate or 200.0,
                     protocol=args.protocol, link=args.link)
        elif args.kind == "ft":
            from usdemo.sim.devices.netft import run_twin

            run_twin(SimulatedScan(demo), stop, faults=faults, rate_hz=int(args.rate or 1000),
                     udp_port=args.port if args.port is not None else 49152, http_port=args.http_port)
        elif args.kind == "video":
            from usdemo.sim.devices.video import run_twin

            run_twin(args.out or "simulated.avi", demo, Phantom(subject, seed=args.seed), size=tuple(args.size),
                     fps=args.rate or 30.0, duration_s=args.duration, stop=stop)
        else:
            from usdemo.sim.devices.igtl import run_twin

            run_twin(demo, Phantom(subject, seed=args.seed), port=args.port if args.port is not None else 18944,
                     fps=args.rate or 30.0, size=tuple(args.size), stop=stop, faults=faults)
    except KeyboardInterrupt:
        stop.set()
        return 130  # the twin shut down cleanly; 130 as an interrupted command exits
    return 0
