"""structlog JSON-lines event log, written by a thread so the control loop never blocks on I/O.

The controller collects events as plain dicts (with the virtual or monotonic ``t``); the shell
hands them to ``EventLog.emit``, which stamps the wall-clock ``ts`` (Unix seconds) beside ``t``,
tells its listeners (the API's subscribers, a recording), renders the line with structlog and
queues it. A file log is rotated by size: ``events.jsonl`` → ``events.jsonl.1`` … ``.{keep}``,
always at a line boundary; every session begins with a ``session_start`` record. The files are
mode 0600 (the event log says what the robot did and where it stands). ``reopen()`` reopens the
file (plcd's SIGHUP: logrotate moved it); ``write(e)`` takes an event already stamped in another
process (the control process's, in the service process). A write that fails (a full disk, a
terminal that hung up) is counted, never raised.
"""

from __future__ import annotations

import errno
import hashlib
import os
import queue
import stat
import sys
import threading
import time
from pathlib import Path
from typing import IO, Any, Callable

import structlog

_LEVELS = {"debug": 10, "info": 20, "warning": 30, "error": 40}
_REOPEN = object()
MAX_BYTES = 16 << 20  # per file, before it is rotated
KEEP = 4  # rotated files kept beside the current one

Listener = Callable[[dict[str, Any]], None]


class _Writer(threading.Thread):
    def __init__(self, stream: IO[str] | None, path: Path | None, max_bytes: int, keep: int):
        super().__init__(name="plc-log-writer", daemon=True)
        self.path, self.max_bytes, self.keep = path, max_bytes, keep
        self.write_errors = 0
        self.written = 0
        self.q: "queue.SimpleQueue[Any]" = queue.SimpleQueue()
        if path is None:
            self.stream = stream
            return
        try:
            self.stream = self._open()
        except OSError as e:  # the log must not keep plcd from its robot: stderr will do
            _warn(f"{path}: cannot be the event log ({e.strerror or e}): events go to stderr")
            self.path, self.stream = None, sys.stderr

    def _open(self) -> IO[str]:
        """The log file, opened without waiting (a FIFO put in its place is refused, not blocked on)."""
        assert self.path is not None
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT | os.O_CLOEXEC | os.O_NONBLOCK, 0o600)
        try:
            if not stat.S_ISREG(os.fstat(fd).st_mode):
                raise OSError(errno.EINVAL, "not a regular file")
            os.set_blocking(fd, True)
            os.fchmod(fd, 0o600)  # (a file an older plcd made 0644)
        except OSError:
            os.close(fd)
            raise
        f = os.fdopen(fd, "a", encoding="utf-8")
        self.written = f.tell()
        return f

    def _rotate(self) -> None:
        assert self.path is not None and self.stream is not None
        self.stream.close()
        for i in range(self.keep - 1, 0, -1):
            older = self.path.with_name(f"{self.path.name}.{i}")
            if older.exists():
                os.replace(older, self.path.with_name(f"{self.path.name}.{i + 1}"))
        os.replace(self.path, self.path.with_name(f"{self.path.name}.1"))
        self.stream = self._open()

    def run(self) -> None:
        assert self.stream is not None
        while True:
            line = self.q.get()
            if line is None:
                break
            try:
                if line is _REOPEN:
                    if self.path is not None:
                        try:
                            fresh = self._open()
                        except OSError as e:
                            self.write_errors += 1
                            _warn(f"{self.path}: cannot be reopened ({e.strerror or e}): the log goes on where it was")
                            continue
                        self.stream.close()
                        self.stream = fresh
                    continue
                if self.path is not None:
                    if self.written and self.written + len(line) + 1 > self.max_bytes:
                        self._rotate()
                    self.written += len(line.encode()) + 1
                self.stream.write(line + "\n")
                if self.q.empty():
                    self.stream.flush()
            except (OSError, ValueError):
                self.write_errors += 1
        try:
            self.stream.flush()
            if self.path is not None:
                self.stream.close()
        except (OSError, ValueError):
            self.write_errors += 1


class EventLog:
    def __init__(self, path: Path | None = None, min_level: str = "info", stream: IO[str] | None = None,
                 max_bytes: int = MAX_BYTES, keep: int = KEEP):
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self.min_level = _LEVELS[min_level]
        self._writer = _Writer(None if path is not None else (stream or sys.stderr), path, max_bytes, keep)
        self._writer.start()
        self._render = structlog.processors.JSONRenderer(sort_keys=False)
        self.counts: dict[str, int] = {}
        self.listeners: list[Listener] = []

    def emit(self, event: dict[str, Any]) -> None:
        level = event.get("level", "info")
        self.counts[level] = self.counts.get(level, 0) + 1
        e = {"t": event.get("t"), "ts": round(time.time(), 6), **event}
        for listener in self.listeners:
            listener(e)
        if _LEVELS.get(level, 20) < self.min_level:
            return
        self._writer.q.put(self._render(None, level, e))

    def write(self, e: dict[str, Any]) -> None:
        """An event stamped elsewhere (its ``ts`` kept): counted, filtered by level, written."""
        level = e.get("level", "info")
        self.counts[level] = self.counts.get(level, 0) + 1
        if _LEVELS.get(level, 20) >= self.min_level:
            self._writer.q.put(self._render(None, level, e))

    def reopen(self) -> None:
        self._writer.q.put(_REOPEN)

    @property
    def write_errors(self) -> int:
        return self._writer.write_errors

    def emit_all(self, events: list[dict[str, Any]]) -> None:
        for e in events:
            self.emit(e)

    def close(self) -> None:
        self._writer.q.put(None)
        self._writer.join(timeout=5.0)


def _warn(line: str) -> None:
    try:
        print(f"plcd: {line}", file=sys.stderr, flush=True)
    except OSError:
        pass


def session_start_record(config_path: str | Path, argv: list[str]) -> dict[str, Any]:
    """What a session log begins with: who ran what, on which config (its SHA-256)."""
    from plc_ctrl import __version__

    path = Path(config_path)
    try:
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError:
        digest = None
    return {"t": 0.0, "event": "session_start", "level": "info", "version": __version__, "pid": os.getpid(),
            "config": str(path.resolve()), "config_sha256": digest, "argv": list(argv)}
