"""Known or uncertain, and back: the reasons a joint becomes uncertain that the matrix does not
single out, the journal that carries doubt across restarts, and the goals that make joints known
again (set_estimate, locate)."""

from __future__ import annotations

import json
import math
import os
import stat

import numpy as np
import pytest

from plc_ctrl.shell import daemon
from plc_ctrl.config import load_config
from plc_ctrl.control.goals import Locate, MoveJoint, RotateJoint, SetEstimate, SetStiffness, Wait
from plc_ctrl.io import journal as journal_mod
from plc_ctrl.io.journal import read_journal, write_journal_body
from plc_ctrl.model.kinematics import chain_fk
from plc_ctrl.shell.session import Session, SessionOptions, run_lockstep
from plc_ctrl.sim.faults import PlantFault
from plc_ctrl.control.tasks import TaskError, parse_task

from tests.conftest import InvariantChecker, assert_angles_equal, config_path, lockstep

R = math.radians


def arm():
    return load_config(config_path("five_unit_arm.yaml"))


def slack_then(cfg, *goals, joint=3, faults=(), **opts):
    """Make one joint's group slack (its joint uncertain) for a second — from ~0.6 s to ~1.6 s, when
    a hand may turn it — relock it, then the goals."""
    g = f"j{joint}"
    before = [SetStiffness("arm", (g,), "slack", "s0"), Wait(1.0, "w"), SetStiffness("arm", (g,), 40.0, "s1")]
    session = Session(cfg, SessionOptions(**opts))
    chk = InvariantChecker(cfg)
    session.hooks.append(chk)
    for f in faults:
        session.sim.inject(f)
    events = []
    orig = session._handle_events
    session._handle_events = lambda evs: (events.extend(evs), orig(evs))
    session.submit(before + list(goals))
    r = run_lockstep(session, 60.0)
    session.close()
    return r, events


def tip_mm(cfg, q_deg):
    c = cfg.chain("arm")
    _, p = chain_fk(np.radians(q_deg), [u.length_mm for u in c.units], [u.beta_rad for u in c.units], np.array(c.tool_mm))
    return tuple(float(x) for x in p)


# -- set_estimate ------------------------------------------------------------------------------

@pytest.mark.slow
def test_set_estimate_makes_a_joint_known_again():
    cfg = arm()
    r, events = slack_then(cfg, SetEstimate("arm", (None, None, 0.0, None, None), "s2"),
                           MoveJoint("arm", 3, R(72), "s3"))
    assert r["state"] == "STOPPED" and [g["outcome"] for g in r["goals"]] == ["done"] * 5
    assert r["uncertain_joints"] == [] and r["needed_uncertain"] == {"arm": []}
    assert_angles_equal(r["q_deg_true"], [0, 0, 72, 0, 0])
    known = [e for e in events if e["event"] == "joint_known"]
    assert known and known[0]["joints"] == [3] and known[0]["by"] == "set_estimate"


def test_set_estimate_of_a_slack_joint_is_refused():
    cfg = arm()
    with pytest.raises(TaskError, match=r"steps\[1\].set_estimate: chain 'arm' joint 3 is not locked "
                                        r"\(group 'j3' is slack\)"):
        parse_task({"name": "t", "steps": [{"stiffness": {"joints": [3], "tension_n": "slack"}},
                                           {"set_estimate": {"q_deg": [None, None, 0, None, None]}}]}, cfg, "t.yaml")
    r, _, _ = lockstep(cfg, [SetStiffness("arm", ("j3",), "slack", "s0"), SetEstimate("arm", (None, None, 0.0, None, None), "s1")])
    assert r["goals"][1]["outcome"] == "refused" and "joint 3 is not locked" in r["goals"][1]["error"]
    assert r["uncertain_joints"] == [3]


# -- locate --------------------------------------------------------------------------------------

@pytest.mark.slow
def test_locate_adopts_the_one_configuration_that_fits_the_measured_tip():
    cfg = arm()
    truth = [0, 0, 108, 0, 0]  # someone turned the compliant joint 3 by three teeth
    turn = PlantFault("hand_turn", start_s=1.0, chain="arm", joint=3, value=108.0)
    r, events = slack_then(cfg, Locate("arm", tip_mm(cfg, truth), 0.5, "s2"), MoveJoint("arm", 3, R(144), "s3"),
                           faults=[turn])
    assert [g["outcome"] for g in r["goals"]] == ["done"] * 5, r["goals"]
    assert r["uncertain_joints"] == []
    assert_angles_equal(r["q_deg_true"], [0, 0, 144, 0, 0])
    loc = [e for e in events if e["event"] == "locate"][0]
    assert loc["matches"] == 1 and loc["unknown"] == [3] and loc["configurations"] == [[0, 0, 108, 0, 0]]


def test_locate_with_several_fits_lists_them_and_leaves_the_joints_uncertain():
    cfg = arm()
    r, events = slack_then(cfg, Locate("arm", tip_mm(cfg, [0, 0, 0, 0, 0]), 60.0, "s2"))
    assert r["goals"][3]["outcome"] == "failed" and "tooth configurations fit the tip within 60 mm" in r["goals"][3]["error"]
    assert r["uncertain_joints"] == [3]
    loc = [e for e in events if e["event"] == "locate"][0]
    assert loc["matches"] > 1 and len(loc["configurations"]) == min(loc["matches"], 20)
    assert all(c[:2] == [0, 0] and c[3:] == [0, 0] for c in loc["configurations"])  # the known joints hold


def test_locate_with_no_fit_says_how_near_it_came():
    cfg = arm()
    r, _ = slack_then(cfg, Locate("arm", (500.0, 0.0, 0.0), 1.0, "s2"))
    assert r["goals"][3]["outcome"] == "failed" and "(nearest " in r["goals"][3]["error"]
    assert r["uncertain_joints"] == [3]


# -- the journal carries doubt --------------------------------------------------------------------

@pytest.mark.slow
def test_uncertainty_survives_a_restart_and_a_refused_goal_exits_1(tmp_path, capsys):
    cfg_path = str(config_path("five_unit_arm.yaml"))
    t1 = tmp_path / "slack.yaml"
    t1.write_text("name: s\nsteps:\n  - stiffness: {joints: [3], tension_n: slack}\n  - stiffness: {joints: [3], tension_n: 40}\n")
    assert daemon.main(["--config", cfg_path, "--sim", "--run", str(t1), "--state-dir", str(tmp_path), "--json"]) == 0
    capsys.readouterr()
    j = read_journal(tmp_path)
    assert j.uncertain == {"arm": {3: {"reason": "group 'j3' made slack (compliant)", "t": pytest.approx(0.208, abs=0.1)}}}
    # the next session starts uncertain about joint 3: the dry run refuses an absolute move of it
    t2 = tmp_path / "move.yaml"
    t2.write_text("name: m\nsteps:\n  - move_joint: {joint: 3, q_deg: 36}\n")
    assert daemon.main(["--config", cfg_path, "--sim", "--run", str(t2), "--state-dir", str(tmp_path)]) == 2
    assert "joint 3 will be uncertain (group 'j3' made slack (compliant))" in capsys.readouterr().err
    # turning it relatively is allowed and leaves it uncertain; a goal that relied on nothing: exit 0
    t3 = tmp_path / "turn.yaml"
    t3.write_text("name: r\nsteps:\n  - rotate_joint: {joint: 3, delta_deg: 36}\n")
    assert daemon.main(["--config", cfg_path, "--sim", "--run", str(t3), "--state-dir", str(tmp_path), "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["uncertain_joints"] == [3] and r["goals"][0]["outcome"] == "done"


@pytest.mark.slow
def test_a_run_whose_needed_joint_ends_uncertain_exits_1(capsys, tmp_path):
    """The reconfiguration completes (it sets every joint); then a twisting load lifts rings past
    their teeth: that goal's result is in doubt, and the exit code says so."""
    scen = tmp_path / "s.yaml"
    scen.write_text("description: a twist after the move\nloads:\n"
                    "  - {chain: arm, force_n: [0, -7, -7], profile: [[2.0, 0], [2.2, 1], [3.0, 1], [3.2, 0]]}\n"
                    "duration_s: 4\n")
    t = tmp_path / "t.yaml"
    t.write_text("name: t\nsteps:\n  - reconfigure: {q_deg: [36, 0, 0, 0, 0]}\n")
    rc = daemon.main(["--config", str(config_path("five_unit_arm.yaml")), "--sim", "--run", str(t),
                      "--scenario", str(scen), "--json"])
    r = json.loads(capsys.readouterr().out)
    assert r["goals_done"] == 1 and r["state"] == "STOPPED" and r["goals_failed"] == 0
    # joints 2 and 3 lifted past their teeth (1.13, 1.11 mm); joint 1 to 0.89 mm, within its
    # estimate's error of the tooth height: doubted too (it held, but nothing can tell)
    assert r["uncertain_joints"] == [1, 2, 3] and r["needed_uncertain"] == {"arm": [1, 2, 3]}
    assert rc == 1


def test_a_journal_of_another_robot_or_shape_is_refused_and_kept(tmp_path, capsys):
    body = {"format": 2, "robot": "gripper", "joints": {"left": 3}, "q_deg": {"left": [0, 0, 0]},
            "uncertain": {}, "in_motion": {}, "t": 0}
    write_journal_body(tmp_path, body)
    before = (tmp_path / "journal.json").read_bytes()
    rc = daemon.main(["--config", str(config_path("five_unit_arm.yaml")), "--sim", "--state-dir", str(tmp_path),
                      "--duration-s", "0.1"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith(f"plcd: {tmp_path / 'journal.json'}: journal is of robot 'gripper', the config "
                                      f"is 'five_unit_arm': move it away (it is kept)")
    assert (tmp_path / "journal.json").read_bytes() == before
    write_journal_body(tmp_path, dict(body, robot="five_unit_arm", q_deg={"arm": [0, 0, 0]}, joints={"arm": 3}))
    rc = daemon.main(["--config", str(config_path("five_unit_arm.yaml")), "--sim", "--state-dir", str(tmp_path)])
    assert rc == 2 and "journal has 3 joints for chain 'arm', the config 5" in capsys.readouterr().err


def test_the_journal_rename_is_made_durable(tmp_path, monkeypatch):
    synced = []
    real = os.fsync

    def spy(fd):
        synced.append(stat.S_ISDIR(os.fstat(fd).st_mode))
        real(fd)

    monkeypatch.setattr(journal_mod.os, "fsync", spy)
    write_journal_body(tmp_path, {"robot": "x", "q_deg": {}})
    assert synced == [False, True]  # the file's data, then the directory holding the rename


def test_a_release_waits_until_its_in_motion_record_is_on_disk(tmp_path, monkeypatch):
    """Real time: the journal is written on a thread. A writer that never finishes means the tendon
    is never released, and the move faults after safety.journal_timeout_s, saying why."""
    import threading

    stuck = threading.Event()
    monkeypatch.setattr(journal_mod, "write_journal_body", lambda d, b: stuck.wait(5.0))
    cfg = arm()
    session = Session(cfg, SessionOptions(state_dir=tmp_path))  # (no run_lockstep: not synchronous)
    session.submit([MoveJoint("arm", 2, R(36))])
    c = session.controller
    positions = []
    k = 0
    while c.top_state != "FAULT" and k < 2000:
        session.tick(k * cfg.period_s)
        positions.append(c.robot.tendons["j2"].position_mm)
        k += 1
    stuck.set()
    session.close()
    assert "the journal did not confirm the move within 2 s" in c.fault_reason
    assert min(p for p in positions if p is not None) >= cfg.chain("arm").groups[1].locked_position_mm - 0.5
    assert c.joints[("arm", 2)].history == ["LOCKED"]  # never released


# -- more reasons for doubt -------------------------------------------------------------------------

@pytest.mark.slow
def test_a_relock_tooth_on_tooth_is_seen_seated_and_leaves_the_joint_uncertain():
    cfg = arm()
    # while compliant, turned 23°; the wound shaft turns it back ~5° (torque limit less friction over
    # its stiffness): ~17.8° off, past the 16.2° capture window: tooth on tooth
    turn = PlantFault("hand_turn", start_s=1.0, chain="arm", joint=2, value=23.0)
    r, events = slack_then(cfg, MoveJoint("arm", 4, R(36), "s2"), joint=2, faults=[turn])
    kinds = [e["event"] for e in events]
    assert "relock_tooth_on_tooth" in kinds and "seating" in kinds and "seated" in kinds
    assert r["state"] == "STOPPED" and [g["outcome"] for g in r["goals"]] == ["done"] * 4, r["goals"]
    assert r["uncertain_joints"] == [2]
    reasons = r["uncertain_reasons"]["2"]
    assert reasons == "group 'j2' made slack (compliant)"  # the first reason stays
    assert_angles_equal(r["q_deg_true"][2:], [0, 36, 0])
    assert r["all_locked"] and r["sim"]["ambiguous_shaft_moves"] == 0


def test_a_tendon_found_free_at_start_up_makes_its_joints_uncertain():
    cfg = arm()
    session = Session(cfg, SessionOptions())
    session.sim.nodes[3].position_mm = session.sim.nodes[3].target_mm = 0.0  # slack before plcd starts
    session.submit([MoveJoint("arm", 5, R(36))])
    r = run_lockstep(session, 20.0)
    session.close()
    assert r["state"] == "STOPPED" and r["goals_done"] == 1
    assert r["uncertain_joints"] == [3] and r["uncertain_reasons"]["3"].startswith("found free at start-up")


def test_an_off_tooth_journal_estimate_is_uncertain_after_the_start_up_lock(tmp_path):
    cfg = arm()
    write_journal_body(tmp_path, {"format": 2, "robot": "five_unit_arm", "joints": {"arm": 5},
                                  "q_deg": {"arm": [0, 20, 0, 0, 0]}, "uncertain": {}, "in_motion": {}, "t": 0})
    session = Session(cfg, SessionOptions(state_dir=tmp_path))  # the robot: locked, on some tooth
    r = run_lockstep(session, 10.0)
    session.close()
    assert r["uncertain_joints"] == [2] and "off its teeth" in r["uncertain_reasons"]["2"]
    assert r["all_locked"] and r["q_deg_estimated"][1] in (0.0, 36.0)  # on a tooth now, the nearest


def test_rotate_joint_of_an_uncertain_joint_turns_it_from_its_guess():
    cfg = arm()
    r, _ = slack_then(cfg, RotateJoint("arm", 3, R(-72), "s2"))
    assert r["goals"][3]["outcome"] == "done" and r["uncertain_joints"] == [3]
    assert_angles_equal(r["q_deg_true"], [0, 0, 288, 0, 0])  # the sim agrees: it was right all along
