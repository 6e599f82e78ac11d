"""The F_th lever model inside the controller: declared loads checked before anything moves
(predictive), the least tension that holds a load (auto), the order of moves chosen so every
intermediate configuration holds, and the model functions underneath."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from plc_ctrl.commands import cli
from plc_ctrl.config import load_config
from plc_ctrl.control.goals import DeclaredLoad, MoveJoint, Reconfigure
from plc_ctrl.control.lever import required_tensions_n
from plc_ctrl.control.planner import choose_order
from plc_ctrl.control.tendon_watch import tension_rise_n
from plc_ctrl.control.planner import plan_reconfiguration
from plc_ctrl.model import ChainGeometry
from plc_ctrl.model.stiffness import load_moments_nmm, opening_lever_mm, ring_lift_mm
from plc_ctrl.sim.loads import ExternalLoad
from plc_ctrl.control.tasks import TaskError, parse_task

from tests.conftest import assert_angles_equal, config_path, lockstep


def arm():
    return load_config(config_path("five_unit_arm.yaml"))


def task(cfg, *steps):
    return parse_task({"name": "t", "steps": list(steps)}, cfg, "t.yaml")


# -- the model -----------------------------------------------------------------------------------

def test_the_paper_unit_opens_at_0_6_t():
    """One straight unit, the load 20 mm above the fulcrum, horizontal: moment 20 F against 2·6·T."""
    g = ChainGeometry("u", length_mm=np.array([20.0]), beta_rad=np.array([0.0]))
    opening, axial = load_moments_nmm(g, np.zeros(1), (10.0, 0.0, 0.0))
    assert opening[0] == pytest.approx(200.0) and axial[0] == pytest.approx(0.0, abs=1e-12)
    T = 40.0
    assert 2 * g.fulcrum_mm * T / 20.0 == pytest.approx(0.6 * T)  # F_th at which 20 F = 2 r T


def test_load_moments_are_vectorised_over_any_leading_axes():
    g = arm().chain("arm").geometry()
    rng = np.random.default_rng(3)
    q = rng.integers(0, 10, size=(4, 3, 5)) * (2 * math.pi / 10)
    force, offset = (3.0, -2.0, -5.0), (1.0, 0.0, 2.0)
    opening, axial = load_moments_nmm(g, q, force, 4, offset)
    assert opening.shape == axial.shape == (4, 3, 5)
    for idx in np.ndindex(4, 3):  # the reference: one configuration at a time
        o1, a1 = load_moments_nmm(g, q[idx], force, 4, offset)
        assert np.allclose(opening[idx], o1) and np.allclose(axial[idx], a1)
    assert np.all(opening[..., 4:] == 0.0)  # joints distal to the load point carry none of it
    # and it is the vector lever model: |(l × u)_xy| + r u_z at the worst fulcrum, times |F|
    from plc_ctrl.model.kinematics import chain_frames

    R, p = chain_frames(q[0, 0], g.length_mm, g.beta_rad)
    point = p[4] + R[4] @ np.array(offset)
    f = np.array(force)
    lever = R[0].T @ (point - p[0])
    want = np.linalg.norm(f) * max(0.0, float(opening_lever_mm(lever, R[0].T @ (f / np.linalg.norm(f)), 6.0)))
    assert opening[0, 0, 0] == pytest.approx(want)


def test_the_ring_lift_follows_from_the_tension_rise():
    g = arm().chain("arm").geometry()
    assert ring_lift_mm(g, 5.0) == pytest.approx(2 * 5.0 / g.tendon_stiffness_n_per_mm)
    assert ring_lift_mm(g, -3.0) == 0.0
    grp = arm().chain("arm").groups[0]
    assert tension_rise_n(grp, 40.0, 4.0) == pytest.approx(0.0)  # 20 N/mm × (4 − 2) mm: meshed, unloaded
    assert tension_rise_n(grp, 45.0, 4.0) == pytest.approx(5.0)
    assert tension_rise_n(grp, 40.0, 3.0) == pytest.approx(20.0)  # a tooth short: a ring tooth on tooth


# -- predictive: the dry run refuses what would open a joint --------------------------------------

def test_a_declared_load_that_would_open_a_joint_is_refused_naming_step_joint_moment_and_tension():
    with pytest.raises(TaskError) as e:  # 5 N at the tip: joint 1's lever is ~100 mm, so 505 N·mm × 1.25
        task(arm(), {"wait": {"seconds": 1, "load": {"force_n": [0, 0, -5]}}})
    msg = str(e.value)
    assert msg == ("t.yaml: steps[0].wait: chain 'arm': the declared load would open joint 1 (group 'j1') at q_deg "
                   "[0, 0, 0, 0, 0]: moment 505 N·mm against 480 N·mm held at 40 N; 52.6 N would hold it")


def test_beyond_the_maximum_tension_it_says_so():
    with pytest.raises(TaskError, match=r"even max_tension_n 60 N would not \(it needs \d+\.\d N\)"):
        task(arm(), {"wait": {"seconds": 1, "load": {"force_n": [0, 0, -30]}}})


def test_a_declared_load_stays_until_load_none():
    cfg = arm()
    light = {"force_n": [0, 0, -3]}  # held at 40 N all the way
    task(cfg, {"wait": {"seconds": 1, "load": light}}, {"reconfigure": {"q_deg": [36, 72, 0, 288, 144]}})
    heavy = {"force_n": [0, 0, -5]}  # held at 60 N, not at 40 N: softening later is refused while it stays
    with pytest.raises(TaskError, match=r"^t.yaml: steps\[1\].stiffness: chain 'arm': the declared load would open"):
        task(cfg, {"stiffness": {"tension_n": 60, "load": heavy}}, {"stiffness": {"tension_n": 40}})
    task(cfg, {"stiffness": {"tension_n": 60, "load": heavy}}, {"wait": {"seconds": 0, "load": "none"}},
         {"stiffness": {"tension_n": 40}})


def test_auto_picks_the_least_tension_that_holds_the_load_and_the_robot_holds_it():
    cfg = arm()
    load = {"force_n": [0, 0, -5]}
    t = task(cfg, {"stiffness": {"tension_n": "auto", "load": load}})
    got = t.plan[0].tension_n
    need = required_tensions_n(cfg.chain("arm"), np.zeros(5), list(cfg.chain("arm").groups),
                               DeclaredLoad("arm", (0, 0, -5)), 1.25)
    for g in cfg.chain("arm").groups:
        assert got[g.name] == pytest.approx(max(need[g.name], g.lock_tension_min_n), abs=0.01)
    assert got["j1"] > 50.0 and got["j5"] == 30.0  # the proximal joints carry the lever, the tip none
    # the robot: the same load applied in the simulator, declared by the task: no ring tips
    r, session, _ = lockstep(cfg, t.goals, hooks=[_apply_once(ExternalLoad("arm", (0.0, 0.0, -5.0)))])
    assert r["state"] == "STOPPED" and r["stats"]["overloads"] == 0, r["fault"]
    assert r["goals"][0]["tension_n"] == got


def test_auto_beyond_the_maximum_is_refused():
    with pytest.raises(TaskError, match=r"tension_n auto: group 'j1' would need \d+\.\d N to hold the declared load "
                                        r"\(× 1.25\), above its max_tension_n 60 N"):
        task(arm(), {"stiffness": {"tension_n": "auto", "load": {"force_n": [0, 0, -30]}}})


def _apply_once(load):
    def hook(session, now_s, frames):
        loads = session.sim.chains[load.chain].loads
        if load not in loads:
            loads.append(load)
    return hook


# -- another order of the moves, where the given one would open a joint ---------------------------

TARGET_DEG = [72, 288, 252, 72, 0]
FORCE_N = (-5.5, -0.8, -3.6)  # found by search: the default order tips joint 1 while joint 3 turns


@pytest.mark.slow
def test_an_order_whose_every_configuration_holds_is_chosen_and_named():
    cfg = arm()
    chain = cfg.chain("arm")
    moves = plan_reconfiguration(chain, [0] * 5, [q // 36 for q in TARGET_DEG])
    assert [m.joint for m in moves] == [1, 2, 3, 4]
    tensions = {g.name: g.locked_tension_n for g in chain.groups}
    order, over = choose_order(chain, [0] * 5, moves, tensions, {g.name for g in chain.groups},
                               DeclaredLoad("arm", FORCE_N), 1.25)
    assert over is None and [m.joint for m in order] == [3, 1, 4, 2]
    # the dry run plans the same order, and the robot runs it, logging it when the goal starts
    t = task(cfg, {"reconfigure": {"q_deg": TARGET_DEG, "load": {"force_n": list(FORCE_N)}}})
    assert [m[0] for m in t.plan[0].moves] == [3, 1, 4, 2]
    events = []
    r, session, _ = lockstep(cfg, t.goals, hooks=[_apply_once(ExternalLoad("arm", FORCE_N))],
                             log=_Collect(events))
    assert r["state"] == "STOPPED" and r["stats"]["overloads"] == 0, r["fault"]
    assert_angles_equal(r["q_deg_true"], TARGET_DEG)
    assert_angles_equal(r["q_deg_estimated"], TARGET_DEG)
    started = [e for e in events if e["event"] == "goal_started"]
    assert started[0]["order"] == [3, 1, 4, 2]


@pytest.mark.slow
def test_the_given_order_would_have_tipped_a_ring_on_the_robot():
    """Why the order matters: the same load, the moves in joint order, nothing declared."""
    cfg = arm()
    goals = [MoveJoint("arm", j, math.radians(q)) for j, q in enumerate(TARGET_DEG, start=1) if q]
    r, _, _ = lockstep(cfg, goals, hooks=[_apply_once(ExternalLoad("arm", FORCE_N))])
    assert r["state"] == "FAULT" and "group 'j1': ring tipping while joint 3 is free" in r["fault"]


def test_no_order_at_all_is_refused_with_the_given_orders_overload(capsys, tmp_path):
    f = tmp_path / "t.yaml"
    f.write_text("name: t\nsteps:\n  - reconfigure: {q_deg: [72, 288, 252, 72, 0], load: {force_n: [-11, -1.6, -7.2]}}\n")
    assert cli.main(["check-task", "--config", str(config_path("five_unit_arm.yaml")), str(f)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"plc check-task: {f}: steps[0].reconfigure: chain 'arm': the declared load would open joint")
    assert "\n" not in err


def test_the_runtime_refuses_a_goal_whose_declared_load_would_open_a_joint():
    cfg = arm()
    goal = Reconfigure("arm", tuple(math.radians(q) for q in TARGET_DEG), "s0", DeclaredLoad("arm", (-11, -1.6, -7.2)))
    r, _, _ = lockstep(cfg, [goal])
    assert r["goals"][0]["outcome"] == "refused" and "would open joint" in r["goals"][0]["error"]
    assert r["state"] == "STOPPED" and r["fault"] is None
    assert_angles_equal(r["q_deg_true"], [0, 0, 0, 0, 0])  # nothing moved


def test_check_task_json_lists_the_order(capsys, tmp_path):
    f = tmp_path / "t.yaml"
    f.write_text(f"name: t\nsteps:\n  - reconfigure: {{q_deg: {TARGET_DEG}, load: {{force_n: {list(FORCE_N)}}}}}\n")
    assert cli.main(["check-task", "--config", str(config_path("five_unit_arm.yaml")), str(f), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["plan"][0]["moves"] == [[3, -3], [1, 2], [4, 2], [2, -2]]  # (joint, teeth), in the order run


class _Collect:
    """An event log that keeps the events (SessionOptions.log)."""

    def __init__(self, into: list):
        self.into = into

    def emit(self, e: dict) -> None:
        self.into.append(e)
