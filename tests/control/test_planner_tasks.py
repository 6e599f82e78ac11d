from __future__ import annotations


import pytest
from hypothesis import given, strategies as st

from plc_ctrl.config import load_config
from plc_ctrl.control.planner import PlanError, plan_reconfiguration, shortest_delta_teeth
from plc_ctrl.control.tasks import TaskError, parse_task

from tests.conftest import config_path


@given(st.integers(0, 9), st.integers(0, 9))
def test_shortest_delta_reaches_target_the_short_way(a, b):
    d = shortest_delta_teeth(a, b, 10)
    assert (a + d) % 10 == b
    assert -5 < d <= 5


def test_shortest_delta_examples():
    assert shortest_delta_teeth(0, 8, 10) == -2  # 288° is −72°
    assert shortest_delta_teeth(0, 4, 10) == 4
    assert shortest_delta_teeth(9, 1, 10) == 2  # across zero


def test_plan_moves_only_differing_joints_in_order():
    arm = load_config(config_path("five_unit_arm.yaml")).chain(None)
    plan = plan_reconfiguration(arm, [0, 0, 0, 0, 0], [1, 2, 0, 8, 4])
    assert [(m.joint, m.delta_teeth, m.to_tooth) for m in plan] == [(1, 1, 1), (2, 2, 2), (4, -2, 8), (5, 4, 4)]


def test_plan_refuses_single_joint_of_multi_joint_group():
    pipe = load_config(config_path("pipe_robot.yaml")).chain(None)
    target = [0] * 16
    target[4] = 1
    with pytest.raises(PlanError, match=r"joint 5 is in tendon group 'rear' with joints 1–13"):
        plan_reconfiguration(pipe, [0] * 16, target)


def test_task_errors_name_the_step():
    cfg = load_config(config_path("five_unit_arm.yaml"))
    with pytest.raises(TaskError, match=r"t.yaml: steps\[1\]: unknown step 'spin'"):
        parse_task({"name": "t", "steps": [{"wait": {"seconds": 1}}, {"spin": {}}]}, cfg, "t.yaml")
    with pytest.raises(TaskError, match=r"t.yaml: steps\[0\].reconfigure.q_deg: chain 'arm' has 5 joints, got 3"):
        parse_task({"name": "t", "steps": [{"reconfigure": {"q_deg": [0, 0, 0]}}]}, cfg, "t.yaml")
    with pytest.raises(TaskError, match=r"steps\[0\].move_joint: unknown key 'speed'"):
        parse_task({"name": "t", "steps": [{"move_joint": {"joint": 1, "q_deg": 36, "speed": 2}}]}, cfg, "t.yaml")
    with pytest.raises(TaskError, match=r"steps\[0\].move_joint.chain: no chain named 'leg'"):
        parse_task({"name": "t", "steps": [{"move_joint": {"chain": "leg", "joint": 1, "q_deg": 36}}]}, cfg, "t.yaml")


def test_task_dry_run_refuses_group_joint_on_pipe_robot():
    cfg = load_config(config_path("pipe_robot.yaml"))
    with pytest.raises(TaskError, match=r"steps\[0\].move_joint: chain 'pipe' joint 3 is in tendon group 'rear'"):
        parse_task({"name": "t", "steps": [{"move_joint": {"joint": 3, "q_deg": 36}}]}, cfg, "t.yaml")


def test_task_counts_joint_moves():
    cfg = load_config(config_path("five_unit_arm.yaml"))
    t = parse_task({"name": "t", "steps": [
        {"reconfigure": {"q_deg": [36, 72, 0, 288, 144]}},
        {"move_joint": {"joint": 3, "q_deg": 36}},
        {"reconfigure": {"q_deg": [36, 72, 36, 288, 144]}},  # already there: no moves
    ]}, cfg, "t.yaml")
    assert t.joint_moves == 5
    assert len(t.goals) == 3
