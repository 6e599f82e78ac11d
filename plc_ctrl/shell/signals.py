"""plcd's signals, counted from its first line on (stdlib only: installed before the heavy imports).

SIGINT and SIGTERM ask for a stop, SIGUSR1 for a clear, SIGHUP for the event log to be reopened
(logrotate; an ssh session that closes sends it too: it never kills plcd mid-move). A signal that
arrives during start-up or a lockstep run is acted on there — never a traceback, never a daemon
killed mid-start. The handlers only count: the control loop acts on the counts between ticks.

In the real-time loop the signals are *deferred* (``defer``: blocked in every thread, so they wait
as pending) and the loop takes them once a tick (``poll``: one ``sigpending``): a storm of them
(a script sending 240 000 SIGHUPs a second once faulted the robot) costs the loop one syscall a
tick, not a handler call a signal. The processes plcd starts unblock them for themselves.
"""

from __future__ import annotations

import signal
import threading
from typing import Any


HANDLED = (signal.SIGINT, signal.SIGTERM, signal.SIGUSR1, signal.SIGHUP)


def unblock_in_child() -> None:
    """For a process plcd started (it inherits the blocked mask across exec): signals act again."""
    signal.pthread_sigmask(signal.SIG_UNBLOCK, HANDLED)


class Signals:
    def __init__(self) -> None:
        self.stops = 0
        self.clears = 0
        self.hups = 0
        self._previous: dict[int, Any] = {}
        self.deferred = False

    def install(self) -> None:
        if threading.current_thread() is not threading.main_thread():
            return  # (signals are delivered to the main thread only)
        for sig, handler in ((signal.SIGINT, self._on_stop), (signal.SIGTERM, self._on_stop),
                             (signal.SIGUSR1, self._on_clear), (signal.SIGHUP, self._on_hup)):
            self._previous[sig] = signal.signal(sig, handler)

    def restore(self) -> None:
        self.undefer()
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous = {}

    def defer(self) -> None:
        """Block the signals (before threads start: they inherit the mask); ``poll`` takes them."""
        if threading.current_thread() is threading.main_thread() and not self.deferred:
            signal.pthread_sigmask(signal.SIG_BLOCK, HANDLED)
            self.deferred = True

    def poll(self) -> None:
        """Count the deferred signals waiting now (each kind at most once: they do not queue)."""
        if not self.deferred:
            return
        pending = signal.sigpending()
        for sig in HANDLED:
            if sig in pending and signal.sigtimedwait([sig], 0) is not None:
                self._count(sig)

    def undefer(self) -> None:
        if self.deferred:
            self.poll()
            self.deferred = False
            signal.pthread_sigmask(signal.SIG_UNBLOCK, HANDLED)

    def _count(self, sig: int) -> None:
        if sig in (signal.SIGINT, signal.SIGTERM):
            self.stops += 1
        elif sig == signal.SIGUSR1:
            self.clears += 1
        elif sig == signal.SIGHUP:
            self.hups += 1

    def _on_stop(self, signum: int, frame: Any) -> None:
        self.stops += 1

    def _on_clear(self, signum: int, frame: Any) -> None:
        self.clears += 1

    def _on_hup(self, signum: int, frame: Any) -> None:
        self.hups += 1
