"""Edge cases found in review: each one once crashed, misreported, or broke a latch."""

from __future__ import annotations

import math
import signal
import time

import pytest
import yaml

from firmware_protocol import Fault, NodeState, encode
from plc_ctrl.config import ConfigError, load_config, parse_config
from plc_ctrl.control.controller import Controller
from plc_ctrl.control.goals import MoveJoint, Reconfigure, Wait
from plc_ctrl.shell.session import Session, SessionOptions, run_lockstep
from plc_ctrl.sim import PlantFault, SimRobot

from tests.conftest import RealtimeDaemon, assert_angles_equal, config_path


def arm():
    return load_config(config_path("five_unit_arm.yaml"))


def test_start_with_a_half_tight_tendon_relocks_it():
    cfg = arm()
    session = Session(cfg, SessionOptions())
    node = session.sim.nodes[1]
    node.position_mm = node.target_mm = 3.0  # 20 N: engaged, but under lock_tension_min_n 30 N
    session.submit([MoveJoint("arm", 2, math.radians(36))])
    r = run_lockstep(session, 20.0)
    session.close()
    assert r["state"] == "STOPPED", r["fault"]
    assert r["joint_states"]["1"] == ["LOCKED", "FREE", "LOCKING", "LOCKED"]
    assert session.sim.nodes[1].tension_n == pytest.approx(40.0, abs=0.4)  # relocked at its lock tension


def test_a_clear_sent_before_a_fault_does_not_clear_it():
    cfg = arm()
    session = Session(cfg, SessionOptions())
    c = session.controller
    for k in range(100):
        session.tick(k * cfg.period_s)
    assert c.state == "IDLE"
    c.request_clear_faults()  # nothing to clear yet
    session.tick(100 * cfg.period_s)
    c.request_estop()
    for k in range(101, 200):
        session.tick(k * cfg.period_s)
    session.close()
    assert c.state == "FAULT"  # still latched


def test_a_reading_above_the_tension_limit_does_not_crash_the_move():
    cfg = arm()
    session = Session(cfg, SessionOptions())
    session.sim.inject(PlantFault("sensor_bias", start_s=0.0, node=2, signal="position_mm", value=1.2))
    session.submit([MoveJoint("arm", 2, math.radians(36))])
    r = run_lockstep(session, 20.0)
    session.close()
    # a reading 1.2 mm off the commanded hold: the actuator does not follow → a clean fault
    # before anything moves (never an internal error), and that group's joint is not trusted
    assert r["state"] == "FAULT" and "internal error" not in str(r["fault"])
    assert "tendon 'j2': actuator at" in r["fault"] and "stuck actuator" in r["fault"]
    assert r["uncertain_joints"] == [2]
    assert_angles_equal(r["q_deg_true"], [0, 0, 0, 0, 0])


def test_stop_between_moves_aborts_the_goal_and_says_so():
    cfg = arm()
    session = Session(cfg, SessionOptions())
    c = session.controller
    session.submit([Reconfigure("arm", tuple(math.radians(q) for q in (36, 72, 108, 0, 0))), Wait(1.0)])
    k = 0
    while c.q_deg()["arm"][1] != pytest.approx(72.0) or c.joints[("arm", 2)].state != "LOCKED":
        session.tick(k * cfg.period_s)
        k += 1
    c.request_stop()
    while c.state != "STOPPED":
        session.tick(k * cfg.period_s)
        k += 1
    r = session.summary()
    session.close()
    assert r["goals_done"] == 0 and r["goals_aborted"] == 2
    assert_angles_equal(r["q_deg_estimated"], [36, 72, 0, 0, 0])
    assert r["all_locked"]


def test_stop_ends_a_wait_at_once():
    cfg = arm()
    session = Session(cfg, SessionOptions())
    c = session.controller
    session.submit([Wait(30.0)])
    k = 0
    for k in range(200):
        session.tick(k * cfg.period_s)
    c.request_stop()
    session.tick((k + 1) * cfg.period_s)
    assert c.goals_aborted == 1 and c.top_state in ("IDLE", "STOPPING")  # the wait ended at once
    # then the nodes are disabled, and the stop ends when every heartbeat says PRE_OPERATIONAL
    for j in range(2, 60):
        session.tick((k + j) * cfg.period_s)
    session.close()
    assert c.state == "STOPPED" and c.goals_aborted == 1
    assert all(n.state.name == "PRE_OPERATIONAL" for n in c.nodes.values())


def test_heartbeat_with_an_unknown_state_does_not_keep_a_node_alive():
    cfg = arm()
    c = Controller(cfg)
    good = encode("Heartbeat", 1, state=2, fault_bits=0, protocol_major=1, protocol_minor=0, node_kind=1, counter=0)
    bad = encode("Heartbeat", 1, state=9, fault_bits=0, protocol_major=1, protocol_minor=0, node_kind=1, counter=1)
    c.step(0.0, [good])
    assert c.nodes[1].last_heartbeat_s == 0.0
    c.step(0.1, [bad])
    assert c.nodes[1].last_heartbeat_s == 0.0 and c.stats["protocol_errors"] == 1


def test_node_refuses_a_bad_mode_and_ignores_repeated_counters():
    cfg = arm()
    sim = SimRobot(cfg)
    node = sim.nodes[1]
    node.state = NodeState.OPERATIONAL
    node._last_setpoint_s = 0.0
    sp = encode("TendonSetpoint", 1, position_mm=4.0, mode=1, counter=7, tension_n=0.0)
    sim.receive([sp], 0.01)
    sim.receive([sp, sp], 0.05)  # the same frame again: no fresh setpoint
    assert node.setpoints_seen == 1 and node._last_setpoint_s == 0.01
    sim.step(0.0)
    sim.step(0.12)  # 0.11 s since the last fresh setpoint > 0.1 s watchdog
    assert node.faults & Fault.WATCHDOG
    other = sim.nodes[2]
    other.state = NodeState.OPERATIONAL
    sim.receive([encode("TendonSetpoint", 2, position_mm=4.0, mode=7, counter=1, tension_n=0.0)], 0.2)
    assert other.state == NodeState.FAULT and other.faults & Fault.BAD_SETPOINT


def test_config_refuses_a_shaft_lag_beyond_a_quarter_tooth():
    d = yaml.safe_load(config_path("five_unit_arm.yaml").read_text())
    d["chains"][0]["unit_defaults"]["teeth"] = 72  # 5° a tooth
    d["chains"][0]["shaft"]["friction_nmm"] = 150  # lag 150 / 2000 rad = 4.3°
    with pytest.raises(ConfigError, match=r"robot.yaml: chains\[0\].shaft: the free joint lags the motor 4.30°"):
        parse_config(d, "robot.yaml")


@pytest.mark.slow
def test_realtime_daemon_at_1khz_still_answers_sigterm(tmp_path):
    d = yaml.safe_load(config_path("bench_single_unit.yaml").read_text())
    d["control_rate_hz"] = 1000
    cfg_path = tmp_path / "fast.yaml"
    cfg_path.write_text(yaml.safe_dump(d))
    daemon = RealtimeDaemon(tmp_path, "--config", str(cfg_path))
    daemon.wait_for('"event": "ready"')
    time.sleep(0.5)
    daemon.signal(signal.SIGTERM)
    r = daemon.finish(timeout_s=20)
    assert r["state"] == "STOPPED" and r["all_locked"]
    assert r["loop"]["period_ms"] == 1.0


def _prefaulted_session(clear: bool):
    cfg = arm()
    session = Session(cfg, SessionOptions(clear_node_faults_at_start=clear))
    node = session.sim.nodes[3]
    node.state = NodeState.FAULT  # latched before plcd started (say, a watchdog when the last host died)
    node.faults = Fault.WATCHDOG
    return session


def test_node_in_fault_from_before_is_not_cleared_without_being_asked():
    session = _prefaulted_session(clear=False)
    r = run_lockstep(session, 10.0)
    session.close()
    assert r["state"] == "FAULT"
    assert ("node 3 (j3) is in FAULT with faults ['WATCHDOG'] from before: check it, then start plcd "
            "with --clear-faults") in r["fault"]


def test_clear_faults_at_start_clears_and_connects():
    session = _prefaulted_session(clear=True)
    session.submit([MoveJoint("arm", 3, math.radians(36))])
    r = run_lockstep(session, 10.0)
    session.close()
    assert r["state"] == "STOPPED", r["fault"]
    assert_angles_equal(r["q_deg_true"], [0, 0, 36, 0, 0])


@pytest.mark.slow
def test_realtime_daemon_holds_on_a_fault_and_sigusr1_clears_it(tmp_path):
    scenario = tmp_path / "dropout.yaml"
    scenario.write_text("description: node 2 silent\nbus:\n  - {kind: silence, node: 2, start_s: 1.0, end_s: 1.3}\n")
    daemon = RealtimeDaemon(tmp_path, "--config", str(config_path("five_unit_arm.yaml")), "--scenario", str(scenario))
    daemon.wait_for('"event": "fault"')
    time.sleep(0.5)  # the node is back; the fault stays latched
    daemon.signal(signal.SIGUSR1)
    daemon.wait_for('"event": "clear_faults"')
    daemon.wait_for('"event": "ready"', count=2)
    daemon.signal(signal.SIGTERM)
    r = daemon.finish(timeout_s=20)
    assert r["state"] == "STOPPED" and r["all_locked"]
    states = r["robot_states"]
    i = states.index("FAULT")
    assert states[i:i + 6] == ["FAULT", "CONNECTING", "CONFIGURING", "ENABLING", "PREPARING", "IDLE"]


def _operational_node(cfg, node_id):
    sim = SimRobot(cfg)
    node = sim.nodes[node_id]
    node.state = NodeState.OPERATIONAL
    node._last_setpoint_s = 0.0
    return sim, node


def test_node_ignores_a_late_copy_of_an_older_setpoint():
    sim, node = _operational_node(arm(), 1)
    for t, counter, pos in ((0.01, 10, 4.1), (0.02, 11, 4.2), (0.03, 10, 4.0)):  # the last is an old frame
        sim.receive([encode("TendonSetpoint", 1, position_mm=pos, mode=1, counter=counter, tension_n=0.0)], t)
    assert node.target_mm == pytest.approx(4.2)
    assert node.setpoints_seen == 2
    sim.receive([encode("TendonSetpoint", 1, position_mm=4.3, mode=1, counter=(11 + 100) & 0xFF, tension_n=0.0)],
                0.04)
    assert node.target_mm == pytest.approx(4.3)  # counters wrap: 111 is newer than 11


def test_an_expired_watchdog_cannot_be_fed_late():
    sim, node = _operational_node(arm(), 1)
    sim.receive([encode("TendonSetpoint", 1, position_mm=4.0, mode=1, counter=1, tension_n=0.0)], 0.004)
    sim.receive([encode("TendonSetpoint", 1, position_mm=4.0, mode=1, counter=2, tension_n=0.0)], 0.5)  # 0.1 s watchdog
    assert node.state == NodeState.FAULT and node.faults & Fault.WATCHDOG


def test_status_frames_encode_whatever_the_sensor_says():
    cfg = arm()
    session = Session(cfg, SessionOptions())
    session.sim.inject(PlantFault("sensor_bias", start_s=0.5, node=1, signal="position_mm", value=9000.0))
    session.sim.inject(PlantFault("sensor_bias", start_s=0.5, node=16, signal="angle_rad", value=30000.0))
    session.submit([Wait(1.0)])
    r = run_lockstep(session, 5.0)  # the readings saturate at the frame's range; no exception
    session.close()
    assert r["sim_s"] > 0.5 and "internal error" not in str(r["fault"])
    assert r["state"] == "FAULT"  # an actuator 8 m from its command is not followed: a clean fault
    assert session.controller.nodes[1].status["position_mm"] == pytest.approx(8388.607)


def test_config_holds_limits_to_what_the_nodes_accept():
    d = yaml.safe_load(config_path("gripper.yaml").read_text())
    d["chains"][0]["tendon_groups"][0]["max_speed_mm_s"] = 80  # 1.5 × 80 = 120 > the node's 100
    with pytest.raises(ConfigError, match=r"tendon_groups\[0\].max_speed_mm_s: must be in \[0.01, 66.666\], got 80"):
        parse_config(d, "robot.yaml")
    d = yaml.safe_load(config_path("gripper.yaml").read_text())
    d["chains"][0]["tendon_groups"][0]["released_position_mm"] = -8
    with pytest.raises(ConfigError, match=r"tendon_groups\[0\].released_position_mm: must be in \[-5, 50\], got -8"):
        parse_config(d, "robot.yaml")


def test_time_delayed_parameter_requests_still_configure():
    from plc_ctrl.sim.faultbus import Delay, by_message
    from plc_ctrl.sim.scenario import Scenario

    cfg = arm()
    scenario = Scenario("d", "", 0, (Delay(match=by_message("ParamRequest"), seconds=0.02, direction="tx"),), (), (), ())
    session = Session(cfg, SessionOptions(scenario=scenario))
    r = run_lockstep(session, 10.0)
    session.close()
    assert r["state"] == "STOPPED", r["fault"]
    assert r["injected"]["delayed"] == 18  # three limits for each of six nodes, each 20 ms late
