"""plcd's options: each refused where it would be ignored, bad ones in one line; --version; a
lockstep run cut off by --max-sim-s says what it cut; the summary's angles; a socket's place; the
progress line of a long lockstep run (and the soak's)."""

from __future__ import annotations

import json
import math
import os
import re
import stat
import subprocess
import sys
import tempfile

import pytest

import plc_ctrl
from plc_ctrl.config import load_config
from plc_ctrl.control.goals import MoveJoint, Wait
from plc_ctrl.shell import daemon
from plc_ctrl.shell import session as session_module
from plc_ctrl.shell.session import Progress, Session, SessionOptions, run_lockstep, starting_estimate
from tests.conftest import ROOT, config_path, load_tool

ARM = str(config_path("five_unit_arm.yaml"))
TASK = str(config_path("tasks/arm_reconfigure.yaml"))
LOCKSTEP = ["--config", ARM, "--sim", "--run", TASK]
REALTIME = ["--config", ARM, "--sim"]
CUT = "time limit reached: --max-sim-s 3.6 s of simulated time: the run was cut off"


def one_error_line(capsys) -> str:
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and captured.out == "", (err, captured.out)
    return err[0]


# -- an option of the other mode is refused, never ignored -------------------------------------
@pytest.mark.parametrize("args, error", [
    (LOCKSTEP + ["--duration-s", "3"],
     "plcd: --duration-s: a lockstep run (--sim --run) ends when its task does, on simulated time: limit it with "
     "--max-sim-s, or add --realtime to run it on the wall clock"),
    (LOCKSTEP + ["--dry-run-limit-s", "3"],
     "plcd: --dry-run-limit-s: a lockstep run (--sim --run) has no API: add --realtime, or drop --dry-run-limit-s"),
    (LOCKSTEP + ["--idle-timeout-s", "30"],
     "plcd: --idle-timeout-s: a lockstep run (--sim --run) has no API: add --realtime, or drop --idle-timeout-s"),
    # (--duration-s in real time: a plcd that ignored the option would end by itself, not hang the test)
    (REALTIME + ["--duration-s", "1", "--max-sim-s", "30"],
     "plcd: --max-sim-s: the simulated-time limit of a lockstep run (--sim --run); in real time give --duration-s"),
    (REALTIME + ["--run", TASK, "--realtime", "--duration-s", "1", "--max-sim-s", "30"],
     "plcd: --max-sim-s: the simulated-time limit of a lockstep run (--sim --run); in real time give --duration-s"),
    (REALTIME + ["--duration-s", "1", "--progress"],
     "plcd: --progress: the progress line is for a lockstep run (--sim --run); in real time ask plc status "
     "(or plc watch)"),
])
def test_an_option_of_the_other_mode_is_refused(capsys, args, error):
    assert daemon.main(args) == 2
    assert one_error_line(capsys) == error


@pytest.mark.parametrize("args, error", [
    # the message and the check agree: no "(0, inf]" that then refuses inf
    (LOCKSTEP + ["--max-sim-s", "0"], "plcd: --max-sim-s: must be greater than 0, got 0"),
    (LOCKSTEP + ["--max-sim-s", "inf"], "plcd: --max-sim-s: must be finite, got inf"),
    (REALTIME + ["--duration-s", "inf"], "plcd: --duration-s: must be finite, got inf"),
    (REALTIME + ["--duration-s", "-2"], "plcd: --duration-s: must be greater than 0, got -2"),
    # argparse's own refusals: one line too, not its usage block
    (["--sim"], "plcd: the following arguments are required: --config (plcd --help)"),
    (REALTIME + ["--max-sim-s", "soon"], "plcd: argument --max-sim-s: invalid float value: 'soon' (plcd --help)"),
    (REALTIME + ["--cpu", "one"], "plcd: argument --cpu: invalid int value: 'one' (plcd --help)"),
])
def test_a_bad_value_is_one_line_that_agrees_with_the_check(capsys, args, error):
    assert daemon.main(args) == 2
    assert one_error_line(capsys) == error


def test_version(capsys):
    assert daemon.main(["--version"]) == 0
    assert capsys.readouterr().out == f"plcd {plc_ctrl.__version__}\n"


@pytest.mark.slow
def test_the_plcd_command_prints_its_version():
    p = subprocess.run([sys.executable, "-m", "plc_ctrl.shell.plcd", "--version"], capture_output=True, text=True,
                       cwd=ROOT, timeout=60)
    assert (p.returncode, p.stdout, p.stderr) == (0, f"plcd {plc_ctrl.__version__}\n", "")


# -- a lockstep run cut off by --max-sim-s -----------------------------------------------------
@pytest.mark.slow
def test_a_cut_off_run_reports_the_goal_aborted_and_the_moving_joint_uncertain(tmp_path, capsys):
    state = tmp_path / "state"
    # at 3.6 s of the demo joint 4 is half-way through its turn (0 → -72°)
    assert daemon.main(LOCKSTEP + ["--max-sim-s", "3.6", "--json", "--state-dir", str(state)]) == 1
    r = json.loads(capsys.readouterr().out)
    assert r["time_limit_reached"] is True and r["state"] == "FAULT" and r["fault"] == CUT
    assert [(g["where"], g["kind"], g["outcome"], g["error"]) for g in r["goals"]] == [
        ("steps[0]", "reconfigure", "aborted", CUT)]
    assert (r["goals_done"], r["goals_failed"], r["goals_aborted"]) == (0, 0, 1)
    assert r["uncertain_joints"] == [4] and not r["all_locked"]
    assert r["uncertain_reasons"]["4"] == ("the run was cut off during its move (rotate phase): it may have turned "
                                           "unseen; its angle is dead-reckoned up to the cut-off")
    assert "time limit reached: --max-sim-s 3.6 s of simulated time" in r["notes"]
    # the journal says so too: the next plcd starts with joint 4 uncertain
    start, _ = starting_estimate(load_config(ARM), state)
    assert [j for j in range(1, 6) if not start.known("arm", j)] == [4]
    events = [json.loads(line) for line in (state / "events.jsonl").read_text().splitlines()]
    assert [e["event"] for e in events[-4:]] == ["sim_time_limit", "joint_uncertain", "goals_aborted", "fault"]

    assert daemon.main(LOCKSTEP + ["--max-sim-s", "3.6"]) == 1
    out = capsys.readouterr().out
    assert out.startswith(f"plcd: five_unit_arm: task 'arm_reconfigure' ended in state FAULT — FAULT: {CUT}\n")
    assert f"  goal steps[0] (reconfigure) aborted: {CUT}\n" in out
    assert "  uncertain: joint 4: the run was cut off during its move (rotate phase)" in out
    assert "  note: time limit reached: --max-sim-s 3.6 s of simulated time\n" in out


@pytest.mark.slow
def test_a_cut_off_before_the_robot_was_ready_aborts_the_queued_goals(capsys):
    assert daemon.main(LOCKSTEP + ["--max-sim-s", "0.1", "--json"]) == 1
    r = json.loads(capsys.readouterr().out)
    cut = "time limit reached: --max-sim-s 0.1 s of simulated time: the run was cut off"
    assert r["fault"] == cut and r["uncertain_joints"] == []  # no tendon had let go
    assert [(g["where"], g["outcome"], g["error"]) for g in r["goals"]] == [("steps[0]", "aborted", cut)]


@pytest.mark.slow
def test_session_cut_off_leaves_a_robot_at_rest_alone_and_cuts_a_move():
    s = Session(load_config(ARM), SessionOptions())
    try:
        c, k = s.controller, 0
        while c.state != "IDLE":
            s.tick(k * s.cfg.period_s)
            k += 1
            assert k < 1000
        assert s.cut_off("cut") is False and c.state == "IDLE" and c.fault_reason is None
        s.submit([MoveJoint("arm", 3, math.radians(72)), Wait(1.0)])
        while not c.movers() or c.movers()[0].phase != "ROTATE":
            s.tick(k * s.cfg.period_s)
            k += 1
            assert k < 5000
        assert s.cut_off("cut") is True
        assert (c.state, c.fault_reason, c.goals_failed, c.goals_aborted) == ("FAULT", "cut", 0, 2)
        assert [(g["kind"], g["outcome"], g["error"]) for g in c.goal_records] == [
            ("move_joint", "aborted", "cut"), ("wait", "aborted", "cut")]
        assert not c.estimate.known("arm", 3) and all(c.estimate.known("arm", j) for j in (1, 2, 4, 5))
        assert s.cut_off("again") is False and c.fault_reason == "cut"  # held already: left as it is
    finally:
        s.close()


# -- the summary's angles ----------------------------------------------------------------------
@pytest.mark.parametrize("x, shown", [(-0.04, "0.0"), (-0.0, "0.0"), (-1e-13, "0.0"), (359.96, "0.0"),
                                      (-100.6, "259.4"), (-72.0, "288.0"), (720.04, "0.0"), (359.94, "359.9")])
def test_wrapped_deg(x, shown):
    w = daemon.wrapped_deg(x)
    assert f"{w:.1f}" == shown and 0.0 <= w < 360.0 and math.copysign(1.0, w) == 1.0


@pytest.mark.slow
def test_the_summary_prints_angles_wrapped_and_the_json_as_estimated(capsys):
    # cut off at 3.3 s, joint 4 is dead-reckoned at about -0.2° (the old summary said "-0.2")
    assert daemon.main(LOCKSTEP + ["--max-sim-s", "3.3", "--json"]) == 1
    r = json.loads(capsys.readouterr().out)
    assert -1.0 < r["q_deg_estimated"][3] < 0.0  # --json: the estimate as it is
    assert daemon.main(LOCKSTEP + ["--max-sim-s", "3.3"]) == 1
    line = next(x for x in capsys.readouterr().out.splitlines() if x.startswith("  joints estimated "))
    m = re.fullmatch(r"  joints estimated \[(.*)\], simulator \[(.*)\]", line)
    assert m, line
    for shown, value in zip(m.group(1).split(", "), r["q_deg_estimated"]):
        assert not shown.startswith("-") and 0.0 <= float(shown) < 360.0
        assert abs((float(shown) - value + 180.0) % 360.0 - 180.0) <= 0.05 + 1e-9
    assert [float(x) for x in m.group(2).split(", ")] == [round(x, 1) for x in r["q_deg_true"]]


# -- a socket's place ----------------------------------------------------------------------------
@pytest.fixture
def private_tmp(tmp_path, monkeypatch):
    """What plcd suggests for a socket: TMPDIR/plcd-USER (here under tmp_path, USER 'alice')."""
    t = tmp_path / "t"
    t.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(t))
    monkeypatch.setenv("LOGNAME", "alice")
    return t / "plcd-alice"


def test_a_socket_in_a_shared_directory_is_refused_with_a_place_that_works(tmp_path, private_tmp, capsys):
    shared = tmp_path / "shared"
    shared.mkdir()
    os.chmod(shared, 0o1777)  # as /tmp
    assert daemon.main(REALTIME + ["--duration-s", "1", "--socket", str(shared / "x.sock")]) == 2
    assert one_error_line(capsys) == (
        f"plcd: --socket {shared}/x.sock: others can enter its directory {shared} (mode 1777): the socket needs a "
        f"directory only plcd's user can enter — give --socket {private_tmp}/x.sock (plcd makes {private_tmp}, "
        f"mode 0700), or leave --socket out (with --state-dir it is STATE_DIR/plcd.sock)")
    assert os.listdir(shared) == []  # refused before its lock file was made beside it
    from plc_ctrl.shell.api import socket_problem

    assert socket_problem(private_tmp / "x.sock") is None  # the place it names is taken as it is
    assert stat.S_IMODE(os.stat(private_tmp).st_mode) == 0o700


def test_an_open_directory_of_plcds_own_is_the_one_to_chmod(tmp_path, private_tmp, capsys):
    private_tmp.mkdir()
    os.chmod(private_tmp, 0o755)
    assert daemon.main(REALTIME + ["--duration-s", "1", "--socket", str(private_tmp / "x.sock")]) == 2
    assert one_error_line(capsys) == (
        f"plcd: --socket {private_tmp}/x.sock: others can enter its directory {private_tmp} (mode 0755): the socket "
        f"needs a directory only plcd's user can enter — chmod 700 {private_tmp} (plcd's own), or leave --socket out "
        f"(with --state-dir it is STATE_DIR/plcd.sock)")
    state = tmp_path / "state"
    state.mkdir()
    os.chmod(state, 0o750)
    assert daemon.main(REALTIME + ["--duration-s", "1", "--state-dir", str(state)]) == 2
    assert one_error_line(capsys) == (
        f"plcd: --socket {state}/plcd.sock: others can enter its directory {state} (mode 0750): the socket needs a "
        f"directory only plcd's user can enter — chmod 700 {state} (plcd's state directory), or give --socket "
        f"{private_tmp}/plcd.sock")


@pytest.mark.slow
def test_plcd_serves_at_the_place_it_suggests(tmp_path):
    own = tmp_path / "plcd-alice"
    env = {**os.environ, "TMPDIR": str(tmp_path), "LOGNAME": "alice"}
    p = subprocess.run([sys.executable, "-m", "plc_ctrl.shell.daemon", *REALTIME, "--socket", str(own / "p.sock"),
                        "--duration-s", "0.5", "--json"], capture_output=True, text=True, cwd=ROOT, env=env,
                       timeout=120)
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["state"] == "STOPPED" and stat.S_IMODE(os.stat(own).st_mode) == 0o700


# -- the progress line -----------------------------------------------------------------------------
class Clock:
    """A wall clock that moves a second every time it is read."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        self.t += 1.0
        return self.t


def frames_of_a_demo_run(progress: Progress | None) -> list:
    from plc_ctrl.control.tasks import load_task

    cfg = load_config(ARM)
    s = Session(cfg, SessionOptions())
    out: list = []
    s.hooks.append(lambda session, now_s, frames: out.append((now_s, [(f.can_id, bytes(f.data)) for f in frames])))
    try:
        s.submit(list(load_task(TASK, cfg).goals))
        r = run_lockstep(s, progress=progress, prefix="demo: ")
    finally:
        s.close()
    assert r["state"] == "STOPPED"
    return out


@pytest.mark.slow
def test_the_progress_line_says_where_a_run_is_and_changes_no_frame():
    lines: list[str] = []
    with_progress = frames_of_a_demo_run(Progress(lines.append, every_s=10.0, clock=Clock()))
    assert with_progress == frames_of_a_demo_run(None)  # the controller reads no clock: the same frames
    assert lines, "no progress line"
    for line in lines:
        assert re.fullmatch(r"demo: t=\d+\.\d s simulated, \d+ ticks, goals [01]/1 done, state [A-Z_]+, \d+ s wall",
                            line), line
    assert "state EXECUTING_RECONFIGURE_" in " ".join(lines)
    # every 10 s of (this) wall clock, read every 64 ticks: one read a second, so a line every 640 ticks
    ticks = [int(re.search(r", (\d+) ticks,", line).group(1)) for line in lines]
    assert ticks == list(range(640, len(with_progress) + 1, 640))


@pytest.mark.slow
def test_plcd_prints_progress_only_on_a_terminal_or_when_asked(capsys, monkeypatch):
    monkeypatch.setattr(session_module, "PROGRESS_EVERY_S", 0.0)  # a line at every look at the clock
    args = LOCKSTEP + ["--json"]

    def run(*more: str) -> list[str]:
        assert daemon.main(args + list(more)) == 0
        out, err = capsys.readouterr()
        assert json.loads(out)["state"] == "STOPPED"  # stdout: the one JSON object, whatever stderr has
        progress = [line for line in err.splitlines() if line.startswith("plcd: five_unit_arm: t=")]
        events = [line for line in err.splitlines() if line not in progress]
        assert all(json.loads(line)["event"] for line in events)  # the event log's lines stay whole JSON
        return progress

    assert run() == []  # stderr is not a terminal: nothing but the event log
    assert len(run("--progress")) > 10
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)
    assert len(run()) > 10
    assert run("--no-progress") == []


@pytest.mark.slow
def test_the_soak_prints_progress_through_the_same_line():
    soak = load_tool("soak")
    lines: list[str] = []
    r = soak.soak("five_unit_arm.yaml", 1300, seed=1, progress=Progress(lines.append, every_s=10.0, clock=Clock()))
    assert r["failure"] is None
    assert len(lines) == 2 and lines[0].startswith("soak five_unit_arm (49% of 1300 ticks): t=2.6 s simulated, "
                                                   "640 ticks, goals ")
    assert re.fullmatch(r"soak five_unit_arm \(98% of 1300 ticks\): t=5\.1 s simulated, 1280 ticks, goals \d+/\d+ "
                        r"done.*, state [A-Z_]+, \d+ s wall", lines[1]), lines[1]


# -- the systemd unit --------------------------------------------------------------------------
def test_the_unit_grants_what_rt_asks_for_every_shipped_config():
    from tests.conftest import SHIPPED_CONFIGS

    unit = dict(line.split("=", 1) for line in (ROOT / "tools" / "plcd.service").read_text().splitlines()
                if "=" in line and not line.startswith("#"))
    assert unit["LimitMEMLOCK"] == "infinity"
    assert all(int(unit["LimitRTPRIO"]) >= load_config(config_path(c)).realtime.priority for c in SHIPPED_CONFIGS)
