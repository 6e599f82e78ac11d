"""The gripper's grasps (paper fig:demo A-C): soft on a sponge, firm on the 2 kg bottle and the
1 kg weight, fingertip and whole-finger rotation while holding. Each runs in process in lockstep
with the invariant checker on every tick (a known joint equals the robot's angle, always)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from plc_ctrl.shell import daemon
from plc_ctrl.config import ConfigError, load_config
from plc_ctrl.model.stiffness import load_moments_nmm
from plc_ctrl.sim.loads import Sponge, contact_points_mm, joint_loads
from plc_ctrl.sim.scenario import load_scenario, parse_scenario
from plc_ctrl.control.tasks import load_task

from tests.conftest import CONFIG_DIR, assert_angles_equal, config_path, enabled_sim, lockstep

TASKS = CONFIG_DIR / "tasks"
SCENARIOS = CONFIG_DIR / "scenarios"
SF = 1.25  # safety.overload_safety_factor of the shipped gripper


@pytest.fixture(scope="module")
def cfg():
    return load_config(config_path("gripper.yaml"))


class ContactLog:
    """A tick hook: the largest contact force on each chain's points, and on every tick the
    chain did not move (so the plant's angles were these), the force equals k × penetration."""

    def __init__(self):
        self.max_n: dict[str, float] = {}
        self.checked = 0
        self._last_q: dict[str, np.ndarray] = {}

    def __call__(self, session, now_s, frames_out) -> None:
        for name, chain in session.sim.chains.items():
            still = name in self._last_q and np.array_equal(self._last_q[name], chain.q_rad)
            self._last_q[name] = chain.q_rad.copy()
            f = chain.load_state.contact_n
            if f is None:
                continue
            magnitude = np.linalg.norm(f, axis=-1)
            self.max_n[name] = max(self.max_n.get(name, 0.0), float(magnitude.max()))
            if still:
                sponge = next(ld for ld in chain.loads if isinstance(ld, Sponge))
                pts = contact_points_mm(chain.geometry, chain.q_rad)
                depth = np.clip(sponge.radius_mm - np.linalg.norm(pts - sponge.center_mm(now_s), axis=-1), 0, None)
                assert magnitude == pytest.approx(sponge.stiffness_n_per_mm * depth, abs=1e-9)
                self.checked += 1


def run_task(cfg, task: str, scenario: str, hooks=()):
    goals = load_task(TASKS / task, cfg).goals
    result, session, checker = lockstep(cfg, goals, hooks=hooks, scenario=load_scenario(SCENARIOS / scenario))
    return result, session, checker


def assert_plcd_would_exit_0(r):
    """plcd's exit 0: stopped, nothing failed or aborted, no joint a goal relied on uncertain."""
    assert r["state"] == "STOPPED" and r["fault"] is None
    assert r["goals_failed"] == 0 and r["goals_aborted"] == 0
    assert r["needed_uncertain"] == {"left": [], "right": []}


# --- the contact model ------------------------------------------------------------------------

def test_sponge_force_is_stiffness_times_penetration_along_the_normal():
    s = Sponge(((0.0, 0.0, 0.0, 50.0),), radius_mm=20.0, stiffness_n_per_mm=1.5)
    f = s.contact_forces_n(np.array([[5.0, 0.0, 50.0], [0.0, -12.0, 50.0], [0.0, 0.0, 75.0]]), 0.0)
    assert f.tolist() == [[22.5, 0.0, 0.0], [0.0, -12.0, 0.0], [0.0, 0.0, 0.0]]


def test_sponge_path_moves_its_centre_linearly_and_holds_at_the_ends():
    s = Sponge(((1.0, 0.0, 10.0, 0.0), (3.0, 0.0, 0.0, 4.0)), 5.0, 1.0)
    assert s.center_mm(0.0).tolist() == [0.0, 10.0, 0.0]
    assert s.center_mm(2.0).tolist() == [0.0, 5.0, 2.0]
    assert s.center_mm(9.0).tolist() == [0.0, 0.0, 4.0]


def test_a_sponge_loads_the_joints_like_the_same_force_given_as_a_load(cfg):
    g = cfg.chain("left").geometry()
    q = np.zeros(3)
    s = Sponge(((0.0, 0.0, 8.0, 57.3),), 22.0, 1.0)
    f_tip = s.contact_forces_n(contact_points_mm(g, q), 0.0)
    assert np.linalg.norm(f_tip[0]) == pytest.approx(22.0 - np.hypot(12.7042, 8.0), abs=1e-3)  # 6.99 N
    assert not f_tip[1:].any()  # only the tip is inside
    ls = joint_loads(g, q, np.ones(3, bool), np.full(3, 15.0), [s], 0.0)
    opening, _ = load_moments_nmm(g, q, f_tip[0], 0)  # the left finger's base frame is the robot's
    want = np.clip(opening - 2 * g.fulcrum_mm * 15.0, 0, None) / 1780.0
    assert ls.opening_rad == pytest.approx(want)
    assert ls.contact_n[0] == pytest.approx(f_tip[0])


def test_objects_are_read_strictly(tmp_path):
    ok = parse_scenario({"objects": [{"kind": "sponge", "center_mm": [0, 8, 57], "radius_mm": 22,
                                      "stiffness_n_per_mm": 1.0, "chains": ["left"], "start_s": 2}]}, "s.yaml")
    (o,) = ok.objects
    assert o.path == ((0.0, 0.0, 8.0, 57.0),) and o.chains == ("left",) and o.start_s == 2.0
    bad = [
        ({"kind": "rock", "center_mm": [0, 0, 0], "radius_mm": 1, "stiffness_n_per_mm": 1},
         r"s.yaml: objects\[0\].kind: unknown object kind 'rock' \(known: sponge\)"),
        ({"kind": "sponge", "radius_mm": 1, "stiffness_n_per_mm": 1},
         r"s.yaml: objects\[0\]: give center_mm \(where it stays\) or path"),
        ({"kind": "sponge", "center_mm": [0, 0, 0], "radius_mm": 0, "stiffness_n_per_mm": 1},
         r"s.yaml: objects\[0\].radius_mm: "),
        ({"kind": "sponge", "path": [[1, 0, 0, 0], [1, 0, 0, 1]], "radius_mm": 1, "stiffness_n_per_mm": 1},
         r"s.yaml: objects\[0\].path\[1\]: times must increase"),
        ({"kind": "sponge", "center_mm": [0, 0, 0], "radius_mm": 1, "stiffness_n_per_mm": 1, "start_s": 2,
          "end_s": 1}, r"s.yaml: objects\[0\].end_s: must be after start_s"),
        ({"kind": "sponge", "center_mm": [0, 0, 0], "radius_mm": 1, "stiffness_n_per_mm": 1, "mass_kg": 1},
         r"s.yaml: objects\[0\]: unknown key 'mass_kg'"),
    ]
    for obj, message in bad:
        with pytest.raises(ConfigError, match=message):
            parse_scenario({"objects": [obj]}, "s.yaml")


def test_an_object_naming_a_chain_the_robot_lacks_is_refused_before_anything_runs(tmp_path, capsys):
    bad = tmp_path / "s.yaml"
    bad.write_text("objects:\n  - {kind: sponge, center_mm: [0, 0, 57], radius_mm: 20, stiffness_n_per_mm: 1,"
                   " chains: [left, thumb]}\n")
    rc = daemon.main(["--config", str(config_path("gripper.yaml")), "--sim", "--scenario", str(bad)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and err == [f"plcd: {bad}: objects[0].chains[1]: no chain 'thumb' (chains: left, right)"]


def test_a_pressing_sponge_keeps_the_plant_off_its_quiet_steps(cfg):
    sim = enabled_sim(cfg)
    chain = sim.chains["left"]
    chain.loads.append(Sponge(((0.0, 0.0, 8.0, 57.3),), 22.0, 1.0))
    for k in range(20):
        sim.step(k * cfg.period_s)
    assert chain._settled is None  # every step is a full one while an object may press
    assert np.linalg.norm(chain.load_state.contact_n[0]) == pytest.approx(6.99, abs=0.01)


# --- soft grasp (fig:demo A) -------------------------------------------------------------------

@pytest.mark.slow
def test_soft_grasp_tips_the_rings_the_fingers_conform_and_the_moved_joints_are_uncertain(cfg):
    contacts = ContactLog()
    r, session, checker = run_task(cfg, "gripper_soft_grasp.yaml", "gripper_sponge.yaml", hooks=[contacts])
    assert_plcd_would_exit_0(r)
    assert checker.known_checks > 1000 and contacts.checked > 1000
    assert r["uncertain_joints"] == {"left": [1, 2], "right": [1, 2]}
    for chain in ("left", "right"):
        assert all(r["uncertain_reasons"][chain][str(j)].startswith("teeth may have skipped") for j in (1, 2))
        assert_angles_equal(r["q_deg_estimated"][chain][2:], r["q_deg_true"][chain][2:])  # joint 3 known, right
        true = np.array(r["q_deg_true"][chain])
        conformed = np.abs((true[:2] + 180.0) % 360.0 - 180.0)
        assert np.all(conformed > 5.0), true  # joints 1 and 2 gave way to the sponge
        # the fingertip presses 7-8 mm into the 1 N/mm sponge, and only the tip touches it
        assert 7.0 < contacts.max_n[chain] < 8.0
        final = np.linalg.norm(session.sim.chains[chain].load_state.contact_n, axis=-1)
        assert 7.0 < final[0] <= contacts.max_n[chain] and not final[1:].any()
    assert r["stats"]["overloads"] >= 4


# --- firm grasps (fig:demo B) ------------------------------------------------------------------

def _grasp_candidates(cfg, force_n, gap_mm):
    """Every tooth configuration of the left finger (the right one mirrored) whose fingertip faces
    the other's across a gap in ``gap_mm``, with the tension its worst joint needs for the load."""
    g = cfg.chain("left").geometry()
    q = np.radians(np.array(list(itertools.product(range(10), repeat=3)), float) * 36.0)
    R, tip = g.robot_fk(q)
    gap = 2.0 * np.abs(tip[:, 0])
    faces = R[:, 0, 2] > np.cos(np.radians(45.0))
    ok = faces & (gap >= gap_mm[0]) & (gap <= gap_mm[1])
    opening, _ = load_moments_nmm(g, q[ok], g.vector_to_chain(np.asarray(force_n, float)), 0)
    need = SF * opening.max(axis=1) / (2.0 * g.fulcrum_mm)
    return np.degrees(q[ok]).round().astype(int) % 360, need


@pytest.mark.parametrize("force_n, gap_mm, shape, need_n", [
    ((0, 0, -9.8), (20, 60), [36, 252, 72], 45.5),   # the bottle: gripper_firm_grasp.yaml
    ((0, 0, -4.9), (20, 30), [0, 0, 36], 30.9),      # the weight's handle: gripper_firm_weight.yaml
])
def test_the_shipped_grasp_shapes_are_the_lever_models_best(cfg, force_n, gap_mm, shape, need_n):
    shapes, need = _grasp_candidates(cfg, force_n, gap_mm)
    best = need.min()
    assert best == pytest.approx(need_n, abs=0.05)
    assert shape in shapes[np.isclose(need, best)].tolist()


@pytest.mark.slow
@pytest.mark.parametrize("task, scenario, shape, tensions", [
    ("gripper_firm_grasp.yaml", "gripper_firm_bottle.yaml", ([36, 252, 72], [324, 108, 288]), (45.49, 37.51, 30.0)),
    ("gripper_firm_weight.yaml", "gripper_firm_weight.yaml", ([0, 0, 36], [0, 0, 324]), (50.0, 50.0, 50.0)),
])
def test_a_firm_grasp_holds_its_load_ten_seconds_without_tipping(cfg, task, scenario, shape, tensions):
    r, session, checker = run_task(cfg, task, scenario)
    assert_plcd_would_exit_0(r)
    assert r["stats"]["overloads"] == 0 and r["sim"]["slips"] == []
    for chain, q in zip(("left", "right"), shape):
        assert r["uncertain_joints"][chain] == []
        assert_angles_equal(r["q_deg_estimated"][chain], q)
        assert_angles_equal(r["q_deg_true"][chain], q)
        got = [session.controller.robot.tendons[f"{chain}_j{j}"].target_tension_n for j in (1, 2, 3)]
        assert got == pytest.approx(list(tensions), abs=0.01)
    loads = session.sim.chains["left"].loads
    held = [t for t in np.arange(0.0, r["sim_s"], 0.1) if loads[0].scale(t) == 1.0]
    assert held[-1] - held[0] >= 9.9  # the full weight hung on the fingers for 10 s of the run
    assert checker.known_checks > 5000


def _dry_run(tmp_path, capsys, steps: str):
    task = tmp_path / "heavy.yaml"
    task.write_text(f"name: heavy\nsteps:\n{steps}")
    rc = daemon.main(["--config", str(config_path("gripper.yaml")), "--sim", "--run", str(task), "--json"])
    out = capsys.readouterr()
    return rc, out.out, out.err.strip().splitlines(), task


def test_a_firm_grasp_beyond_the_maximum_tension_is_refused_by_the_dry_run(tmp_path, capsys):
    # the bottle in the straight closed shape: joint 1 carries 601 N·mm (62.6 N with the safety factor)
    rc, out, err, task = _dry_run(tmp_path, capsys, (
        "  - stiffness: {chain: left, tension_n: auto, load: {chain: left, force_n: [0, 0, -9.8]}}\n"))
    assert rc == 2 and out == ""
    assert err == [f"plcd: {task}: steps[0].stiffness: chain 'left': tension_n auto: group 'left_j1' would need "
                   f"62.6 N to hold the declared load (× 1.25), above its max_tension_n 60 N"]
    # 3 kg in the bottle's shape, firm: even the maximum would not hold joint 1
    rc, out, err, task = _dry_run(tmp_path, capsys, (
        "  - reconfigure: {chains: {left: [36, 252, 72], right: [324, 108, 288]}}\n"
        "  - stiffness: {chain: left, tension_n: firm, load: {chain: left, force_n: [0, 0, -14.7]}}\n"))
    assert rc == 2 and out == ""
    assert err == [f"plcd: {task}: steps[1].stiffness: chain 'left': the declared load would open joint 1 "
                   f"(group 'left_j1') at q_deg [36, 252, 72]: moment 655 N·mm against 600 N·mm held at 50 N; "
                   f"even max_tension_n 60 N would not (it needs 68.2 N)"]


# --- rotation while holding (fig:demo C) -------------------------------------------------------

@pytest.mark.slow
@pytest.mark.parametrize("task, right", [
    ("gripper_rotate_fingertip.yaml", [0, 0, 36]),
    ("gripper_rotate_finger.yaml", [36, 0, 324]),
])
def test_rotation_while_holding_keeps_the_grip_and_the_estimate(cfg, task, right):
    r, session, checker = run_task(cfg, task, "gripper_hold_weight.yaml")
    assert_plcd_would_exit_0(r)
    assert r["goals_done"] == 6 and r["stats"]["overloads"] == 0
    assert r["uncertain_joints"] == {"left": [], "right": []}
    assert_angles_equal(r["q_deg_estimated"]["right"], right)
    assert_angles_equal(r["q_deg_true"]["right"], right)
    assert_angles_equal(r["q_deg_true"]["left"], [0, 0, 36])
    assert session.controller.robot.declared_load["right"].force_n == (0.0, 0.0, -4.9)
    assert session.sim.chains["right"].loads[0].scale(r["sim_s"]) == 1.0  # still held at the end
    assert checker.shaft_moves > 0
