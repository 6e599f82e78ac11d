"""plcd's signals, counted from its first line on (stdlib only: installed before the heavy imports).

SIGINT and SIGTERM ask for a stop, SIGUSR1 for a clear, SIGHUP for the event log to be reopened
(logrotate; an ssh session that closes sends it too: it never kills plcd mid-move). A signal that
arrives during start-up or a lockstep run is acted on there — never a traceback, never a daemon
killed mid-start. The handlers only count: the control loop acts on the counts between ticks.
"""

from __future__ import annotations

import signal
import threading
from typing import Any


class Signals:
    def __init__(self) -> None:
        self.stops = 0
        self.clears = 0
        self.hups = 0
        self._previous: dict[int, Any] = {}

    def install(self) -> None:
        if threading.current_thread() is not threading.main_thread():
            return  # (signals are delivered to the main thread only)
        for sig, handler in ((signal.SIGINT, self._on_stop), (signal.SIGTERM, self._on_stop),
                             (signal.SIGUSR1, self._on_clear), (signal.SIGHUP, self._on_hup)):
            self._previous[sig] = signal.signal(sig, handler)

    def restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous = {}

    def _on_stop(self, signum: int, frame: Any) -> None:
        self.stops += 1

    def _on_clear(self, signum: int, frame: Any) -> None:
        self.clears += 1

    def _on_hup(self, signum: int, frame: Any) -> None:
        self.hups += 1
