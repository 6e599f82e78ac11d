"""Identify and parameter read-back at start-up: the host checks who it talks to and what
limits the nodes will enforce before it enables anything."""

from __future__ import annotations

import math

import pytest

from firmware_protocol import NodeKind, NodeState, ParamId
from plc_ctrl.config import load_config
from plc_ctrl.control.goals import MoveJoint
from plc_ctrl.control.safety import node_limits
from plc_ctrl.shell.session import Session, SessionOptions, run_lockstep

from tests.conftest import config_path


def session_for(name="five_unit_arm.yaml"):
    cfg = load_config(config_path(name))
    return cfg, Session(cfg, SessionOptions())


def run(session, goals=(), max_s=10.0):
    session.submit(list(goals))
    try:
        return run_lockstep(session, max_s)
    finally:
        session.close()


@pytest.mark.slow
def test_host_writes_the_configured_limits_into_every_node():
    cfg, s = session_for("gripper.yaml")
    for node in s.sim.nodes.values():  # factory values, all different from the config's
        node.watchdog_s = 5.0
        if hasattr(node, "max_tension_n"):
            node.max_tension_n = 250.0
            node.max_speed_mm_s = 90.0
        else:
            node.torque_limit_nmm = 1900.0
            node.max_speed_rad_s = 19.0
    r = run(s, [MoveJoint("left", 1, math.radians(36))])
    assert r["state"] == "STOPPED", r["fault"]
    assert "CONFIGURING" in r["robot_states"]
    for c in cfg.chains:
        for g in c.groups:
            node = s.sim.nodes[g.node_id]
            assert node.max_tension_n == pytest.approx(g.max_tension_n)
            assert node.watchdog_s == pytest.approx(cfg.bus.node_watchdog_s)
        assert s.sim.nodes[c.shaft.node_id].torque_limit_nmm == pytest.approx(c.shaft.torque_limit_nmm)
        assert s.sim.nodes[c.shaft.node_id].max_speed_rad_s == pytest.approx(1.5 * c.shaft.max_speed_rad_s, abs=1e-3)
        for g in c.groups:
            assert s.sim.nodes[g.node_id].max_speed_mm_s == pytest.approx(1.5 * g.max_speed_mm_s)
    limits = node_limits(cfg)
    assert dict(limits[1])[ParamId.MAX_SPEED] == pytest.approx(1.5 * cfg.chains[0].groups[0].max_speed_mm_s)


def test_node_refusing_a_limit_is_a_fault_with_the_read_back():
    cfg, s = session_for()
    node = s.sim.nodes[3]
    node.HARD_LIMITS = {**node.HARD_LIMITS, ParamId.MAX_TENSION: 50.0}
    node.max_tension_n = 45.0
    r = run(s)
    assert r["state"] == "FAULT"
    assert r["fault"] == "node 3 (j3): parameter MAX_TENSION: wrote 60, node answered OUT_OF_RANGE with 45 in effect"
    assert all(n.state == NodeState.PRE_OPERATIONAL for n in s.sim.nodes.values())  # nothing was enabled


def test_node_that_never_answers_a_parameter_is_a_fault():
    cfg, s = session_for()
    s.sim.nodes[16]._on_param = lambda sig: None
    r = run(s)
    assert r["state"] == "FAULT"
    assert r["fault"] == "node 16 (arm.shaft): no answer to parameter MAX_SPEED after 3 tries"


def test_node_of_the_wrong_kind_is_refused():
    cfg, s = session_for()
    s.sim.nodes[16].kind = NodeKind.TENDON  # a tendon board on the shaft's id
    r = run(s)
    assert r["state"] == "FAULT"
    assert r["fault"] == "node 16 (arm.shaft): is a TENDON node, the config expects a SHAFT node: refusing it"


def test_node_built_from_another_dbc_is_refused():
    cfg, s = session_for()
    s.sim.nodes[2].dbc_hash = 0xDEADBEEF
    r = run(s)
    assert r["state"] == "FAULT"
    assert "node 2 (j2): was built from another plc.dbc (hash deadbeef" in r["fault"]


def test_missed_boot_identify_is_asked_for_again():
    cfg, s = session_for()
    node = s.sim.nodes[4]
    node.silenced = True  # its boot Identify is lost
    asked = []

    def unsilence(session, now_s, frames_out):
        if now_s >= 0.05:
            node.silenced = False
        asked.extend(f for f in frames_out if f.can_id == 0x080 + 4 and f.data == bytes([4]))

    s.hooks.append(unsilence)
    r = run(s, [MoveJoint("arm", 4, math.radians(36))])
    assert r["state"] == "STOPPED", r["fault"]
    assert asked, "the host must send NodeCommand IDENTIFY"
