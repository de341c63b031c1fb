import os
import tempfile

# Qt must never need a screen in tests; set before anything imports Qt.
os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
# Tests never touch the user's real settings (recent studies and the like).
os.environ["USDEMO_CONFIG_DIR"] = tempfile.mkdtemp(prefix="usdemo-test-config-")

import faulthandler
import gc
import sys

import pytest

# Python's cyclic garbage collector runs in whichever thread allocates when a threshold is crossed. A test's
# leftover widgets in a reference cycle were then destroyed in a rig job's thread (gc_collect_main ->
# QObject::~QObject -> GilState::acquire) and the worker hung for good. As the app does
# (usdemo.gui.app.collect_in_gui_thread), a process that runs the tests collects only in its main thread: after
# every test, each generation when its threshold is crossed (what the automatic collector would have done, in
# this thread). In the xdist workers, which is how the suite runs; the controller (no Qt, no threads) keeps the
# automatic collector, and so does a `-n 0` run.
_THRESHOLDS = gc.get_threshold()


def pytest_configure(config):
    if hasattr(config, "workerinput"):
        gc.disable()


@pytest.fixture(autouse=True)
def _collect_garbage_in_the_main_thread():
    yield
    if gc.isenabled():
        return
    for generation, (count, threshold) in enumerate(zip(gc.get_count(), _THRESHOLDS)):
        if count <= threshold:
            break
        gc.collect(generation)

# pytest-timeout's watchdog is a Python thread: a test that blocks while holding the GIL (a C
# call into Qt that waits on a thread needing Python) starves it, and the worker hangs with no
# word. faulthandler's timer is a C thread that needs no GIL: past pytest-timeout's limit it
# prints every thread's stack and ends the worker, so the run fails in minutes, saying where.
HARD_LIMIT_S = 420
EXIT_LIMIT_S = 120  # after the last test: a worker that cannot exit (a thread or a child it waits on)


def _arm(seconds):
    faulthandler.dump_traceback_later(seconds, exit=True, file=sys.__stderr__)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    _arm(HARD_LIMIT_S)
    try:
        yield
    finally:
        faulthandler.cancel_dump_traceback_later()


@pytest.hookimpl(trylast=True)
def pytest_sessionfinish(session, exitstatus):
    _arm(EXIT_LIMIT_S)  # never cancelled: the process ends before it fires unless it hangs
