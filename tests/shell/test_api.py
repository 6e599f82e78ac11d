"""plcd's Unix-socket API and the plc client: behaviour, never wall-clock numbers.

A real-time plcd runs as a subprocess (its loop, its signals); the limits (clients, buffers, peer
uid) are checked on an ApiServer in this process. Every wait is bounded and polls.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import socket
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

from plc_ctrl.commands import client
from plc_ctrl.shell.api import ApiServer, parse_request, socket_problem, ApiError
from plc_ctrl.config import load_config
from plc_ctrl.shell.session import Session, SessionOptions
from tests.conftest import ROOT, config_path

ARM = str(config_path("five_unit_arm.yaml"))
WAIT_S = 30.0  # bounds, not expectations: a loaded machine may be slow


class Api:
    """A blocking JSON-lines client, as a test drives it."""

    def __init__(self, path: Path, timeout_s: float = WAIT_S):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.settimeout(timeout_s)
        self.sock.connect(str(path))
        self.file = self.sock.makefile("rb")
        self.n = 0

    def send_raw(self, data: bytes) -> None:
        self.sock.sendall(data)

    def line(self) -> dict:
        raw = self.file.readline()
        assert raw, "plcd closed the connection"
        return json.loads(raw)

    def reply(self) -> dict:
        while True:
            msg = self.line()
            if "stream" not in msg:
                return msg

    def ask(self, op: str, **fields) -> dict:
        self.n += 1
        self.send_raw((json.dumps({"id": self.n, "op": op, **fields}) + "\n").encode())
        r = self.reply()
        assert r["id"] == self.n
        return r

    def result(self, op: str, **fields) -> dict:
        r = self.ask(op, **fields)
        assert r["ok"], r
        return r["result"]

    def close(self) -> None:
        self.file.close()
        self.sock.close()


def until(check, timeout_s: float = WAIT_S, every_s: float = 0.02):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        got = check()
        if got:
            return got
        time.sleep(every_s)
    pytest.fail(f"not within {timeout_s} s: {check}")


class Plcd:
    """plcd in real time as a subprocess, serving the API in its state directory."""

    def __init__(self, state_dir: Path, *args: str):
        self.state_dir = state_dir
        self.sock = state_dir / "plcd.sock"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "plc_ctrl.shell.daemon", "--config", ARM, "--sim", "--json", "--state-dir",
             str(state_dir), *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=ROOT, text=True)
        until(lambda: self.sock.exists() or self.proc.poll() is not None)
        assert self.proc.poll() is None, self.proc.stderr.read()

    def api(self) -> Api:
        return Api(self.sock)

    def wait_state(self, api: Api, state: str) -> dict:
        return until(lambda: (lambda s: s if s["state"] == state else None)(api.result("status")))

    def finish(self, timeout_s: float = WAIT_S) -> tuple[int, dict]:
        try:
            out, err = self.proc.communicate(timeout=timeout_s)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
        return self.proc.returncode, json.loads(out)

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.communicate(timeout=WAIT_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()


@pytest.fixture
def plcd(tmp_path):
    d = Plcd(tmp_path / "state")
    yield d
    d.kill()


@pytest.mark.slow
def test_status_has_the_result_shapes_and_the_socket_is_private(plcd):
    api = plcd.api()
    s = plcd.wait_state(api, "IDLE")
    assert s["robot"] == "five_unit_arm" and s["chain"] == "arm"
    assert s["q_deg_estimated"] == [0.0, 0.0, 0.0, 0.0, 0.0]  # a plain list for one chain, as --json
    assert s["uncertain_joints"] == [] and s["uncertain_reasons"] == {}
    assert set(s["tension_n"]) == {"j1", "j2", "j3", "j4", "j5"}
    assert s["goals"] == {"queued": [], "running": None, "done": 0, "failed": 0, "aborted": 0, "recent": [],
                          "records": {"kept": 0, "dropped": 0, "unread": 0, "submissions_forgotten": 0}}
    assert {n["state"] for n in s["nodes"].values()} == {"OPERATIONAL"}
    assert all(n["heartbeat_age_s"] is not None and n["heartbeat_age_s"] < 1.0 for n in s["nodes"].values())
    assert s["loop"]["period_ms"] == 4.0 and s["loop"]["ticks"] > 0 and "p99_ms" in s["loop"]["lateness"]
    v = api.result("version")
    assert v["api"] == 1 and v["robot"] == "five_unit_arm" and v["pid"] == plcd.proc.pid
    assert stat.S_IMODE(os.stat(plcd.sock).st_mode) == 0o600
    assert stat.S_IMODE(os.stat(plcd.state_dir).st_mode) == 0o700
    api.result("stop")
    rc, r = plcd.finish()
    assert rc == 0 and r["state"] == "STOPPED" and r["all_locked"]
    assert not plcd.sock.exists()  # removed at exit


@pytest.mark.slow
def test_bad_requests_get_one_line_errors_and_the_connection_stays_usable(plcd):
    api = plcd.api()
    bad = [
        (b"{not json\n", "request: not JSON: "),
        (b'{"id": 1, "op": "launch"}\n', "request: op: unknown op 'launch' (known: status, submit"),
        (b'[1, 2]\n', "request: must be a JSON object"),
        (b'{"id": 2, "op": "status", "x": NaN}\n', "request: not JSON: NaN is not JSON"),
        (b'{"id": 3, "op": "status", "op": "stop"}\n', "request: not JSON: duplicate key 'op'"),
        (b'{"id": 4, "op": "status", "verbose": true}\n', "request: (top level): unknown key 'verbose'"),
        (b'{"id": 5, "op": "subscribe", "telemetry_hz": 1e9}\n', "request: telemetry_hz: must be in [0, 250]"),
        (b'{"id": 6, "op": "wait", "submission": 99}\n', "request: submission: no submission 99"),
        (b"\xff\xfe\n", "request: not UTF-8 text"),
        (b'{"op": "status", "id": "' + b"x" * (70 * 1024) + b'"}\n', "request: longer than 64 KiB: refused"),
    ]
    for data, want in bad:
        api.send_raw(data)
        r = api.reply()
        assert r["ok"] is False and r["error"].startswith(want), (data[:40], r)
        assert "\n" not in r["error"] and "Traceback" not in r["error"]
    api.send_raw(b'{"id": 4, "op": "status", "verbose": true}\n')
    assert api.reply()["id"] == 4  # the id is echoed when it could be read
    assert api.result("status")["robot"] == "five_unit_arm"  # still usable


@pytest.mark.slow
def test_submit_is_dry_run_and_refused_whole_then_runs_and_waits(plcd, tmp_path):
    api = plcd.api()
    plcd.wait_state(api, "IDLE")
    bad = api.ask("submit", steps=[{"move_joint": {"joint": 2, "q_deg": 36}},
                                   {"move_joint": {"joint": 3, "q_deg": 40}}])
    assert bad == {"id": bad["id"], "ok": False, "code": "bad_request",
                   "error": "request: steps[1].move_joint.q_deg: must be a multiple of 36° (a tooth), got 40"}
    assert api.result("status")["goals"]["queued"] == []  # nothing of it was taken
    ok = api.result("submit", steps=[{"move_joint": {"joint": 2, "q_deg": 36}}, {"wait": {"seconds": 0.2}}])
    assert ok["goals"] == ["#1 steps[0]", "#1 steps[1]"] and ok["joint_moves"] == 1
    busy = api.ask("submit", steps=[{"wait": {"seconds": 0.1}}])
    assert busy["ok"] is False and busy["code"] == "busy" and busy["error"].startswith("busy (")
    s = until(lambda: (lambda s: s if s["goals"]["running"] else None)(api.result("status")))
    assert s["busy"] and s["goals"]["running"] in ("#1 steps[0]", "#1 steps[1]")
    done = api.result("wait", submission=ok["submission"])
    assert done["ok"] is True and [g["outcome"] for g in done["goals"]] == ["done", "done"]
    s = api.result("status")
    assert s["q_deg_estimated"] == [0.0, 36.0, 0.0, 0.0, 0.0] and s["goals"]["done"] == 2
    # one-step ops: set_estimate and locate are goals, read by the same step reader
    r = api.ask("set_estimate", q_deg=[0, 40, None, None, None])
    assert r["ok"] is False and r["error"] == "request: steps[0].set_estimate.q_deg[1]: must be a multiple of 36° (a tooth), got 40"
    n = api.result("set_estimate", q_deg=[None, 36, None, None, None])["submission"]
    done = api.result("wait", submission=n)
    assert done["ok"] and done["goals"][0]["kind"] == "set_estimate"
    # the plc client: a task file, --wait; exit 0 when every goal is done, 2 when refused
    task = tmp_path / "t.yaml"
    task.write_text("name: t\nsteps:\n  - move_joint: {joint: 2, q_deg: 0}\n")
    assert client.main(["submit", str(task), "--socket", str(plcd.sock), "--wait"]) == 0
    task.write_text("name: t\nsteps:\n  - move_joint: {joint: 2, q_deg: 10}\n")
    assert client.main(["submit", str(task), "--socket", str(plcd.sock)]) == 2
    assert api.result("status")["q_deg_estimated"] == [0.0, 0.0, 0.0, 0.0, 0.0]


@pytest.mark.slow
def test_goals_that_do_not_all_succeed_make_submit_wait_exit_1(plcd, tmp_path, capsys):
    import threading

    api = plcd.api()
    plcd.wait_state(api, "IDLE")
    task = tmp_path / "t.yaml"
    task.write_text("name: t\nsteps:\n  - move_joint: {joint: 1, q_deg: 108}\n  - wait: {seconds: 0.1}\n")
    rc = []
    waiter = threading.Thread(target=lambda: rc.append(client.main(["submit", str(task), "--socket", str(plcd.sock),
                                                                    "--wait"])))
    waiter.start()
    until(lambda: api.result("status")["state"].startswith("EXECUTING"))
    api.result("estop")  # the move is dropped by the fault: the wait ends, not every goal done
    waiter.join(WAIT_S)
    assert rc == [1]
    out = capsys.readouterr().out
    assert "submission 1: not every goal done" in out and "#1 steps[1] wait: aborted: fault" in out


@pytest.mark.slow
def test_estop_faults_at_once_clear_resumes_and_events_stream(plcd):
    watcher = plcd.api()
    api = plcd.api()
    plcd.wait_state(api, "IDLE")
    assert watcher.result("subscribe", events=True, telemetry_hz=50) == {"events": True, "level": "info",
                                                                          "telemetry_hz": 50.0}
    r = api.ask("clear")
    assert r["ok"] is False and r["code"] == "state" and r["error"].startswith("nothing to clear: the robot is IDLE")
    api.result("submit", steps=[{"move_joint": {"joint": 1, "q_deg": 72}}])
    until(lambda: api.result("status")["state"].startswith("EXECUTING"))
    api.result("estop")  # while busy
    s = plcd.wait_state(api, "FAULT")
    assert s["fault"] == "e-stop requested"
    # the nodes act on the broadcast by themselves; their next heartbeats show it
    until(lambda: {f for n in api.result("status")["nodes"].values() for f in n["faults"]} == {"ESTOP"})
    assert api.ask("submit", steps=[{"wait": {"seconds": 0.1}}])["code"] == "state"
    api.result("clear")
    plcd.wait_state(api, "IDLE")
    seen: dict[str, list] = {"event": [], "telemetry": []}

    def streamed() -> bool:
        msg = watcher.line()
        seen[msg["stream"]].append(msg)
        return any(e["event"] == "ready" for e in seen["event"]) and len(seen["telemetry"]) >= 3

    until(streamed)
    names = [e["event"] for e in seen["event"]]
    assert "fault" in names and "clear_faults" in names and names.index("fault") < names.index("clear_faults")
    assert all("ts" in e and "t" in e for e in seen["event"])
    t = seen["telemetry"][-1]
    assert t["state"] in ("IDLE", "PREPARING", "ENABLING", "CONNECTING", "CONFIGURING") and len(t["q_deg_estimated"]) == 5
    api.result("stop")
    rc, r = plcd.finish()
    assert r["state"] == "STOPPED"


@pytest.mark.slow
def test_stop_through_the_api_ends_the_session_cleanly(plcd):
    api = plcd.api()
    plcd.wait_state(api, "IDLE")
    assert client.main(["stop", "--socket", str(plcd.sock)]) == 0
    rc, r = plcd.finish()
    assert rc == 0 and r["state"] == "STOPPED" and r["all_locked"] is True


# -- limits, on a server in this process ------------------------------------------------------
class LocalLink:
    """The link an ApiServer has to the control process, here to a Session in this process that
    does not tick: commands answered by the same ControlEndpoint, a snapshot made for each ask."""

    def __init__(self, session: Session):
        from plc_ctrl.shell.dryrun_worker import DryRunner
        from plc_ctrl.shell.endpoint import ControlEndpoint

        self.endpoint = ControlEndpoint(session)
        cfg = session.cfg
        self.info = {"robot": cfg.name, "config_path": str(cfg.path), "control_pid": os.getpid(),
                     "control_rate_hz": cfg.control_rate_hz}
        self.dry_runner = DryRunner(str(cfg.path), Path(cfg.path).read_text(), 30.0)
        self.snapshot_version = 0
        self.logged: list[dict] = []
        self.telemetry_hz = 0.0

    @property
    def snapshot(self) -> dict:
        self.snapshot_version += 1
        return self.endpoint.snapshot()

    @property
    def snapshot_at(self) -> float:
        import time

        return time.monotonic()  # (made for each ask: always fresh)

    async def command(self, op: str, **args) -> dict:
        return self.endpoint.handle(op, args)

    def set_telemetry_hz(self, hz: float) -> None:
        self.telemetry_hz = hz

    def log(self, event: str, level: str = "info", **fields) -> None:
        self.logged.append({"event": event, "level": level, **fields})


def _serve(tmp_path: Path, body, samples_hz: float = 0.0, **kw):
    """``body(path, server)`` on a thread while an ApiServer serves ``path`` in this process; with
    ``samples_hz`` the server is fed telemetry samples at that rate, as the control process would."""
    session = Session(load_config(ARM), SessionOptions())
    sock_dir = tmp_path / "s"
    sock_dir.mkdir(mode=0o700, parents=True)
    path = sock_dir / "plcd.sock"

    async def feed(server):
        from plc_ctrl.shell.live import telemetry

        t = 0.0
        while True:
            await asyncio.sleep(1.0 / samples_hz)
            t += 1.0 / samples_hz
            server.on_sample({**telemetry(session), "t": t})

    async def main():
        link = LocalLink(session)
        server = ApiServer(link, path, **kw)
        await server.start()
        feeder = asyncio.get_running_loop().create_task(feed(server)) if samples_hz else None
        loop = asyncio.get_running_loop()
        try:
            return await loop.run_in_executor(None, body, path, server)
        finally:
            if feeder is not None:
                feeder.cancel()
            await server.close()
            await link.dry_runner.close()

    try:
        return asyncio.run(main())
    finally:
        session.close()


def test_at_most_max_clients_and_a_peer_of_another_uid_is_refused(tmp_path):
    def body(path, server):
        a, b = Api(path), Api(path)
        assert a.result("version")["api"] == 1 and b.result("version")["api"] == 1
        c = Api(path)
        r = c.reply()
        assert r["ok"] is False and r["code"] == "refused" and r["error"].startswith("too many clients (2): try again")
        assert "control socket" in r["error"]  # where estop, stop and status still get in
        a.close()
        until(lambda: len(server.clients) == 1)
        d = Api(path)
        assert d.result("version")["api"] == 1
        return True

    assert _serve(tmp_path, body, max_clients=2)

    def other_uid(path, server):
        r = Api(path).reply()
        assert r["ok"] is False and r["code"] == "refused" and "is not plcd's" in r["error"]
        return server.refused

    assert _serve(tmp_path / "u", other_uid, allowed_uid=os.getuid() + 1) == 1


@pytest.mark.slow
def test_a_slow_subscriber_is_dropped_not_waited_for(tmp_path):
    def body(path, server):
        slow = Api(path)
        slow.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        slow.result("subscribe", telemetry_hz=250)  # and never reads again
        assert server.link.telemetry_hz == 250  # the control process is asked for samples at that rate
        fast = Api(path)
        until(lambda: fast.result("status")["api"]["dropped"] == 1)
        assert fast.result("status")["api"]["clients"] == 1  # the others go on
        assert server.link.telemetry_hz == 0  # nobody wants telemetry now
        return True

    assert _serve(tmp_path, body, samples_hz=250, max_buffer_bytes=16 * 1024)


@pytest.mark.slow
def test_one_step_ops_are_task_steps_dry_run_and_queued(tmp_path):
    def body(path, server):
        api = Api(path)
        bad = api.ask("locate", tip_mm=[1, 2], chain="arm")
        assert bad["error"] == "request: steps[0].locate.tip_mm: must be three numbers [x, y, z], got [1, 2]"
        bad = api.ask("set_estimate", chain="leg", q_deg=[0])
        assert bad["error"].startswith("request: steps[0].set_estimate.chain: ")
        r = api.result("locate", tip_mm=[18.4, 104.7, 69.5], tolerance_mm=1)
        assert r["goals"] == ["#1 steps[0]"] and r["plan"] == [{"where": "steps[0]", "kind": "locate", "chain": "arm"}]
        assert api.result("status")["goals"]["queued"] == ["#1 steps[0]"]  # (this robot does not tick)
        return True

    assert _serve(tmp_path, body)


@pytest.mark.slow
def test_an_idle_connection_is_closed_and_waits_are_bounded_per_connection(tmp_path):
    def body(path, server):
        idle = Api(path)
        r = idle.reply()  # it says nothing: after the idle timeout plcd says so and closes
        assert r == {"id": None, "ok": False, "code": "refused", "error": "idle for 0.3 s: connection closed"}
        assert idle.file.readline() == b""
        api = Api(path)
        n = api.result("submit", steps=[{"wait": {"seconds": 1}}])["submission"]
        for i in range(5):  # pipelined: two pending, then refused at once
            api.send_raw((json.dumps({"id": 100 + i, "op": "wait", "submission": n}) + "\n").encode())
        refused = [api.reply() for _ in range(3)]
        assert [(r["id"], r["code"]) for r in refused] == [(102, "busy"), (103, "busy"), (104, "busy")]
        assert refused[0]["error"] == "at most 2 waits may be pending on one connection"
        return server.idle_closed

    assert _serve(tmp_path, body, idle_timeout_s=0.3, max_waits=2) == 1


def test_parse_request_refuses_what_json_allows_but_we_do_not():
    assert parse_request(b'{"id": "a", "op": "status"}') == ("a", {"id": "a", "op": "status"})
    for line, want in [(b'{"id": [1], "op": "status"}', "request: id: must be a string, a number or null"),
                       (b"[" * 100_000, "request: nested too deeply"),
                       (b'{"op": "x", "n": 1' + b"0" * 5000 + b"}", "request: not JSON: ")]:
        with pytest.raises(ApiError) as e:
            parse_request(line)
        assert str(e.value).startswith(want)


def test_socket_place_is_checked(tmp_path):
    open_dir = tmp_path / "open"
    open_dir.mkdir(mode=0o755)
    os.chmod(open_dir, 0o755)
    assert socket_problem(open_dir / "plcd.sock") == (
        f"--socket {open_dir}/plcd.sock: others can enter its directory {open_dir} (mode 0755): "
        f"chmod 700 {open_dir}, or give --socket in a directory only you can enter")
    assert socket_problem(tmp_path / ("x" * 120) / "s.sock").endswith("(a Unix socket path): use a shorter one")
    private = tmp_path / "private"
    assert socket_problem(private / "plcd.sock") is None and stat.S_IMODE(os.stat(private).st_mode) == 0o700
    (private / "file").write_text("")
    assert socket_problem(private / "file") == f"--socket {private}/file: exists and is not a socket"
    stale = socket.socket(socket.AF_UNIX)
    stale.bind(str(private / "plcd.sock"))
    stale.close()  # a socket file nobody serves: replaced
    assert socket_problem(private / "plcd.sock") is None
    live = socket.socket(socket.AF_UNIX)
    (private / "plcd.sock").unlink()
    live.bind(str(private / "plcd.sock"))
    live.listen()
    try:
        assert socket_problem(private / "plcd.sock") == f"--socket {private}/plcd.sock: another plcd is serving there"
    finally:
        live.close()


def test_plcd_refuses_a_socket_in_an_open_directory_and_in_lockstep(tmp_path, capsys):
    from plc_ctrl.shell import daemon

    open_dir = tmp_path / "open"
    open_dir.mkdir()
    os.chmod(open_dir, 0o755)
    assert daemon.main(["--config", ARM, "--sim", "--duration-s", "1", "--socket", str(open_dir / "p.sock")]) == 2
    assert "others can enter its directory" in capsys.readouterr().err
    assert daemon.main(["--config", ARM, "--sim", "--run", str(config_path("tasks/arm_reconfigure.yaml")),
                        "--socket", str(tmp_path / "p" / "p.sock")]) == 2
    assert "plcd: --socket: a lockstep run (--sim --run) has no API" in capsys.readouterr().err


def test_client_without_a_daemon_says_so(tmp_path, capsys):
    assert client.main(["status", "--socket", str(tmp_path / "none.sock")]) == 1
    assert capsys.readouterr().err.startswith(f"plc status: cannot reach plcd at {tmp_path}/none.sock: ")
    assert client.main(["status"]) == 2 if "PLCD_SOCKET" not in os.environ else True


@pytest.mark.slow
def test_set_estimate_of_a_known_joint_that_disagrees_is_refused_unless_overridden(plcd, capsys):
    api = plcd.api()
    plcd.wait_state(api, "IDLE")
    refused = api.ask("set_estimate", q_deg=[None, 36, None, None, None])
    assert refused["ok"] is False and refused["code"] == "bad_request"
    assert refused["error"] == ("request: steps[0].set_estimate: chain 'arm' joint 2 is known at 0°, not 36°: "
                                "say override: true (plc set-estimate --override) to replace it")
    bad = api.ask("set_estimate", q_deg=[None, 36, None, None, None], override="yes")
    assert bad["error"] == "request: steps[0].set_estimate.override: must be true or false, got string 'yes'"
    n = api.result("set_estimate", q_deg=[0, 36, None, None, None], override=True)["submission"]
    assert api.result("wait", submission=n)["ok"]
    assert api.result("status")["q_deg_estimated"] == [0.0, 36.0, 0.0, 0.0, 0.0]
    log = plcd.state_dir / "events.jsonl"
    said = until(lambda: [e for e in map(json.loads, log.read_text().splitlines()) if e["event"] == "estimate_overridden"]
                 if log.exists() else None)
    assert [(e["level"], e["chain"], e["joint"], e["known_deg"], e["set_deg"]) for e in said] == [
        ("warning", "arm", 2, 0.0, 36.0)]  # joint 1, the same angle, is not said
    # the plc client: the refusal, the flag, and its own words for a joint left as it is
    sock = str(plcd.sock)
    assert client.main(["set-estimate", "--socket", sock, "--q-deg", "?", "72", "?", "?", "?"]) == 2
    assert "chain 'arm' joint 2 is known at 36°, not 72°: say override: true" in capsys.readouterr().err
    assert client.main(["set-estimate", "--socket", sock, "--q-deg", "?", "72", "?", "?", "?", "--override", "--wait"]) == 0
    assert api.result("status")["q_deg_estimated"] == [0.0, 72.0, 0.0, 0.0, 0.0]
    capsys.readouterr()
    assert client.main(["set-estimate", "--socket", sock, "--q-deg", "0", "?"]) == 2
    assert capsys.readouterr().err == ("plc set-estimate: request: steps[0].set_estimate.q_deg: chain 'arm' has 5 "
                                       "joints, got 2 angles (? leaves one as it is)\n")
    assert client.main(["set-estimate", "--socket", sock, "--q-deg", "?", "?", "?", "?", "?"]) == 2
    assert capsys.readouterr().err.endswith("names no joint (every angle is ?)\n")
