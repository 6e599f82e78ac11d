"""The joint-angle estimate on disk (invariant 7).

There are no joint encoders: the estimate is dead reckoning, so it is journaled atomically
(write a temp file, fsync it, rename, fsync the directory) after every committed step, with
every joint known or uncertain (and why), and the joints whose move has begun listed
``in_motion``. The controller journals a move as ``in_motion`` and waits until that write is
durable before it releases the tendon, so a crash or power cut never leaves a journal older than
the robot without saying so: at start, a journal that lists a joint ``in_motion`` makes that
joint uncertain.

A journal written for another robot, or for another number of joints, is refused (and left
where it is): it would silently replace the estimate with someone else's.
"""

from __future__ import annotations

import errno
import json
import os
import queue
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from plc_ctrl.control.recent import Recent

JOURNAL_NAME = "journal.json"
JOURNAL_ERRORS_KEPT = 100  # a disk that keeps failing is said by its newest errors and a count
JOURNAL_WRITE_ATTEMPTS = 3  # the state directory removed or moved while a write was under way
MAX_JOURNAL_BYTES = 1 << 20  # a 64-joint robot's journal is a few kB


class JournalError(ValueError):
    pass


@dataclass(frozen=True)
class JournalState:
    robot: str
    q_deg: dict[str, list[float]]
    uncertain: dict[str, dict[int, dict[str, Any]]] = field(default_factory=dict)  # chain → joint → reason, t
    in_motion: dict[str, list[int]] = field(default_factory=dict)  # chain → joints whose move began
    t: float = 0.0
    joints: dict[str, int] | None = None  # chain → joint count, when the journal says


def _fsync_dir(directory: Path) -> None:
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_journal_body(state_dir: Path, body: dict[str, Any]) -> None:
    """Atomically, durably; a directory removed under a running plcd is made again, and a write
    that landed in a directory moved away meanwhile is written again (it would be lost with it)."""
    final = state_dir / JOURNAL_NAME
    for attempt in range(JOURNAL_WRITE_ATTEMPTS):
        try:
            _write_once(state_dir, final, body)
        except FileNotFoundError:
            if attempt == JOURNAL_WRITE_ATTEMPTS - 1:
                raise
            continue
        if final.exists():
            return
    raise FileNotFoundError(errno.ENOENT, f"{state_dir} keeps vanishing", str(final))


def _write_once(state_dir: Path, final: Path, body: dict[str, Any]) -> None:
    state_dir.mkdir(mode=0o700, parents=True, exist_ok=True)
    tmp = state_dir / (JOURNAL_NAME + ".tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, 0o600)
    os.fchmod(fd, 0o600)  # where the robot stands is plcd's user's business only
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        json.dump(body, f, allow_nan=False)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, final)
    _fsync_dir(state_dir)  # the rename itself must survive a power cut


def _parse(body: Any) -> JournalState:
    if not isinstance(body, dict):
        raise TypeError("not a JSON object")
    q_deg = {str(k): [float(x) for x in v] for k, v in body["q_deg"].items()}
    in_motion_raw = body.get("in_motion")
    in_motion: dict[str, list[int]] = {}
    if isinstance(in_motion_raw, dict) and "chain" in in_motion_raw:  # format 1: one move, or null
        in_motion = {str(in_motion_raw["chain"]): [int(in_motion_raw["joint"])]}
    elif isinstance(in_motion_raw, dict):
        in_motion = {str(c): sorted(int(j) for j in js) for c, js in in_motion_raw.items()}
    elif in_motion_raw is not None:
        raise TypeError("in_motion must be an object or null")
    uncertain = {str(c): {int(j): {"reason": str(d["reason"]), "t": float(d.get("t", 0.0))} for j, d in js.items()}
                 for c, js in (body.get("uncertain") or {}).items()}
    joints = body.get("joints")
    return JournalState(str(body["robot"]), q_deg, uncertain, in_motion, float(body.get("t", 0.0)),
                        {str(c): int(n) for c, n in joints.items()} if joints is not None else None)


def read_journal(state_dir: Path) -> JournalState | None:
    """The journal, or None where there is none. Anything at its path that is not a readable
    regular file holding a journal (a directory, a FIFO, a link to a device or to nowhere, JSON
    nested past reason) is refused in one line, never waited on and never taken for "none"."""
    from plc_ctrl.reader import ConfigError, read_regular_file

    path = state_dir / JOURNAL_NAME
    hint = "move it away to start from the config's initial angles"
    try:
        os.lstat(path)
    except FileNotFoundError:
        return None
    except OSError as e:
        raise JournalError(f"{path}: cannot read the journal ({e.strerror or e}): {hint}") from None
    try:
        data = read_regular_file(path, limit=MAX_JOURNAL_BYTES)
    except ConfigError as e:
        raise JournalError(f"{e}: {hint}") from None
    if len(data) > MAX_JOURNAL_BYTES:
        raise JournalError(f"{path}: larger than a journal can be ({MAX_JOURNAL_BYTES} bytes): {hint}")
    try:
        return _parse(json.loads(data.decode("utf-8")))
    except (ValueError, KeyError, TypeError, AttributeError, UnicodeDecodeError, RecursionError) as e:
        raise JournalError(f"{path}: unreadable journal ({type(e).__name__}: {e}); {hint}") from None


def check_fits(state: JournalState, robot: str, joints: dict[str, int], path: Path) -> None:
    """Refuse a journal of another robot or shape, naming what differs; it stays on disk."""
    hint = "move it away (it is kept) to start from the config's initial angles"
    if state.robot != robot:
        raise JournalError(f"{path}: journal is of robot {state.robot!r}, the config is {robot!r}: {hint}")
    for chain, n in joints.items():
        q = state.q_deg.get(chain)
        if q is None:
            raise JournalError(f"{path}: journal has no chain {chain!r} (it has {', '.join(state.q_deg)}): {hint}")
        if len(q) != n:
            raise JournalError(f"{path}: journal has {len(q)} joints for chain {chain!r}, the config {n}: {hint}")
    extra = sorted(set(state.q_deg) - set(joints))
    if extra:
        raise JournalError(f"{path}: journal has chain {extra[0]!r}, which the config does not: {hint}")
    for chain, js in list(state.uncertain.items()) + [(c, {j: None for j in v}) for c, v in state.in_motion.items()]:
        bad = [j for j in js if chain not in joints or not 1 <= j <= joints[chain]]
        if bad:
            raise JournalError(f"{path}: journal names joint {bad[0]} of chain {chain!r}, which the config does not "
                               f"have: {hint}")


class JournalWriter:
    """Writes journal states on a thread, in order, so the control loop never waits on fsync.

    Every state carries a sequence number; ``durable_seq`` is the last one on disk, which the
    shell passes back to the controller (it releases a tendon only once the ``in_motion`` record
    is durable). ``flush()`` waits until everything put is written (lockstep runs use it so the
    virtual clock never overtakes the disk)."""

    def __init__(self, state_dir: Path):
        self.state_dir = state_dir
        self.writes = 0
        self.errors: Recent[str] = Recent(JOURNAL_ERRORS_KEPT)  # a disk that keeps failing: the newest, counted
        self.durable_seq = 0
        self._q: "queue.Queue[tuple[int, dict[str, Any]] | None]" = queue.Queue()
        self._thread = threading.Thread(target=self._run, name="plc-journal", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while True:
            item = self._q.get()
            try:
                if item is None:
                    return
                seq, body = item
                try:
                    write_journal_body(self.state_dir, body)
                    self.writes += 1
                    self.durable_seq = seq
                except OSError as e:  # not acknowledged: the controller will not release on it
                    self.errors.append(f"{self.state_dir / JOURNAL_NAME}: {e.strerror or e}")
            finally:
                self._q.task_done()

    def put(self, seq: int, body: dict[str, Any]) -> None:
        self._q.put((seq, body))

    def flush(self) -> None:
        self._q.join()

    def close(self) -> None:
        self._q.put(None)
        self._thread.join(timeout=10.0)
