"""A ring lifted close to its tooth height is not known to have held: the tendons' watch counts a
lift within its estimate's error of the tooth height (the load cell's tolerance through
2 / k_t, plus the model's own error) as a possible skip. Scenario-driven lockstep runs on the
simulator, the invariant checker on every tick, and the end compared with the simulator."""

from __future__ import annotations

import itertools
import math

import pytest

from plc_ctrl.config import load_config
from plc_ctrl.control.goals import MoveJoint, Wait
from plc_ctrl.control.tendon_watch import LIFT_MODEL_ERROR
from plc_ctrl.sim.scenario import load_scenario
from tests.conftest import config_path, lockstep


@pytest.fixture(scope="module")
def arm():
    return load_config(config_path("five_unit_arm.yaml"))


def run_with_load(arm, tmp_path, goals, force_n, profile):
    scenario = tmp_path / "scenario.yaml"
    scenario.write_text(f"loads:\n  - {{chain: arm, force_n: {list(force_n)}, profile: {profile}}}\n")
    result, _, checker = lockstep(arm, goals, scenario=load_scenario(scenario), max_sim_s=10.0)
    assert checker.known_checks > 0
    return result


def wrong_and_known(r: dict) -> list[int]:
    est, true, unc = r["q_deg_estimated"], r["q_deg_true"], r["uncertain_joints"]
    return [j for j, (e, t) in enumerate(zip(est, true), start=1)
            if j not in unc and abs((e - t + 180.0) % 360.0 - 180.0) > 1e-6]


def test_the_margin_is_the_load_cell_tolerance_through_the_lift_model_plus_the_models_error(arm):
    from plc_ctrl.control.tendons import tension_tolerance_n
    from plc_ctrl.shell.session import Session, SessionOptions

    session = Session(arm, SessionOptions())
    try:
        robot = session.controller.robot
        g = arm.groups[0]
        k_t = arm.chain("arm").geometry().tendon_stiffness_n_per_mm
        sensor_mm = 2.0 * tension_tolerance_n(robot.tendons[g.name]) / k_t
        want = sensor_mm + LIFT_MODEL_ERROR * robot.watch.tooth_height_mm(g)
        assert robot.watch.lift_error_mm(g) == pytest.approx(want)
        assert robot.watch.lift_error_mm(g) == pytest.approx(0.13)  # 40 N lock: 0.4 N → 0.08 mm, + 5 % of 1 mm
    finally:
        session.close()


def test_a_ring_read_at_99_percent_of_its_tooth_height_while_another_joint_turns_is_not_claimed_known(arm, tmp_path):
    """The adversarial case: a twisting tip load comes while joint 1 turns; joint 2's ring tips
    (a fault: the robot holds, joint 1 stays free), joint 3's is read at 0.81 then 0.996 mm, and
    lifts past its tooth height between two samples: it turns, unseen by a rule of a tooth height
    or more, and the run ends with joint 3 1.4° off its tooth, claimed known."""
    r = run_with_load(arm, tmp_path, [MoveJoint("arm", 1, math.radians(72))],
                      (0.0, -6.5, -6.5), [[0.8, 0], [0.9, 1], [100, 1]])
    assert r["state"] == "FAULT" and "ring tipping while joint 1 is free" in r["fault"]
    assert not wrong_and_known(r), (r["q_deg_estimated"], r["q_deg_true"], r["uncertain_joints"])
    assert 3 in r["uncertain_joints"]
    assert r["uncertain_reasons"]["3"].startswith("teeth may have skipped: ring lift up to")


@pytest.mark.parametrize("scale, percent", [(15.5, 91), (15.7, 96), (15.8, 99)])
def test_an_idle_ring_lifted_to_90_99_percent_of_its_tooth_height_is_uncertain(arm, tmp_path, scale, percent):
    """A tip load lifting joint 1's ring to 91-99 % of its tooth height (the others stay shut)."""
    r = run_with_load(arm, tmp_path, [Wait(2.5)], (-0.99 * scale, 0.03 * scale, 0.1 * scale),
                      [[0.5, 0], [0.8, 1], [1.8, 1], [2.0, 0]])
    assert r["state"] == "STOPPED"
    assert r["uncertain_joints"] == [1]
    reason = r["uncertain_reasons"]["1"]
    assert reason.startswith("teeth may have skipped: ring lift up to 0.")
    assert "mm, within its estimate's error (0.13 mm) of the tooth height 1 mm" in reason
    lift_mm = float(reason.split("up to ")[1].split(" mm")[0])
    assert abs(lift_mm - percent / 100) < 0.01
    assert not wrong_and_known(r)


def test_a_ring_lifted_well_short_of_the_margin_stays_known(arm, tmp_path):
    """Tipping, not skipping: 0.64 mm is more than the estimate's error away from the tooth."""
    r = run_with_load(arm, tmp_path, [Wait(2.5)], (-0.99 * 14.5, 0.03 * 14.5, 0.1 * 14.5),
                      [[0.5, 0], [0.8, 1], [1.8, 1], [2.0, 0]])
    assert r["state"] == "STOPPED" and r["uncertain_joints"] == []
    assert r["q_deg_estimated"] == r["q_deg_true"]


@pytest.mark.slow
@pytest.mark.parametrize("start_s", [0.8, 0.82, 0.85])
def test_one_sample_clearly_past_the_tooth_height_is_enough_when_no_second_comes(arm, tmp_path, start_s):
    """A lift that jumps from under the margin to past the tooth height on the last sample before
    the run ends (a fault, 5 ticks on) gives the two-sample rule no time: one sample at the tooth
    height or past it is a possible skip by itself (joint 3 read at 0.862, then 1.048 mm, once
    ended 0.69° off its tooth, claimed known)."""
    r = run_with_load(arm, tmp_path, [MoveJoint("arm", 1, math.radians(72))],
                      (0.0, -6.6, -6.6), [[start_s, 0], [start_s + 0.15, 1], [100, 1]])
    assert not wrong_and_known(r), (r["q_deg_estimated"], r["q_deg_true"], r["uncertain_joints"])


@pytest.mark.slow
def test_no_twist_of_the_family_leaves_a_joint_wrong_while_known(arm, tmp_path):
    """The adversarial case's family: a twisting tip load of 6-7.4 N coming at 0.75-0.95 s over
    0.05-0.3 s while joint 1 turns (the rule of a tooth height or more, two samples, left 23 of
    126 such runs with a joint wrong while known)."""
    wrong = []
    for force, start_s, ramp_s in itertools.product([6.0, 6.5, 6.6, 7.0, 7.4], [0.8, 0.82, 0.85, 0.9],
                                                    [0.05, 0.15, 0.3]):
        r = run_with_load(arm, tmp_path, [MoveJoint("arm", 1, math.radians(72))], (0.0, -force, -force),
                          [[start_s, 0], [start_s + ramp_s, 1], [100, 1]])
        if wrong_and_known(r):
            wrong.append((force, start_s, ramp_s, wrong_and_known(r)))
    assert wrong == []
