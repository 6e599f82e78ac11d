"""The trigger tables give what the transitions machines give, on every (state, trigger) pair."""

from __future__ import annotations

import pytest
from transitions import MachineError

from plc_ctrl.control.states import (
    JOINT_STATES,
    JOINT_TRANSITIONS,
    JointModel,
    RobotModel,
    fire_group,
    make_joint_machine,
    make_robot_machine,
    robot_states,
    robot_transitions,
    state_names,
)


def outcomes(make, states, triggers, by_name):
    """For every (state, trigger): the state it ends in, the states recorded, or the machine's error.
    One machine for every pair (a model holds only its state and history, both set afresh each
    time): building one a pair cost 1600 builds and 11 s."""
    out = {}
    machine, model = make()
    for st in states:
        for tr in triggers:
            machine.set_state(st, model)
            model.history = []
            try:
                ok = model.trigger(tr) if by_name else getattr(model, tr)()
                out[(st, tr)] = (model.state, model.history, ok)
            except MachineError as e:
                out[(st, tr)] = ("error", str(e))
    return out


def robot(fast):
    r = RobotModel()
    return make_robot_machine(r, fast=fast), r


def joint(fast):
    j = JointModel("c", 1)
    return make_joint_machine([j], fast=fast), j


@pytest.mark.slow
@pytest.mark.parametrize("by_name", [False, True])
def test_the_robot_table_is_the_hierarchical_machine(by_name):
    states = state_names(robot_states())
    triggers = sorted({t["trigger"] for t in robot_transitions()})
    slow = outcomes(lambda: robot(False), states, triggers, by_name)
    assert outcomes(lambda: robot(True), states, triggers, by_name) == slow
    assert sum(v[0] != "error" for v in slow.values()) > 150  # most pairs are transitions
    assert slow[("EXECUTING_RECONFIGURE_ROTATE", "finish")] == ("IDLE", ["IDLE"], True)


@pytest.mark.parametrize("by_name", [False, True])
def test_the_joint_table_is_the_joint_machine(by_name):
    triggers = sorted({t["trigger"] for t in JOINT_TRANSITIONS})
    slow = outcomes(lambda: joint(False), JOINT_STATES, triggers, by_name)
    assert outcomes(lambda: joint(True), JOINT_STATES, triggers, by_name) == slow
    assert slow[("LOCKING", "seat")] == ("ROTATING", ["ROTATING"], True)
    assert slow[("FREE", "release")][0] == "error"


def test_an_unknown_trigger_is_refused_as_by_the_machine():
    for fast in (False, True):
        _, r = robot(fast)
        with pytest.raises(AttributeError, match="no_such"):
            r.trigger("no_such")


def test_a_group_trigger_moves_every_joint_it_names_and_records_each():
    joints = [JointModel("c", j) for j in range(1, 14)]
    make_joint_machine(joints)
    joints[3].release()
    fire_group(joints, "release", only_from=("LOCKED",))
    assert [j.state for j in joints] == ["LOOSENING"] * 13
    assert all(j.history == ["LOCKED", "LOOSENING"] for j in joints)
    fire_group(joints, "freed")
    assert {j.state for j in joints} == {"FREE"}
    with pytest.raises(MachineError):
        fire_group(joints, "locked")
