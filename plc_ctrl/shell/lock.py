"""One daemon a robot: an exclusive ``flock`` on a lock file, held for plcd's lifetime.

Two plcd on one state directory both ran and drove, and the journal — last writer wins — held one
daemon's angles, all "known", while the other robot stood elsewhere. So plcd takes
``STATE_DIR/plcd.lock`` (and, for a ``--socket`` outside the state directory, ``SOCKET.lock``)
before it opens the bus, and a second one is refused in one line naming the holder's pid. The
lock is the kernel's: it goes with the process, however it ends (no stale lock after a crash or a
kill -9). The file (mode 0600) holds the holder's pid, for the message only.
"""

from __future__ import annotations

import fcntl
import os
from pathlib import Path

LOCK_NAME = "plcd.lock"


class LockError(Exception):
    pass


class DaemonLock:
    def __init__(self, path: Path, what: str):
        self.path = Path(path)
        self.what = what
        self.fd = -1

    def acquire(self) -> "DaemonLock":
        try:
            self.path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o600)
        except OSError as e:
            raise LockError(f"{self.what}: cannot open its lock {self.path}: {e.strerror or e}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _read_pid(fd)
            os.close(fd)
            who = f"plcd pid {holder}" if holder else "another plcd"
            raise LockError(f"{self.what}: in use by {who} (it holds {self.path}): one plcd a robot — stop that "
                            f"one first (plc stop, or kill -TERM {holder or 'its pid'})") from None
        self.fd = fd  # held from here on, whether or not the pid can be written
        try:
            os.fchmod(fd, 0o600)
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())
        except OSError:
            pass  # (a full disk: the lock holds all the same; only its message loses the pid)
        return self

    def release(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)  # (the file stays: removing it would race the next plcd's open)
            self.fd = -1


def _read_pid(fd: int) -> int | None:
    try:
        text = os.pread(fd, 32, 0).decode().strip()
        return int(text) if text else None
    except (OSError, ValueError):
        return None


def daemon_locks(state_dir: Path | None, socket: Path | None) -> list[DaemonLock]:
    """The locks a plcd takes: its state directory's, and its socket's when that lies elsewhere."""
    locks = []
    if state_dir is not None:
        locks.append(DaemonLock(state_dir / LOCK_NAME, f"--state-dir {state_dir}"))
    if socket is not None and (state_dir is None or socket.parent.resolve() != state_dir.resolve()):
        locks.append(DaemonLock(socket.with_name(socket.name + ".lock"), f"--socket {socket}"))
    return locks
