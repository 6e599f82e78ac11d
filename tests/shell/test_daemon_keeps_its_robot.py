"""plcd keeps its robot whatever its clients, its planner, its GC and stray signals do.

Each test is an attack that used to drop the robot (every node's watchdog tripping, FAULT
latched) or lock the operator out, tried against a real-time plcd as a subprocess. The daemon
must survive it, stay out of FAULT, keep every node OPERATIONAL with no fault bits, and keep
serving e-stop. Behaviour only: no wall-clock figure is asserted (this machine is shared).
"""

from __future__ import annotations

import gc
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
from tests.conftest import ROOT, config_path
from tests.shell.test_api import ARM, WAIT_S, Api, Plcd, plcd, until  # noqa: F401  (plcd: the fixture)

pytestmark = pytest.mark.slow  # (make test-fast leaves these out)


def healthy(api: Api) -> dict:
    """The robot ticks on, out of FAULT, every node OPERATIONAL without faults."""
    s = api.result("status")
    assert s["state"] != "FAULT", s["fault"]
    assert {n["state"] for n in s["nodes"].values()} == {"OPERATIONAL"}, s["nodes"]
    assert all(not n["faults"] for n in s["nodes"].values()), s["nodes"]
    return s


def ticks_go_on(api: Api) -> None:
    t0 = api.result("status")["ticks"]
    until(lambda: api.result("status")["ticks"] > t0 + 25)


def test_a_thousand_pipelined_requests_are_all_served_and_the_robot_keeps_ticking(plcd):
    api = plcd.api()
    plcd.wait_state(api, "IDLE")
    flood = Api(plcd.sock)
    flood.send_raw(b"".join(json.dumps({"id": i, "op": "version"}).encode() + b"\n" for i in range(1500)))
    other = plcd.api()
    assert other.result("status")["state"] == "IDLE"  # served while the flood is
    ids = [flood.reply()["id"] for _ in range(1500)]
    assert ids == list(range(1500))  # every one answered, in order
    ticks_go_on(api)
    healthy(api)
    assert client.main(["estop", "--socket", str(plcd.sock)]) == 0
    assert plcd.wait_state(api, "FAULT")["fault"] == "e-stop requested"


def test_waits_are_answered_when_their_goals_end_and_bounded_per_connection(plcd):
    api = plcd.api()
    plcd.wait_state(api, "IDLE")
    n = api.result("submit", steps=[{"wait": {"seconds": 0.5}}])["submission"]
    waiter = Api(plcd.sock)
    waiter.send_raw(b"".join(json.dumps({"id": i, "op": "wait", "submission": n}).encode() + b"\n"
                             for i in range(100)))
    replies = [waiter.reply() for _ in range(100)]
    refused = [r for r in replies if not r["ok"]]
    answered = [r for r in replies if r["ok"]]
    assert len(refused) == 36 and {r["code"] for r in refused} == {"busy"}  # 64 may be pending
    assert len(answered) == 64 and all(r["result"]["ok"] and r["result"]["submission"] == n for r in answered)
    healthy(api)


def _many_reaches(tmp_path: Path, count: int) -> Path:
    targets = [[18.4374, 104.694, 69.4639], [106.9154, 0.0, 28.6479]]
    steps = "".join(f"  - reach: {{target_mm: {targets[i % 2]}, method: mitm}}\n" for i in range(count))
    path = tmp_path / "reaches.yaml"
    path.write_text("name: reaches\nsteps:\n" + steps)
    return path


def test_a_dry_run_past_its_limit_is_stopped_and_costly_ones_never_touch_the_tick(tmp_path):
    d = Plcd(tmp_path / "state", "--dry-run-limit-s", "0.3")
    try:
        api = d.api()
        d.wait_state(api, "IDLE")
        task = _many_reaches(tmp_path, 1000)  # (a task has at most 1000 steps)
        for _ in range(3):  # one after another
            r = api.ask("submit", path=str(task))
            assert r["ok"] is False and r["code"] == "bad_request"
            assert r["error"] == (f"the dry run of {str(task)!r} took longer than 0.3 s: stopped "
                                  "(plcd --dry-run-limit-s; a shorter task, or fewer reach steps)")
        healthy(api)
        ok = api.result("submit", steps=[{"move_joint": {"joint": 2, "q_deg": 36}}])  # a fresh worker
        assert api.result("wait", submission=ok["submission"])["ok"]
        healthy(api)
        long = tmp_path / "waits.yaml"  # (cheap steps: reading them fits the 0.3 s on a loaded machine)
        long.write_text("name: waits\nsteps:\n" + "  - wait: {seconds: 0}\n" * 1001)
        r = api.ask("submit", path=str(long))
        assert r["error"] == f"{long}: steps: at most 1000 steps in a task, got 1001: split it into several"
    finally:
        d.kill()


def test_a_task_path_that_is_a_fifo_is_refused_at_once_and_sigterm_ends_plcd(plcd, tmp_path):
    api = plcd.api()
    plcd.wait_state(api, "IDLE")
    fifo = tmp_path / "task.yaml"
    os.mkfifo(fifo)
    r = api.ask("submit", path=str(fifo))
    assert r["ok"] is False and r["error"] == f"{fifo}: not a regular file (a FIFO): only a file is read"
    big = tmp_path / "big.yaml"
    big.write_bytes(b"name: big\nsteps:\n" + b"#" * (2 << 20))
    assert api.ask("submit", path=str(big))["ok"] is False  # read no further than the cap
    n = api.result("set_estimate", q_deg=[0, None, None, None, None])["submission"]  # nothing held on
    assert api.result("wait", submission=n)["ok"]
    plcd.proc.send_signal(signal.SIGTERM)
    out, err = plcd.proc.communicate(timeout=WAIT_S)
    assert plcd.proc.returncode == 0 and json.loads(out)["state"] == "STOPPED"
    assert "Traceback" not in err


def test_idle_clients_cannot_keep_out_estop_stop_or_status(tmp_path):
    d = Plcd(tmp_path / "state")
    try:
        api = d.api()
        d.wait_state(api, "IDLE")
        hogs = [Api(d.sock) for _ in range(15)]  # with `api`, all 16 places taken
        until(lambda: api.result("status")["api"]["clients"] == 16)
        extra = Api(d.sock)
        r = extra.reply()
        assert r["ok"] is False and r["code"] == "refused" and r["error"].startswith("too many clients (16)")
        p = subprocess.run([sys.executable, "-m", "plc_ctrl.commands.cli", "status", "--socket", str(d.sock), "--json"],
                           capture_output=True, text=True, cwd=ROOT, timeout=WAIT_S)
        assert p.returncode == 0, p.stderr
        assert json.loads(p.stdout)["state"] == "IDLE" and "control socket" in p.stderr
        p = subprocess.run([sys.executable, "-m", "plc_ctrl.commands.cli", "estop", "--socket", str(d.sock)],
                           capture_output=True, text=True, cwd=ROOT, timeout=WAIT_S)
        assert p.returncode == 0 and "estop: ok" in p.stdout, p.stderr
        assert d.wait_state(api, "FAULT")["fault"] == "e-stop requested"
        assert client.main(["stop", "--socket", str(d.sock)]) == 0
        rc, result = d.finish()
        assert result["state"] == "FAULT" and len(hogs) == 15  # a held robot stops where it is
    finally:
        d.kill()


def test_plc_never_prints_a_traceback_when_refused_or_when_its_reader_leaves(tmp_path):
    d = Plcd(tmp_path / "state")
    try:
        api = d.api()
        d.wait_state(api, "IDLE")
        for _ in range(10):  # refused at connect, many times over: one line each time, never BrokenPipeError
            p = subprocess.run([sys.executable, "-m", "plc_ctrl.commands.cli", "status", "--socket", str(d.sock)],
                               capture_output=True, text=True, cwd=ROOT, timeout=WAIT_S)
            assert p.returncode == 0 and "Traceback" not in p.stderr
        p = subprocess.run(f"{sys.executable} -m plc_ctrl.commands.cli status --socket {d.sock} | head -1", shell=True,
                           capture_output=True, text=True, cwd=ROOT, timeout=WAIT_S)
        assert p.stdout.startswith("five_unit_arm: IDLE") and "Traceback" not in p.stderr
    finally:
        d.kill()


def test_two_plcd_on_one_state_directory_the_second_is_refused_naming_the_first(plcd, tmp_path):
    api = plcd.api()
    plcd.wait_state(api, "IDLE")
    for extra in ([], ["--socket", str(tmp_path / "other" / "p.sock")]):
        p = subprocess.run([sys.executable, "-m", "plc_ctrl.shell.daemon", "--config", ARM, "--sim", "--duration-s", "5",
                            "--state-dir", str(plcd.state_dir), *extra],
                           capture_output=True, text=True, cwd=ROOT, timeout=WAIT_S)
        assert p.returncode == 2
        assert p.stderr == (f"plcd: --state-dir {plcd.state_dir}: in use by plcd pid {plcd.proc.pid} (it holds "
                            f"{plcd.state_dir}/plcd.lock): one plcd a robot — stop that one first (plc stop, or "
                            f"kill -TERM {plcd.proc.pid})\n")
    healthy(api)


def test_a_deleted_socket_file_is_made_again_and_said(plcd):
    api = plcd.api()
    plcd.wait_state(api, "IDLE")
    control = plcd.sock.with_name("plcd-control.sock")
    os.unlink(plcd.sock)
    os.unlink(control)
    until(lambda: plcd.sock.exists() and control.exists())
    fresh = Api(plcd.sock)
    assert fresh.result("status")["state"] == "IDLE"
    assert client.main(["estop", "--socket", str(plcd.sock)]) == 0
    plcd.wait_state(fresh, "FAULT")
    until(lambda: {"api_socket_recreated", "control_socket_recreated"} <= _logged_events(plcd))


def test_sighup_mid_move_reopens_the_log_and_the_move_ends_on_its_tooth(plcd):
    api = plcd.api()
    plcd.wait_state(api, "IDLE")
    n = api.result("submit", steps=[{"move_joint": {"joint": 1, "q_deg": 108}}])["submission"]
    until(lambda: api.result("status")["state"].startswith("EXECUTING"))
    log = plcd.state_dir / "events.jsonl"
    log.rename(plcd.state_dir / "events.jsonl.old")  # as logrotate would
    plcd.proc.send_signal(signal.SIGHUP)
    done = api.result("wait", submission=n)
    assert done["ok"] and api.result("status")["q_deg_estimated"] == [108.0, 0.0, 0.0, 0.0, 0.0]
    until(lambda: log.exists() and "goal_done" in log.read_text())  # the new file gets what follows
    events = [json.loads(x) for x in log.read_text().splitlines()]
    assert events[0]["event"] == "signal" and events[0]["signal"] == "SIGHUP"
    assert stat.S_IMODE(os.stat(log).st_mode) == 0o600
    healthy(api)


def test_a_stalled_host_says_so_in_the_fault_it_caused(plcd):
    api = plcd.api()
    plcd.wait_state(api, "IDLE")
    plcd.proc.send_signal(signal.SIGSTOP)  # the control process only: the nodes' watchdogs trip
    time.sleep(0.6)
    plcd.proc.send_signal(signal.SIGCONT)
    s = plcd.wait_state(api, "FAULT")
    assert " — after a host stall: no control tick for " in s["fault"]
    stall_ms = float(s["fault"].split("no control tick for ")[1].split(" ms")[0])
    assert stall_ms >= 500.0 and "the nodes' watchdogs trip at 100 ms" in s["fault"]
    def stall_logged():
        logged = [json.loads(x) for x in (plcd.state_dir / "events.jsonl").read_text().splitlines()]
        return any(e["event"] == "host_stall" and e["no_tick_ms"] >= 500.0 for e in logged)

    until(stall_logged)  # (the service process writes the log a moment later)


def test_the_state_directory_keeps_its_files_to_plcds_user(plcd):
    api = plcd.api()
    plcd.wait_state(api, "IDLE")
    n = api.result("submit", steps=[{"move_joint": {"joint": 2, "q_deg": 36}}])["submission"]
    assert api.result("wait", submission=n)["ok"]
    for name in ("events.jsonl", "journal.json", "plcd.lock", "plcd.sock", "plcd-control.sock"):
        assert stat.S_IMODE(os.stat(plcd.state_dir / name).st_mode) == 0o600, name
    assert stat.S_IMODE(os.stat(plcd.state_dir).st_mode) == 0o700


def test_a_killed_service_process_is_started_again_and_estop_never_waits_for_it(plcd):
    api = plcd.api()
    plcd.wait_state(api, "IDLE")
    service_pid = api.result("version")["service_pid"]
    os.kill(service_pid, signal.SIGKILL)
    assert client.main(["estop", "--socket", str(plcd.sock)]) == 0  # the control socket: no service needed
    fresh = until(lambda: _connect(plcd.sock), timeout_s=WAIT_S)
    assert fresh.result("version")["service_pid"] != service_pid
    assert plcd.wait_state(fresh, "FAULT")["fault"] == "e-stop requested"
    until(lambda: {"service_process_ended", "service_process_started"} <= _logged_events(plcd))


def _logged_events(plcd) -> set[str]:
    return {json.loads(x)["event"] for x in (plcd.state_dir / "events.jsonl").read_text().splitlines()}


def _connect(path: Path) -> Api | None:
    try:
        api = Api(path, timeout_s=2)
        api.result("version")
        return api
    except (OSError, AssertionError, ValueError):
        return None


def test_the_control_process_collects_garbage_only_between_ticks(monkeypatch):
    """In process: a collection during a tick would fail the test (gc.callbacks sees every one)."""
    from plc_ctrl.config import load_config
    from plc_ctrl.control.goals import MoveJoint
    from plc_ctrl.shell.realtime import RealtimeRequest
    from plc_ctrl.shell.session import Session, SessionOptions
    from plc_ctrl.shell.control import RealtimeOptions, run_realtime

    import math

    in_tick = {"now": False, "collections": 0, "in_tick": 0}

    class Watched(Session):
        def tick(self, now_s):
            in_tick["now"] = True
            try:
                return super().tick(now_s)
            finally:
                in_tick["now"] = False

    def seen(phase, info):
        if phase == "start":
            in_tick["collections"] += 1
            in_tick["in_tick"] += in_tick["now"]

    session = Watched(load_config(ARM), SessionOptions(bus="python-can"))
    session.submit([MoveJoint("arm", 1, math.radians(36)), MoveJoint("arm", 1, 0.0)])
    gc.callbacks.append(seen)
    try:
        loop = run_realtime(session, RealtimeOptions(duration_s=4.0, exit_when_idle=True, rt=RealtimeRequest()))
    finally:
        gc.callbacks.remove(seen)
        session.close()
    r = loop.report()
    assert session.controller.goals_done == 2
    assert in_tick["in_tick"] == 0  # never inside a tick
    assert r["gc"]["frozen"] is True and sum(r["gc"]["collections"]) >= 1 and in_tick["collections"] >= 1
    assert r["gc"]["longest_pause_ms"] > 0.0


def test_plcd_sim_process_runs_the_robot_across_a_bus_it_shares_with_nothing_else(tmp_path):
    p = subprocess.run([sys.executable, "-m", "plc_ctrl.shell.daemon", "--config", ARM, "--sim", "--sim-process",
                        "--realtime", "--run", str(config_path("tasks/arm_reconfigure.yaml")), "--json",
                        "--state-dir", str(tmp_path / "s")],
                       capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert p.returncode == 0, p.stderr[-2000:]
    r = json.loads(p.stdout)
    assert r["state"] == "STOPPED" and r["goals_done"] == 1 and r["uncertain_joints"] == []
    assert r["q_deg_estimated"] == r["q_deg_true"] == [36.0, 72.0, 0.0, 288.0, 144.0]
    assert r["sim_process"]["exit"] == 0 and r["sim_process"]["pid"] != os.getpid()
    assert r["sim"]["bad_frames"] == 0
    assert not list(Path("/tmp").glob(f"plc-sim-*/bus/{r['sim_process']['pid']}-*.sock"))  # cleaned up


def test_plc_sim_robot_alone_is_driven_as_hardware_is(tmp_path):
    channel = tmp_path / "bus"
    sim = subprocess.Popen([sys.executable, "-m", "plc_ctrl.commands.cli", "sim-robot", "--config", ARM, "--channel",
                            str(channel), "--ready-line"], stdout=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        assert sim.stdout.readline().strip() == "ready"
        p = subprocess.run([sys.executable, "-m", "plc_ctrl.shell.daemon", "--config", ARM, "--interface", "plc_unix",
                            "--channel", str(channel), "--run", str(config_path("tasks/arm_reconfigure.yaml")),
                            "--json"], capture_output=True, text=True, cwd=ROOT, timeout=120)
        assert p.returncode == 0, p.stderr[-2000:]
        r = json.loads(p.stdout)
        assert r["state"] == "STOPPED" and r["q_deg_estimated"] == [36.0, 72.0, 0.0, 288.0, 144.0]
        assert r["q_deg_true"] is None  # hardware: plcd cannot see the robot
    finally:
        sim.send_signal(signal.SIGTERM)
        out, _ = sim.communicate(timeout=30)
    report = json.loads(out.splitlines()[-1])
    assert report["q_deg"]["arm"] == pytest.approx([36.0, 72.0, 0.0, 288.0, 144.0], abs=1e-6)


def test_a_host_stall_is_named_by_the_controller_from_its_own_clock_alone():
    """Deterministic: the gap between two ticks' times is what the controller sees of a stall."""
    from plc_ctrl.config import load_config
    from plc_ctrl.shell.session import Session, SessionOptions

    class Log:
        def __init__(self):
            self.events = []

        def emit(self, e):
            self.events.append(e)

    cfg = load_config(ARM)
    log = Log()
    s = Session(cfg, SessionOptions(log=log))
    try:
        k = 0
        while s.controller.state != "IDLE":
            s.tick(k * cfg.period_s)
            k += 1
        t = k * cfg.period_s + 0.6  # the host stopped for 0.6 s; the nodes did not
        for i in range(200):
            s.tick(t + i * cfg.period_s)
            if s.controller.state == "FAULT":
                break
        events = [e for e in log.events if e["event"] in ("host_stall", "fault")]
        assert [e["event"] for e in events] == ["host_stall", "fault"]
        assert events[0]["no_tick_ms"] == pytest.approx(604.0, abs=0.1)
        assert s.controller.state == "FAULT"
        reason = s.controller.fault_reason
        assert "WATCHDOG" in reason and reason.endswith(
            f"— after a host stall: no control tick for 604.0 ms (t={(k - 1) * cfg.period_s:.3f}–{t:.3f} s; "
            f"the nodes' watchdogs trip at 100 ms)")
    finally:
        s.close()


def test_garbage_on_the_control_socket_is_answered_in_one_line_and_never_drops_the_robot(plcd):
    """One 4 KB datagram of '[' used to end plcd mid-move (a RecursionError in the tick)."""
    api = plcd.api()
    plcd.wait_state(api, "IDLE")
    control = str(plcd.sock.with_name("plcd-control.sock"))
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as s:
        s.bind("")
        s.settimeout(WAIT_S)
        for data, want in [(b"[" * 4000, "request: not JSON: RecursionError"), (b"\xff\xfe", "request: not JSON"),
                           (b'{"op": "status", "id": NaN}', "request: not JSON: ValueError: NaN is not JSON"),
                           (b'{"op": "launch"}', "request: op: must be one of estop, stop, status"),
                           (b"{" * 9000, "request: longer than 4096 bytes: refused"), (b"[1]", "request: must be a JSON object")]:
            s.sendto(data, control)
            r = json.loads(s.recv(1 << 20))
            assert r["ok"] is False and r["error"].startswith(want), (data[:20], r)
        s.sendto(b'{"id": 1e999, "op": "status"}', control)
        raw = s.recv(1 << 20)
        assert json.loads(raw)["id"] is None and b"Infinity" not in raw  # only finite numbers are echoed
    healthy(api)


def test_a_control_socket_taken_by_another_file_sends_estop_through_the_api(plcd):
    api = plcd.api()
    plcd.wait_state(api, "IDLE")
    control = plcd.sock.with_name("plcd-control.sock")
    control.unlink()
    control.write_text("not a socket\n")
    assert client.main(["estop", "--socket", str(plcd.sock)]) == 0
    assert plcd.wait_state(api, "FAULT")["fault"] == "e-stop requested"
    until(lambda: "control_socket_lost" in _logged_events(plcd))
    time.sleep(2.5)  # (checked once a second: said once, not every second)
    lost = [x for x in (plcd.state_dir / "events.jsonl").read_text().splitlines() if "control_socket_lost" in x]
    assert len(lost) == 1 and control.read_text() == "not a socket\n"  # left alone


def test_a_removed_state_directory_is_made_again_and_estop_still_gets_in(plcd):
    import shutil

    api = plcd.api()
    plcd.wait_state(api, "IDLE")
    n = api.result("submit", steps=[{"move_joint": {"joint": 1, "q_deg": 108}}, {"move_joint": {"joint": 2, "q_deg": 72}}])
    until(lambda: api.result("status")["state"].startswith("EXECUTING"))
    os.rename(plcd.state_dir, plcd.state_dir.with_name("gone"))  # a careless cleanup, mid-move (in one step)
    shutil.rmtree(plcd.state_dir.with_name("gone"), ignore_errors=True)
    until(lambda: (plcd.state_dir / "journal.json").exists() and plcd.sock.with_name("plcd-control.sock").exists())
    assert stat.S_IMODE(os.stat(plcd.state_dir).st_mode) == 0o700
    assert plcd.proc.poll() is None
    assert client.main(["estop", "--socket", str(plcd.sock)]) == 0
    assert client.main(["stop", "--socket", str(plcd.sock)]) == 0
    rc, r = plcd.finish()
    assert r["state"] == "FAULT" and r["fault"] == "e-stop requested" and n["submission"] == 1


def test_a_killed_plcd_takes_its_service_and_simulated_robot_with_it(tmp_path):
    p = subprocess.Popen([sys.executable, "-m", "plc_ctrl.shell.daemon", "--config", ARM, "--sim", "--sim-process",
                          "--state-dir", str(tmp_path / "s")], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                         cwd=ROOT)
    try:
        api = until(lambda: _connect(tmp_path / "s" / "plcd.sock"))
        until(lambda: api.result("status")["state"] == "IDLE")
        children = _children(p.pid)
        assert len(children) >= 2  # the service process and the simulated robot's
        sim_dirs = [d for d in Path("/tmp").glob("plc-sim-*") if any(str(d) in _cmdline(c) for c in children)]
        assert len(sim_dirs) == 1
        p.kill()  # no chance to tidy up
        p.wait(timeout=WAIT_S)
        until(lambda: not any(Path(f"/proc/{c}").exists() and _state(c) != "Z" for c in children))
        until(lambda: not sim_dirs[0].exists())
    finally:
        if p.poll() is None:
            p.kill()


def _children(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-o", "pid=", "--ppid", str(pid)], capture_output=True, text=True).stdout
    return [int(x) for x in out.split()]


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_text().replace("\0", " ")
    except OSError:
        return ""


def _state(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return "gone"


@pytest.mark.parametrize("kind", ["directory", "fifo", "device", "loop", "nested"])
def test_a_journal_that_is_not_a_journal_is_refused_in_one_line_never_waited_on(tmp_path, kind, capsys):
    from plc_ctrl.shell import daemon

    state = tmp_path / "s"
    state.mkdir(mode=0o700)
    j = state / "journal.json"
    if kind == "directory":
        j.mkdir()
    elif kind == "fifo":
        os.mkfifo(j)
    elif kind == "device":
        j.symlink_to("/dev/zero")
    elif kind == "loop":
        j.symlink_to(j)
    else:
        j.write_text("[" * 100_000)
    assert daemon.main(["--config", ARM, "--sim", "--duration-s", "1", "--state-dir", str(state)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"plcd: {j}") and err.count("\n") == 1 and "Traceback" not in err
    assert err.rstrip().endswith("move it away to start from the config's initial angles")


def test_a_recording_that_cannot_be_written_stops_and_says_so_once(tmp_path):
    """A full disk, as a file-size limit in a process of its own: the writer fails, says it once,
    and stops; nothing raises."""
    script = f"""
import json, resource, signal
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG instead
resource.setrlimit(resource.RLIMIT_FSIZE, (20000, 20000))
from pathlib import Path
from plc_ctrl.config import load_config
from plc_ctrl.io.record import RecordWriter
said = []
w = RecordWriter(Path({str(tmp_path / "rec")!r}), load_config({ARM!r}), "vcan0", on_error=said.append)
for k in range(2000):
    w.put(("tick", k * 0.004, k, [(0x201, bytes(8))], [(0x101, bytes(8))]))
    w.put(("event", k * 0.004, {{"event": "x", "level": "info", "pad": "y" * 200}}))
print(json.dumps({{"said": said, "problems": w.close(), "lost": w.lost}}))
"""
    p = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=ROOT, timeout=WAIT_S)
    assert p.returncode == 0 and "Traceback" not in p.stderr, p.stderr
    r = json.loads(p.stdout)
    assert len(r["said"]) == 1 and "File too large: the recording stopped there" in r["said"][0]
    assert r["problems"][0] == r["said"][0] and r["lost"] > 0
