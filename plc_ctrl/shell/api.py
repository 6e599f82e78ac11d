"""plcd's API: JSON lines on a Unix socket, served by the service process.

One request object a line, ``{"id": …, "op": …, …}``; one reply a line, ``{"id": …, "ok": true,
"result": …}`` or ``{"id": …, "ok": false, "error": "one line", "code": …}``. Subscriptions
stream ``{"stream": "event" | "telemetry", …}`` lines on the same connection until it closes.

The server runs in the service process, beside the control process that ticks (``shell/``): it
reaches the robot only through its ``link`` (the newest status snapshot, and commands the control
process answers between ticks), and a dry run goes to a worker process with a time limit. So no
client, and no number of them, can make a tick late; what remains is fairness among clients:

- at most ``requests_per_turn`` requests of one connection are served before the others get a
  turn (a thousand pipelined requests do not hold the loop);
- a ``wait`` is answered when its submission ends (the control process says so), not by polling,
  and a connection may have at most ``max_waits`` pending;
- a connection that sends nothing for ``idle_timeout_s`` (with no subscription and no pending
  wait) is closed; at most ``max_clients`` connections (beyond: ``refused``). ``estop``, ``stop``
  and ``status`` also have a way in no client can take: the control process's own datagram socket
  (``shell/controlsock.py``), which ``plc`` uses for them.
- a task file (``submit`` with ``path``) is read only if it is a regular file, by the worker.

Who may talk: the socket is mode 0600 in a directory only plcd's user can enter, and a peer of
another uid (SO_PEERCRED) is refused.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import os
import socket
import stat
import struct
import time
from pathlib import Path
from typing import Any, Callable

from firmware_protocol import PROTOCOL_VERSION, dbc_hash
from plc_ctrl import __version__
from plc_ctrl.config import ConfigError
from plc_ctrl.jsonout import dumps_compact
from plc_ctrl.reader import Reader, one_line
from plc_ctrl.shell.controlsock import control_socket_path
from plc_ctrl.shell.replies import ApiError

API_VERSION = 1
MAX_LINE_BYTES = 64 * 1024
MAX_CLIENTS = 16
MAX_BUFFER_BYTES = 1 << 20  # a client's unsent lines beyond this: it is too slow, dropped
MAX_SUN_PATH = 107  # bytes of a Unix socket path (sun_path less its NUL)
REQUESTS_PER_TURN = 8  # served on one connection before the other connections get a turn
MAX_WAITS = 64  # pending waits on one connection
IDLE_TIMEOUT_S = 60.0  # a connection silent this long (no subscription, no wait) is closed
COMMAND_TIMEOUT_S = 10.0  # the control process answers between two ticks; this is for one that is gone
FRESH_S = 0.02  # a status may show the robot this long ago
ENDED_KEPT = 64
GOALS_PER_PACKET = 100  # a submission's goals cross to the control process at most this many a tick
SOCKET_CHECK_S = 1.0  # how often the socket file is checked (re-created if it vanished)
LEVELS = ("debug", "info", "warning", "error")
OPS = ("status", "submit", "wait", "stop", "clear", "estop", "set_estimate", "locate", "subscribe", "version")
SOCKET_NAME = "plcd.sock"

__all__ = ["ApiServer", "ApiError", "parse_request", "socket_problem", "default_socket", "OPS"]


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
    control = control_socket_path(path)
    if len(os.fsencode(str(staging_path(path)))) > MAX_SUN_PATH:
        return f"--socket {path}: its directory's path is too long for a Unix socket: use a shorter one"
    if len(os.fsencode(str(control))) > MAX_SUN_PATH:
        return f"--socket {path}: its control socket {control.name} would be longer than {MAX_SUN_PATH} bytes: use a shorter path"
    if path.exists() or path.is_symlink():
        if not stat.S_ISSOCK(os.lstat(path).st_mode):
            return f"--socket {path}: exists and is not a socket"
        if _socket_answers(path):
            return f"--socket {path}: another plcd is serving there"
    return None


def staging_path(path: Path) -> Path:
    """Where the API socket is bound before it is renamed into place (beside it, as short)."""
    return path.with_name(f".s{os.getpid() % 10**7}")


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


class _Client:
    def __init__(self, writer: asyncio.StreamWriter, max_buffer: int, on_drop: Callable[["_Client"], None]):
        self.writer = writer
        self.max_buffer = max_buffer
        self.on_drop = on_drop
        self.closed = False
        self.events_level: int | None = None  # subscribed to events at this level and above
        self.telemetry_hz = 0.0
        self.telemetry_due_s = 0.0
        self.waits: set[asyncio.Task] = set()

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
        self.telemetry_hz = 0.0
        if abort:
            self.writer.transport.abort()
        else:
            self.writer.close()




_dumps = dumps_compact


class ApiServer:
    """Serves the API at ``path`` for the robot behind ``link``: ``link.snapshot`` (the newest
    status from the control process, or None before the first), ``link.snapshot_version`` and
    ``link.snapshot_at`` (when it came, time.monotonic()),
    ``await link.command(op, **args)`` (the control process's reply dict), ``link.dry_run(request,
    task_name)`` (a DryRunner's ``run``), ``link.set_telemetry_hz(hz)``, ``link.log(event, **fields)``,
    and ``link.info`` (robot, config, pids, control rate). The service process feeds it the
    control process's events (``on_events``), telemetry (``on_sample``) and the submissions that
    ended (``on_outcomes``)."""

    def __init__(self, link: Any, path: Path, *, allowed_uid: int | None = None, max_clients: int = MAX_CLIENTS,
                 max_buffer_bytes: int = MAX_BUFFER_BYTES, max_line_bytes: int = MAX_LINE_BYTES,
                 requests_per_turn: int = REQUESTS_PER_TURN, max_waits: int = MAX_WAITS,
                 idle_timeout_s: float = IDLE_TIMEOUT_S):
        self.link = link
        self.path = Path(path)
        self.allowed_uid = os.getuid() if allowed_uid is None else allowed_uid
        self.max_clients = max_clients
        self.max_buffer_bytes = max_buffer_bytes
        self.max_line_bytes = max_line_bytes
        self.requests_per_turn = requests_per_turn
        self.max_waits = max_waits
        self.idle_timeout_s = idle_timeout_s
        self.clients: set[_Client] = set()
        self.dropped = 0
        self.refused = 0
        self.idle_closed = 0
        self.recreated = 0
        self._server: asyncio.AbstractServer | None = None
        self._inode: int | None = None
        self._waiters: dict[int, list[asyncio.Future]] = {}
        self._ended: dict[int, dict[str, Any]] = {}  # the newest ended submissions, for a wait that comes late
        self._handlers: set[asyncio.Task] = set()
        self._status: tuple[Any, str] | None = None
        self._watch: asyncio.Task | None = None
        self._asking: asyncio.Task | None = None
        self._stages = itertools.count(1)

    # -- life ------------------------------------------------------------------------------
    async def start(self) -> None:
        await self._listen()
        self._watch = asyncio.get_running_loop().create_task(self._watch_socket())
        self.link.log("api_listening", path=str(self.path))

    async def _listen(self) -> None:
        """Bind beside the path, listen, then rename into place: once the socket file is there it
        accepts (a client that connects the moment it appears is never refused)."""
        staging = staging_path(self.path)
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            try:
                os.unlink(staging)
            except FileNotFoundError:
                pass
            old = os.umask(0o177)  # the socket is born 0600
            try:
                sock.bind(str(staging))
            finally:
                os.umask(old)
            sock.listen(self.max_clients + 8)
            os.rename(staging, self.path)
            self._inode = os.stat(self.path).st_ino
        except OSError:
            sock.close()
            raise
        self._server = await asyncio.start_unix_server(self._serve, sock=sock)

    async def _watch_socket(self) -> None:
        """A socket file removed (by hand, by a cleaner of /tmp) leaves plcd with no API: it is made
        again, and said; one replaced by another file is left alone, and said."""
        lost_said = False
        while True:
            await asyncio.sleep(SOCKET_CHECK_S)
            try:
                if os.stat(self.path).st_ino == self._inode:
                    continue
                if not lost_said:
                    lost_said = True
                    self.link.log("api_socket_lost", level="error", path=str(self.path),
                                  why="another file is at its path: not touched; the API is unreachable there")
                continue
            except FileNotFoundError:
                pass
            old = self._server
            try:
                await self._listen()
            except OSError as e:  # (its directory gone too): tried again in a second
                if not lost_said:
                    lost_said = True
                    self.link.log("api_socket_lost", level="error", path=str(self.path),
                                  why=f"cannot make it again ({e.strerror or e}); plc estop and stop still reach "
                                      f"the control socket if it is there")
                continue
            if old is not None:
                old.close()  # (its connections go on)
            self.recreated += 1
            lost_said = False
            self.link.log("api_socket_recreated", level="warning", path=str(self.path))

    async def close(self, why: str = "plcd stopped") -> None:
        if self._watch is not None:
            self._watch.cancel()
        if self._server is not None:
            self._server.close()
        for futures in self._waiters.values():  # a waiting client hears its goals did not end
            for f in futures:
                if not f.done():
                    f.set_exception(ApiError(why, "state"))
        await asyncio.sleep(0)
        for client in list(self.clients):
            client.close(abort=True)  # (never waits on a reader that does not read)
        if self._handlers:  # each sees its connection end, and returns
            await asyncio.wait(list(self._handlers), timeout=1.0)
        try:
            if self._inode is not None and os.stat(self.path).st_ino == self._inode:
                os.unlink(self.path)
        except OSError:
            pass

    # -- one connection ----------------------------------------------------------------------
    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        client = _Client(writer, self.max_buffer_bytes, self._dropped)
        uid = peer_uid(writer.get_extra_info("socket"))
        if uid != self.allowed_uid:
            self.refused += 1
            self.link.log("api_peer_refused", level="warning", uid=uid)
            client.send({"id": None, "ok": False, "code": "refused",
                         "error": f"peer uid {uid} is not plcd's ({self.allowed_uid}): refused"})
            client.close()
            return
        if len(self.clients) >= self.max_clients:
            self.refused += 1
            client.send({"id": None, "ok": False, "code": "refused",
                         "error": f"too many clients ({self.max_clients}): try again later (plc estop, stop and "
                                  f"status also go through the control socket, which no client can take)"})
            client.close()
            return
        self.clients.add(client)
        me = asyncio.current_task()
        if me is not None:
            self._handlers.add(me)
        lines = _Lines(reader, self.max_line_bytes)
        served = 0
        try:
            while not client.closed:
                idle = client.events_level is None and not client.telemetry_hz and not client.waits
                try:
                    line = await asyncio.wait_for(lines.next(), self.idle_timeout_s if idle else None)
                except asyncio.TimeoutError:
                    self.idle_closed += 1
                    client.send({"id": None, "ok": False, "code": "refused",
                                 "error": f"idle for {self.idle_timeout_s:g} s: connection closed"})
                    break
                if line is None:
                    break
                if line is _Lines.TOO_LONG:
                    client.send({"id": None, "ok": False, "code": "bad_request",
                                 "error": f"request: longer than {self.max_line_bytes // 1024} KiB: refused"})
                    continue
                if not line.strip():
                    continue
                await self._request(client, line)
                served += 1
                if served % self.requests_per_turn == 0:
                    await asyncio.sleep(0)  # the other connections' turn
        except (ConnectionError, OSError):
            pass
        finally:
            self.clients.discard(client)
            self._handlers.discard(me)
            for task in list(client.waits):
                task.cancel()
            client.close()
            self._telemetry_changed()

    def _dropped(self, client: _Client) -> None:
        self.dropped += 1
        self.clients.discard(client)
        self.link.log("api_client_dropped", level="warning",
                      why=f"too slow: unsent lines over {self.max_buffer_bytes} bytes")
        self._telemetry_changed()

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
            if op == "status":  # the one op clients poll: its text is built once a snapshot
                r.finish()
                await self._fresh_snapshot()
                client.send_text(f'{{"id":{json.dumps(rid)},"ok":true,"result":{self._status_text()}}}\n')
                return
            result = getattr(self, f"_op_{op}")(client, r)
            if asyncio.iscoroutine(result):
                result = await result
            client.send({"id": rid, "ok": True, "result": result})
        except ApiError as e:
            client.send({"id": rid, "ok": False, "code": e.code, "error": str(e)})
        except ConfigError as e:
            client.send({"id": rid, "ok": False, "code": "bad_request", "error": str(e)})
        except Exception as e:  # a bug here must not take the service down
            self.link.log("api_internal_error", level="error", error=f"{type(e).__name__}: {e}")
            client.send({"id": rid, "ok": False, "code": "internal",
                         "error": one_line(f"internal error: {type(e).__name__}: {e}")})

    async def _command(self, op: str, **args: Any) -> Any:
        reply = await self.link.command(op, **args)
        if not reply["ok"]:
            raise ApiError(reply["error"], reply.get("code", "internal"))
        return reply["result"]

    # -- ops ---------------------------------------------------------------------------------
    def _op_version(self, client: _Client, r: Reader) -> dict[str, Any]:
        r.finish()
        info = self.link.info
        return {"plcd": __version__, "api": API_VERSION, "protocol": ".".join(map(str, PROTOCOL_VERSION)),
                "dbc_hash": dbc_hash(), "robot": info["robot"], "config": info["config_path"],
                "pid": info["control_pid"], "service_pid": os.getpid(),
                "control_socket": str(control_socket_path(self.path))}

    async def _fresh_snapshot(self) -> None:
        """A snapshot no older than FRESH_S: asked of the control process when the newest is older,
        one request at a time however many clients ask meanwhile."""
        if self.link.snapshot is not None and time.monotonic() - self.link.snapshot_at <= FRESH_S:
            return
        if self._asking is None or self._asking.done():
            self._asking = asyncio.get_running_loop().create_task(self.link.command("snapshot"))
        try:
            await asyncio.shield(self._asking)
        except ApiError:
            pass  # the newest there is will do; _snapshot says if there is none

    def _snapshot(self) -> dict[str, Any]:
        snap = self.link.snapshot
        if snap is None:
            raise ApiError("plcd is starting: no status yet (ask again in a moment)", "state")
        return snap

    def _status_text(self) -> str:
        key = (self.link.snapshot_version, len(self.clients), self.dropped, self.refused, self.idle_closed)
        if self._status is None or self._status[0] != key:
            self._status = (key, _dumps(self.status()))
        return self._status[1]

    def status(self) -> dict[str, Any]:
        out = {k: v for k, v in self._snapshot().items() if k not in ("estimate", "estimate_key", "refuse_submit")}
        out["api"] = {"clients": len(self.clients), "dropped": self.dropped, "refused": self.refused,
                      "idle_closed": self.idle_closed}
        return out

    async def _op_stop(self, client: _Client, r: Reader) -> dict[str, Any]:
        r.finish()
        return await self._command("stop")

    async def _op_clear(self, client: _Client, r: Reader) -> dict[str, Any]:
        r.finish()
        return await self._command("clear")

    async def _op_estop(self, client: _Client, r: Reader) -> dict[str, Any]:
        r.finish()
        return await self._command("estop")

    async def _op_submit(self, client: _Client, r: Reader) -> dict[str, Any]:
        given = [k for k in ("task", "steps", "path") if r.has(k)]
        if len(given) != 1:
            raise ApiError("request: give one of task (a task mapping), steps (a list) or path (a task file)")
        source = r.string("source", "request")  # what error lines call the task (a client's file name)
        path = None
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
        return await self._submit(data, where, None if path is None else str(path))

    async def _op_set_estimate(self, client: _Client, r: Reader) -> dict[str, Any]:
        return await self._one_step("set_estimate", r, ("chain", "q_deg", "override"))

    async def _op_locate(self, client: _Client, r: Reader) -> dict[str, Any]:
        return await self._one_step("locate", r, ("chain", "tip_mm", "tolerance_mm"))

    async def _one_step(self, kind: str, r: Reader, keys: tuple[str, ...]) -> dict[str, Any]:
        """An op that is one task step: read by the task reader, dry-run, queued like a submit."""
        body = {k: r.raw(k) for k in keys if r.has(k)}
        r.finish()
        return await self._submit({"name": kind, "steps": [{kind: body}]}, "request", None)

    async def _submit(self, data: Any, where: str, path: str | None) -> dict[str, Any]:
        """Dry-run from the estimate of the newest snapshot (in the worker, with its time limit),
        then queued by the control process if the robot can take it and the estimate still holds."""
        await self._fresh_snapshot()
        snap = self._snapshot()
        if snap["refuse_submit"] is not None:
            raise ApiError(snap["refuse_submit"]["error"], snap["refuse_submit"]["code"])
        runner = self.link.dry_runner
        if runner.busy:
            raise ApiError(f"busy: the dry run of {runner.running} is in progress: submit when it ends", "busy")
        name = repr(where) if path is not None or where != "request" else "the request"
        task = await runner.run({"data": data, "where": where, "path": path, "estimate": snap["estimate"]}, name)
        goals, stage = task["goals"], next(self._stages)
        for i in range(0, max(0, len(goals) - GOALS_PER_PACKET), GOALS_PER_PACKET):  # in parts: see endpoint
            await self._command("stage", stage=stage, goals=goals[i:i + GOALS_PER_PACKET])
        last = goals[len(goals) - (len(goals) - 1) % GOALS_PER_PACKET - 1:] if goals else []
        queued = await self._command("submit", goals=last, stage=stage, task=task["name"],
                                     estimate_key=snap["estimate_key"])
        return {"submission": queued["submission"], "task": task["name"], "goals": queued["goals"],
                "joint_moves": task["joint_moves"], "plan": task["plan"]}

    def _start_wait(self, client: _Client, rid: Any, r: Reader) -> None:
        n = r.integer("submission", lo=0)
        r.finish()
        if len(client.waits) >= self.max_waits:
            raise ApiError(f"at most {self.max_waits} waits may be pending on one connection", "busy")
        task = asyncio.get_running_loop().create_task(self._wait(client, rid, n))
        client.waits.add(task)
        task.add_done_callback(client.waits.discard)

    async def _wait(self, client: _Client, rid: Any, n: int) -> None:
        try:
            out = await self._command("wait", submission=n)
            if out.get("pending") and n in self._ended:  # it ended in the tick that answered
                out = self._ended[n]
            if out.get("pending"):
                future = asyncio.get_running_loop().create_future()
                self._waiters.setdefault(n, []).append(future)
                try:
                    out = await future
                finally:
                    waiting = self._waiters.get(n, [])
                    if future in waiting:
                        waiting.remove(future)
                    if not waiting:
                        self._waiters.pop(n, None)
            client.send({"id": rid, "ok": True, "result": out})
        except ApiError as e:
            client.send({"id": rid, "ok": False, "code": e.code, "error": str(e)})
        except asyncio.CancelledError:
            pass  # the client left

    def on_outcomes(self, outcomes: list[tuple[int, dict[str, Any]]]) -> None:
        for n, out in outcomes:
            self._ended[n] = out
            while len(self._ended) > ENDED_KEPT:
                del self._ended[next(iter(self._ended))]
            for f in self._waiters.pop(n, []):
                if not f.done():
                    f.set_result(out)

    def _op_subscribe(self, client: _Client, r: Reader) -> dict[str, Any]:
        events = r.raw("events", True)
        if not isinstance(events, bool):
            r.fail("must be true or false", "events")
        level = r.choice("level", LEVELS, "info", what="level")
        hz = r.number("telemetry_hz", 0, lo=0, hi=self.link.info["control_rate_hz"])
        r.finish()
        client.events_level = LEVELS.index(level) if events else None
        client.telemetry_hz, client.telemetry_due_s = float(hz), 0.0
        self._telemetry_changed()
        return {"events": events, "level": level, "telemetry_hz": hz}

    def _telemetry_changed(self) -> None:
        self.link.set_telemetry_hz(max((c.telemetry_hz for c in self.clients if not c.closed), default=0.0))

    # -- what the control process tells -------------------------------------------------------
    def on_sample(self, sample: dict[str, Any]) -> None:
        """A telemetry sample: to each subscriber at its own rate (a late one skips, never bunches)."""
        t = sample["t"]
        text = None
        for client in list(self.clients):
            if client.telemetry_hz and t >= client.telemetry_due_s:
                client.telemetry_due_s = max(t, client.telemetry_due_s) + 1.0 / client.telemetry_hz
                text = text or _dumps({"stream": "telemetry", **sample}) + "\n"
                client.send_text(text)

    def on_events(self, events: list[dict[str, Any]]) -> None:
        listening = [c for c in self.clients if c.events_level is not None]
        if not listening or not events:
            return
        lines = [(LEVELS.index(e.get("level", "info")) if e.get("level") in LEVELS else 1,
                  _dumps({"stream": "event", **e}) + "\n") for e in events]
        for client in listening:
            text = "".join(line for lvl, line in lines if lvl >= client.events_level)  # type: ignore[operator]
            if text:
                client.send_text(text)


def default_socket(state_dir: Path | None) -> Path | None:
    return state_dir / SOCKET_NAME if state_dir is not None else None
