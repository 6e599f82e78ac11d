"""The simulated plant and firmware: compliance, stall, and injected plant faults."""

from __future__ import annotations

import math

import numpy as np
import pytest

from firmware_protocol import Fault, NodeState
from plc_ctrl.config import ConfigError, _Reader, load_config
from plc_ctrl.control.goals import MoveJoint
from plc_ctrl.shell.session import Session, SessionOptions, run_lockstep
from plc_ctrl.sim import PlantFault, SimRobot
from plc_ctrl.sim.faults import parse_plant_fault

from tests.conftest import enabled_sim, InvariantChecker, assert_angles_equal, config_path


def arm():
    return load_config(config_path("five_unit_arm.yaml"))


def run_with_faults(cfg, goals, faults, max_sim_s=30.0, check=True, hooks=(), scenario=None):
    session = Session(cfg, SessionOptions(scenario=scenario))
    if check:
        session.hooks.append(InvariantChecker(cfg))
    session.hooks.extend(hooks)
    for f in faults:
        session.sim.inject(f)
    session.submit(goals)
    r = run_lockstep(session, max_sim_s)
    session.close()
    return r, session


def test_shaft_stalls_when_no_joint_is_free():
    cfg = arm()
    sim = enabled_sim(cfg)
    shaft = sim.chains["arm"].shaft
    shaft.target_rad = 1.0  # ask it to turn with every joint locked
    dt = cfg.period_s
    for k in range(1, 200):
        sim.step(k * dt)
    limit = cfg.chain(None).shaft.torque_limit_nmm
    k_s = cfg.chain(None).shaft.torsional_stiffness_nmm_per_rad
    assert shaft.torque_nmm == pytest.approx(limit)
    assert shaft.angle_rad == pytest.approx(limit / k_s)  # wound up, no further
    assert np.all(sim.chains["arm"].q_rad == 0.0)  # no joint turned
    assert shaft.state == NodeState.FAULT and shaft.faults & Fault.STALL


def test_free_joint_lags_the_motor_by_friction_over_stiffness():
    cfg = arm()
    sim = enabled_sim(cfg)
    chain = sim.chains["arm"]
    chain.tendons["j2"].target_mm = 0.0  # release joint 2
    dt = cfg.period_s
    k = 1
    for k in range(1, 100):
        sim.step(k * dt)
    assert chain.engaged.tolist() == [True, False, True, True, True]
    chain.shaft.target_rad = math.radians(30)
    for k in range(k + 1, k + 300):
        sim.step(k * dt)
    sc = cfg.chain(None).shaft
    lag = sc.friction_nmm / sc.torsional_stiffness_nmm_per_rad
    assert chain.shaft.angle_rad == pytest.approx(math.radians(30))
    assert chain.q_rad[1] == pytest.approx(math.radians(30) - lag)
    assert chain.shaft.torque_nmm == pytest.approx(sc.friction_nmm)
    # relocking cams it onto the nearest tooth (36°, since 30° - lag is nearer 36° than 0°)
    chain.tendons["j2"].target_mm = 4.0
    for k in range(k + 1, k + 200):
        sim.step(k * dt)
    assert chain.q_rad[1] == pytest.approx(math.radians(36))


def test_two_free_joints_the_sim_picks_the_proximal_one_and_records_it():
    cfg = arm()
    sim = enabled_sim(cfg)
    chain = sim.chains["arm"]
    chain.tendons["j2"].target_mm = 0.0
    chain.tendons["j4"].target_mm = 0.0
    dt = cfg.period_s
    for k in range(1, 100):
        sim.step(k * dt)
    chain.shaft.target_rad = math.radians(20)
    for k in range(100, 300):
        sim.step(k * dt)
    assert chain.q_rad[1] > math.radians(15) and chain.q_rad[3] == 0.0
    assert chain.ambiguous_events and chain.ambiguous_events[0][1:] == ((2, 4), 2)


def test_tendon_snap_while_locked_latches_fault_and_stops_the_shaft():
    """A tendon snapping mid-rotation frees a second joint: the plant breaks invariant 1 by itself.
    The controller must notice within two status samples and stop the shaft."""
    cfg = arm()
    fault_at = []

    def watch(session, now_s, frames_out):
        if session.controller.state == "FAULT" and not fault_at:
            fault_at.append(now_s)

    r, session = run_with_faults(cfg, [MoveJoint("arm", 1, math.radians(72))],
                                 [PlantFault("tendon_snap", start_s=0.8, group="j3")], check=False, hooks=[watch])
    assert r["state"] == "FAULT"
    assert "group 'j3': lost tension while locked" in r["fault"]
    assert session.sim.chains["arm"].engaged[2] == False  # noqa: E712 — it really is free
    # the tension falls over the next ticks; two status samples at 125 Hz, plus a tick, at most
    assert 0.8 < fault_at[0] <= 0.8 + 3 / cfg.bus.status_rate_hz + cfg.period_s
    assert session.sim.last_steps[0].motor_delta_rad == 0.0  # held


def test_single_tension_spike_is_not_a_fault():
    cfg = arm()
    r, _ = run_with_faults(cfg, [MoveJoint("arm", 1, math.radians(36))],
                           [PlantFault("sensor_spike", start_s=0.5, node=3, signal="tension_n", value=-40.0)])
    assert r["state"] == "STOPPED" and r["goals_failed"] == 0


def test_tension_bias_below_engage_is_a_fault():
    cfg = arm()
    r, _ = run_with_faults(cfg, [MoveJoint("arm", 1, math.radians(36))],
                           [PlantFault("sensor_bias", start_s=0.5, node=4, signal="tension_n", value=-35.0)])
    assert r["state"] == "FAULT" and "group 'j4': lost tension while locked" in r["fault"]


def test_stuck_actuator_is_caught_by_its_tracking_error():
    """The actuator does not follow the release ramp: its measured position departs from the
    command, a fault long before the release timeout, whatever its load cell says."""
    cfg = arm()
    r, _ = run_with_faults(cfg, [MoveJoint("arm", 2, math.radians(36))],
                           [PlantFault("stuck_actuator", start_s=0.0, node=2)])
    assert r["state"] == "FAULT"
    assert "tendon 'j2': actuator at 4.00 mm, commanded" in r["fault"] and "stuck actuator" in r["fault"]
    assert r["sim_s"] < 0.6  # the release began at ~0.2 s; its timeout would be seconds later
    assert_angles_equal(r["q_deg_true"], [0, 0, 0, 0, 0])
    assert r["uncertain_joints"] == [2]


@pytest.mark.slow
def test_jammed_joint_stalls_the_shaft_and_faults():
    cfg = arm()
    r, session = run_with_faults(cfg, [MoveJoint("arm", 5, math.radians(108))],
                                 [PlantFault("jammed_joint", start_s=0.0, chain="arm", joint=5)])
    assert r["state"] == "FAULT"
    shaft = session.sim.chains["arm"].shaft
    assert shaft.faults & Fault.STALL
    assert "STALL" in r["fault"]
    assert session.sim.chains["arm"].q_rad[4] == 0.0


def test_plant_fault_parsing_errors():
    def parse(d):
        return parse_plant_fault(_Reader("s.yaml", "plant[0]", d))

    assert parse({"kind": "tendon_snap", "group": "j1", "start_s": 1.0}) == PlantFault("tendon_snap", 1.0, group="j1")
    with pytest.raises(ConfigError, match=r"s.yaml: plant\[0\].kind: unknown plant fault 'melt'"):
        parse({"kind": "melt"})
    with pytest.raises(ConfigError, match=r"s.yaml: plant\[0\].signal: unknown signal 'volts'"):
        parse({"kind": "sensor_bias", "node": 1, "signal": "volts", "value": 1})
    with pytest.raises(ConfigError, match=r"plant\[0\].end_s: must be after start_s \(2\), got 1"):
        parse({"kind": "stuck_actuator", "node": 1, "start_s": 2, "end_s": 1})
    sim = SimRobot(arm())
    with pytest.raises(ConfigError, match=r"fault.group: no tendon group 'j9'"):
        sim.inject(PlantFault("tendon_snap", group="j9"))
    with pytest.raises(ConfigError, match=r"fault.signal: node 16 \(shaft\) has no 'tension_n'"):
        sim.inject(PlantFault("sensor_bias", node=16, signal="tension_n", value=1))


def _release_turn_lock(cfg, sim, joint, turn_rad):
    """Release a joint, turn the shaft by turn_rad, relock; returns the chain."""
    chain = sim.chains["arm"]
    name = f"j{joint}"
    dt = cfg.period_s
    k = 1
    chain.tendons[name].target_mm = 0.0
    for k in range(k, k + 100):
        sim.step(k * dt)
    chain.shaft.target_rad = chain.shaft.angle_rad + turn_rad
    for k in range(k + 1, k + 300):
        sim.step(k * dt)
    chain.tendons[name].target_mm = 4.0
    for k in range(k + 1, k + 200):
        sim.step(k * dt)
    return chain


def test_misaligned_ring_within_the_capture_window_cams_onto_the_nearest_tooth():
    cfg = arm()
    sim = enabled_sim(cfg)
    chain = _release_turn_lock(cfg, sim, 3, math.radians(-10))  # 10° off tooth 0, window 16.2°
    assert chain.engaged[2] and chain.q_rad[2] == pytest.approx(0.0, abs=1e-12)
    assert chain.perch_events == []


def test_ring_tip_on_tip_stays_perched_and_unmeshed():
    cfg = arm()
    sim = enabled_sim(cfg)
    sc = cfg.chain(None).shaft
    lag = sc.friction_nmm / sc.torsional_stiffness_nmm_per_rad
    chain = _release_turn_lock(cfg, sim, 3, math.radians(18) + lag)  # half a tooth: tip on tip
    assert not chain.engaged[2]
    assert chain.tendons["j3"].tension_n >= 30.0  # the tendon is tight all the same
    assert chain.perch_events and chain.perch_events[0][1] == 3
    assert abs(math.degrees(chain.perch_events[0][2])) > 16.2


def test_capture_window_config_is_checked():
    import yaml
    from plc_ctrl.config import parse_config

    d = yaml.safe_load(config_path("five_unit_arm.yaml").read_text())
    d["chains"][0]["units"][1] = {"capture_window_deg": 25}
    with pytest.raises(ConfigError, match=r"chains\[0\].units\[1\].capture_window_deg: must be in \(0, 18\], got 25"):
        parse_config(d, "robot.yaml")
    d["chains"][0]["units"][1] = {"capture_window_deg": 10}
    assert math.degrees(parse_config(d, "robot.yaml").chain(None).units[1].capture_window_rad) == pytest.approx(10)


def test_bus_off_on_the_host_trips_the_node_watchdogs_and_latches_a_fault():
    from plc_ctrl.sim.faultbus import BusOff
    from plc_ctrl.sim.scenario import Scenario

    cfg = arm()
    scenario = Scenario("bus_off", "", 0, (BusOff(start_s=1.0, end_s=1.3),), (), (), ())
    session = Session(cfg, SessionOptions(scenario=scenario))
    session.submit([MoveJoint("arm", 2, math.radians(72))])
    c = session.controller
    fault_at = None
    for k in range(int(1.4 / cfg.period_s)):  # the daemon keeps ticking through the outage
        session.tick(k * cfg.period_s)
        if fault_at is None and c.state == "FAULT":
            fault_at = k * cfg.period_s
    r = session.summary()
    session.close()
    assert r["state"] == "FAULT"
    assert "telemetry stale" in r["fault"] or "heartbeat late" in r["fault"]
    assert 1.0 < fault_at <= 1.0 + cfg.safety.telemetry_timeout_s + 2 / cfg.bus.status_rate_hz
    assert r["bus"]["tx_failures"] > 0
    # the nodes, cut off from setpoints, held by themselves and latched WATCHDOG
    assert all(n.faults & Fault.WATCHDOG for n in session.sim.nodes.values())
    assert all(n.state == NodeState.FAULT for n in session.sim.nodes.values())


def test_delayed_shaft_status_within_the_telemetry_timeout_is_tolerated():
    from plc_ctrl.sim.faultbus import Delay, by_message
    from plc_ctrl.sim.scenario import Scenario

    cfg = arm()
    scenario = Scenario("delay", "", 0, (Delay(match=by_message("ShaftStatus"), steps=5, direction="rx"),), (), (), ())
    r, _ = run_with_faults(cfg, [MoveJoint("arm", 4, math.radians(144))], [], scenario=scenario)
    assert r["state"] == "STOPPED" and r["goals_failed"] == 0, r["fault"]
    assert_angles_equal(r["q_deg_true"], [0, 0, 0, 144, 0])
    assert r["injected"]["delayed"] > 100


def test_duplicated_setpoints_change_nothing():
    from plc_ctrl.sim.faultbus import Duplicate
    from plc_ctrl.sim.scenario import Scenario

    cfg = arm()
    scenario = Scenario("dup", "", 0, (Duplicate(copies=2, direction="tx"),), (), (), ())
    r, _ = run_with_faults(cfg, [MoveJoint("arm", 1, math.radians(36))], [], scenario=scenario)
    assert r["state"] == "STOPPED"
    assert_angles_equal(r["q_deg_true"], [36, 0, 0, 0, 0])
