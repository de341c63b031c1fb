"""Acquisition: device drivers, one clock, the acquisition, the crash-safe recorder and the
rig session behind the Acquire tab. No Qt, and nothing from usdemo.sim: the simulated
twins live there and ``usdemo.rig`` builds rigs from both."""
