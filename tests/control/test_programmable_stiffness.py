"""Stiffness is programmable: tension is a command (TENSION mode, ramped), set by stiffness steps."""

from __future__ import annotations

import json
import math

import pytest

from firmware_protocol import Mode, decode
from plc_ctrl.commands import cli
from plc_ctrl.shell import daemon
from plc_ctrl.config import ConfigError, load_config
from plc_ctrl.control.goals import MoveJoint, SetStiffness
from plc_ctrl.control.tasks import TaskError, parse_task

from tests.conftest import assert_angles_equal, config_path, lockstep


def arm():
    return load_config(config_path("five_unit_arm.yaml"))


def task(cfg, *steps, name="t"):
    return parse_task({"name": name, "steps": list(steps)}, cfg, "t.yaml")


def run_task(cfg, *steps, **kw):
    t = task(cfg, *steps)
    frames = []
    r, session, chk = lockstep(cfg, t.goals, hooks=[lambda s, now, out: frames.extend(out)], **kw)
    return r, session, chk, frames


def tension_setpoints(frames, node_id):
    out = []
    for f in frames:
        m = decode(f)
        if m.name == "TendonSetpoint" and m.node_id == node_id:
            out.append((int(m.signals["mode"]), m.signals["tension_n"], m.signals["position_mm"]))
    return out


def test_a_preset_ramps_every_group_in_tension_mode_and_holds_it():
    cfg = arm()
    r, session, chk, frames = run_task(cfg, {"stiffness": {"tension_n": "firm"}})
    assert r["state"] == "STOPPED" and r["goals_done"] == 1
    assert all(abs(t - 50.0) <= 0.5 for t in r["tension_n"].values()), r["tension_n"]
    assert "EXECUTING_STIFFNESS" in r["robot_states"]
    assert r["goals"][0]["tension_n"] == {f"j{i}": 50.0 for i in range(1, 6)}
    sp = tension_setpoints(frames, 1)
    ramp = [t for mode, t, _ in sp if mode == Mode.TENSION]
    assert len(ramp) > 10 and ramp == sorted(ramp)  # a smooth ramp up, never a step
    assert ramp[0] == pytest.approx(40.0, abs=0.5) and ramp[-1] == pytest.approx(50.0, abs=0.01)
    assert max(b - a for a, b in zip(ramp, ramp[1:])) < 2.0
    assert sp[-1][0] == Mode.POSITION  # then held where the tension was reached
    assert chk.max_commanded_tension_n <= 60.0  # invariant 2 on every tick


def test_the_dry_run_reports_how_long_each_change_takes(capsys, tmp_path):
    f = tmp_path / "t.yaml"
    f.write_text("name: t\nsteps:\n  - stiffness: {tension_n: firm}\n  - stiffness: {joints: [3], tension_n: slack}\n")
    assert cli.main(["check-task", "--config", str(config_path("five_unit_arm.yaml")), str(f), "--json"]) == 0
    plan = json.loads(capsys.readouterr().out)["plan"]
    assert plan[0]["tension_n"] == {f"j{i}": 50.0 for i in range(1, 6)}
    assert all(0.05 < d < 1.0 for d in plan[0]["duration_s"].values())
    assert plan[1]["tension_n"] == {"j3": "slack"} and plan[1]["uncertain_after"] == [3]


@pytest.mark.slow
def test_a_joint_move_relocks_its_group_at_the_tension_it_had():
    cfg = arm()
    r, session, _, _ = run_task(cfg, {"stiffness": {"groups": ["j3"], "tension_n": 55}},
                                {"move_joint": {"joint": 3, "q_deg": 72}})
    assert r["state"] == "STOPPED" and r["goals_done"] == 2
    assert r["tension_n"]["j3"] == pytest.approx(55.0, abs=0.6)
    assert r["tension_n"]["j2"] == pytest.approx(40.0, abs=0.1)  # the others as they were
    assert_angles_equal(r["q_deg_true"], [0, 0, 72, 0, 0])


def test_a_move_with_a_soft_or_slack_group_on_its_chain_is_refused_naming_the_group():
    cfg = arm()
    with pytest.raises(TaskError, match=r"^t.yaml: steps\[1\].move_joint: chain 'arm': cannot move joint 4: "
                                        r"group 'j2' is soft \(15 N < its lock_tension_min_n 30 N\)"):
        task(cfg, {"stiffness": {"joints": [2], "tension_n": "soft"}}, {"move_joint": {"joint": 4, "q_deg": 36}})
    with pytest.raises(TaskError, match=r"steps\[1\].move_joint: chain 'arm': cannot move joint 1: group 'j5' is slack"):
        task(cfg, {"stiffness": {"joints": [5], "tension_n": "slack"}}, {"move_joint": {"joint": 1, "q_deg": 36}})
    # the moving joint's own group may be soft: it is released anyway, and relocked soft
    task(cfg, {"stiffness": {"joints": [2], "tension_n": "soft"}}, {"move_joint": {"joint": 2, "q_deg": 36}})
    # at run time too (a goal submitted without the dry run, as the API will): refused, not a fault
    r, _, _ = lockstep(cfg, [SetStiffness("arm", ("j2",), 15.0, "s0"), MoveJoint("arm", 4, math.radians(36), "s1")])
    assert r["state"] == "STOPPED" and [g["outcome"] for g in r["goals"]] == ["done", "refused"]
    assert "group 'j2' is soft" in r["goals"][1]["error"] and r["fault"] is None


@pytest.mark.slow
def test_slack_makes_the_joints_uncertain_and_a_relock_keeps_them_so():
    cfg = arm()
    r, _, _, _ = run_task(cfg, {"stiffness": {"joints": [3], "tension_n": "slack"}},
                          {"rotate_joint": {"joint": 3, "delta_deg": 36}},
                          {"stiffness": {"joints": [3], "tension_n": 40}},
                          {"move_joint": {"joint": 5, "q_deg": 72}})
    assert r["state"] == "STOPPED" and r["goals_done"] == 4
    assert r["uncertain_joints"] == [3] and r["uncertain_reasons"]["3"] == "group 'j3' made slack (compliant)"
    assert_angles_equal(r["q_deg_true"], [0, 0, 36, 0, 72])
    assert r["all_locked"]
    # the dry run knows too: an absolute target on it is refused, naming the joint and why
    with pytest.raises(TaskError, match=r"steps\[1\].move_joint: chain 'arm': joint 3 will be uncertain "
                                        r"\(group 'j3' made slack \(compliant\)\): an absolute target needs its angle"):
        task(cfg, {"stiffness": {"joints": [3], "tension_n": "slack"}}, {"move_joint": {"joint": 3, "q_deg": 36}})


@pytest.mark.parametrize("tension, message", [
    (5, r"tension_n 5 N is below group 'j1''s engage_tension_n 10 N \(its rings would not mesh\): use slack"),
    (61, r"tension_n 61 N is above group 'j1''s max_tension_n 60 N"),
    ("stiff", r"\.tension_n: must be a tension in N or one of soft, medium, firm, slack, auto, got 'stiff'"),
    ("auto", r"tension_n auto needs a declared load"),
])
def test_a_tension_the_groups_cannot_take_is_refused_with_the_step_path(tension, message):
    with pytest.raises(TaskError, match=r"^t.yaml: steps\[0\]\.stiffness.*" + message):
        task(arm(), {"stiffness": {"tension_n": tension}})


def test_groups_and_joints_are_checked():
    cfg = load_config(config_path("pipe_robot.yaml"))
    with pytest.raises(TaskError, match=r"steps\[0\].stiffness.groups\[0\]: chain 'pipe' has no tendon group 'front'"):
        task(cfg, {"stiffness": {"groups": ["front"], "tension_n": 40}})
    with pytest.raises(TaskError, match=r"steps\[0\].stiffness: give groups or joints, not both"):
        task(cfg, {"stiffness": {"groups": ["rear"], "joints": [3], "tension_n": 40}})
    t = task(cfg, {"stiffness": {"joints": [3, 7, 15], "tension_n": 50}})  # a joint of the rear group: all of it
    assert t.goals[0].groups == ("rear", "j15")


def test_presets_are_checked_against_every_group():
    import yaml

    from plc_ctrl.config import parse_config

    d = yaml.safe_load(config_path("five_unit_arm.yaml").read_text())
    d["stiffness_presets_n"] = {"firm": 70}
    with pytest.raises(ConfigError, match=r"robot.yaml: stiffness_presets_n.firm: must be in \[10, 60\], got 70"):
        parse_config(d, "robot.yaml")
    d["stiffness_presets_n"] = {"slack": 20}
    with pytest.raises(ConfigError, match=r"preset names must be words other than slack and auto"):
        parse_config(d, "robot.yaml")


def test_every_shipped_robot_ships_presets():
    for name in ("five_unit_arm.yaml", "gripper.yaml", "pipe_robot.yaml", "bench_single_unit.yaml"):
        assert dict(load_config(config_path(name)).stiffness_presets_n).keys() >= {"soft", "firm"}


def test_tension_n_in_the_json_is_keyed_by_chain_when_there_are_several(capsys, tmp_path):
    f = tmp_path / "t.yaml"
    f.write_text("name: t\nsteps:\n  - stiffness: {chain: left, tension_n: firm}\n")
    rc = daemon.main(["--config", str(config_path("gripper.yaml")), "--sim", "--run", str(f), "--json"])
    r = json.loads(capsys.readouterr().out)
    assert rc == 0
    assert set(r["tension_n"]) == {"left", "right"}
    assert all(abs(t - 50.0) <= 0.5 for t in r["tension_n"]["left"].values())
    assert all(abs(t - 40.0) <= 0.1 for t in r["tension_n"]["right"].values())
