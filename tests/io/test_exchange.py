"""Lockstep's in-process exchange carries the same frames in the same order as python-can's
virtual bus, both ways, with and without injected bus faults."""

from __future__ import annotations

import math

import can
import pytest

from firmware_protocol import Frame, encode
from plc_ctrl.config import load_config
from plc_ctrl.control.goals import MoveJoint
from plc_ctrl.io.bus import BusPort
from plc_ctrl.io.exchange import Exchange, ExchangeBus, ExchangePort
from plc_ctrl.sim.faultbus import Corrupt, Delay, Drop, Duplicate, Reorder, by_message
from plc_ctrl.shell.session import Session, SessionOptions, run_lockstep
from plc_ctrl.sim.scenario import Scenario

from tests.conftest import config_path

R = math.radians


def traffic(cfg, goals, **opts):
    """Every frame either side received, tick by tick, and the run's result."""
    host_in, sim_in = [], []
    session = Session(cfg, SessionOptions(**opts))
    for port, seen in ((session.host_port, host_in), (session.sim_port, sim_in)):
        def tap(limit=10_000, _inner=port.recv_all, _seen=seen):
            got = _inner(limit)
            _seen.append([(f.can_id, f.data) for f in got])
            return got
        port.recv_all = tap
    session.submit(goals)
    r = run_lockstep(session, 60.0)
    session.close()
    return host_in, sim_in, r


def test_the_exchange_is_used_in_lockstep_and_python_can_when_asked_or_on_a_named_channel():
    cfg = load_config(config_path("five_unit_arm.yaml"))
    s = Session(cfg, SessionOptions())
    assert isinstance(s.host_port, ExchangePort) and isinstance(s.sim_port, ExchangePort)
    s.close()
    s = Session(cfg, SessionOptions(bus="python-can"))
    assert isinstance(s.host_port, BusPort) and isinstance(s.host_port.bus, can.interfaces.virtual.VirtualBus)
    s.close()
    s = Session(cfg, SessionOptions(channel="plc-test-exchange-named"))
    assert isinstance(s.host_port, BusPort)
    s.close()


@pytest.mark.slow
def test_same_frames_in_the_same_order_as_the_virtual_bus():
    cfg = load_config(config_path("five_unit_arm.yaml"))
    goals = [MoveJoint("arm", 2, R(72)), MoveJoint("arm", 5, R(-36))]
    host_a, sim_a, ra = traffic(cfg, goals)
    host_b, sim_b, rb = traffic(cfg, goals, bus="python-can")
    assert ra["state"] == "STOPPED" and ra["goals_done"] == 2, ra["fault"]
    assert sum(map(len, host_a)) > 1000 and sum(map(len, sim_a)) > 1000
    assert host_a == host_b
    assert sim_a == sim_b
    assert ra["bus"] == rb["bus"]


@pytest.mark.slow
@pytest.mark.parametrize("fault", [
    Drop(match=by_message("TendonStatus"), rate=0.2, direction="rx"),
    Delay(match=by_message("TendonSetpoint"), rate=0.1, steps=3, direction="tx"),
    Delay(match=by_message("ShaftStatus"), rate=0.3, seconds=0.006, direction="rx"),
    Duplicate(match=by_message("ShaftSetpoint"), rate=0.3, copies=2),
    Reorder(match=by_message("TendonStatus"), rate=0.2, after=2),
    Corrupt(match=by_message("TendonStatus"), rate=0.05, bits=1, length=4, direction="rx"),  # refused, counted
])
def test_seeded_bus_faults_give_the_same_frames_through_the_exchange(fault):
    cfg = load_config(config_path("gripper.yaml"))
    scenario = Scenario("f", "", 11, (fault,), (), (), ())
    goals = [MoveJoint("left", 1, R(72))]
    host_a, sim_a, ra = traffic(cfg, goals, scenario=scenario)
    host_b, sim_b, rb = traffic(cfg, goals, scenario=scenario, bus="python-can")
    assert sum(ra["injected"].values()) > 5  # the fault really struck
    assert ra["injected"] == rb["injected"]
    assert host_a == host_b
    assert sim_a == sim_b
    assert (ra["state"], ra["stats"]) == (rb["state"], rb["stats"])


def test_exchange_ports_pass_frames_both_ways_in_order_and_count_them():
    ex = Exchange()
    a, b = encode("EStop", reason=1), Frame(0x123, b"\x01")
    ex.host.send([a, b])
    ex.sim.send([b])
    assert ex.sim.recv_all() == [a, b] and ex.sim.recv_all() == []
    assert ex.host.recv_all() == [b]
    ex.host.send([a, b, a])
    assert ex.sim.recv_all(limit=2) == [a, b] and ex.sim.recv_all() == [a]
    assert (ex.host.tx_frames, ex.sim.rx_frames, ex.sim.tx_frames, ex.host.rx_frames) == (5, 5, 1, 1)


def test_exchange_bus_is_a_python_can_bus_over_a_port():
    ex = Exchange()
    bus = ExchangeBus(ex.host)
    bus.send(can.Message(arbitration_id=0x101, data=b"\x02\x03", is_extended_id=False))
    bus.send(can.Message(arbitration_id=0x101, is_error_frame=True))  # no frame: the receiver ignores it
    assert ex.sim.recv_all() == [Frame(0x101, b"\x02\x03")]
    assert ex.sim.rx_ignored == 1
    ex.sim.send([Frame(0x281, b"\x00" * 8)])
    m = bus.recv(timeout=0.0)
    assert (m.arbitration_id, bytes(m.data), m.is_extended_id) == (0x281, b"\x00" * 8, False)
    assert bus.recv(timeout=0.0) is None
    bus.shutdown()
