"""acquire/threads.py: the one way drivers and twins start and stop their threads."""

import threading

from usdemo.acquire.threads import DeviceThreads


def test_start_once_halt_promptly_join_on_stop():
    threads = DeviceThreads()
    entered = threading.Barrier(3)

    def loop():
        entered.wait(5)
        while not threads.wait(10.0):  # a stop must end this sleep at once
            pass

    assert threads.start(("a", loop), ("b", loop))
    assert not threads.start(("c", loop))  # already started: nothing more
    entered.wait(5)
    assert threads.running and threads.started
    assert threads.stop(timeout=5)
    assert not threads.running and not threads.started and threads.halt.is_set()


def test_a_loop_may_stop_its_own_threads():
    threads = DeviceThreads()
    done = threading.Event()

    def loop():
        threads.stop()  # never joins the calling thread
        done.set()

    threads.start(("self-stopping", loop))
    assert done.wait(5) and not threads.started
    assert threads.start(("again", lambda: None)) and threads.stop(timeout=5)
