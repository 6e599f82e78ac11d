"""``screw``: a torque-limited drive of one joint through the shaft, seated at the seat torque,
relocked on a tooth; the locked joints hold the reaction (tooth-flank model) or the drive stops."""

from __future__ import annotations

import dataclasses
import json
import math

import pytest

from plc_ctrl.shell import daemon
from plc_ctrl.config import load_config
from plc_ctrl.sim.scenario import parse_scenario
from plc_ctrl.control.tasks import TaskError, parse_task

from tests.conftest import CONFIG_DIR, assert_angles_equal, config_path, lockstep

SEAT_NMM = 150.0


def screw_step(**kw):
    step = {"chain": "pipe", "joint": 16, "direction": "tighten", "max_turns": 2, "seat_torque_nmm": SEAT_NMM}
    step.update(kw)
    return {"screw": step}


def scenario(seat_after_deg=180, plant=()):
    return parse_scenario({"description": "t", "screws": [
        {"chain": "pipe", "joint": 16, "run_torque_nmm": 10, "seat_after_deg": seat_after_deg,
         "seat_stiffness_nmm_per_rad": 300}], "plant": list(plant)}, "s.yaml")


def curled(cfg):
    """The pipe robot with its rear curled into a ring (every joint at 0°) instead of straight:
    rear joints whose axes point back against the screw's carry up to twice its torque."""
    chain = dataclasses.replace(cfg.chains[0], initial_q_rad=(0.0,) * cfg.chains[0].n_joints)
    return dataclasses.replace(cfg, chains=(chain,))


def run(steps, sc, *, before=None, shape=None):
    cfg = load_config(config_path("pipe_robot.yaml"))
    cfg = shape(cfg) if shape else cfg
    t = parse_task({"name": "t", "steps": steps}, cfg, "t.yaml")
    torque = []

    def watch(session, now_s, frames):
        if before is not None and not torque:
            before(session.sim.chains["pipe"])
        torque.append(session.sim.chains["pipe"].shaft.torque_nmm)

    r, session, chk = lockstep(cfg, t.goals, hooks=[watch], scenario=sc)
    return r, session.sim.chains["pipe"], torque, chk


@pytest.mark.slow
def test_the_shipped_screw_task_seats_and_relocks_with_the_estimate_right(capsys):
    rc = daemon.main(["--config", str(config_path("pipe_robot.yaml")), "--sim", "--json",
                      "--scenario", str(CONFIG_DIR / "scenarios" / "pipe_screw.yaml"),
                      "--run", str(CONFIG_DIR / "tasks" / "pipe_screw.yaml")])
    r = json.loads(capsys.readouterr().out)
    assert rc == 0 and r["state"] == "STOPPED", r["fault"]
    g = r["goals"][0]
    assert g["kind"] == "screw" and g["outcome"] == "done" and g["seated"] is True
    assert SEAT_NMM <= g["torque_reached_nmm"] <= g["drive_limit_nmm"] == math.floor(1.05 * SEAT_NMM + 2)
    assert 0.5 < g["turns"] < 0.7  # free for half a turn, then seated within 0.2 s of the seat torque
    assert "EXECUTING_SCREW_DRIVE" in r["robot_states"] and "EXECUTING_SCREW_LOCK" in r["robot_states"]
    assert r["uncertain_joints"] == []
    assert_angles_equal(r["q_deg_estimated"], r["q_deg_true"])
    # relocked at or behind where it seated: half a turn on from its start (180°), on a tooth
    assert r["q_deg_true"][15] % 360.0 == pytest.approx(0.0, abs=1e-6)


@pytest.mark.slow
def test_the_drive_never_exceeds_its_cap_and_the_node_limit_is_untouched():
    r, plant, torque, chk = run([screw_step()], scenario())
    assert r["state"] == "STOPPED" and r["goals"][0]["seated"]
    cap = math.floor(1.05 * SEAT_NMM + 2.0)
    assert max(torque) <= cap + 1e-6
    assert plant.shaft.torque_limit_nmm == load_config(config_path("pipe_robot.yaml")).chain(None).shaft.torque_limit_nmm
    assert plant.shaft.drive_limit_nmm is None  # the cap ended with the drive
    assert plant.slip_events == [] and chk.known_checks > 0
    # the screw stays tightened to its seat: it was not turned on past it by the relock
    seat = plant.screws[16]
    wound = seat.seat_stiffness_nmm_per_rad * (plant.screw_turned_rad[16] - seat.seat_after_rad)
    assert 0.0 < wound <= cap


@pytest.mark.slow
def test_a_screw_that_does_not_seat_in_max_turns_fails_and_relocks_on_the_nearest_tooth():
    r, plant, torque, _ = run([screw_step(max_turns=1)], scenario(seat_after_deg=720))
    g = r["goals"][0]
    assert r["state"] == "STOPPED" and g["outcome"] == "failed" and g["seated"] is False
    assert g["error"] == ("chain 'pipe' joint 16: not seated after 1 turns (torque reached "
                          f"{g['torque_reached_nmm']:.0f} N·mm of 150)")
    assert g["torque_reached_nmm"] < SEAT_NMM
    assert abs(g["turns"] - 1.0) < 0.05
    assert r["uncertain_joints"] == []
    assert_angles_equal(r["q_deg_estimated"], r["q_deg_true"])
    assert r["q_deg_true"][15] % 36.0 == pytest.approx(0.0, abs=1e-6) or r["q_deg_true"][15] % 36.0 == pytest.approx(36.0)


@pytest.mark.slow
def test_loosening_a_seated_screw_backs_it_out_by_max_turns():
    def seated(plant):
        plant.screw_turned_rad[16] = math.pi + 0.4  # tightened before the run
    r, plant, torque, _ = run([screw_step(direction="loosen", max_turns=1)], scenario(), before=seated)
    g = r["goals"][0]
    assert r["state"] == "STOPPED" and g["outcome"] == "done", g
    assert plant.screw_turned_rad[16] == pytest.approx(math.pi + 0.4 - 2 * math.pi, abs=0.1)
    assert min(torque) >= -math.floor(1.05 * SEAT_NMM + 2.0) - 1e-6
    assert_angles_equal(r["q_deg_estimated"], r["q_deg_true"])


def test_loosening_a_jammed_screw_is_stuck_and_fails_with_the_joint_known():
    jam = {"kind": "jammed_joint", "chain": "pipe", "joint": 16}
    r, plant, torque, _ = run([screw_step(direction="loosen", max_turns=1)], scenario(plant=[jam]))
    g = r["goals"][0]
    assert g["outcome"] == "failed" and "the screw is stuck: the torque held at" in g["error"]
    assert r["state"] == "STOPPED" and r["uncertain_joints"] == []
    assert_angles_equal(r["q_deg_estimated"], r["q_deg_true"])


@pytest.mark.slow
def test_worn_rear_teeth_lift_under_the_reaction_the_drive_stops_and_the_goal_fails():
    """The rear curled so joint 10's axis points back against the screw's (it carries ~2 τ); the
    controller's model says its teeth hold that, but they are worn to half (the plant knows, the
    model does not). The rings climb their flanks, the tendon watch sees the rise, the drive stops
    before a crest is passed: the goal fails and no estimate is wrong. (On the straight robot the
    reaction about a rear joint is at most ~0.5 τ, and the shaft's own give takes a climb up: no
    slip is possible there at the drive's cap.)"""
    worn = {"kind": "worn_teeth", "chain": "pipe", "joint": 10, "value": 0.5}
    r, plant, torque, chk = run([screw_step()], scenario(plant=[worn]), shape=curled)
    g = r["goals"][0]
    assert r["state"] == "STOPPED" and g["outcome"] == "failed" and g["slipped_group"] == "rear"
    assert g["error"].startswith("chain 'pipe': the screw's reaction lifted the teeth of group 'rear' at ")
    assert g["seated"] is False and g["torque_reached_nmm"] < SEAT_NMM
    assert max(plant.flank_lift_mm) == 0.0  # dropped back once the drive eased off
    assert plant.slip_events == []
    assert_angles_equal(r["q_deg_estimated"], r["q_deg_true"])
    # with sound teeth the same screw holds: the difference is the wear alone
    r2, plant2, _, _ = run([screw_step()], scenario(), shape=curled)
    assert r2["goals"][0]["seated"] and plant2.slip_events == []


def test_the_dry_run_refuses_a_reaction_the_rear_tension_cannot_hold_saying_what_would():
    """After the rear has been slack its joints are uncertain: the check takes the worst case for
    every rear joint (its axis against the screw's: 2 × 159 − 20 N·mm), which 35 N cannot hold."""
    cfg = load_config(config_path("pipe_robot.yaml"))
    slack = {"stiffness": {"groups": ["rear"], "tension_n": "slack"}}
    with pytest.raises(TaskError, match=r"^t\.yaml: steps\[2\]\.screw: chain 'pipe': the screw's reaction at 159 "
                                        r"N·mm would slip joint \d+ \(group 'rear'\): 298 N·mm about its axis \(an "
                                        r"uncertain joint lies between: the worst case, its axis against the screw's\) "
                                        r"× safety 1\.25 against the 336 N·mm its teeth hold at 35 N; 38\.9 N would "
                                        r"hold it$"):
        parse_task({"name": "t", "steps": [slack, {"stiffness": {"groups": ["rear"], "tension_n": 35}}, screw_step()]},
                   cfg, "t.yaml")
    with pytest.raises(TaskError, match=r"group 'rear' is soft \(15 N < its lock_tension_min_n 35 N\): stiffen it first"):
        parse_task({"name": "t", "steps": [{"stiffness": {"groups": ["rear"], "tension_n": "soft"}}, screw_step()]},
                   cfg, "t.yaml")
    t = parse_task({"name": "t", "steps": [slack, {"stiffness": {"groups": ["rear"], "tension_n": "firm"}}, screw_step()]},
                   cfg, "t.yaml")
    assert t.plan[2].screw["drive_limit_nmm"] == 159.0


@pytest.mark.parametrize("change, message", [
    ({"joint": 5}, "steps[0].screw: chain 'pipe' joint 5 is in tendon group 'rear' with joints [1, 2, 3, 4, 5, 6, 7, 8, "
                   "9, 10, 11, 12, 13]: they free together, so it cannot be driven on its own"),
    ({"direction": "tight"}, "steps[0].screw.direction: unknown direction 'tight' (known: tighten, loosen)"),
    ({"max_turns": 0}, "steps[0].screw.max_turns: must be in (0, 50], got 0"),
    ({"seat_torque_nmm": 5000}, "steps[0].screw.seat_torque_nmm: 5000 N·mm is above the shaft torque_limit_nmm of "
                                "chain 'pipe' (300): the drive never exceeds its configured limit"),
    ({"seat_torque_nmm": 30}, "steps[0].screw.seat_torque_nmm: 30 N·mm is within twice the shaft's friction (20 N·mm): "
                              "a joint turning stiffly would read as seated"),
    ({"joint": 17}, "steps[0].screw.joint: must be in [1, 16], got 17"),
])
def test_bad_screw_steps_get_one_line_naming_the_key(change, message):
    cfg = load_config(config_path("pipe_robot.yaml"))
    with pytest.raises(TaskError) as e:
        parse_task({"name": "t", "steps": [screw_step(**change)]}, cfg, "t.yaml")
    assert str(e.value) == f"t.yaml: {message}"
