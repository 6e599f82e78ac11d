"""A shaft left wound against its locked chain (a stall, a relock camming its ring, a screw's seat)
unwinds through the joint a move frees, as its ring lets go and with the motor still. The move
dead reckons the shaft's far end (motor angle less torque / stiffness) from that moment and turns
the joint to its planned tooth from where the unwinding left it.

Counting the motor alone missed that turn: with more than half a tooth of wind-up the joint
relocked on the neighbouring tooth while the estimate claimed the planned one (wrong while known:
the invariant checker's joint check fails), and with less the relock cammed the joint back and wound
the shaft up again, move after move."""

from __future__ import annotations

import math

import pytest

from plc_ctrl.config import RobotConfig, load_config
from plc_ctrl.control.controller import MoveJoint
from plc_ctrl.runtime import Session, SessionOptions, run_lockstep

from .conftest import InvariantChecker, assert_angles_equal, config_path


def soft_shaft_arm(tmp_path) -> RobotConfig:
    """The five-unit arm on a shaft half as stiff and a motor allowed 1.5 N·m: its rings (383 N·mm
    at their 40 N lock) hold up to 22° of wind-up, more than half a tooth."""
    text = config_path("five_unit_arm.yaml").read_text().replace(
        "torque_limit_nmm: 200", "torque_limit_nmm: 1500\n      torsional_stiffness_nmm_per_rad: 1000")
    path = tmp_path / "arm_soft_shaft.yaml"
    path.write_text(text)
    return load_config(path)


def move_on_wound_shaft(cfg: RobotConfig, twist_deg: float, joint: int):
    """One tooth of ``joint`` with the shaft wound ``twist_deg`` against the locked arm at start."""
    session = Session(cfg, SessionOptions())
    checker = InvariantChecker(cfg)
    session.hooks.append(checker)
    chain = session.sim.chains["arm"]
    chain.twist_rad = math.radians(twist_deg)
    chain.shaft.torque_nmm = cfg.chains[0].shaft.torsional_stiffness_nmm_per_rad * chain.twist_rad
    session.submit([MoveJoint("arm", joint, math.radians(36.0))])
    try:
        result = run_lockstep(session, 30.0)
    finally:
        session.close()
    return result, chain, checker


def friction_lag_deg(cfg: RobotConfig) -> float:
    s = cfg.chains[0].shaft
    return math.degrees(s.friction_nmm / s.torsional_stiffness_nmm_per_rad)


@pytest.mark.parametrize("twist_deg", [20.0, -20.0])
@pytest.mark.parametrize("joint", [5, 2])
def test_a_move_lands_on_its_planned_tooth_however_far_the_shaft_unwinds(tmp_path, twist_deg, joint):
    cfg = soft_shaft_arm(tmp_path)
    r, chain, checker = move_on_wound_shaft(cfg, twist_deg, joint)
    assert r["state"] == "STOPPED", r["fault"]
    want = [36.0 if j == joint else 0.0 for j in range(1, 6)]
    assert r["uncertain_joints"] == []
    assert_angles_equal(r["q_deg_estimated"], want)
    assert_angles_equal(r["q_deg_true"], want)  # not 72° (or 0°): the unwinding was seen
    assert checker.known_checks > 0
    # and the shaft is left with no more wind-up than the joint's friction takes
    assert abs(math.degrees(chain.twist_rad)) <= friction_lag_deg(cfg) + 0.5


def test_a_move_on_a_shipped_robot_leaves_the_shaft_unwound():
    """Within half a tooth the relock used to cam the joint back and wind the shaft up again: each
    move left it as wound as it found it."""
    cfg = load_config(config_path("five_unit_arm.yaml"))
    r, chain, _ = move_on_wound_shaft(cfg, 5.0, 5)
    assert r["state"] == "STOPPED", r["fault"]
    assert_angles_equal(r["q_deg_true"], [0, 0, 0, 0, 36])
    assert_angles_equal(r["q_deg_estimated"], [0, 0, 0, 0, 36])
    assert abs(math.degrees(chain.twist_rad)) <= friction_lag_deg(cfg) + 0.5  # was 5°
