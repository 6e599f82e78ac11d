"""A shaft left wound against its locked chain (a stall, a relock camming its ring, a screw's seat)
unwinds through the joint a move frees, as its ring lets go and with the motor still. The move
dead reckons the shaft's far end (motor angle less torque / stiffness) from that moment and turns
the joint to its planned tooth from where the unwinding left it.

Counting the motor alone missed that turn: with more than half a tooth of wind-up the joint
relocked on the neighbouring tooth while the estimate claimed the planned one (wrong while known:
the invariant checker's joint check fails), and with less the relock cammed the joint back and wound
the shaft up again, move after move.

The count through the torque is only as good as the torque reading, so where it rests on the
reading for a quarter tooth or more (a larger wind-up than the shipped robots' motors can store,
or a sensor gone wrong) the joint is left uncertain: landed on its tooth, but not claimed."""

from __future__ import annotations

import math

import pytest

from plc_ctrl.config import RobotConfig, load_config
from plc_ctrl.control.goals import MoveJoint
from plc_ctrl.shell.session import Session, SessionOptions, run_lockstep
from plc_ctrl.sim.faults import PlantFault

from tests.conftest import InvariantChecker, assert_angles_equal, config_path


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
    assert_angles_equal(r["q_deg_true"], want)  # not 72° (or 0°): the unwinding was seen, and the turn aimed for it
    assert_angles_equal(r["q_deg_estimated"], want)
    # 20° of it rests on the torque reading: more than a quarter tooth, so not claimed known
    assert r["uncertain_joints"] == [joint]
    assert "rests on the shaft's torque reading for " in r["uncertain_reasons"][str(joint)]
    assert checker.known_checks > 0
    # and the shaft is left with no more wind-up than the joint's friction takes
    assert abs(math.degrees(chain.twist_rad)) <= friction_lag_deg(cfg) + 0.5


@pytest.mark.slow
@pytest.mark.parametrize("bias_nmm", [300.0, 700.0, -700.0])
def test_a_torque_reading_gone_wrong_mid_move_leaves_the_joint_uncertain_not_wrong(tmp_path, bias_nmm):
    """A torque sensor that takes on an offset while the ring lets go moves the count (and the aim)
    by offset / stiffness: 17–40° here, a tooth off or more; the joint is doubted, never claimed."""
    cfg = soft_shaft_arm(tmp_path)
    session = Session(cfg, SessionOptions())
    checker = InvariantChecker(cfg)  # it fails a known joint that is not where the robot is
    session.hooks.append(checker)
    c = session.controller
    session.submit([MoveJoint("arm", 5, math.radians(36.0))])
    k = 0
    while not c.state.endswith("_RELEASE"):
        session.tick(k * cfg.period_s)
        k += 1
    shaft_node = cfg.chains[0].shaft.node_id
    session.sim.inject(PlantFault("sensor_bias", start_s=(k + 3) * cfg.period_s, node=shaft_node,
                                  signal="torque_nmm", value=bias_nmm))
    while c.busy or c.top_state not in ("IDLE", "FAULT"):
        session.tick(k * cfg.period_s)
        k += 1
        assert k < 5000
    session.close()
    assert c.estimate.uncertain_joints("arm") == [5]
    assert checker.known_checks > 0


def test_a_move_on_a_shipped_robot_leaves_the_shaft_unwound():
    """Within half a tooth the relock used to cam the joint back and wind the shaft up again: each
    move left it as wound as it found it."""
    cfg = load_config(config_path("five_unit_arm.yaml"))
    r, chain, _ = move_on_wound_shaft(cfg, 5.0, 5)
    assert r["state"] == "STOPPED", r["fault"]
    assert_angles_equal(r["q_deg_true"], [0, 0, 0, 0, 36])
    assert_angles_equal(r["q_deg_estimated"], [0, 0, 0, 0, 36])
    assert abs(math.degrees(chain.twist_rad)) <= friction_lag_deg(cfg) + 0.5  # was 5°


class BiasWhileTheRingIsFree:
    """A torque-reading offset from just after the ring begins to let go until the ring has meshed
    (VERIFY): the count's last word before the mesh carries it, the reading at VERIFY does not."""

    def __init__(self, node_id: int, bias_nmm: float):
        self.node_id, self.bias_nmm = node_id, bias_nmm
        self.fault: PlantFault | None = None
        self.ended = False

    def __call__(self, session, now_s, frames_out) -> None:
        mover = session.controller.robot.mover_on("arm")
        if mover is None or self.ended:
            return
        if self.fault is None and mover.phase == "RELEASE" and mover.released:
            self.fault = PlantFault("sensor_bias", start_s=now_s + 3 * session.cfg.period_s, node=self.node_id,
                                    signal="torque_nmm", value=self.bias_nmm)
            session.sim.inject(self.fault)
        elif self.fault is not None and mover.phase == "VERIFY":
            faults = session.sim.faults
            faults[faults.index(self.fault)] = PlantFault("sensor_bias", start_s=self.fault.start_s, end_s=now_s,
                                                          node=self.node_id, signal="torque_nmm", value=self.bias_nmm)
            self.ended = True


@pytest.mark.parametrize("bias_nmm", [1257.0, -1257.0, 400.0])
def test_a_torque_offset_gone_by_the_verify_still_leaves_the_joint_uncertain(bias_nmm):
    """On the shipped arm a 1257 N·mm offset is a tooth's worth (2000 N·mm/rad × 36°): once it
    claimed the joint had unwound a tooth, the turn aimed a tooth further, the ring meshed there and
    the count said the planned tooth; the offset gone by the verify, nothing saw it (found by an
    adversarial run). Now a reading that claims more unwinding than the shaft can hold is not aimed
    on (the joint lands on its planned tooth, doubted), and the most the count ever rested on the
    reading is what is checked."""
    cfg = load_config(config_path("five_unit_arm.yaml"))
    session = Session(cfg, SessionOptions())
    checker = InvariantChecker(cfg)
    bias = BiasWhileTheRingIsFree(cfg.chains[0].shaft.node_id, bias_nmm)
    session.hooks.extend([checker, bias])
    session.submit([MoveJoint("arm", 5, math.radians(36.0))])
    try:
        r = run_lockstep(session, 30.0)
    finally:
        session.close()
    assert bias.ended
    assert r["state"] == "STOPPED", r["fault"]
    assert r["uncertain_joints"] == [5]
    assert_angles_equal(r["q_deg_true"], [0, 0, 0, 0, 36])  # where it was planned to go, not a tooth on
    assert_angles_equal(r["q_deg_estimated"], [0, 0, 0, 0, 36])
    assert checker.known_checks > 0
