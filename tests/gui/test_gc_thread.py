"""Python's cyclic garbage collector runs in the GUI thread only (usdemo.gui.app.collect_in_gui_thread): a cycle
holding Qt objects is never finalized in a job's or a device's thread."""

import gc
import threading


def test_cycles_are_collected_on_the_gui_threads_timer_not_in_the_thread_that_allocates(qtbot):
    from usdemo.gui.app import collect_in_gui_thread

    finalized_in = []

    class Cyclic:
        def __init__(self):
            self.me = self

        def __del__(self):
            finalized_in.append(threading.current_thread() is threading.main_thread())

    was = gc.isenabled()
    gc.enable()  # as in a plain process, before the app starts
    collector = collect_in_gui_thread(interval_s=0.05)
    try:
        assert not gc.isenabled()  # no automatic collection in any thread from now on

        kept = []

        def churn():  # a worker thread that makes cycles and far more allocations than gen 0's threshold
            for _ in range(20):
                Cyclic()
            kept.extend([] for _ in range(50_000))

        t = threading.Thread(target=churn)
        t.start()
        t.join()
        assert finalized_in == []  # nothing collected in the thread that allocated
        qtbot.waitUntil(lambda: len(finalized_in) == 20, timeout=10_000)
        assert all(finalized_in)  # every cycle finalized in the GUI thread, on the collector's timer
    finally:
        collector.timer.stop()
        gc.enable() if was else gc.disable()
