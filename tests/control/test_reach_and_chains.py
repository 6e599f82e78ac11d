"""reach (a tool-tip target by IK, then sequential reconfiguration), and steps on several chains
running at the same time."""

from __future__ import annotations

import math

import numpy as np
import pytest

from plc_ctrl.config import load_config
from plc_ctrl.control.goals import Reach, SetStiffness
from plc_ctrl.control.reach import plan_reach
from plc_ctrl.model.ik import brute_force_nearest
from plc_ctrl.model.workspace import build_workspace
from plc_ctrl.control.tasks import TaskError, parse_task

from tests.conftest import assert_angles_equal, config_path, lockstep


def task(cfg, *steps):
    return parse_task({"name": "t", "steps": list(steps)}, cfg, "t.yaml")


@pytest.mark.slow
def test_reach_goes_to_the_true_nearest_tooth_configuration_and_says_where_it_got():
    cfg = load_config(config_path("five_unit_arm.yaml"))
    target = [40.0, 20.0, 110.0]
    t = task(cfg, {"reach": {"target_mm": target, "tolerance_mm": 6}})
    plan = t.plan[0].reach
    # the true nearest: against brute force over all 10^5 configurations
    ws = build_workspace(cfg.chain("arm").geometry())
    best, _ = brute_force_nearest(ws.positions_mm, target)
    assert plan["error_mm"] == pytest.approx(best, abs=1e-4)
    r, session, chk = lockstep(cfg, t.goals)
    assert r["state"] == "STOPPED" and r["goals_done"] == 1, r["fault"]
    g = r["goals"][0]
    assert g["kind"] == "reach" and g["target_mm"] == target
    assert g["reached_tip_mm"] == pytest.approx(plan["tip_mm"], abs=1e-3)
    assert g["reached_tip_mm"] == pytest.approx(r["tip_mm"], abs=1e-3)
    assert g["error_mm"] == pytest.approx(best, abs=1e-3) and g["joints_moved"] == [m[0] for m in t.plan[0].moves]
    assert_angles_equal(r["q_deg_true"], r["q_deg_estimated"])
    assert "EXECUTING_REACH_ROTATE" in r["robot_states"]


def test_a_target_beyond_the_tolerance_is_refused_saying_how_far():
    cfg = load_config(config_path("five_unit_arm.yaml"))
    with pytest.raises(TaskError, match=r"^t.yaml: steps\[0\].reach: chain 'arm': the nearest reachable tip, "
                                        r"\(.*\) mm, is 38\d\.\d\d mm from the target, more than tolerance_mm 5$"):
        task(cfg, {"reach": {"target_mm": [500, 0, 0]}})


def test_the_default_tolerance_is_the_workspace_resolution_where_it_is_at_hand():
    cfg = load_config(config_path("gripper.yaml"))  # 10^3 configurations per finger: at hand
    chain = cfg.chain("left")
    ws = build_workspace(chain.geometry())
    p = plan_reach(chain, np.zeros(3), chain.geometry().to_robot_mm(ws.positions_mm[123]))
    assert p.tolerance_mm == pytest.approx(ws.resolution_mm()) and p.error_mm < 1e-9


def test_reach_is_refused_while_a_joint_of_the_chain_is_uncertain():
    cfg = load_config(config_path("five_unit_arm.yaml"))
    with pytest.raises(TaskError, match=r"steps\[1\].reach: chain 'arm': joint 2 will be uncertain \(group 'j2' made "
                                        r"slack \(compliant\)\): a Cartesian target needs every joint's angle"):
        task(cfg, {"stiffness": {"joints": [2], "tension_n": "slack"}}, {"reach": {"target_mm": [40, 20, 110]}})
    r, _, _ = lockstep(cfg, [SetStiffness("arm", ("j2",), "slack", "s0"), Reach("arm", (40.0, 20.0, 110.0), 6.0)])
    assert r["goals"][1]["outcome"] == "refused" and "Cartesian target" in r["goals"][1]["error"]


def test_cost_stiffness_weighs_the_declared_load_direction():
    cfg = load_config(config_path("five_unit_arm.yaml"))
    with pytest.raises(TaskError, match=r"cost stiffness needs a declared load"):
        task(cfg, {"reach": {"target_mm": [40, 20, 110], "tolerance_mm": 6, "cost": "stiffness"}})
    t = task(cfg, {"reach": {"target_mm": [40, 20, 110], "tolerance_mm": 6, "cost": "stiffness",
                             "load": {"force_n": [0, 0, -1]}}})
    assert t.plan[0].reach["error_mm"] < 6


@pytest.mark.slow
def test_reach_on_the_pipe_robot_holds_the_rear_group():
    cfg = load_config(config_path("pipe_robot.yaml"))
    geometry = cfg.chain("pipe").geometry()
    _, tip = geometry.robot_fk(np.radians([0, 180] * 6 + [0] + [36, 108, 252]))  # the rear as it starts
    t = task(cfg, {"reach": {"target_mm": [float(x) for x in tip], "tolerance_mm": 0.01}})
    assert t.plan[0].reach["error_mm"] < 1e-6
    assert {m[0] for m in t.plan[0].moves} <= {14, 15, 16}  # only the front joints move
    r, _, _ = lockstep(cfg, t.goals)
    assert r["state"] == "STOPPED" and r["goals"][0]["error_mm"] < 1e-3


@pytest.mark.slow
def test_both_fingers_move_at_once_in_well_under_the_time_of_one_after_the_other():
    cfg = load_config(config_path("gripper.yaml"))
    both = task(cfg, {"reconfigure": {"chains": {"left": [72, 36, 0], "right": [72, 36, 0]}}})
    one_by_one = task(cfg, {"reconfigure": {"chain": "left", "q_deg": [72, 36, 0]}},
                      {"reconfigure": {"chain": "right", "q_deg": [72, 36, 0]}})
    times = {}
    for name, t in (("both", both), ("one_by_one", one_by_one)):
        events = []
        r, _, chk = lockstep(cfg, t.goals, log=_Collect(events))  # invariants checked per chain, every tick
        assert r["state"] == "STOPPED" and r["goals_failed"] == 0, r["fault"]
        assert r["q_deg_true"] == {"left": [72.0, 36.0, 0.0], "right": [72.0, 36.0, 0.0]}
        start = min(e["t"] for e in events if e["event"] == "goal_started")
        end = max(e["t"] for e in events if e["event"] == "goal_done")
        times[name] = end - start
    assert times["both"] <= 0.6 * times["one_by_one"], times
    assert r["goals"][0]["joints_moved"] == [1, 2]


def test_reach_with_chains_reaches_each_finger_target():
    cfg = load_config(config_path("gripper.yaml"))
    tips = {}
    for name, q in (("left", [36, 72, 0]), ("right", [324, 36, 0])):
        _, tip = cfg.chain(name).geometry().robot_fk(np.radians(q))
        tips[name] = [float(x) for x in tip]
    t = task(cfg, {"reach": {"chains": tips, "tolerance_mm": 0.01}})
    r, _, _ = lockstep(cfg, t.goals)
    assert r["state"] == "STOPPED" and r["goals_done"] == 1, r["fault"]
    for name in ("left", "right"):
        assert r["goals"][0]["chains"][name]["error_mm"] < 1e-3
        assert r["tip_mm"][name] == pytest.approx(tips[name], abs=1e-3)


def test_steps_on_several_chains_are_checked():
    cfg = load_config(config_path("gripper.yaml"))
    with pytest.raises(TaskError, match=r"steps\[0\].reconfigure.chains.middle: no chain named 'middle' \(chains: left, right\)"):
        task(cfg, {"reconfigure": {"chains": {"middle": [0, 0, 0]}}})
    with pytest.raises(TaskError, match=r"steps\[0\].reconfigure.chains.left\[1\]: must be a multiple of 36°"):
        task(cfg, {"reconfigure": {"chains": {"left": [0, 40, 0]}}})
    with pytest.raises(TaskError, match=r"steps\[0\].reach: give chain or chains, not both"):
        task(cfg, {"reach": {"chain": "left", "chains": {"left": [0, 0, 60]}}})
    with pytest.raises(TaskError, match=r"steps\[0\].reach.chains.left: must be three numbers"):
        task(cfg, {"reach": {"chains": {"left": [0, 0]}}})


class _Collect:
    def __init__(self, into: list):
        self.into = into

    def emit(self, e: dict) -> None:
        self.into.append(e)


