"""``plc status|submit|wait|stop|clear|estop|watch|set-estimate|locate --socket PATH``: a running
plcd's API client (stdlib sockets; the protocol is in plc_ctrl/shell/api.py and docs/architecture.md).

One-line motions, each a one-step task with the same dry run as a task file: ``plc move --joint J
--q-deg A``, ``plc rotate --joint J --delta-deg D``, ``plc reach --target-mm X Y Z``, ``plc
stiffness --tension-n T|PRESET [--groups G … | --joints J …]`` (the model's ``plc stiffness``
takes ``--q-deg``; without it, and with a socket, this one), and ``plc submit -`` (a task on
standard input).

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
    from plc_ctrl.reader import ConfigError, load_yaml, parse_yaml_bytes

    try:
        if path == "-":
            return parse_yaml_bytes(sys.stdin.buffer.read(), STDIN_NAME)
        return load_yaml(path)
    except ConfigError as e:
        raise ClientError(str(e), EXIT_USAGE) from None


def _submit(conn: Connection, args: argparse.Namespace) -> int:
    source = STDIN_NAME if args.task == "-" else args.task
    return _queued(conn, args, conn.call("submit", task=_read_task(args.task), source=source))


def _queued(conn: Connection, args: argparse.Namespace, r: dict[str, Any]) -> int:
    if not args.wait:
        _print(args, r, f"submission {r['submission']}: {len(r['goals'])} goals queued ({r['joint_moves']} joint moves)")
        return EXIT_OK
    return _wait_for(conn, args, r["submission"])


def _one_line_step(kind: str, args: argparse.Namespace, **body: Any) -> dict[str, Any]:
    if args.chain:
        body = {"chain": args.chain, **body}
    return {kind: body}


def _submit_step(conn: Connection, args: argparse.Namespace, step: dict[str, Any]) -> int:
    # (errors then read "plc move: request: steps[0].move_joint.joint: …": the step the options made)
    return _queued(conn, args, conn.call("submit", steps=[step], name=f"plc {args.command}"))


def _move(conn: Connection, args: argparse.Namespace) -> int:
    return _submit_step(conn, args, _one_line_step("move_joint", args, joint=args.joint, q_deg=args.q_deg))


def _rotate(conn: Connection, args: argparse.Namespace) -> int:
    return _submit_step(conn, args, _one_line_step("rotate_joint", args, joint=args.joint, delta_deg=args.delta_deg))


def _reach(conn: Connection, args: argparse.Namespace) -> int:
    body: dict[str, Any] = {"target_mm": list(args.target_mm)}
    for key in ("tolerance_mm", "cost", "method"):
        if getattr(args, key) is not None:
            body[key] = getattr(args, key)
    return _submit_step(conn, args, _one_line_step("reach", args, **body))


def _stiffness(conn: Connection, args: argparse.Namespace) -> int:
    body: dict[str, Any] = {"tension_n": args.tension_n}
    if args.groups:
        body["groups"] = args.groups
    if args.joints:
        body["joints"] = args.joints
    return _submit_step(conn, args, _one_line_step("stiffness", args, **body))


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


def _set_estimate_checked(args: argparse.Namespace) -> int:
    """``plc set-estimate``: its angles read before plcd is asked (a bad one is said without plcd)."""
    try:
        args.q_deg = [None if x == "?" else _number(x, "--q-deg") for x in args.q_deg]
    except ClientError as e:
        return _fail(args, e)
    return _run(args)


def _set_estimate(conn: Connection, args: argparse.Namespace) -> int:
    q = args.q_deg  # read by _set_estimate_checked
    fields: dict[str, Any] = {"q_deg": q, "override": True} if args.override else {"q_deg": q}
    try:
        return _one_step(conn, args, "set_estimate", **fields)
    except ClientError as e:
        raise ClientError(_in_cli_words(str(e)), e.code) from None


def _in_cli_words(error: str) -> str:
    """plcd's set_estimate error as this command takes its angles: ``?`` where the step says null."""
    return (error.replace("(null leaves one as it is)", "(? leaves one as it is)")
            .replace("(every angle is null)", "(every angle is ?)"))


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
    """A finite number: NaN and inf are not JSON (plcd would refuse the line, not the angle)."""
    try:
        return finite(text)
    except argparse.ArgumentTypeError:
        raise ClientError(f"{flag}: must be finite numbers or ?, got {text!r}", EXIT_USAGE) from None


def finite(text: str) -> float:
    """An argparse type: a finite number (NaN and inf would not survive the trip as JSON)."""
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if x != x or x in (float("inf"), float("-inf")):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return x


def tension_or_preset(text: str) -> float | str:
    """``--tension-n``: newtons, or a preset's name (``soft``, ``firm``, …, ``slack``, ``auto``)."""
    try:
        return finite(text)
    except argparse.ArgumentTypeError:
        if text.replace("_", "").isalnum() and not text[0].isdigit():
            return text
        raise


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


COMMANDS = ("status", "submit", "wait", "stop", "clear", "estop", "watch", "set-estimate", "move", "rotate", "reach")
STDIN_NAME = "<stdin>"


def _names_socket(argv: list[str]) -> bool:
    return any(a == "--socket" or a.startswith("--socket=") for a in argv) or bool(os.environ.get(SOCKET_ENV))


def wants_client(argv: list[str]) -> bool:
    """A client command: parsed without the heavy imports. ``plc locate`` and ``plc stiffness``
    are the offline model with ``--config`` (and, for stiffness, ``--q-deg``), and a running
    plcd's goal with a socket (``--socket`` or $PLCD_SOCKET)."""
    if not argv:
        return False
    rest = argv[1:]
    if argv[0] == "locate":
        return "--config" not in rest and _names_socket(rest)
    if argv[0] == "stiffness":
        return "--q-deg" not in rest and "--config" not in rest and _names_socket(rest)
    return argv[0] in COMMANDS


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="plc", description="the client of a running plcd")
    sub = p.add_subparsers(dest="command", required=True)
    register(sub)
    lp = _add(sub, "locate", _locate, "a measured tool tip: a locate goal on a running plcd")
    _locate_arguments(lp)
    _stiffness_arguments(_add(sub, "stiffness", _stiffness, "program tendon groups' stiffness on a running plcd"))
    args = p.parse_args(argv)
    return int(args.func(args) or 0)


def _add(sub: Any, name: str, func: Any, help: str) -> argparse.ArgumentParser:
    p = sub.add_parser(name, help=help)
    p.add_argument("--socket", help=f"plcd's API socket (default ${SOCKET_ENV})")
    p.add_argument("--timeout-s", type=float, default=10.0, help="how long to wait for plcd's answer")
    p.add_argument("--json", action="store_true", help="print plcd's reply as JSON")
    p.set_defaults(func=_run, client_func=func)
    return p


def _locate_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--tip-mm", type=finite, nargs=3, required=True, metavar=("X", "Y", "Z"),
                   help="the measured tool tip in the robot frame (mm)")
    p.add_argument("--tolerance-mm", type=finite, default=1.0, help="how far from the tip a configuration may put it")
    _chain_and_wait(p)


def _chain_and_wait(p: argparse.ArgumentParser) -> None:
    p.add_argument("--chain", help="which chain (needed where the robot has several)")
    p.add_argument("--wait", action="store_true", help="return when the goal ends: exit 0 if it succeeded")


def _stiffness_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--tension-n", type=tension_or_preset, required=True, metavar="N|PRESET",
                   help="the groups' tension in N, or a preset of the config (or slack, auto)")
    which = p.add_mutually_exclusive_group()
    which.add_argument("--groups", nargs="+", metavar="GROUP", help="these tendon groups (default: every group of the chain)")
    which.add_argument("--joints", nargs="+", type=int, metavar="J", help="the groups of these joints (1-based)")
    _chain_and_wait(p)


def _motion_commands(add: Any) -> None:
    p = add("move", _move, "one joint to an absolute tooth angle on a running plcd (a move_joint step)")
    p.add_argument("--joint", type=int, required=True, metavar="J", help="the joint (1-based)")
    p.add_argument("--q-deg", type=finite, required=True, metavar="DEG", help="its angle, a multiple of a tooth (36°)")
    _chain_and_wait(p)
    p = add("rotate", _rotate, "turn one joint by whole teeth on a running plcd (a rotate_joint step; runs on an uncertain joint)")
    p.add_argument("--joint", type=int, required=True, metavar="J", help="the joint (1-based)")
    p.add_argument("--delta-deg", type=finite, required=True, metavar="DEG", help="by how much, a multiple of a tooth (36°)")
    _chain_and_wait(p)
    p = add("reach", _reach, "bring the tool tip near a point on a running plcd (a reach step, IK in the dry run)")
    p.add_argument("--target-mm", type=finite, nargs=3, required=True, metavar=("X", "Y", "Z"),
                   help="the target in the robot frame (mm)")
    p.add_argument("--tolerance-mm", type=finite, help="how near is near enough (default: the model's rule)")
    p.add_argument("--cost", choices=("reference", "moves", "stiffness"), help="which configuration of the near ones")
    p.add_argument("--method", help="IK method (auto, kdtree, mitm, …: as in the task file)")
    _chain_and_wait(p)


def register(sub: Any) -> None:
    def add(name: str, func: Any, help: str) -> argparse.ArgumentParser:
        return _add(sub, name, func, help)

    _motion_commands(add)

    add("status", _status, "a running plcd's state, estimate, goals, nodes and loop timing")
    p = add("submit", _submit, "queue a task file's steps on a running plcd (dry-run there first)")
    p.add_argument("task", help="the task file, or - to read the task from standard input")
    p.add_argument("--wait", action="store_true", help="return when its goals end: exit 0 if all succeeded")
    p = add("wait", _wait, "wait for a submission's goals to end")
    p.add_argument("submission", type=int, help="the number plc submit printed")
    add("stop", _simple("stop"), "stop plcd cleanly (as SIGTERM: the move in progress ends on a tooth)")
    add("clear", _simple("clear"), "clear the fault plcd holds (as SIGUSR1)")
    add("estop", _simple("estop"), "e-stop: every node holds at once; plcd latches FAULT")
    p = add("watch", _watch, "stream plcd's events (and telemetry) until interrupted")
    p.add_argument("--telemetry-hz", type=finite, default=0.0, help="telemetry lines a second (0: none)")
    p.add_argument("--level", default="info", choices=["debug", "info", "warning", "error"],
                   help="the least level of the events shown")
    p.add_argument("--no-events", action="store_true", help="telemetry only")
    p = add("set-estimate", _set_estimate, "someone looked: the joints' angles (? leaves one as it is)")
    p.add_argument("--q-deg", nargs="+", required=True, metavar="DEG|?",
                   help="one angle a joint, a multiple of a tooth (36°), or ? to leave that joint as it is")
    p.add_argument("--override", action="store_true",
                   help="replace the angle of a joint known at another (refused without; a warning event says so)")
    _chain_and_wait(p)
    p.set_defaults(func=_set_estimate_checked)


def extend_locate(p: argparse.ArgumentParser) -> None:
    """``plc locate`` is the offline model (``--config``) and, with ``--socket``, a running
    plcd's locate goal: the same ``--tip-mm`` and ``--tolerance-mm``."""
    for action in p._actions:
        if action.dest == "config":
            action.required = False
    p.add_argument("--socket", help="a running plcd's API socket: queue a locate goal there")
    p.add_argument("--timeout-s", type=float, default=10.0, help="with --socket: how long to wait for plcd's answer")
    p.add_argument("--wait", action="store_true", help="with --socket: return when the goal ends")
    offline = p.get_default("func")

    def run(args: argparse.Namespace) -> int:
        if args.socket or (not args.config and os.environ.get(SOCKET_ENV)):
            args.client_func = _locate
            return _run(args)
        if not args.config:
            print(f"plc locate: give --config (the model, off line) or --socket (a running plcd; or set {SOCKET_ENV})",
                  file=sys.stderr)
            return EXIT_USAGE
        return offline(args)

    p.set_defaults(func=run)
