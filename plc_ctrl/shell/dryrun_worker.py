"""Dry runs in a process of their own, each with a time limit (the service process's side, and the
worker's ``main``).

A dry run is the one costly thing a client can ask for (a task of 200 ``reach`` steps took
~150 ms; a reach on a long chain builds a workspace or runs a meet-in-the-middle search), and
Python cannot stop a thread. So the service process hands each one to a worker process —
``python -m plc_ctrl.shell.dryrun_worker`` on pipes, length-prefixed pickles — and at the limit
kills it (one line: which task, how long) and starts a fresh one. The worker keeps its caches
(workspaces, k-d trees) between dry runs, and reads a task file only if it is a regular file
(``reader.read_regular_file``: a FIFO is refused, never waited on).
"""

from __future__ import annotations

import asyncio
import os
import pickle
import struct
import sys
from typing import Any

from .replies import ApiError

_LEN = struct.Struct(">I")
START_TIMEOUT_S = 20.0  # a worker's imports, on a loaded machine


# -- the service process's side ----------------------------------------------------------------
class DryRunner:
    def __init__(self, config_path: str, config_text: str, limit_s: float):
        self.config_path = config_path
        self.config_text = config_text
        self.limit_s = limit_s
        self.proc: asyncio.subprocess.Process | None = None
        self.killed = 0
        self.running: str | None = None  # the task being dry-run, if any
        self._lock = asyncio.Lock()

    async def start(self) -> None:
        """Start a worker now (a warm one waits for the first dry run)."""
        async with self._lock:
            if self.proc is None or self.proc.returncode is not None:
                await self._start()

    async def _start(self) -> None:
        self.proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "plc_ctrl.shell.dryrun_worker", stdin=asyncio.subprocess.PIPE,
            stdout=asyncio.subprocess.PIPE, stderr=None)
        await self._send({"config_path": self.config_path, "config_text": self.config_text})
        try:  # its imports and the config: not part of any dry run's time
            await asyncio.wait_for(self._receive(), START_TIMEOUT_S)
        except (asyncio.TimeoutError, asyncio.IncompleteReadError):
            self._kill()
            raise ApiError(f"the dry-run worker did not start within {START_TIMEOUT_S:g} s", "internal") from None

    async def _send(self, obj: Any) -> None:
        assert self.proc is not None and self.proc.stdin is not None
        data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
        self.proc.stdin.write(_LEN.pack(len(data)) + data)
        await self.proc.stdin.drain()

    async def _receive(self) -> Any:
        assert self.proc is not None and self.proc.stdout is not None
        head = await self.proc.stdout.readexactly(_LEN.size)
        return pickle.loads(await self.proc.stdout.readexactly(_LEN.unpack(head)[0]))

    @property
    def busy(self) -> bool:
        """A dry run is in progress (a worker starting is not one: a dry run waits for it)."""
        return self.running is not None

    async def run(self, request: dict[str, Any], task_name: str) -> dict[str, Any]:
        """One dry run: its result, or ApiError (the task refused, or stopped at the limit)."""
        self.running = task_name
        async with self._lock:
            try:
                if self.proc is None or self.proc.returncode is not None:
                    await self._start()
                try:
                    await asyncio.wait_for(self._send(request), self.limit_s)
                    reply = await asyncio.wait_for(self._receive(), self.limit_s)
                except asyncio.TimeoutError:
                    self._kill()
                    raise ApiError(f"the dry run of {task_name} took longer than {self.limit_s:g} s: stopped "
                                   f"(plcd --dry-run-limit-s; a shorter task, or fewer reach steps)") from None
                except (asyncio.IncompleteReadError, ConnectionError, BrokenPipeError):
                    self._kill()
                    raise ApiError(f"the dry run of {task_name} ended its worker process: refused",
                                   "internal") from None
            finally:
                self.running = None
        if not reply["ok"]:
            raise ApiError(reply["error"], reply.get("code", "bad_request"))
        return reply

    def _kill(self) -> None:
        self.kill()
        self.killed += 1
        self.proc = None  # the next dry run starts a fresh worker

    def kill(self) -> None:
        """Now, whatever it is doing (even stopped: SIGKILL needs no cooperation)."""
        if self.proc is not None and self.proc.returncode is None:
            try:
                self.proc.kill()
            except ProcessLookupError:
                pass

    async def close(self) -> None:
        if self.proc is None:
            return
        if self.proc.returncode is None:
            self.proc.kill()
        try:
            await asyncio.wait_for(self.proc.wait(), 5.0)
        except asyncio.TimeoutError:
            pass
        self.proc = None


# -- the worker --------------------------------------------------------------------------------
def _read(stream: Any) -> Any:
    head = stream.read(_LEN.size)
    if len(head) < _LEN.size:
        return None
    n = _LEN.unpack(head)[0]
    body = stream.read(n)
    return pickle.loads(body) if len(body) == n else None  # (cut short: the service process is gone)


def _write(stream: Any, obj: Any) -> None:
    data = pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(_LEN.pack(len(data)) + data)
    stream.flush()


def dry_run(cfg: Any, request: dict[str, Any]) -> dict[str, Any]:
    from plc_ctrl.config import ConfigError
    from plc_ctrl.io.record import decode_estimate
    from plc_ctrl.reader import parse_yaml_bytes, read_regular_file
    from plc_ctrl.control.tasks import parse_task

    try:
        where = request["where"]
        data = request.get("data")
        if request.get("path") is not None:
            data = parse_yaml_bytes(read_regular_file(request["path"]), request["path"])
        task = parse_task(data, cfg, where, decode_estimate(cfg, request["estimate"]))
    except ConfigError as e:
        return {"ok": False, "code": "bad_request", "error": str(e)}
    except Exception as e:  # a bug in a dry run refuses the task; the worker goes on
        return {"ok": False, "code": "internal", "error": f"internal error in the dry run: {type(e).__name__}: {e}"}
    return {"ok": True, "name": task.name, "goals": list(task.goals), "joint_moves": task.joint_moves,
            "plan": [p.as_dict() for p in task.plan]}


def _die_with_parent() -> None:
    """Killed with the service process that started it, however that one ends."""
    import ctypes
    import signal

    try:
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def main() -> int:
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the terminal's Ctrl-C is plcd's to handle
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, (signal.SIGTERM,))
    _die_with_parent()
    try:
        os.nice(10)  # on a small robot computer a dry run yields the CPU to the control loop
    except OSError:
        pass
    stdin, stdout = sys.stdin.buffer, sys.stdout.buffer
    sys.stdout = sys.stderr  # nothing else may write on the reply pipe
    try:
        return _serve(stdin, stdout)
    except (BrokenPipeError, EOFError, ConnectionError):
        return 0  # the service process is gone: so is the reason to go on


def _serve(stdin: Any, stdout: Any) -> int:
    from plc_ctrl.config import parse_config
    from plc_ctrl.reader import parse_yaml

    hello = _read(stdin)
    if hello is None:
        return 0
    cfg = parse_config(parse_yaml(hello["config_text"], hello["config_path"]), hello["config_path"])
    import plc_ctrl.io.record  # noqa: F401  (what every dry run needs, loaded before the first is timed)
    import plc_ctrl.control.dryrun  # noqa: F401
    import plc_ctrl.control.tasks  # noqa: F401
    from plc_ctrl.control.goals.registry import kinds

    kinds()  # every goal kind's module

    _write(stdout, {"ready": True})
    while True:
        request = _read(stdin)
        if request is None:
            return 0
        _write(stdout, dry_run(cfg, request))


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    sys.exit(main())
