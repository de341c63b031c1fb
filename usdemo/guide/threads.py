"""How many CPU threads torch may use for guidance: one policy for ``usdemo guide`` and the window.

Torch's default (one intra-op thread per core, a pool of inter-op threads) takes every
core; on a small machine it then fights the rig's device threads and the recorder for
them, and a decision that takes 30-50 ms on one thread takes several hundred. So:

- intra-op threads: the cores this process may run on, less one for the rig when it is
  running (its device threads, the recorder and, in the window, the GUI thread), never
  fewer than one;
- one inter-op thread: a decision is one batch through one network, with nothing to run
  beside it;
- ``threads`` (``usdemo guide --threads N``) overrides the intra-op count.

The setting is process-wide (torch has no per-call thread count), so the window applies
it when guidance starts and the command line before it loads the model.
"""

from __future__ import annotations

import os

RIG_CORES = 1  # what the running rig (device threads, recorder, the window's GUI thread) is left


def available_cores() -> int:
    """Cores this process may run on (its affinity mask, not the machine's count)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def guidance_threads(threads: int | None = None, rig_running: bool = False) -> int:
    """The intra-op thread count for guidance: ``threads`` if given, else the cores the rig leaves free."""
    if threads:
        return max(1, int(threads))
    return max(1, available_cores() - (RIG_CORES if rig_running else 0))


def apply_thread_policy(threads: int | None = None, rig_running: bool = False) -> int:
    """Set torch's threads for guidance (see the module docstring); returns the intra-op count set."""
    import torch

    n = guidance_threads(threads, rig_running)
    torch.set_num_threads(n)
    if torch.get_num_interop_threads() != 1:
        try:
            torch.set_num_interop_threads(1)
        except RuntimeError:  # torch allows it only before its first parallel work; the pool stays as it is
            pass
    return n
