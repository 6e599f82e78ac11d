"""`plc check-task` on a robot of several chains says which chain each step moves
(plc_ctrl.commands.plans.check_task); a robot of one chain prints as before."""

from __future__ import annotations

import argparse
import json

from plc_ctrl.commands import plans
from plc_ctrl.commands.cli import build_parser
from tests.conftest import CONFIG_DIR

GRIPPER = str(CONFIG_DIR / "gripper.yaml")
ARM = str(CONFIG_DIR / "five_unit_arm.yaml")
TASKS = CONFIG_DIR / "tasks"


def check_task(capsys, *argv):
    parser = argparse.ArgumentParser(prog="plc")
    plans.register_check_task(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["check-task", *argv])
    capsys.readouterr()
    rc = args.func(args)
    out, err = capsys.readouterr()
    return rc, out, err


def test_a_step_on_one_chain_names_it(capsys):
    task = str(TASKS / "gripper_fingertip.yaml")
    rc, out, err = check_task(capsys, "--config", GRIPPER, task)
    assert (rc, err) == (0, "")
    assert out == f"{task}: ok: 1 step, 1 joint move\n  steps[0] move_joint (right): joint 3 +1 teeth\n"


def test_a_step_on_both_chains_gives_each_chains_moves(capsys):
    task = str(TASKS / "gripper_firm_grasp.yaml")
    rc, out, err = check_task(capsys, "--config", GRIPPER, task)
    assert (rc, err) == (0, "")
    assert out.splitlines() == [
        f"{task}: ok: 4 steps, 6 joint moves",
        "  steps[0] reconfigure (left, right): left: joint 1 +1 teeth, joint 2 -3 teeth, joint 3 +2 teeth; "
        "right: joint 1 -1 teeth, joint 2 +3 teeth, joint 3 -2 teeth",
        "  steps[1] stiffness (left): left_j1 → 45.49 N (0.13 s), left_j2 → 37.51 N (0.10 s), left_j3 → 30 N (0.16 s)",
        "  steps[2] stiffness (right): right_j1 → 45.49 N (0.13 s), right_j2 → 37.51 N (0.10 s), "
        "right_j3 → 30 N (0.16 s)",
        "  steps[3] wait",
    ]


def test_a_step_on_one_chain_names_it_before_its_doubts(capsys, tmp_path):
    task = tmp_path / "slack.yaml"
    task.write_text("name: slack\nsteps:\n  - stiffness: {chain: left, joints: [3], tension_n: slack}\n")
    rc, out, err = check_task(capsys, "--config", GRIPPER, str(task))
    assert (rc, err) == (0, "")
    assert out.splitlines()[1] == "  steps[0] stiffness (left): left_j3 → slack (0.35 s); uncertain after: joints [3]"


def test_one_chain_robot_prints_as_before(capsys):
    task = str(TASKS / "arm_reconfigure.yaml")
    rc, out, err = check_task(capsys, "--config", ARM, task)
    assert (rc, err) == (0, "")
    assert out == (f"{task}: ok: 1 step, 4 joint moves\n"
                   "  steps[0] reconfigure: joint 1 +1 teeth, joint 2 +2 teeth, joint 4 -2 teeth, joint 5 +4 teeth\n")


def test_the_json_is_the_dry_runs_plan(capsys):
    rc, out, err = check_task(capsys, "--config", GRIPPER, str(TASKS / "gripper_fingertip.yaml"), "--json")
    assert (rc, err) == (0, "")
    assert json.loads(out) == {"task": "gripper_fingertip", "steps": 1, "joint_moves": 1, "ok": True, "plan": [
        {"where": "steps[0]", "kind": "move_joint", "chain": "right", "moves": [[3, 1]]}]}


def test_plc_check_task_is_this_command(capsys):
    """plc check-task is plans.check_task, registered by plans.register_check_task."""
    choices = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)).choices
    assert choices["check-task"].get_default("func") is plans.check_task
    from plc_ctrl.commands import cli

    task = str(TASKS / "gripper_fingertip.yaml")
    assert cli.main(["check-task", "--config", GRIPPER, task]) == 0
    assert "steps[0] move_joint (right): joint 3 +1 teeth" in capsys.readouterr().out
