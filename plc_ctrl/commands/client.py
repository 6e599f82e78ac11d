"""``plc status|submit|wait|stop|clear|estop|watch|set-estimate|locate --socket PATH``: a running
plcd's API client (stdlib sockets; the protocol is in plc_ctrl/shell/api.py and docs/architecture.md).

``plc estop`` and ``plc stop`` go to plcd's control socket (a datagram socket the control process
reads itself, beside the API socket: no number of API clients can keep them out), and to the API
only where there is none. ``plc status`` asks the API and, when the API refuses or does not
answer, the control socket.

Exit codes: 0 done (for ``submit --wait``: every goal done); 1 plcd said no, a goal did not
succeed, or plcd cannot be reached; 2 bad input (arguments, a task the dry run refuses).
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import socket
import sys
from pathlib import Path
from typing import Any, Iterator

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2
SOCKET_ENV = "PLCD_SOCKET"
STATUS_API_TIMEOUT_S = 2.0  # a status the API does not give by then comes from the control socket


class ClientError(Exception):
    def __init__(self, message: str, code: int = EXIT_FAILED):
        super().__init__(message)
        self.code = code


class Connection:
    """One connection to plcd: requests out, replies (matched by id) and stream lines in."""

    def __init__(self, path: Path, timeout_s: float | None = 10.0):
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.settimeout(timeout_s)
        try:
            self.sock.connect(str(path))
        except OSError as e:
            self.sock.close()
            raise ClientError(f"cannot reach plcd at {path}: {e.strerror or e} (is plcd running with --socket "
                              f"{path}, or --state-dir {path.parent}?)") from None
        self.file = self.sock.makefile("rb")
        self._ids = itertools.count(1)

    def close(self) -> None:
        self.file.close()
        self.sock.close()

    def lines(self) -> Iterator[dict[str, Any]]:
        while True:
            try:
                raw = self.file.readline()
            except socket.timeout:
                raise ClientError(f"plcd at {self.path} did not answer in time") from None
            except OSError as e:
                raise ClientError(f"plcd at {self.path} closed the connection ({e.strerror or e})") from None
            if not raw:
                raise ClientError(f"plcd at {self.path} closed the connection")
            yield json.loads(raw)

    def send(self, op: str, **fields: Any) -> int:
        rid = next(self._ids)
        try:
            self.sock.sendall((json.dumps({"id": rid, "op": op, **fields}) + "\n").encode())
        except OSError:  # plcd refused the connection and closed it: its line says why
            raise ClientError(self._refusal() or f"plcd at {self.path} closed the connection") from None
        return rid

    def _refusal(self) -> str | None:
        try:
            raw = self.file.readline()
            msg = json.loads(raw) if raw else None
        except (OSError, ValueError):
            return None
        return msg.get("error") if isinstance(msg, dict) and not msg.get("ok", True) else None

    def call(self, op: str, timeout_s: float | None = None, **fields: Any) -> dict[str, Any]:
        """Send a request and return its result; ClientError with plcd's line if it said no."""
        if timeout_s is not None or op == "wait":
            self.sock.settimeout(timeout_s)
        rid = self.send(op, **fields)
        for msg in self.lines():
            if msg.get("id") == rid or (msg.get("id") is None and not msg.get("ok", True)):
                if not msg.get("ok"):
                    code = EXIT_USAGE if msg.get("code") == "bad_request" else EXIT_FAILED
                    raise ClientError(msg.get("error", "refused"), code)
                return msg["result"]
        raise AssertionError("unreachable")


def control_socket_path(api_socket: Path) -> Path:
    """Beside the API socket (as plc_ctrl/shell/controlsock.py names it): plcd-control.sock."""
    return api_socket.with_name(f"{api_socket.stem}-control{api_socket.suffix}")


def control_call(api_socket: Path, op: str, timeout_s: float | None) -> dict[str, Any]:
    """``op`` (estop, stop, status) on plcd's control socket: one datagram each way, re-sent every
    0.2 s until answered (a datagram may find the queue full) or the timeout; ClientError if not."""
    import time

    import stat

    path = control_socket_path(api_socket)
    try:
        if not stat.S_ISSOCK(os.stat(path).st_mode):
            raise ClientError(f"{path} is not a socket")
    except OSError:
        raise ClientError(f"no control socket at {path}") from None
    rid = f"{os.getpid()}-{time.monotonic_ns()}"
    request = json.dumps({"id": rid, "op": op}).encode()
    deadline = time.monotonic() + (timeout_s if timeout_s is not None else 10.0)
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as s:
        s.bind("")  # an autobound address the answer comes back to
        while True:
            try:
                s.sendto(request, str(path))
            except BlockingIOError:
                pass  # its queue is full this moment: asked again below
            except OSError:
                raise ClientError(f"nobody answers at {path} (is plcd running?)") from None
            s.settimeout(max(0.01, min(0.2, deadline - time.monotonic())))
            try:
                while True:
                    msg = json.loads(s.recv(1 << 20))
                    if msg.get("id") == rid:
                        break
            except socket.timeout:
                if time.monotonic() >= deadline:
                    raise ClientError(f"plcd's control socket {path} did not answer in time") from None
                continue
            if not msg.get("ok"):
                raise ClientError(msg.get("error", "refused"), EXIT_USAGE if msg.get("code") == "bad_request" else EXIT_FAILED)
            return msg["result"]


def _socket_of(args: argparse.Namespace) -> Path:
    path = args.socket or os.environ.get(SOCKET_ENV)
    if not path:
        raise ClientError(f"give --socket PATH (plcd's --socket, or STATE_DIR/plcd.sock), or set {SOCKET_ENV}",
                          EXIT_USAGE)
    return Path(path)


def _run(args: argparse.Namespace) -> int:
    try:
        if args.command in ("estop", "stop", "status"):
            done = _by_control_socket(args)
            if done is not None:
                return done
        conn = Connection(_socket_of(args), min(args.timeout_s or STATUS_API_TIMEOUT_S, STATUS_API_TIMEOUT_S)
                          if args.command == "status" else args.timeout_s)
    except ClientError as e:
        if args.command == "status" and e.code != EXIT_USAGE:
            try:
                return _status_by_control_socket(args, str(e))
            except ClientError:
                pass
        return _fail(args, e)
    except BrokenPipeError:  # `plc status | head -1`: the reader left
        return _quiet_stdout(EXIT_OK)
    try:
        return int(args.client_func(conn, args) or 0)
    except ClientError as e:
        if args.command == "status":  # the API is there but will not serve: the control socket will
            try:
                return _status_by_control_socket(args, str(e))
            except ClientError:
                pass
        return _fail(args, e)
    except KeyboardInterrupt:
        return EXIT_FAILED
    except BrokenPipeError:
        return _quiet_stdout(EXIT_OK)
    finally:
        conn.close()


def _fail(args: argparse.Namespace, e: ClientError) -> int:
    try:
        print(f"plc {args.command}: {e}", file=sys.stderr)
    except OSError:
        pass
    return e.code


def _quiet_stdout(code: int) -> int:
    """The reader of our output left (``| head``): no more output, and no traceback at exit."""
    try:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    except OSError:
        pass
    return code


def _by_control_socket(args: argparse.Namespace) -> int | None:
    """estop and stop through the control socket; None where it does not answer (then the API:
    an older plcd, or a control socket someone removed)."""
    if args.command == "status":
        return None
    try:
        r = control_call(_socket_of(args), args.command, min(args.timeout_s or 2.0, 2.0))
    except ClientError as e:
        if e.code == EXIT_USAGE:
            raise
        return None
    _print(args, r, f"{args.command}: ok (state {r['state']})")
    return EXIT_OK


def _status_by_control_socket(args: argparse.Namespace, why: str) -> int:
    r = control_call(_socket_of(args), "status", args.timeout_s)
    print(f"plc status: the API did not serve ({why}): this is the control socket's status", file=sys.stderr)
    return _show_status(args, r)


def _print(args: argparse.Namespace, result: Any, text: str) -> None:
    print(json.dumps(result) if args.json else text)


# -- commands ---------------------------------------------------------------------------------
def _status(conn: Connection, args: argparse.Namespace) -> int:
    return _show_status(args, conn.call("status"))


def _show_status(args: argparse.Namespace, r: dict[str, Any]) -> int:
    if args.json:
        print(json.dumps(r))
        return EXIT_OK
    print(f"{r['robot']}: {r['state']}" + (f" — FAULT: {r['fault']}" if r.get("fault") else ""))
    est, unc = r["q_deg_estimated"], r["uncertain_joints"]
    for chain, q in (est.items() if isinstance(est, dict) else [(r.get("chain"), est)]):
        doubt = unc[chain] if isinstance(unc, dict) else unc
        joints = ", ".join(f"{x:.0f}{'?' if j + 1 in doubt else ''}" for j, x in enumerate(q))
        print(f"  {chain}: [{joints}]°" + (f"  (? uncertain: {', '.join(map(str, doubt))})" if doubt else ""))
    tensions = r["tension_n"]
    flat = {g: t for ch in tensions.values() for g, t in ch.items()} if any(
        isinstance(v, dict) for v in tensions.values()) else tensions
    print("  tension " + ", ".join(f"{g} {t:g} N" for g, t in flat.items()))
    g = r["goals"]
    print(f"  goals: running {g['running'] or '-'}, {len(g['queued'])} queued, {g['done']} done, "
          f"{g['failed']} failed, {g['aborted']} aborted")
    bad = [f"{n['name']} {n['state']}" + (f" {n['faults']}" if n["faults"] else "")
           for n in r["nodes"].values() if n["state"] != "OPERATIONAL" or n["faults"]]
    if bad:
        print("  nodes: " + "; ".join(bad))
    loop = r.get("loop")
    if loop and loop.get("lateness"):
        print(f"  loop: lateness p99 {loop['lateness']['p99_ms']} ms, compute p99 {loop['compute']['p99_ms']} ms, "
              f"{loop['overruns']} overruns")
    return EXIT_OK


def _read_task(path: str) -> Any:
    from plc_ctrl.reader import load_yaml
    from plc_ctrl.config import ConfigError

    try:
        return load_yaml(path)
    except ConfigError as e:
        raise ClientError(str(e), EXIT_USAGE) from None


def _submit(conn: Connection, args: argparse.Namespace) -> int:
    r = conn.call("submit", task=_read_task(args.task), source=args.task)
    if not args.wait:
        _print(args, r, f"submission {r['submission']}: {len(r['goals'])} goals queued ({r['joint_moves']} joint moves)")
        return EXIT_OK
    return _wait_for(conn, args, r["submission"])


def _wait(conn: Connection, args: argparse.Namespace) -> int:
    return _wait_for(conn, args, args.submission)


def _wait_for(conn: Connection, args: argparse.Namespace, n: int) -> int:
    try:
        out = conn.call("wait", timeout_s=None, submission=n)
    except ClientError as e:
        if "closed the connection" in str(e):  # the service process ended: the task goes on
            raise ClientError(f"{e}: submission {n} goes on; `plc wait {n}` once plcd answers again") from None
        raise
    lines = [f"submission {n}: " + ("every goal done" if out["ok"] else "not every goal done")]
    for g in out["goals"]:
        lines.append(f"  {g['where']} {g['kind']}: {g['outcome']}" + (f": {g['error']}" if g.get("error") else ""))
    _print(args, out, "\n".join(lines))
    return EXIT_OK if out["ok"] else EXIT_FAILED


def _simple(op: str):
    def run(conn: Connection, args: argparse.Namespace) -> int:
        r = conn.call(op)
        _print(args, r, f"{op}: ok (state {r['state']})")
        return EXIT_OK

    return run


def _set_estimate(conn: Connection, args: argparse.Namespace) -> int:
    q = [None if x == "?" else _number(x, "--q-deg") for x in args.q_deg]
    return _one_step(conn, args, "set_estimate", q_deg=q)


def _locate(conn: Connection, args: argparse.Namespace) -> int:
    return _one_step(conn, args, "locate", tip_mm=args.tip_mm, tolerance_mm=args.tolerance_mm)


def _one_step(conn: Connection, args: argparse.Namespace, op: str, **fields: Any) -> int:
    if args.chain:
        fields["chain"] = args.chain
    r = conn.call(op, **fields)
    if not args.wait:
        _print(args, r, f"{op}: queued as {r['goals'][0]}")
        return EXIT_OK
    return _wait_for(conn, args, r["submission"])


def _number(text: str, flag: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise ClientError(f"{flag}: must be numbers or ?, got {text!r}", EXIT_USAGE) from None


def _watch(conn: Connection, args: argparse.Namespace) -> int:
    conn.sock.settimeout(None)
    conn.call("subscribe", events=not args.no_events, level=args.level, telemetry_hz=args.telemetry_hz)
    for msg in conn.lines():
        if args.json:
            print(json.dumps(msg), flush=True)
        elif msg.get("stream") == "event":
            extra = {k: v for k, v in msg.items() if k not in ("stream", "t", "ts", "event", "level")}
            print(f"{msg['t']:10.3f} {msg['level']:7} {msg['event']} {json.dumps(extra) if extra else ''}", flush=True)
        elif msg.get("stream") == "telemetry":
            print(f"{msg['t']:10.3f} {msg['state']} q {msg['q_deg_estimated']} T {msg['tension_n']}", flush=True)
    return EXIT_OK


COMMANDS = ("status", "submit", "wait", "stop", "clear", "estop", "watch", "set-estimate")


def wants_client(argv: list[str]) -> bool:
    """A client command (``plc locate`` with ``--socket`` too): parsed without the heavy imports."""
    if not argv:
        return False
    return argv[0] in COMMANDS or (argv[0] == "locate" and any(a == "--socket" or a.startswith("--socket=")
                                                              for a in argv[1:]))


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="plc", description="the client of a running plcd")
    sub = p.add_subparsers(dest="command", required=True)
    register(sub)
    lp = _add(sub, "locate", _locate, "a measured tool tip: a locate goal on a running plcd")
    _locate_arguments(lp)
    args = p.parse_args(argv)
    return int(args.func(args) or 0)


def _add(sub: Any, name: str, func: Any, help: str) -> argparse.ArgumentParser:
    p = sub.add_parser(name, help=help)
    p.add_argument("--socket", help=f"plcd's API socket (default ${SOCKET_ENV})")
    p.add_argument("--timeout-s", type=float, default=10.0, help="how long to wait for plcd's answer")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=_run, client_func=func)
    return p


def _locate_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--chain")
    p.add_argument("--tip-mm", type=float, nargs=3, required=True, metavar=("X", "Y", "Z"))
    p.add_argument("--tolerance-mm", type=float, default=1.0)
    p.add_argument("--wait", action="store_true")


def register(sub: Any) -> None:
    def add(name: str, func: Any, help: str) -> argparse.ArgumentParser:
        return _add(sub, name, func, help)

    add("status", _status, "a running plcd's state, estimate, goals, nodes and loop timing")
    p = add("submit", _submit, "queue a task file's steps on a running plcd (dry-run there first)")
    p.add_argument("task")
    p.add_argument("--wait", action="store_true", help="return when its goals end: exit 0 if all succeeded")
    p = add("wait", _wait, "wait for a submission's goals to end")
    p.add_argument("submission", type=int)
    add("stop", _simple("stop"), "stop plcd cleanly (as SIGTERM: the move in progress ends on a tooth)")
    add("clear", _simple("clear"), "clear the fault plcd holds (as SIGUSR1)")
    add("estop", _simple("estop"), "e-stop: every node holds at once; plcd latches FAULT")
    p = add("watch", _watch, "stream plcd's events (and telemetry) until interrupted")
    p.add_argument("--telemetry-hz", type=float, default=0.0)
    p.add_argument("--level", default="info", choices=["debug", "info", "warning", "error"])
    p.add_argument("--no-events", action="store_true")
    p = add("set-estimate", _set_estimate, "someone looked: the joints' angles (? leaves one as it is)")
    p.add_argument("--chain")
    p.add_argument("--q-deg", nargs="+", required=True, metavar="DEG|?")
    p.add_argument("--wait", action="store_true")


def extend_locate(p: argparse.ArgumentParser) -> None:
    """``plc locate`` is the offline model (``--config``) and, with ``--socket``, a running
    plcd's locate goal: the same ``--tip-mm`` and ``--tolerance-mm``."""
    for action in p._actions:
        if action.dest == "config":
            action.required = False
    p.add_argument("--socket", help="a running plcd's API socket: queue a locate goal there")
    p.add_argument("--timeout-s", type=float, default=10.0)
    p.add_argument("--wait", action="store_true", help="with --socket: return when the goal ends")
    offline = p.get_default("func")

    def run(args: argparse.Namespace) -> int:
        if args.socket:
            args.client_func = _locate
            return _run(args)
        if not args.config:
            print("plc locate: give --config (the model, off line) or --socket (a running plcd)", file=sys.stderr)
            return EXIT_USAGE
        return offline(args)

    p.set_defaults(func=run)
