"""structlog JSON-lines event log, written by a thread so the control loop never blocks on I/O.

The controller collects events as plain dicts (with the virtual or monotonic ``t``); the shell
hands them to ``EventLog.emit``, which renders them with structlog and queues the line.
"""

from __future__ import annotations

import queue
import sys
import threading
from pathlib import Path
from typing import IO, Any

import structlog

_LEVELS = {"debug": 10, "info": 20, "warning": 30, "error": 40}


class _Writer(threading.Thread):
    def __init__(self, stream: IO[str], close: bool):
        super().__init__(name="plc-log-writer", daemon=True)
        self.stream = stream
        self.close_stream = close
        self.q: "queue.SimpleQueue[str | None]" = queue.SimpleQueue()

    def run(self) -> None:
        while True:
            line = self.q.get()
            if line is None:
                break
            self.stream.write(line + "\n")
            if self.q.empty():
                self.stream.flush()
        self.stream.flush()
        if self.close_stream:
            self.stream.close()


class EventLog:
    def __init__(self, path: Path | None = None, min_level: str = "info", stream: IO[str] | None = None):
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            out, close = open(path, "a", encoding="utf-8"), True
        else:
            out, close = (stream or sys.stderr), False
        self.path = path
        self.min_level = _LEVELS[min_level]
        self._writer = _Writer(out, close)
        self._writer.start()
        self._render = structlog.processors.JSONRenderer(sort_keys=False)
        self.counts: dict[str, int] = {}

    def emit(self, event: dict[str, Any]) -> None:
        level = event.get("level", "info")
        self.counts[level] = self.counts.get(level, 0) + 1
        if _LEVELS.get(level, 20) < self.min_level:
            return
        self._writer.q.put(self._render(None, level, dict(event)))

    def emit_all(self, events: list[dict[str, Any]]) -> None:
        for e in events:
            self.emit(e)

    def close(self) -> None:
        self._writer.q.put(None)
        self._writer.join(timeout=5.0)
