"""plcd as a service: recordings stock tools read, replay, the robot DBC, sessions that always
end, the event log's session records and rotation, systemd notifications."""

from __future__ import annotations

import json
import math
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from plc_ctrl.shell import daemon
from plc_ctrl.commands.cli import main as plc
from tests.conftest import ROOT, config_path

ARM = str(config_path("five_unit_arm.yaml"))
TASK = str(config_path("tasks/arm_reconfigure.yaml"))


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """The demo, recorded (lockstep)."""
    d = tmp_path_factory.mktemp("rec")
    out = d / "out.json"
    rc = subprocess.run([sys.executable, "-m", "plc_ctrl.shell.daemon", "--config", ARM, "--sim", "--run", TASK, "--json",
                         "--record", str(d / "r"), "--state-dir", str(d / "state")],
                        capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert rc.returncode == 0, rc.stderr
    out.write_text(rc.stdout)
    return d / "r", json.loads(rc.stdout)


@pytest.mark.slow
def test_cantools_decodes_every_frame_of_a_recording(recording, tmp_path):
    rec, result = recording
    dbc = tmp_path / "robot.dbc"
    assert plc(["dbc", "--config", ARM, "--out", str(dbc)]) == 0
    log = (rec / "can.log").read_text().splitlines()
    assert len(log) == result["bus"]["tx_frames"] + result["bus"]["rx_frames"]  # every frame, both ways
    assert {line.rsplit(" ", 1)[1] for line in log} == {"R", "T"}
    with open(rec / "can.log") as f:  # exactly as a user would run it
        r = subprocess.run([sys.executable, "-m", "cantools", "decode", str(dbc)], stdin=f, capture_output=True,
                           text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    decoded = [line for line in r.stdout.splitlines() if line.endswith(" ::")]
    assert len(decoded) == len(log)
    assert "Unknown frame id" not in r.stdout
    assert "TendonStatus_j2(" in r.stdout and "ShaftSetpoint_arm_shaft(" in r.stdout and "EStop" not in r.stdout


def test_the_robot_dbc_names_every_node(tmp_path):
    import cantools

    dbc = tmp_path / "g.dbc"
    assert plc(["dbc", "--config", str(config_path("gripper.yaml")), "--out", str(dbc)]) == 0
    db = cantools.database.load_file(str(dbc))
    m = db.get_message_by_frame_id(0x200 | 5)
    assert m.name == "TendonStatus_right_j2" and m.senders == ["right_j2"]
    assert "node 5 (tendon group right_j2 of chain right (joints 2))" in m.comment
    assert db.get_message_by_frame_id(0x180 | 18).name == "ShaftSetpoint_right_shaft"
    with pytest.raises(KeyError):
        db.get_message_by_frame_id(0x100 | 17)  # no tendon setpoint for a shaft node
    assert {n.name for n in db.nodes} == {"HOST", "left_j1", "left_j2", "left_j3", "left_shaft",
                                          "right_j1", "right_j2", "right_j3", "right_shaft"}


@pytest.mark.slow
def test_replay_of_our_own_recording_agrees_on_every_tick(recording, capsys):
    rec, result = recording
    assert plc(["replay", str(rec), "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["differs"] is None and r["ticks"] == result["ticks"] and r["state"] == "STOPPED"


def test_replay_reports_the_first_tick_that_differs(recording, tmp_path, capsys):
    import shutil

    rec, _ = recording
    bad = tmp_path / "bad"
    shutil.copytree(rec, bad)
    lines = (bad / "can.log").read_text().splitlines(keepends=True)
    k = [i for i, line in enumerate(lines) if line.endswith(" T\n")][500]  # a sent frame, mid-run
    stamp, channel, frame, d = lines[k].split()
    can_id, data = frame.split("#")
    lines[k] = f"{stamp} {channel} {can_id}#{'%02X' % (int(data[:2], 16) ^ 1)}{data[2:]} {d}\n"
    (bad / "can.log").write_text("".join(lines))
    assert plc(["replay", str(bad), "--json"]) == 1
    r = json.loads(capsys.readouterr().out)
    diff = r["differs"]
    assert diff is not None and diff["recorded"][diff["first_frame"]] == f"{can_id}#{'%02X' % (int(data[:2], 16) ^ 1)}{data[2:]}"
    assert diff["replayed"][diff["first_frame"]] == f"{can_id}#{data}"
    assert plc(["replay", str(tmp_path / "nothing")]) == 2
    assert "no telemetry.mcap: not a plcd --record directory" in capsys.readouterr().err


def test_telemetry_mcap_has_the_channels_and_the_scene(recording):
    from mcap.reader import make_reader

    rec, result = recording
    with open(rec / "telemetry.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic: c for c in summary.channels.values()}
        schemas = {s.id: s for s in summary.schemas.values()}
        assert {"/plc/state", "/plc/estimate", "/plc/tension", "/plc/shaft", "/plc/events", "/plc/scene",
                "/plc/tick", "/plc/input", "/plc/session"} <= set(topics)
        assert schemas[topics["/plc/scene"].schema_id].name == "foxglove.SceneUpdate"
        assert all(schemas[c.schema_id].encoding == "jsonschema" and c.message_encoding == "json"
                   for c in topics.values())
        last: dict[str, dict] = {}
        events = []
        for _, channel, message in reader.iter_messages(topics=["/plc/scene", "/plc/estimate", "/plc/events"]):
            body = json.loads(message.data)
            last[channel.topic] = body
            if channel.topic == "/plc/events":
                events.append(body["event"])
    scene = last["/plc/scene"]["entities"][0]
    points = scene["lines"][0]["points"]
    assert scene["frame_id"] == "plc_base" and len(points) == 5 + 2  # base, five unit exits, tool tip
    tip_m = [points[-1][k] for k in "xyz"]
    assert tip_m == pytest.approx([x / 1000 for x in result["tip_mm"]], abs=1e-6)
    assert last["/plc/estimate"]["chains"]["arm"]["known"] == [True] * 5
    assert "goal_done" in events and "stopped" in events


@pytest.mark.slow
def test_a_realtime_recording_with_api_submits_replays_identically(tmp_path):
    """The real-time shell's calls (a goal through the API, journal acknowledgements from the
    writer thread, the stop) are recorded between the ticks they came between."""
    from tests.shell.test_api import Plcd

    d = Plcd(tmp_path / "state", "--record", str(tmp_path / "r"))
    api = d.api()
    d.wait_state(api, "IDLE")
    n = api.result("submit", steps=[{"move_joint": {"joint": 4, "q_deg": -36}}])["submission"]
    assert api.result("wait", submission=n)["ok"]
    api.result("stop")
    rc, r = d.finish()
    assert rc == 0
    from plc_ctrl.commands.replay import replay

    report = replay(tmp_path / "r")
    assert report["differs"] is None and report["ticks"] == r["ticks"] and report["state"] == "STOPPED"


# -- sessions that end -------------------------------------------------------------------------
@pytest.mark.slow
def test_duration_ends_a_session_held_in_fault(tmp_path):
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-m", "plc_ctrl.shell.daemon", "--config", ARM, "--sim", "--scenario",
                        str(config_path("scenarios/rear_node_dropout.yaml")), "--duration-s", "2", "--json"],
                       capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert p.returncode == 1, p.stderr
    r = json.loads(p.stdout)
    assert r["state"] == "FAULT" and "node 2" in r["fault"]
    assert time.monotonic() - t0 < 55  # it ended by itself (before it, it ran until killed)


def test_a_lockstep_run_that_hits_max_sim_s_says_time_limit_reached(capsys):
    assert daemon.main(["--config", ARM, "--sim", "--run", TASK, "--max-sim-s", "0.5", "--json"]) == 1
    r = json.loads(capsys.readouterr().out)
    assert r["time_limit_reached"] is True
    assert "time limit reached: --max-sim-s 0.5 s of simulated time" in r["notes"]
    assert daemon.main(["--config", ARM, "--sim", "--run", TASK, "--max-sim-s", "0.5"]) == 1
    assert "note: time limit reached" in capsys.readouterr().out


def test_a_stop_in_progress_says_what_it_waits_for():
    from plc_ctrl.config import load_config
    from plc_ctrl.control.goals import MoveJoint
    from plc_ctrl.shell.live import waiting_for
    from plc_ctrl.shell.session import Session, SessionOptions

    s = Session(load_config(ARM), SessionOptions())
    try:
        s.submit([MoveJoint("arm", 3, math.radians(72))])
        k = 0
        while not s.controller.movers() or s.controller.movers()[0].phase != "ROTATE":
            s.tick(k * s.cfg.period_s)
            k += 1
            assert k < 5000
        s.controller.request_stop()
        assert waiting_for(s.controller).startswith("the move of chain 'arm' joint 3 to end on a tooth (phase ROTATE)")
        while s.controller.top_state != "STOPPING":
            s.tick(k * s.cfg.period_s)
            k += 1
        assert waiting_for(s.controller).startswith("the nodes to answer DISABLE")
    finally:
        s.close()


# -- the event log -------------------------------------------------------------------------------
@pytest.mark.slow
def test_the_event_log_starts_each_session_with_a_record_and_stamps_wall_clock(tmp_path):
    state = tmp_path / "state"
    assert daemon.main(["--config", ARM, "--sim", "--run", TASK, "--state-dir", str(state), "--json"]) == 0
    assert daemon.main(["--config", ARM, "--sim", "--run", TASK, "--state-dir", str(state), "--json"]) == 0  # (there already)
    lines = [json.loads(x) for x in (state / "events.jsonl").read_text().splitlines()]
    starts = [i for i, e in enumerate(lines) if e["event"] == "session_start"]
    assert starts[0] == 0 and len(starts) == 2
    first = lines[0]
    import hashlib

    assert first["pid"] == os.getpid() and first["config"] == str(Path(ARM).resolve())
    assert first["config_sha256"] == hashlib.sha256(Path(ARM).read_bytes()).hexdigest()
    assert first["argv"][:2] == ["--config", ARM] and first["version"]
    now = time.time()
    assert all(now - 600 < e["ts"] <= now and "t" in e for e in lines)


def test_the_event_log_rotates_by_size(tmp_path):
    from plc_ctrl.io.eventlog import EventLog

    path = tmp_path / "events.jsonl"
    log = EventLog(path, max_bytes=2000, keep=2)
    for i in range(100):
        log.emit({"t": i * 0.1, "event": "tick", "level": "info", "n": i, "pad": "x" * 40})
    log.close()
    files = sorted(p.name for p in tmp_path.iterdir())
    assert files == ["events.jsonl", "events.jsonl.1", "events.jsonl.2"]
    kept = [json.loads(x)["n"] for name in reversed(files) for x in (tmp_path / name).read_text().splitlines()]
    assert kept == list(range(100 - len(kept), 100))  # the newest, in order, whole lines only
    assert all(p.stat().st_size <= 2000 for p in tmp_path.iterdir())


# -- systemd ---------------------------------------------------------------------------------
def test_sd_notify_reaches_the_notify_socket_and_is_silent_without_one(tmp_path, monkeypatch):
    from plc_ctrl.io import sdnotify

    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    assert sdnotify.notify("READY=1") is False
    path = tmp_path / "notify"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as s:
        s.bind(str(path))
        monkeypatch.setenv("NOTIFY_SOCKET", str(path))
        assert sdnotify.notify("READY=1") is True
        assert s.recv(100) == b"READY=1"
    monkeypatch.setenv("WATCHDOG_USEC", "2000000")
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    assert sdnotify.watchdog_period_s() == 1.0
    monkeypatch.setenv("WATCHDOG_PID", "1")
    assert sdnotify.watchdog_period_s() is None  # meant for another process


@pytest.mark.slow
def test_plcd_says_ready_after_the_handshake_and_feeds_the_watchdog(tmp_path):
    path = tmp_path / "notify"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as s:
        s.bind(str(path))
        s.settimeout(30)
        env = dict(os.environ, NOTIFY_SOCKET=str(path), WATCHDOG_USEC="200000")
        p = subprocess.Popen([sys.executable, "-m", "plc_ctrl.shell.daemon", "--config", ARM, "--sim", "--json"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, env=env)
        try:
            got = []
            while not (any(m.startswith("READY=1") for m in got) and got.count("WATCHDOG=1") >= 2):
                got.append(s.recv(1000).decode())
            assert got.index("WATCHDOG=1") >= 0
            assert [m for m in got if m.startswith("READY=1")][0] == "READY=1\nSTATUS=ready: IDLE"
            p.terminate()
            out, _ = p.communicate(timeout=30)
            while "STOPPING=1" not in got:
                got.append(s.recv(1000).decode())
        finally:
            if p.poll() is None:
                p.kill()
    assert p.returncode == 0 and json.loads(out)["state"] == "STOPPED"


def test_the_systemd_unit_is_complete():
    unit = (ROOT / "tools" / "plcd.service").read_text()
    for line in ("Type=notify", "Restart=on-failure", "WatchdogSec=", "StateDirectory=plcd", "StateDirectoryMode=0700",
                 "NotifyAccess=main", "KillMode=mixed", "LimitRTPRIO=40", "LimitMEMLOCK=infinity"):
        assert line in unit
    exec_start = next(x for x in unit.splitlines() if x.startswith("ExecStart="))
    assert "--state-dir /var/lib/plcd" in exec_start


def test_default_paths_resolve_from_the_package_not_the_working_directory(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert plc(["experiment", "bench-push", "--json", "--tension-n", "30", "--curve-points", "2"]) == 0
    assert json.loads(capsys.readouterr().out)["tension_n"] == 30.0
