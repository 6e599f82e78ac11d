"""plcd's API: JSON lines on a Unix socket, served in the daemon's asyncio loop beside the tick.

One request object a line, ``{"id": …, "op": …, …}``; one reply a line, ``{"id": …, "ok": true,
"result": …}`` or ``{"id": …, "ok": false, "error": "one line", "code": …}``. Subscriptions
stream ``{"stream": "event" | "telemetry", …}`` lines on the same connection until it closes.

Every request is handled between ticks (the loop runs one thing at a time); a dry run, the one
costly step, runs on a worker thread from a copy of the estimate. Nothing here waits on a client:
a client whose unsent lines pass ``max_buffer_bytes`` is dropped.

Who may talk: the socket is mode 0600 in a directory only plcd's user can enter, and a peer of
another uid (SO_PEERCRED) is refused.
"""

from __future__ import annotations

import asyncio
import dataclasses
import json
import os
import socket
import stat
import struct
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from firmware_protocol import PROTOCOL_VERSION, dbc_hash
from plc_ctrl import __version__
from plc_ctrl.config import ConfigError
from plc_ctrl.control.estimate import Estimate
from plc_ctrl.jsonout import dumps_compact
from plc_ctrl.live import node_health, telemetry
from plc_ctrl.reader import Reader, load_yaml, one_line

API_VERSION = 1
MAX_LINE_BYTES = 64 * 1024
MAX_CLIENTS = 16
MAX_BUFFER_BYTES = 1 << 20  # a client's unsent lines beyond this: it is too slow, dropped
MAX_SUN_PATH = 107  # bytes of a Unix socket path (sun_path less its NUL)
RECENT_GOALS = 20  # goal records in a status
KEPT_SUBMISSIONS = 1000  # submissions a wait may name (older ended ones are forgotten)
LOOP_WINDOW = 1250  # ticks the status's loop timing covers (5 s at 250 Hz)
LOOP_REPORT_EVERY_S = 0.25  # its percentiles are recomputed at most this often
LEVELS = ("debug", "info", "warning", "error")
OPS = ("status", "submit", "wait", "stop", "clear", "estop", "set_estimate", "locate", "subscribe", "version")
SOCKET_NAME = "plcd.sock"


class ApiError(Exception):
    """A request refused: one line, and a code (``bad_request``, ``busy``, ``state``)."""

    def __init__(self, message: str, code: str = "bad_request"):
        super().__init__(one_line(message))
        self.code = code


# ---------------------------------------------------------------------------------------------
# the socket's place


def socket_problem(path: Path) -> str | None:
    """Why plcd cannot serve at ``path`` (one line), or None. The directory must exist or be
    creatable (0700), belong to this user and be closed to others; a live plcd there is refused."""
    if len(os.fsencode(str(path))) > MAX_SUN_PATH:
        return f"--socket {path}: longer than {MAX_SUN_PATH} bytes (a Unix socket path): use a shorter one"
    directory = path.parent
    try:
        directory.mkdir(mode=0o700, parents=True, exist_ok=True)
        st = os.stat(directory)
    except OSError as e:
        return f"--socket {path}: cannot create its directory: {e.strerror or e}"
    if st.st_uid != os.getuid():
        return f"--socket {path}: its directory {directory} belongs to uid {st.st_uid}, not to plcd's ({os.getuid()})"
    if st.st_mode & 0o077:
        return (f"--socket {path}: others can enter its directory {directory} (mode {stat.S_IMODE(st.st_mode):04o}): "
                f"chmod 700 {directory}, or give --socket in a directory only you can enter")
    if path.exists() or path.is_symlink():
        if not stat.S_ISSOCK(os.lstat(path).st_mode):
            return f"--socket {path}: exists and is not a socket"
        if _socket_answers(path):
            return f"--socket {path}: another plcd is serving there"
    return None


def _socket_answers(path: Path) -> bool:
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(1.0)
        try:
            s.connect(str(path))
            return True
        except OSError:
            return False  # a socket left by a plcd that died: replaced


def peer_uid(sock: Any) -> int | None:
    try:
        _, uid, _ = struct.unpack("3i", sock.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i")))
        return uid
    except (OSError, AttributeError):
        return None


# ---------------------------------------------------------------------------------------------
# requests


def _refuse_constant(name: str) -> Any:
    raise ValueError(f"{name} is not JSON")


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in pairs:
        if k in out:
            raise ValueError(f"duplicate key {k!r}")
        out[k] = v
    return out


def parse_request(line: bytes) -> tuple[Any, dict[str, Any]]:
    """A request line → (its id, the request), or ApiError (the id when it could be read)."""
    try:
        obj = json.loads(line.decode("utf-8"), parse_constant=_refuse_constant, object_pairs_hook=_no_duplicates)
    except UnicodeDecodeError as e:
        raise ApiError(f"request: not UTF-8 text (byte 0x{line[e.start]:02x} at {e.start})") from None
    except RecursionError:
        raise ApiError("request: nested too deeply") from None
    except ValueError as e:  # JSONDecodeError, NaN, huge integers, duplicate keys
        raise ApiError(f"request: not JSON: {e}") from None
    if not isinstance(obj, dict):
        raise ApiError("request: must be a JSON object {\"id\": …, \"op\": …}")
    rid = obj.get("id")
    if not (rid is None or isinstance(rid, (str, int, float))) or isinstance(rid, bool):
        raise ApiError("request: id: must be a string, a number or null")
    return rid, obj


class _Lines:
    """Splits a stream into lines of at most ``limit`` bytes; a longer line is skipped whole and
    reported as ``TOO_LONG`` (the connection stays usable)."""

    TOO_LONG = object()

    def __init__(self, reader: asyncio.StreamReader, limit: int):
        self.reader, self.limit = reader, limit
        self.buf = bytearray()
        self.skipping = False

    async def next(self) -> Any:
        """The next line (bytes, without its newline), TOO_LONG, or None at the end."""
        while True:
            nl = self.buf.find(b"\n")
            if nl >= 0:
                line = bytes(self.buf[:nl])
                del self.buf[: nl + 1]
                if self.skipping:
                    self.skipping = False
                    return self.TOO_LONG
                if len(line) > self.limit:
                    return self.TOO_LONG
                return line
            if len(self.buf) > self.limit:
                self.skipping = True
                self.buf.clear()
            chunk = await self.reader.read(65536)
            if not chunk:
                return None
            self.buf += chunk


# ---------------------------------------------------------------------------------------------
# goals submitted through the API


class GoalBook:
    """Which goals came in which submission, and how each ended (the controller's goal records).
    A submission's goals are named ``#N steps[i]`` so their records can be told apart.

    A daemon runs for weeks: the book keeps the newest ``KEPT_SUBMISSIONS`` submissions (older
    ended ones are forgotten, and counted; the event log has every goal's end). It reads the
    controller's window of goal records at every submission, status and wait: submissions run one
    at a time, so a submission's records are read before the window can drop them. A record
    dropped unread all the same (a queue longer than the window, aborted at once) is counted
    (``unread``), and its goal is reported ``unknown``."""

    def __init__(self, controller: Any):
        self.c = controller
        self.submissions: dict[int, list[str]] = {}
        self.ended: dict[str, dict[str, Any]] = {}
        self._wheres: set[str] = set()  # the goals of the submissions kept
        self._seen = 0
        self._next = 1
        self.forgotten = 0
        self.unread = 0
        self._unsettled = False  # records were dropped unread: their goals are to be marked unknown
        self._first = 0 if controller.goals else 1  # the first submission's number
        self.version = 0  # changes with every submission (a status built before it is stale)
        if controller.goals:  # a --run task queued before the API started
            self._keep(0, [g.where for g in controller.goals])

    def add(self, goals: list[Any]) -> tuple[int, list[Any]]:
        self._update()
        n, self._next = self._next, self._next + 1
        self.version += 1
        named = [dataclasses.replace(g, where=f"#{n} {g.where}") for g in goals]
        self._keep(n, [g.where for g in named])
        self._forget_old()
        return n, named

    def _keep(self, n: int, wheres: list[str]) -> None:
        self.submissions[n] = wheres
        self._wheres.update(wheres)

    def _forget_old(self) -> None:
        """The oldest ended submissions beyond ``KEPT_SUBMISSIONS`` go, with their records."""
        while len(self.submissions) > KEPT_SUBMISSIONS:
            n = next(iter(self.submissions))
            if any(w not in self.ended for w in self.submissions[n]):
                return  # still running (submissions run in order)
            for w in self.submissions.pop(n):
                del self.ended[w]
                self._wheres.discard(w)
            self.forgotten += 1

    def _update(self) -> None:
        records, lost = self.c.goal_records.since(self._seen)
        self.unread += lost
        self._unsettled = self._unsettled or lost > 0
        for r in records:
            if r["where"] in self._wheres:
                self.ended[r["where"]] = r
        self._seen = self.c.goal_records.total
        if self._unsettled and not self.c.busy:  # nothing queued or running: what has not ended, ended unread
            for w in self._wheres:
                self.ended.setdefault(w, {"where": w, "outcome": "unknown", "error":
                                          "its record left the controller's window unread (the event log has it)"})
            self._unsettled = False

    def why_unknown(self, n: int) -> str:
        """Why ``wait n`` names no submission it can answer for."""
        if self._first <= n < self._next:
            return (f"submission {n} is forgotten: plcd keeps the newest {KEPT_SUBMISSIONS} "
                    f"(the event log has its goals)")
        ns = list(self.submissions)
        known = ", ".join(map(str, ns)) if len(ns) <= 10 else f"{ns[0]} … {ns[-1]}"
        return f"no submission {n} (known: {known or 'none'})"

    def outcome(self, n: int) -> dict[str, Any] | None:
        """None while a goal of submission ``n`` is queued or running; else its records."""
        self._update()
        wheres = self.submissions[n]
        if any(w not in self.ended for w in wheres):
            return None
        records = [self.ended[w] for w in wheres]
        return {"submission": n, "ok": all(r["outcome"] == "done" for r in records), "goals": records}

    def report(self) -> dict[str, Any]:
        self._update()
        c = self.c
        queued = [g.where for g in c.goals]
        waiting = set(queued)
        running = None
        if c.busy:
            running = next((w for ws in reversed(self.submissions.values()) for w in ws  # the newest runs
                            if w not in self.ended and w not in waiting), None)
        return {"queued": queued, "running": running, "done": c.goals_done, "failed": c.goals_failed,
                "aborted": c.goals_aborted, "recent": c.goal_records[-RECENT_GOALS:],
                "records": {"kept": len(c.goal_records), "dropped": c.goal_records.dropped,
                            "unread": self.unread, "submissions_forgotten": self.forgotten}}


# ---------------------------------------------------------------------------------------------
# the server


class _Client:
    def __init__(self, writer: asyncio.StreamWriter, max_buffer: int, on_drop: Callable[["_Client"], None]):
        self.writer = writer
        self.max_buffer = max_buffer
        self.on_drop = on_drop
        self.closed = False
        self.events_level: int | None = None  # subscribed to events at this level and above
        self.telemetry: asyncio.Task | None = None

    def send(self, obj: dict[str, Any]) -> None:
        self.send_text(_dumps(obj) + "\n")

    def send_text(self, text: str) -> None:
        if self.closed:
            return
        transport = self.writer.transport
        if transport.is_closing():
            self.close()
            return
        transport.write(text.encode())
        if transport.get_write_buffer_size() > self.max_buffer:  # too slow: dropped, never waited for
            self.on_drop(self)
            self.close(abort=True)

    def close(self, abort: bool = False) -> None:
        if self.closed:
            return
        self.closed = True
        if self.telemetry is not None:
            self.telemetry.cancel()
        if abort:
            self.writer.transport.abort()
        else:
            self.writer.close()


_dumps = dumps_compact


class ApiServer:
    """Serves the API for ``session`` at ``path``. ``timing`` (the loop's LoopTiming: period_s,
    recent_s(part, n), ticks, overruns, skipped_ticks) feeds the status's loop figures."""

    def __init__(self, session: Any, path: Path, timing: Any = None, *, allowed_uid: int | None = None,
                 max_clients: int = MAX_CLIENTS, max_buffer_bytes: int = MAX_BUFFER_BYTES,
                 max_line_bytes: int = MAX_LINE_BYTES):
        self.session = session
        self.c = session.controller
        self.path = Path(path)
        self.timing = timing
        self.allowed_uid = os.getuid() if allowed_uid is None else allowed_uid
        self.max_clients = max_clients
        self.max_buffer_bytes = max_buffer_bytes
        self.max_line_bytes = max_line_bytes
        self.book = GoalBook(self.c)
        self.clients: set[_Client] = set()
        self.dropped = 0
        self.refused = 0
        self._server: asyncio.AbstractServer | None = None
        self._inode: int | None = None
        self._submitting = asyncio.Lock()
        self._pending_events: list[dict[str, Any]] = []
        self._flush_scheduled = False
        self._cache: dict[str, tuple[Any, Any]] = {}
        self._waits: set[asyncio.Task] = set()
        self._handlers: set[asyncio.Task] = set()

    # -- life ------------------------------------------------------------------------------
    async def start(self) -> None:
        old = os.umask(0o177)  # the socket is born 0600
        try:
            self._server = await asyncio.start_unix_server(self._serve, path=str(self.path))
        finally:
            os.umask(old)
        os.chmod(self.path, 0o600)
        self._inode = os.stat(self.path).st_ino
        if self.session.log is not None:
            self.session.log.listeners.append(self._on_event)
        self._log("api_listening", path=str(self.path))

    async def close(self) -> None:
        if self.session.log is not None and self._on_event in self.session.log.listeners:
            self.session.log.listeners.remove(self._on_event)
        if self._server is not None:
            self._server.close()
        for task in list(self._waits):  # a waiting client hears how its goals ended, or did not
            task.cancel()
        self._flush_events()
        for client in list(self.clients):
            client.close()
        if self._handlers:  # each sees its connection end, and returns
            await asyncio.wait(list(self._handlers), timeout=1.0)
        if self._server is not None:
            await self._server.wait_closed()
        try:
            if self._inode is not None and os.stat(self.path).st_ino == self._inode:
                os.unlink(self.path)
        except OSError:
            pass

    def _log(self, event: str, level: str = "info", **fields: Any) -> None:
        self.session._log({"t": round(self.session.now_s, 6), "event": event, "level": level, **fields})

    # -- one connection ----------------------------------------------------------------------
    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        client = _Client(writer, self.max_buffer_bytes, self._dropped)
        sock = writer.get_extra_info("socket")
        uid = peer_uid(sock)
        if uid != self.allowed_uid:
            self.refused += 1
            self._log("api_peer_refused", level="warning", uid=uid)
            client.send({"id": None, "ok": False, "code": "refused",
                         "error": f"peer uid {uid} is not plcd's ({self.allowed_uid}): refused"})
            client.close()
            return
        if len(self.clients) >= self.max_clients:
            self.refused += 1
            client.send({"id": None, "ok": False, "code": "busy",
                         "error": f"too many clients ({self.max_clients}): try again later"})
            client.close()
            return
        self.clients.add(client)
        me = asyncio.current_task()
        if me is not None:
            self._handlers.add(me)
        lines = _Lines(reader, self.max_line_bytes)
        try:
            while not client.closed:
                line = await lines.next()
                if line is None:
                    break
                if line is _Lines.TOO_LONG:
                    client.send({"id": None, "ok": False, "code": "bad_request",
                                 "error": f"request: longer than {self.max_line_bytes // 1024} KiB: refused"})
                    continue
                if not line.strip():
                    continue
                await self._request(client, line)
        except (ConnectionError, OSError):
            pass
        finally:
            self.clients.discard(client)
            self._handlers.discard(me)
            client.close()

    def _dropped(self, client: _Client) -> None:
        self.dropped += 1
        self.clients.discard(client)
        self._log("api_client_dropped", level="warning", why="too slow: unsent lines over "
                  f"{self.max_buffer_bytes} bytes")

    async def _request(self, client: _Client, line: bytes) -> None:
        rid: Any = None
        try:
            rid, req = parse_request(line)
            op = req.get("op")
            if op not in OPS:
                raise ApiError(f"request: op: unknown op {op!r} (known: {', '.join(OPS)})")
            r = Reader("request", "", req)
            r.raw("id", None)
            r.raw("op")
            if op == "wait":
                self._start_wait(client, rid, r)
                return
            if op == "status":  # the one op clients poll: its text is built once a tick
                r.finish()
                client.send_text(f'{{"id":{json.dumps(rid)},"ok":true,"result":{self._status_text()}}}\n')
                return
            handler = getattr(self, f"_op_{op}")
            result = handler(client, r)
            if asyncio.iscoroutine(result):
                result = await result
            client.send({"id": rid, "ok": True, "result": result})
        except ApiError as e:
            client.send({"id": rid, "ok": False, "code": e.code, "error": str(e)})
        except ConfigError as e:
            client.send({"id": rid, "ok": False, "code": "bad_request", "error": str(e)})
        except Exception as e:  # a bug here must not take the daemon down
            self._log("api_internal_error", level="error", error=f"{type(e).__name__}: {e}")
            client.send({"id": rid, "ok": False, "code": "internal", "error": one_line(f"internal error: {type(e).__name__}: {e}")})

    # -- ops ---------------------------------------------------------------------------------
    def _op_version(self, client: _Client, r: Reader) -> dict[str, Any]:
        r.finish()
        return {"plcd": __version__, "api": API_VERSION, "protocol": ".".join(map(str, PROTOCOL_VERSION)),
                "dbc_hash": dbc_hash(), "robot": self.session.cfg.name, "config": str(self.session.cfg.path),
                "pid": os.getpid()}

    def _status_text(self) -> str:
        key = (self.c.stats["ticks"], self.book.version, len(self.clients), self.dropped, self.refused)
        hit = self._cache.get("status")
        if hit is None or hit[0] != key:
            hit = (key, _dumps(self.status()))
            self._cache["status"] = hit
        return hit[1]

    def status(self) -> dict[str, Any]:
        s, c = self.session, self.c
        out = dict(self._per_tick("state", lambda: {**s.state_fields(), "nodes": node_health(s)}))
        out.update({"t": round(s.now_s, 6), "ticks": c.stats["ticks"], "busy": c.busy, "goals": self.book.report(),
                    "loop": self._loop_report(),
                    "api": {"clients": len(self.clients), "dropped": self.dropped, "refused": self.refused}})
        return out

    def _per_tick(self, key: str, build: Callable[[], Any]) -> Any:
        """``build()``, once per tick however many clients ask."""
        tick = self.c.stats["ticks"]
        hit = self._cache.get(key)
        if hit is None or hit[0] != tick:
            hit = (tick, build())
            self._cache[key] = hit
        return hit[1]

    def _loop_report(self) -> dict[str, Any] | None:
        t = self.timing
        if t is None:
            return None

        def ms(part: str) -> dict[str, float]:
            a = t.recent_s(part, LOOP_WINDOW) * 1e3
            return {} if not a.size else {"p50_ms": round(float(np.percentile(a, 50)), 3),
                                          "p99_ms": round(float(np.percentile(a, 99)), 3),
                                          "max_ms": round(float(a.max()), 3)}

        now = time.monotonic()
        hit = self._cache.get("loop")
        if hit is None or now - hit[0] > LOOP_REPORT_EVERY_S:
            hit = (now, {"period_ms": round(t.period_s * 1e3, 3), "window_ticks": min(LOOP_WINDOW, t.ticks),
                         "lateness": ms("lateness"), "compute": ms("compute")})
            self._cache["loop"] = hit
        return {**hit[1], "ticks": t.ticks, "overruns": t.overruns, "skipped_ticks": t.skipped_ticks}

    def _op_stop(self, client: _Client, r: Reader) -> dict[str, Any]:
        r.finish()
        self.c.request_stop()
        self._log("api_request", op="stop")
        return {"state": self.c.state, "stopping": True}

    def _op_clear(self, client: _Client, r: Reader) -> dict[str, Any]:
        r.finish()
        if self.c.top_state != "FAULT":
            raise ApiError(f"nothing to clear: the robot is {self.c.state}, not in FAULT "
                           "(a clear acts on a fault present now)", "state")
        self.c.request_clear_faults()
        self._log("api_request", op="clear", fault=self.c.fault_reason)
        return {"state": self.c.state, "clearing": self.c.fault_reason}

    def _op_estop(self, client: _Client, r: Reader) -> dict[str, Any]:
        r.finish()
        self.c.request_estop()
        self._log("api_request", op="estop", level="warning")
        return {"state": self.c.state, "estop": "sent with the next tick"}

    async def _op_submit(self, client: _Client, r: Reader) -> dict[str, Any]:
        given = [k for k in ("task", "steps", "path") if r.has(k)]
        if len(given) != 1:
            raise ApiError("request: give one of task (a task mapping), steps (a list) or path (a task file)")
        source = r.string("source", "request")  # what error lines call the task (a client's file name)
        if given[0] == "task":
            data, where = r.raw("task"), source
        elif given[0] == "steps":
            data, where = {"name": r.string("name", "api"), "steps": r.sequence("steps")}, source
        else:
            path = Path(r.string("path"))
            if not path.is_absolute():
                raise ApiError(f"request: path: must be an absolute path (plcd's working directory is not "
                               f"yours), got {str(path)!r}")
            data, where = None, str(path)
        r.finish()
        return await self._submit(data, where)

    async def _op_set_estimate(self, client: _Client, r: Reader) -> dict[str, Any]:
        return await self._one_step("set_estimate", r, ("chain", "q_deg"))

    async def _op_locate(self, client: _Client, r: Reader) -> dict[str, Any]:
        return await self._one_step("locate", r, ("chain", "tip_mm", "tolerance_mm"))

    async def _one_step(self, kind: str, r: Reader, keys: tuple[str, ...]) -> dict[str, Any]:
        """An op that is one task step: read by the task reader, dry-run, queued like a submit."""
        body = {k: r.raw(k) for k in keys if r.has(k)}
        r.finish()
        return await self._submit({"name": kind, "steps": [{kind: body}]}, "request")

    async def _submit(self, data: Any, where: str) -> dict[str, Any]:
        from plc_ctrl.tasks import parse_task

        async with self._submitting:  # one dry run at a time: the second sees the first's goals
            self._check_can_submit()
            start = _copy_estimate(self.c.estimate)
            cfg = self.session.cfg

            def dry_run():
                return parse_task(load_yaml(where) if data is None else data, cfg, where, start)

            task = await asyncio.get_running_loop().run_in_executor(None, dry_run)
            self._check_can_submit()  # the robot may have faulted meanwhile
            if self.c.estimate.doubts != start.doubts or self.c.estimate.q_rad != start.q_rad:
                raise ApiError("the estimate changed while the task was checked: submit again", "state")
            n, goals = self.book.add(list(task.goals))
            self.session.submit(goals)
        self._log("api_submit", submission=n, task=task.name, goals=[g.where for g in goals])
        return {"submission": n, "task": task.name, "goals": [g.where for g in goals],
                "joint_moves": task.joint_moves, "plan": [p.as_dict() for p in task.plan]}

    def _check_can_submit(self) -> None:
        c = self.c
        if c.stop_requested or c.top_state in ("STOPPING", "STOPPED"):
            raise ApiError(f"plcd is stopping (state {c.state}): nothing more is taken", "state")
        if c.top_state == "FAULT":
            raise ApiError(f"the robot is in FAULT ({c.fault_reason}): clear it first", "state")
        if c.busy:
            goals = self.book.report()
            now = [f"goal {goals['running']} running"] if goals["running"] else []
            now += [f"{len(goals['queued'])} queued"] if goals["queued"] else []
            raise ApiError(f"busy ({', '.join(now) or 'a goal ending'}): submit when they end "
                           "(plc submit --wait, or plc wait N) or stop", "busy")

    def _start_wait(self, client: _Client, rid: Any, r: Reader) -> None:
        n = r.integer("submission", lo=0)
        r.finish()
        if n not in self.book.submissions:
            raise ApiError(f"request: submission: {self.book.why_unknown(n)}")
        task = asyncio.get_running_loop().create_task(self._wait(client, rid, n))
        self._waits.add(task)
        task.add_done_callback(self._waits.discard)

    async def _wait(self, client: _Client, rid: Any, n: int) -> None:
        try:
            while not client.closed:
                out = self.book.outcome(n)
                if out is not None:
                    client.send({"id": rid, "ok": True, "result": out})
                    return
                await asyncio.sleep(0.02)
        except asyncio.CancelledError:
            client.send({"id": rid, "ok": False, "code": "state",
                         "error": f"plcd stopped before submission {n} ended (state {self.c.state})"})

    def _op_subscribe(self, client: _Client, r: Reader) -> dict[str, Any]:
        events = r.raw("events", True)
        if not isinstance(events, bool):
            r.fail("must be true or false", "events")
        level = r.choice("level", LEVELS, "info", what="level")
        hz = r.number("telemetry_hz", 0, lo=0, hi=self.session.cfg.control_rate_hz)
        r.finish()
        client.events_level = LEVELS.index(level) if events else None
        if client.telemetry is not None:
            client.telemetry.cancel()
            client.telemetry = None
        if hz > 0:
            client.telemetry = asyncio.get_running_loop().create_task(self._stream_telemetry(client, hz))
        return {"events": events, "level": level, "telemetry_hz": hz}

    async def _stream_telemetry(self, client: _Client, hz: float) -> None:
        loop = asyncio.get_running_loop()
        period = 1.0 / hz
        due = loop.time()
        while not client.closed:
            due += period
            await asyncio.sleep(max(0.0, due - loop.time()))
            if loop.time() - due > period:  # fell behind (a busy loop): skip, never bunch
                due = loop.time()
            sample = self._per_tick("telemetry", lambda: _dumps({"stream": "telemetry", **telemetry(self.session)}))
            client.send_text(sample + "\n")

    # -- events, handed on after the tick that made them --------------------------------------
    def _on_event(self, e: dict[str, Any]) -> None:
        if not any(c.events_level is not None for c in self.clients):
            return
        self._pending_events.append(e)
        if not self._flush_scheduled:
            self._flush_scheduled = True
            asyncio.get_running_loop().call_soon(self._flush_events)

    def _flush_events(self) -> None:
        self._flush_scheduled = False
        events, self._pending_events = self._pending_events, []
        if not events:
            return
        lines = [(LEVELS.index(e.get("level", "info")) if e.get("level") in LEVELS else 1,
                  _dumps({"stream": "event", **e}) + "\n") for e in events]
        for client in list(self.clients):
            if client.events_level is not None:
                text = "".join(line for lvl, line in lines if lvl >= client.events_level)
                if text:
                    client.send_text(text)


def _copy_estimate(est: Estimate) -> Estimate:
    """A copy a dry run on another thread may read while the tick goes on changing the original."""
    out = Estimate(est.cfg, {k: list(v) for k, v in est.q_rad.items()})
    out.doubts = dict(est.doubts)
    out.in_motion = set(est.in_motion)
    return out


def default_socket(state_dir: Path | None) -> Path | None:
    return state_dir / SOCKET_NAME if state_dir is not None else None

