"""Safety behaviour of the skeleton: latched faults, hold, explicit clear, bad frames, e-stop."""

from __future__ import annotations

import math

import can
import pytest

from firmware_protocol import Fault, Frame, Mode, NodeState, decode
from plc_ctrl.config import load_config
from plc_ctrl.control.goals import MoveJoint
from plc_ctrl.io.bus import new_virtual_channel
from plc_ctrl.io.journal import read_journal, write_journal_body
from plc_ctrl.shell.session import Session, SessionOptions

from tests.conftest import InvariantChecker, assert_angles_equal, config_path, lockstep


def arm():
    return load_config(config_path("five_unit_arm.yaml"))


def run_ticks(session: Session, start_k: int, n: int) -> int:
    for k in range(start_k, start_k + n):
        session.tick(k * session.cfg.period_s)
    return start_k + n


def decoded(frames):
    return [decode(f) for f in frames]


def test_silent_node_latches_fault_and_holds_until_cleared():
    cfg = arm()
    session = Session(cfg, SessionOptions())
    session.hooks.append(InvariantChecker(cfg))
    c = session.controller
    k = run_ticks(session, 0, 100)
    assert c.state == "IDLE"
    session.sim.nodes[3].silenced = True
    k = run_ticks(session, k, 50)
    assert c.state == "FAULT"
    assert c.fault_reason.startswith("node 3 (j3): telemetry stale")
    # hold: every setpoint goes out in HOLD mode at the measured state
    out = decoded(session.tick(k * cfg.period_s))
    k += 1
    sp = [m for m in out if m.name in ("TendonSetpoint", "ShaftSetpoint")]
    assert sp and all(m.signals["mode"] == Mode.HOLD for m in sp)
    # still latched after the node comes back: only an explicit clear resumes
    session.sim.nodes[3].silenced = False
    k = run_ticks(session, k, 100)
    assert c.state == "FAULT"
    c.request_clear_faults()
    # a clear starts over from the handshake (identify, limits), then enables
    tendon1 = None
    for _ in range(200):
        out = decoded(session.tick(k * cfg.period_s))
        k += 1
        sp = [m for m in out if m.name == "TendonSetpoint" and m.node_id == 1]
        if sp and sp[0].signals["mode"] == Mode.POSITION:
            tendon1 = sp[0]
            break
    assert tendon1 is not None
    assert c.machine.history[-4:] == ["FAULT", "CONNECTING", "CONFIGURING", "ENABLING"]
    # setpoints restart from the measured state: no jump
    assert tendon1.signals["position_mm"] == pytest.approx(session.sim.nodes[1].position_mm, abs=2e-3)
    k = run_ticks(session, k, 100)
    assert c.state == "IDLE"
    # and it works again
    c.submit([MoveJoint("arm", 1, math.radians(36))])
    for _ in range(3000):
        session.tick(k * cfg.period_s)
        k += 1
        if c.state == "IDLE" and not c.busy:
            break
    assert_angles_equal(c.q_deg()["arm"], [36, 0, 0, 0, 0])
    assert_angles_equal(session.sim.q_deg()["arm"], [36, 0, 0, 0, 0])
    session.close()


def test_node_of_other_major_protocol_is_refused():
    cfg = arm()
    r, session, _ = lockstep(cfg, [], sim_protocol_version=(2, 0))
    assert r["state"] == "FAULT"
    assert "speaks protocol 2.0, this host speaks 1.2: refusing it" in r["fault"]
    # refused before enabling: no node was ever made OPERATIONAL
    assert all(n.state == NodeState.PRE_OPERATIONAL for n in session.sim.nodes.values())


def test_node_of_other_minor_protocol_is_accepted():
    r, _, _ = lockstep(arm(), [], sim_protocol_version=(1, 7))
    assert r["state"] == "STOPPED"


@pytest.mark.slow
def test_malformed_frames_are_counted_and_the_task_completes():
    cfg = arm()
    channel = new_virtual_channel()
    rogue = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    sent = {"n": 0}

    def inject(session, now_s, frames_out):
        if sent["n"] < 3:
            # short payload on a status id, an unknown id, an extended id
            for msg in (can.Message(arbitration_id=0x201, data=b"\x01\x02", is_extended_id=False),
                        can.Message(arbitration_id=0x7F0 & 0x3FF | 0x300, data=b"\x00" * 8, is_extended_id=False),
                        can.Message(arbitration_id=0x1234567, data=b"\x00", is_extended_id=True)):
                rogue.send(msg)
            sent["n"] += 1

    r, session, _ = lockstep(cfg, [MoveJoint("arm", 5, math.radians(72))], hooks=[inject], channel=channel)
    rogue.shutdown()
    assert r["state"] == "STOPPED" and r["goals_failed"] == 0
    assert r["stats"]["protocol_errors"] == 9
    assert_angles_equal(r["q_deg_true"], [0, 0, 0, 0, 72])


def test_node_watchdog_expires_without_setpoints():
    cfg = arm()
    session = Session(cfg, SessionOptions())
    k = run_ticks(session, 0, 100)
    assert session.controller.state == "IDLE"
    # the host goes quiet: the nodes' watchdogs expire, hold, latch WATCHDOG
    for j in range(40):
        now = (k + j) * cfg.period_s
        session.sim.receive(session.sim_port.recv_all(), now)
        session.sim.step(now)
    for node in session.sim.nodes.values():
        assert node.state == NodeState.FAULT
        assert node.faults & Fault.WATCHDOG
    session.close()


def test_estop_is_one_broadcast_frame_and_every_node_latches():
    cfg = load_config(config_path("gripper.yaml"))
    session = Session(cfg, SessionOptions())
    c = session.controller
    k = run_ticks(session, 0, 100)
    assert c.state == "IDLE"
    c.request_estop()
    out = session.tick(k * cfg.period_s)
    assert out[0] == Frame(0x000, bytes([1]))  # first out, id 0: the highest priority
    assert c.state == "FAULT"
    k = run_ticks(session, k + 1, 2)
    for node in session.sim.nodes.values():
        assert node.state == NodeState.FAULT and node.faults & Fault.ESTOP
    session.close()


def test_journal_in_motion_is_reported_at_start(tmp_path):
    cfg = arm()
    write_journal_body(tmp_path, {"robot": "five_unit_arm", "q_deg": {"arm": [36, 0, 0, 0, 0]},
                                  "in_motion": {"chain": "arm", "joint": 2}, "t": 1.0})  # the first format
    r, session, _ = lockstep(cfg, [], state_dir=tmp_path)
    assert any("did not finish" in n for n in r["notes"])
    # the estimate starts from the journal, and the simulated robot is where it was left
    assert_angles_equal(r["q_deg_estimated"], [36, 0, 0, 0, 0])
    assert_angles_equal(r["q_deg_true"], [36, 0, 0, 0, 0])
    # the joint that was moving is uncertain, and stays so in the journal
    assert r["uncertain_joints"] == [2] and "restart" in r["uncertain_reasons"]["2"]
    final = read_journal(tmp_path)
    assert list(final.uncertain["arm"]) == [2]


def test_journal_is_marked_in_motion_during_a_move(tmp_path):
    """The move is on disk as in_motion before its tendon lets go, and cleared when verified."""
    cfg = arm()
    seen = []

    def watch(session, now_s, frames_out):
        if session.controller.joints[("arm", 1)].state == "LOOSENING" and not seen:
            seen.append(read_journal(tmp_path))  # lockstep: every record is durable before the next tick

    r, _, _ = lockstep(cfg, [MoveJoint("arm", 1, math.radians(36))], hooks=[watch], state_dir=tmp_path)
    assert r["state"] == "STOPPED" and r["goals_done"] == 1
    assert seen and seen[0].in_motion == {"arm": [1]}
    final = read_journal(tmp_path)
    assert final.in_motion == {} and final.uncertain == {}
    assert_angles_equal(final.q_deg["arm"], [36, 0, 0, 0, 0])
