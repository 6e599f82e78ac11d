"""A daemon that runs for weeks keeps a window of its past: the goal records, the robot's and each
joint's state history keep the newest entries and count the ones they dropped.

The windows are made small here (monkeypatched) and real lockstep sessions are driven past them;
each capped run is held to the same run with the shipped windows: the newest entries, in order,
and the dropped counts are exactly what the whole record says they must be.
"""

from __future__ import annotations

import math

import pytest

from plc_ctrl.shell import submissions as api
from plc_ctrl.config import load_config
from plc_ctrl.control import controller as controller_module
from plc_ctrl.control import states
from plc_ctrl.control.goals import MoveJoint, Wait
from plc_ctrl.control.recent import Recent
from plc_ctrl.shell.session import Session, SessionOptions

from tests.conftest import config_path, load_tool, lockstep

BENCH = "bench_single_unit.yaml"


class _Collect:
    def __init__(self):
        self.events: list[dict] = []

    def emit(self, e: dict) -> None:
        self.events.append(e)


def _windows(monkeypatch, goals: int, robot: int, joint: int) -> None:
    monkeypatch.setattr(controller_module, "GOAL_RECORDS_KEPT", goals)
    monkeypatch.setattr(states, "ROBOT_HISTORY_KEPT", robot)
    monkeypatch.setattr(states, "JOINT_HISTORY_KEPT", joint)


def _there_and_back(n: int) -> list:
    """n moves of the bench's joint, 36° and back, each followed by a short wait."""
    goals = []
    for i in range(n):
        goals.append(MoveJoint("bench", 1, math.radians(36 * ((i + 1) % 2)), where=f"steps[{2 * i}]"))
        goals.append(Wait(0.01, where=f"steps[{2 * i + 1}]"))
    return goals


def _run(goals) -> tuple[dict, _Collect]:
    log = _Collect()
    result, _, _ = lockstep(load_config(config_path(BENCH)), goals, log=log)
    return result, log


def test_recent_keeps_the_newest_in_order_and_counts_the_rest():
    r = Recent(3, ["a"])
    for x in "bcdef":
        r.append(x)
    assert list(r) == ["d", "e", "f"] and len(r) == 3 and r.dropped == 3 and r.total == 6
    assert r == ["d", "e", "f"] and r != ["c", "d", "e", "f"]
    assert r[-1] == "f" and r[0] == "d" and r[-2:] == ["e", "f"] and r[-20:] == ["d", "e", "f"] and r[:1] == ["d"]
    # a reader that stopped at position n gets what came after, and hears what it missed
    assert r.since(6) == ([], 0) and r.since(4) == (["e", "f"], 0) and r.since(1) == (["d", "e", "f"], 2)
    r.clear()
    assert list(r) == [] and r.dropped == 6 and r.total == 6 and r.since(4) == ([], 2)
    with pytest.raises(ValueError):
        Recent(0)


@pytest.mark.slow
def test_a_run_past_small_windows_keeps_the_newest_and_counts_the_dropped(monkeypatch):
    goals = _there_and_back(6)
    whole, whole_log = _run(goals)
    assert whole["dropped"] == {"goals": 0, "robot_states": 0, "joint_states": 0}
    n_goals, n_robot, n_joint = len(whole["goals"]), len(whole["robot_states"]), len(whole["joint_states"]["1"])
    assert n_goals == 12 and n_robot > 30 and n_joint > 20  # the windows below are well inside these

    _windows(monkeypatch, goals=5, robot=12, joint=8)
    capped, capped_log = _run(goals)
    assert capped["goals"] == whole["goals"][-5:]
    assert capped["robot_states"] == whole["robot_states"][-12:]
    assert capped["joint_states"] == {"1": whole["joint_states"]["1"][-8:]}
    assert capped["dropped"] == {"goals": n_goals - 5, "robot_states": n_robot - 12, "joint_states": n_joint - 8}
    # the same run otherwise; the event log keeps every goal's end
    assert (capped["state"], capped["ticks"], capped["q_deg_estimated"], capped["goals_done"]) == (
        whole["state"], whole["ticks"], whole["q_deg_estimated"], whole["goals_done"])
    assert capped_log.events == whole_log.events
    assert [e["where"] for e in capped_log.events if e["event"] == "goal_done"] == [g.where for g in goals]


def test_the_event_log_has_every_goals_end_the_window_dropped(monkeypatch):
    from plc_ctrl.control.goals import Locate

    _windows(monkeypatch, goals=1, robot=12, joint=8)
    nowhere = (500.0, 500.0, 500.0)  # no configuration puts the tip there: the goal fails
    goals = [Locate("bench", nowhere, where="steps[0]"), Wait(0.01, where="steps[1]"),
             Locate("bench", nowhere, where="steps[2]")]
    r, log = _run(goals)
    assert [g["outcome"] for g in r["goals"]] == ["failed"] and r["dropped"]["goals"] == 2
    ends = [(e["event"], e["where"]) for e in log.events if e["event"] in ("goal_done", "goal_failed")]
    assert ends == [("goal_failed", "steps[0]"), ("goal_done", "steps[1]"), ("goal_failed", "steps[2]")]
    assert "no tooth configuration" in next(e for e in log.events if e["event"] == "goal_failed")["error"]


@pytest.mark.slow
def test_a_one_shot_run_that_fits_the_windows_returns_everything(monkeypatch):
    goals = _there_and_back(3)
    whole, _ = _run(goals)
    _windows(monkeypatch, goals=len(whole["goals"]), robot=len(whole["robot_states"]),
             joint=len(whole["joint_states"]["1"]))  # exactly full: nothing may go
    fitted, _ = _run(goals)
    assert fitted["dropped"] == {"goals": 0, "robot_states": 0, "joint_states": 0}
    assert (fitted["goals"], fitted["robot_states"], fitted["joint_states"]) == (
        whole["goals"], whole["robot_states"], whole["joint_states"])
    assert [g["where"] for g in fitted["goals"]] == [g.where for g in goals]


@pytest.mark.slow
def test_the_shipped_windows_hold_a_shipped_task_whole():
    from plc_ctrl.control.tasks import load_task

    cfg = load_config(config_path("five_unit_arm.yaml"))
    task = load_task(config_path("tasks") / "arm_s_shape.yaml", cfg)
    r, _, _ = lockstep(cfg, task.goals)
    assert r["dropped"] == {"goals": 0, "robot_states": 0, "joint_states": 0}
    assert [g["where"] for g in r["goals"]] == [g.where for g in task.goals]
    assert r["robot_states"][0] == "CONNECTING" and r["robot_states"][-1] == "STOPPED"
    assert all(h[0] == "LOCKED" for h in r["joint_states"].values())  # each from its first state


# -- the API's goal book, over the window ------------------------------------------------------
class _Lockstep:
    def __init__(self, session: Session):
        self.session, self.k = session, 0

    def until(self, done, max_s: float = 60.0) -> None:
        period = self.session.cfg.period_s
        for _ in range(int(max_s / period)):
            if done():
                return
            self.session.tick(self.k * period)
            self.k += 1
        pytest.fail(f"not within {max_s} s of simulated time (state {self.session.controller.state})")


def _bench_session():
    session = Session(load_config(config_path(BENCH)), SessionOptions())
    run = _Lockstep(session)
    c = session.controller
    run.until(lambda: c.state == "IDLE")
    return session, run, c


def _submit(book, session, run, goals) -> int:
    n, named = book.add(goals)
    session.submit(named)
    c = session.controller
    run.until(lambda: c.state == "IDLE" and not c.busy)
    return n


def test_the_api_answers_from_the_window_and_forgets_old_submissions(monkeypatch):
    _windows(monkeypatch, goals=5, robot=12, joint=8)
    monkeypatch.setattr(api, "KEPT_SUBMISSIONS", 3)
    monkeypatch.setattr(api, "RECENT_GOALS", 3)
    session, run, c = _bench_session()
    try:
        book = api.GoalBook(c)
        ns = [_submit(book, session, run, _there_and_back(1 + i % 2)) for i in range(5)]  # 2, 4, 2, 4, 2 goals
        assert c.goal_records.total == 14 and c.goal_records.dropped == 9
        report = book.report()
        assert [r["where"] for r in c.goal_records] == (
            [f"#4 steps[{i}]" for i in (1, 2, 3)] + [f"#5 steps[{i}]" for i in (0, 1)])
        assert report["recent"] == list(c.goal_records)[-3:]
        assert [r["where"] for r in report["recent"]] == ["#4 steps[3]", "#5 steps[0]", "#5 steps[1]"]
        assert report["records"] == {"kept": 5, "dropped": 9, "unread": 0, "submissions_forgotten": 2}
        assert report["done"] == 14 and report["queued"] == [] and report["running"] is None
        # submission 3's records left the controller's window, but the book read them in time
        out = book.outcome(ns[2])
        assert out["ok"] is True and [r["where"] for r in out["goals"]] == ["#3 steps[0]", "#3 steps[1]"]
        assert list(book.submissions) == ns[2:]
        assert "submission 1 is forgotten" in book.why_unknown(ns[0]) and "no submission 9" in book.why_unknown(9)
    finally:
        session.close()


def test_records_dropped_before_the_api_read_them_end_unknown(monkeypatch):
    _windows(monkeypatch, goals=5, robot=12, joint=8)
    session, run, c = _bench_session()
    try:
        book = api.GoalBook(c)
        n, named = book.add([Wait(0.01, where=f"steps[{i}]") for i in range(8)])
        session.submit(named)
        c.request_stop()  # all eight aborted on the next tick: more records at once than the window
        run.until(lambda: c.state == "STOPPED")
        out = book.outcome(n)  # answered, not waited on forever
        assert out is not None and out["ok"] is False
        assert [r["outcome"] for r in out["goals"]] == ["unknown"] * 3 + ["aborted"] * 5
        assert book.report()["records"] == {"kept": 5, "dropped": 3, "unread": 3, "submissions_forgotten": 0}
    finally:
        session.close()


# -- the soak, past the windows ------------------------------------------------------------------
@pytest.mark.slow
def test_the_soak_under_small_windows_runs_the_same_and_reports_the_dropped(monkeypatch):
    soak = load_tool("soak")
    whole = soak.soak(BENCH, 5000, seed=1)
    kept = whole["kept"]
    assert kept["goal_records_dropped"] == kept["robot_history_dropped"] == kept["joint_history_dropped"] == 0
    assert kept["goal_records"] > 10 and kept["robot_history"] > 40 and kept["joint_history"] > 20

    _windows(monkeypatch, goals=4, robot=16, joint=8)
    capped = soak.soak(BENCH, 5000, seed=1)
    assert capped["failure"] is None and capped["goals"] == whole["goals"] and capped["loads"] == whole["loads"]
    assert capped["kept"] == {
        **kept, "goal_records": 4, "goal_records_dropped": kept["goal_records"] - 4,
        "robot_history": 16, "robot_history_dropped": kept["robot_history"] - 16,
        "joint_history": 8, "joint_history_dropped": kept["joint_history"] - 8}


def test_the_soaks_load_mirror_follows_the_records_past_a_full_window(monkeypatch):
    """The soak puts a stiffness step's load on once the step's record says done: it finds that
    record by its position among every record ever made, which a full window no longer gives."""
    from plc_ctrl.control.goals import DeclaredLoad, SetStiffness

    soak = load_tool("soak")
    _windows(monkeypatch, goals=2, robot=12, joint=8)
    session, run, c = _bench_session()
    try:
        mirror = soak.LoadMirror()
        session.hooks.append(mirror)
        for i in range(3):
            session.submit([Wait(0.01, where=f"wait {i}")])
            run.until(lambda: not c.busy)
        assert c.goal_records.dropped == 1  # the window is full
        load = DeclaredLoad("bench", (0.0, 2.0, 0.0), 0)
        goal = SetStiffness("bench", ("j1",), 50.0, "firm", load=load)
        soak.dry_run_from(c).step(goal)  # accepted (a PlanError otherwise)
        session.submit([goal])
        run.until(lambda: c.state.startswith("EXECUTING_STIFFNESS"))
        assert session.sim.chains["bench"].loads == []  # not while the step runs
        run.until(lambda: c.state == "IDLE" and not c.busy)
        assert c.goal_records[-1]["outcome"] == "done"
        assert [ld.force_n for ld in session.sim.chains["bench"].loads] == [load.force_n] and mirror.deferred == 1
    finally:
        session.close()


def test_a_journal_whose_writes_keep_failing_keeps_its_newest_errors_and_counts_the_rest(tmp_path):
    from plc_ctrl.io.journal import JOURNAL_ERRORS_KEPT, JournalWriter

    blocker = tmp_path / "not_a_directory"
    blocker.write_text("")
    writer = JournalWriter(blocker / "state")  # every write fails: its directory is a file
    for seq in range(1, JOURNAL_ERRORS_KEPT + 51):
        writer.put(seq, {"seq": seq})
    writer.flush()
    assert writer.writes == 0 and writer.durable_seq == 0
    assert len(writer.errors) == JOURNAL_ERRORS_KEPT and writer.errors.dropped == 50
    assert "not_a_directory" in writer.errors[-1]
