"""Loads on the plant: the lever model per locked joint, tendon stretch, reseating, slip, screws;
and scenario files: "this fault at this time → the system does this"."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from firmware_protocol import Fault
from plc_ctrl.shell import daemon
from plc_ctrl.config import ConfigError, load_config
from plc_ctrl.control.goals import MoveJoint
from plc_ctrl.model.stiffness import joint_loosening_thresholds_n
from plc_ctrl.shell.session import Session, SessionOptions, run_lockstep
from plc_ctrl.sim.loads import ExternalLoad, Screw
from plc_ctrl.sim.scenario import load_scenario, parse_scenario

from tests.conftest import enabled_sim, CONFIG_DIR, assert_angles_equal, config_path

SCENARIOS = CONFIG_DIR / "scenarios"


def run_sim(sim, t0_s, t1_s, dt_s):
    k0, k1 = int(round(t0_s / dt_s)), int(round(t1_s / dt_s))
    for k in range(k0, k1):
        sim.step(k * dt_s)


def arm_sim_with(load):
    cfg = load_config(config_path("five_unit_arm.yaml"))
    sim = enabled_sim(cfg)
    sim.chains["arm"].loads.append(load)
    return cfg, sim


def test_load_below_every_threshold_changes_nothing():
    cfg, sim = arm_sim_with(ExternalLoad("arm", (0.0, 0.0, -4.0)))
    g = sim.chains["arm"].geometry
    th = joint_loosening_thresholds_n(g, np.zeros(5), 40.0, direction=(0, 0, -1))
    assert th.min() > 4.0  # the lever model says: firm
    run_sim(sim, 0.0, 0.5, cfg.period_s)
    chain = sim.chains["arm"]
    assert np.all(chain.load_state.opening_rad == 0.0)
    assert [round(chain.tendons[g.name].tension_n, 6) for g in cfg.chain(None).groups] == [40.0] * 5


def test_overload_opens_the_proximal_joints_and_stretches_their_tendons():
    cfg, sim = arm_sim_with(ExternalLoad("arm", (0.0, 0.0, -10.0), ((0.0, 1.0), (0.5, 1.0))))
    g = sim.chains["arm"].geometry
    th = joint_loosening_thresholds_n(g, np.zeros(5), 40.0, direction=(0, 0, -1))
    opens = th < 10.0
    assert opens.tolist() == [True, True, True, True, False]
    run_sim(sim, 0.0, 0.4, cfg.period_s)
    chain = sim.chains["arm"]
    assert (chain.load_state.opening_rad > 0).tolist() == opens.tolist()
    tensions = [chain.tendons[gr.name].tension_n for gr in cfg.chain(None).groups]
    assert all(t > 45.0 for t in tensions[:3]) and 40.0 < tensions[3] < 41.0 and tensions[4] == 40.0
    # joints 1-3 tip far enough to lift their rings clear of the teeth; joint 4 barely opens
    assert chain.engaged.tolist() == [False, False, False, True, True]
    # the load goes: the teeth reseat on the tooth they left (no moment about the axes: no slip)
    run_sim(sim, 0.4, 1.0, cfg.period_s)
    assert chain.engaged.all() and chain.slip_events == []
    assert np.allclose(chain.q_rad, 0.0)
    assert [chain.tendons[gr.name].tension_n for gr in cfg.chain(None).groups] == pytest.approx([40.0] * 5)


def test_a_twisting_overload_slips_teeth_and_they_reseat_away():
    cfg, sim = arm_sim_with(ExternalLoad("arm", (0.0, -10.0, -10.0), ((0.0, 1.0), (0.5, 1.0))))
    run_sim(sim, 0.0, 1.0, cfg.period_s)
    chain = sim.chains["arm"]
    assert chain.engaged.all()
    assert chain.slip_events, "a moment about a lifted joint's axis must turn it"
    for t, joint, teeth in chain.slip_events:
        assert 0.0 < t <= 1.0 and teeth != 0
        k = chain.q_rad[joint - 1] / chain.tooth_rad
        assert abs(k - round(k)) < 1e-9  # reseated on a tooth
    assert not np.allclose(chain.q_rad[:3], 0.0)


def _run_logged(session, goals, max_s=10.0):
    log = []
    orig = session._handle_events
    session._handle_events = lambda evs: (log.extend(evs), orig(evs))
    session.submit(goals)
    r = run_lockstep(session, max_s)
    session.close()
    return r, log


@pytest.mark.slow
def test_host_reports_rings_tipping_while_the_chain_is_still():
    """The detective model: a locked tendon's tension above what its position explains is a ring
    tipped open; a lift of a tooth height or more means its teeth may have let go."""
    from plc_ctrl.control.goals import Wait

    cfg = load_config(config_path("five_unit_arm.yaml"))
    session = Session(cfg, SessionOptions())
    session.sim.chains["arm"].loads.append(ExternalLoad("arm", (0.0, 0.0, -10.0), ((0.5, 0.0), (0.6, 1.0), (1.5, 1.0), (1.6, 0.0))))
    r, log = _run_logged(session, [Wait(2.5)])
    assert r["state"] == "STOPPED" and r["goals_done"] == 1
    tipping = [e for e in log if e["event"] == "ring_tipping"]
    assert {e["group"] for e in tipping} == {"j1", "j2", "j3"}  # the joints the lever model opens
    assert all(e["rise_n"] > cfg.safety.tipping_deadband_n and e["moment_nmm"] > 480.0 for e in tipping)
    skipped = {e["group"] for e in log if e["event"] == "teeth_may_have_skipped"}
    assert skipped == {"j1", "j2", "j3"}  # lifted past the tooth height: they may have turned
    assert {e["group"] for e in log if e["event"] == "ring_tipping_cleared"} == {"j1", "j2", "j3"}
    assert r["stats"]["overloads"] == 3
    # honest, never wrong: the joints that may have moved are uncertain, the others are right
    assert r["uncertain_joints"] == [1, 2, 3]
    assert all(r["uncertain_reasons"][str(j)].startswith("teeth may have skipped") for j in (1, 2, 3))
    assert_angles_equal(r["q_deg_estimated"][3:], r["q_deg_true"][3:])


def test_tipping_of_another_group_during_a_move_faults_and_holds():
    cfg = load_config(config_path("five_unit_arm.yaml"))
    session = Session(cfg, SessionOptions())
    session.sim.chains["arm"].loads.append(ExternalLoad("arm", (0.0, 0.0, -10.0), ((0.5, 0.0), (0.6, 1.0), (9.0, 1.0))))
    r, log = _run_logged(session, [MoveJoint("arm", 5, math.radians(144))])
    assert r["state"] == "FAULT"
    assert "ring tipping while joint 5 is free" in r["fault"]
    assert r["goals_failed"] == 1
    assert 5 in r["uncertain_joints"]  # it was turning when the fault held it


def test_a_tipping_group_blocks_the_next_move():
    cfg = load_config(config_path("five_unit_arm.yaml"))
    session = Session(cfg, SessionOptions())
    session.sim.chains["arm"].loads.append(ExternalLoad("arm", (0.0, 0.0, -10.0)))
    session.submit([MoveJoint("arm", 5, math.radians(36))])
    r = run_lockstep(session, 10.0)
    session.close()
    assert r["state"] == "FAULT"
    assert "cannot move joint 5: group 'j1' has a ring tipping under a load" in r["fault"]
    assert r["sim"]["ambiguous_shaft_moves"] == 0  # it never turned the shaft with two joints free
    assert r["uncertain_joints"] == [1, 2, 3] and r["q_deg_true"][3:] == r["q_deg_estimated"][3:]


@pytest.mark.slow
def test_a_plain_move_into_a_seated_screw_stalls_the_shaft_and_the_locked_teeth_hold():
    """move_joint knows nothing of screws: it drives at the shaft's full torque. Past the seat the
    shaft stalls at its limit (STALL); on the straight pipe robot the reaction about each locked
    joint is at most about half the shaft's torque, far below what its teeth hold: no ring slips."""
    cfg = load_config(config_path("pipe_robot.yaml"))
    session = Session(cfg, SessionOptions())
    plant = session.sim.chains["pipe"]
    plant.screws[16] = Screw("pipe", 16, run_torque_nmm=10.0, seat_after_rad=math.pi,
                             seat_stiffness_nmm_per_rad=300.0)
    torques = []
    session.hooks.append(lambda s, t, f: torques.append(s.sim.chains["pipe"].shaft.torque_nmm))
    session.submit([MoveJoint("pipe", 16, math.radians(q)) for q in (324, 108, 252, 36, 180)])
    r = run_lockstep(session, 60.0)
    session.close()
    assert r["state"] == "FAULT" and "STALL" in r["fault"]
    assert plant.shaft.faults & Fault.STALL
    assert max(torques) == pytest.approx(cfg.chain(None).shaft.torque_limit_nmm)
    assert plant.slip_events == []
    # it seated after half a turn, then turned on until the torque reached the limit, no further
    limit_turn = math.pi + (300.0 - 20.0 - 10.0) / 300.0
    assert plant.screw_turned_rad[16] == pytest.approx(limit_turn, abs=0.02)
    est, true = np.array(r["q_deg_estimated"]), np.array(r["q_deg_true"])
    known = [j for j in range(len(est)) if j + 1 not in r["uncertain_joints"]]
    assert known == list(range(15)) and np.allclose(est[known], true[known], atol=1.0)


# -- scenario files ---------------------------------------------------------------------------

@pytest.mark.parametrize("path", sorted(SCENARIOS.glob("*.yaml")), ids=lambda p: p.name)
def test_shipped_scenarios_parse(path):
    s = load_scenario(path)
    assert s.description


def _plcd_json(capsys, *argv):
    rc = daemon.main(list(argv) + ["--json"])
    return rc, json.loads(capsys.readouterr().out)


def test_scenario_node_dropout_latches_fault_naming_the_node(capsys):
    rc, r = _plcd_json(capsys, "--config", str(config_path("five_unit_arm.yaml")), "--sim",
                       "--run", str(CONFIG_DIR / "tasks" / "arm_reconfigure.yaml"),
                       "--scenario", str(SCENARIOS / "rear_node_dropout.yaml"))
    assert rc == 1
    assert r["state"] == "FAULT" and r["fault"].startswith("node 2 (j2): telemetry stale")
    assert r["injected"]["silenced"] > 0


@pytest.mark.slow
def test_scenario_gripper_bottle_reports_tipping(capsys):
    rc, r = _plcd_json(capsys, "--config", str(config_path("gripper.yaml")), "--sim",
                       "--run", str(CONFIG_DIR / "tasks" / "gripper_fingertip.yaml"),
                       "--scenario", str(SCENARIOS / "gripper_bottle.yaml"))
    assert rc == 0 and r["state"] == "STOPPED"
    assert r["stats"]["overloads"] >= 2  # a proximal ring of each finger
    assert r["sim_s"] >= 4.0  # the scenario's duration, not just the task's
    for chain in ("left", "right"):  # tipped, not lifted clear: every estimate stays known and right
        assert r["uncertain_joints"][chain] == []
        assert_angles_equal(r["q_deg_estimated"][chain], r["q_deg_true"][chain])


@pytest.mark.slow
def test_scenario_pipe_wall_push_below_threshold_stays_firm(capsys):
    rc, r = _plcd_json(capsys, "--config", str(config_path("pipe_robot.yaml")), "--sim",
                       "--run", str(CONFIG_DIR / "tasks" / "pipe_front.yaml"),
                       "--scenario", str(SCENARIOS / "pipe_wall_push.yaml"))
    assert rc == 0 and r["stats"]["overloads"] == 0
    assert_angles_equal(r["q_deg_true"], [0.0, 180.0] * 7 + [0.0, 108.0])


def test_scenario_errors_name_file_and_key(tmp_path, capsys):
    bad = tmp_path / "s.yaml"
    bad.write_text("loads:\n  - {chain: arm, force_n: [0, 0], profile: [[0, 1]]}\n")
    with pytest.raises(ConfigError, match=r"s.yaml: loads\[0\].force_n: must be three numbers"):
        load_scenario(bad)
    bad.write_text("plant:\n  - {kind: tendon_snap, group: j9}\n")
    rc = daemon.main(["--config", str(config_path("five_unit_arm.yaml")), "--sim", "--scenario", str(bad)])
    assert rc == 2
    assert "s.yaml: plant[0].group: no tendon group 'j9'" in capsys.readouterr().err
    bad.write_text("bus:\n  - {kind: melt}\n")
    with pytest.raises(ConfigError, match=r"s.yaml: bus\[0\].kind: unknown fault kind 'melt'"):
        load_scenario(bad)
    bad.write_text("loads:\n  - {chain: arm, force_n: [0, 0, 1], unit: 9}\n")
    rc = daemon.main(["--config", str(config_path("five_unit_arm.yaml")), "--sim", "--scenario", str(bad)])
    assert rc == 2
    assert "loads[0].unit: chain 'arm' has units 1..5" in capsys.readouterr().err
    with pytest.raises(ConfigError, match=r"<scenario>: \(top level\): unknown key 'faults'"):
        parse_scenario({"faults": []})


def test_scenario_needs_sim(capsys):
    rc = daemon.main(["--config", str(config_path("five_unit_arm.yaml")), "--interface", "socketcan",
                      "--channel", "can0", "--scenario", str(SCENARIOS / "pipe_screw.yaml")])
    assert rc == 2
    assert "--scenario needs --sim" in capsys.readouterr().err
