"""The agents' stop flag: a signal handler that takes no lock."""

from __future__ import annotations

import os
import signal
import threading
import time

from rfbump.agents.common import StopFlag


def test_the_signal_handler_does_not_wait_for_the_events_lock() -> None:
    # The handler runs in the main thread, which may hold the event's lock
    # inside wait(); a handler that set the threading.Event took that lock and
    # hung the agent on SIGTERM (an RSU agent in the HIL rig, killed after the
    # rig's 10 s grace). Holding the lock here, the handler must still return.
    flag = StopFlag(install_signals=False)
    done = threading.Event()

    def handle() -> None:
        flag._handler(signal.SIGTERM, None)
        done.set()

    with flag._event._cond:  # what Event.wait() holds around its check
        worker = threading.Thread(target=handle, daemon=True)
        worker.start()
        returned = done.wait(2.0)
    worker.join(2.0)
    assert returned
    assert flag.is_set()
    assert flag.wait(5.0)  # and wait() returns at once


def test_sigterm_stops_a_waiting_agent_loop() -> None:
    flag = StopFlag()  # installs the handlers (pytest runs tests in the main thread)
    try:
        timer = threading.Timer(0.3, os.kill, (os.getpid(), signal.SIGTERM))
        timer.start()
        t0 = time.monotonic()
        stopped = False
        while not stopped and time.monotonic() - t0 < 10.0:
            stopped = flag.wait(0.5)
        assert stopped
    finally:
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.signal(signal.SIGINT, signal.default_int_handler)


def test_wait_times_out_and_set_wakes_it() -> None:
    flag = StopFlag(install_signals=False)
    t0 = time.monotonic()
    assert not flag.wait(0.25)
    assert time.monotonic() - t0 >= 0.25 - 1e-3
    threading.Timer(0.1, flag.set).start()
    assert flag.wait(5.0)
