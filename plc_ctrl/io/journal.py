"""The joint-angle estimate on disk (DESIGN.md invariant 7).

There are no joint encoders: the estimate is dead reckoning, so it is journaled atomically
(write a temp file, fsync, rename) after every committed step, and marked ``in_motion`` while a
joint is released. A journal found ``in_motion`` at start means the daemon died mid-move.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

JOURNAL_NAME = "journal.json"


class JournalError(ValueError):
    pass


@dataclass(frozen=True)
class JournalState:
    robot: str
    q_deg: dict[str, list[float]]
    in_motion: dict[str, Any] | None  # {"chain", "joint"} of the move that did not finish
    t: float


def write_journal(state_dir: Path, state: JournalState) -> None:
    state_dir.mkdir(parents=True, exist_ok=True)
    final = state_dir / JOURNAL_NAME
    tmp = state_dir / (JOURNAL_NAME + ".tmp")
    body = {"robot": state.robot, "q_deg": state.q_deg, "in_motion": state.in_motion, "t": state.t}
    with open(tmp, "w", encoding="utf-8") as f:
        json.dump(body, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, final)


def read_journal(state_dir: Path) -> JournalState | None:
    path = state_dir / JOURNAL_NAME
    if not path.exists():
        return None
    try:
        body = json.loads(path.read_text())
        return JournalState(str(body["robot"]), {k: [float(x) for x in v] for k, v in body["q_deg"].items()},
                            body.get("in_motion"), float(body.get("t", 0.0)))
    except (ValueError, KeyError, TypeError, AttributeError) as e:
        raise JournalError(f"{path}: unreadable journal: {e}") from None


class JournalWriter:
    """Writes journal states on a thread, in order, so the control loop never waits on fsync."""

    def __init__(self, state_dir: Path):
        import queue
        import threading

        self.state_dir = state_dir
        self.writes = 0
        self.errors: list[str] = []
        self._q: "queue.SimpleQueue[JournalState | None]" = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name="plc-journal", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            state = self._q.get()
            if state is None:
                return
            try:
                write_journal(self.state_dir, state)
                self.writes += 1
            except OSError as e:
                self.errors.append(str(e))

    def put(self, state: JournalState) -> None:
        self._q.put(state)

    def close(self) -> None:
        self._q.put(None)
        self._thread.join(timeout=10.0)
