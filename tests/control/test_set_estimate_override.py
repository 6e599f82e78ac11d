"""set_estimate of a joint already known at another angle: refused, by the dry run and by the robot
alike, unless the step says ``override: true`` — then a warning event names the joint and both
angles. The same angle, or an uncertain joint, is a look like any other."""

from __future__ import annotations

import math

import pytest

from plc_ctrl.commands import client
from plc_ctrl.config import load_config
from plc_ctrl.control.estimate import Estimate
from plc_ctrl.control.goals import MoveJoint, SetEstimate
from plc_ctrl.control.tasks import TaskError, parse_task
from plc_ctrl.shell.session import Session, SessionOptions, run_lockstep
from tests.conftest import InvariantChecker, config_path

R = math.radians
REFUSAL = ("chain 'arm' joint 2 is known at 180°, not 216°: "
           "say override: true (plc set-estimate --override) to replace it")


@pytest.fixture(scope="module")
def arm():
    return load_config(config_path("five_unit_arm.yaml"))


def joint_2_known_at_180(cfg) -> Estimate:
    return Estimate(cfg, {"arm": [0.0, R(180), 0.0, 0.0, 0.0]})


def dry_run(cfg, *steps, start=None):
    return parse_task({"name": "t", "steps": list(steps)}, cfg, "t.yaml", start)


# -- the task step and the dry run ------------------------------------------------------------

def test_a_known_joint_given_another_angle_is_refused_in_one_line_naming_both(arm):
    with pytest.raises(TaskError) as e:
        dry_run(arm, {"set_estimate": {"q_deg": [None, 216, None, None, None]}}, start=joint_2_known_at_180(arm))
    assert str(e.value) == f"t.yaml: steps[0].set_estimate: {REFUSAL}"


def test_the_dry_run_refuses_by_what_the_steps_before_made_known(arm):
    with pytest.raises(TaskError, match=r"^t\.yaml: steps\[1\]\.set_estimate: chain 'arm' joint 2 is known at 180°, "
                                        r"not 216°: say override: true"):
        dry_run(arm, {"move_joint": {"joint": 2, "q_deg": 180}},
                {"set_estimate": {"q_deg": [None, 216, None, None, None]}})


def test_override_true_replaces_it(arm):
    task = dry_run(arm, {"set_estimate": {"q_deg": [None, 216, None, None, None], "override": True}},
                   {"move_joint": {"joint": 2, "q_deg": 252}}, start=joint_2_known_at_180(arm))
    assert task.goals[0].override is True
    assert task.plan[1].moves == ((2, 1),)  # planned from 216°, as overridden


@pytest.mark.parametrize("q_deg", [180, 540, -180])
def test_the_same_angle_on_a_known_joint_is_fine(arm, q_deg):
    task = dry_run(arm, {"set_estimate": {"q_deg": [None, q_deg, None, None, None]}}, start=joint_2_known_at_180(arm))
    assert task.goals[0].override is False


def test_an_uncertain_joint_takes_any_angle(arm):
    start = joint_2_known_at_180(arm)
    start.doubt("arm", [2], "a test", 0.0)
    dry_run(arm, {"set_estimate": {"q_deg": [None, 216, None, None, None]}}, start=start)


@pytest.mark.parametrize("value, said", [("yes", "string 'yes'"), (1, "number 1"), (None, "nothing")])
def test_override_must_be_true_or_false(arm, value, said):
    with pytest.raises(TaskError) as e:
        dry_run(arm, {"set_estimate": {"q_deg": [None, 216, None, None, None], "override": value}})
    assert str(e.value) == f"t.yaml: steps[0].set_estimate.override: must be true or false, got {said}"


# -- the robot ------------------------------------------------------------------------------------

def run_on_robot(cfg, goals, check: bool):
    """The goals as the robot runs them (no dry run before), with the events it says."""
    session = Session(cfg, SessionOptions())
    if check:
        session.hooks.append(InvariantChecker(cfg))
    events: list[dict] = []
    said = session._handle_events
    session._handle_events = lambda evs: (events.extend(evs), said(evs))
    session.submit(goals)
    try:
        return run_lockstep(session, 30.0), events
    finally:
        session.close()


@pytest.mark.slow
def test_the_robot_refuses_as_the_dry_run_does_and_takes_the_same_angle_without_a_word(arm):
    r, events = run_on_robot(arm, [MoveJoint("arm", 2, R(180), "s0"),
                                   SetEstimate("arm", (None, R(216), None, None, None), "s1"),
                                   SetEstimate("arm", (None, R(180), None, None, None), "s2")], check=True)
    assert [g["outcome"] for g in r["goals"]] == ["done", "refused", "done"]
    assert r["goals"][1]["error"] == REFUSAL
    assert r["q_deg_estimated"] == [0.0, 180.0, 0.0, 0.0, 0.0] and r["uncertain_joints"] == []
    assert not [e for e in events if e["event"] == "estimate_overridden"]


@pytest.mark.slow
def test_the_robot_overrides_when_told_and_says_so(arm):
    # the operator's word is believed, as it must be: the invariant checker would rightly find the
    # estimate off the simulator's from then on, so it is not run here
    r, events = run_on_robot(arm, [MoveJoint("arm", 2, R(180), "s0"),
                                   SetEstimate("arm", (None, R(216), None, None, None), "s1", override=True)],
                             check=False)
    assert [g["outcome"] for g in r["goals"]] == ["done", "done"]
    assert r["q_deg_estimated"] == [0.0, 216.0, 0.0, 0.0, 0.0]
    said = [e for e in events if e["event"] == "estimate_overridden"]
    assert len(said) == 1
    assert {k: said[0][k] for k in ("level", "where", "chain", "joint", "known_deg", "set_deg")} == {
        "level": "warning", "where": "s1", "chain": "arm", "joint": 2, "known_deg": 180.0, "set_deg": 216.0}


# -- the CLI (what needs no plcd; the rest is in tests/shell/test_api.py) ---------------------------

@pytest.mark.parametrize("bad", ["nan", "inf", "ten"])
def test_plc_set_estimate_refuses_an_angle_that_is_not_a_finite_number_naming_the_option(capsys, tmp_path, bad):
    rc = client.main(["set-estimate", "--socket", str(tmp_path / "none.sock"), "--q-deg", "0", bad, "?", "?", "?"])
    err = capsys.readouterr().err
    assert rc == 2
    assert err == f"plc set-estimate: --q-deg: must be finite numbers or ?, got {bad!r}\n"


def test_plc_set_estimate_has_an_override_flag():
    import argparse

    p = argparse.ArgumentParser()
    client.register(p.add_subparsers(dest="command"))
    args = p.parse_args(["set-estimate", "--q-deg", "0", "--override"])
    assert args.override is True
    assert p.parse_args(["set-estimate", "--q-deg", "0"]).override is False
