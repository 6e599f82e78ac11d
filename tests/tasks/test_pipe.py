"""A pipe in a scenario: the slack rear conforms to a bend as the base is fed in, a locked group
that meets the wall is loaded, and the shipped insert-and-screw task ends seated."""

from __future__ import annotations

import math

import numpy as np
import pytest

from plc_ctrl.config import ConfigError, load_config
from plc_ctrl.sim.pipe import Pipe, conform_step_rad, wall_penetration_mm, wall_push, unit_exits_robot_mm
from plc_ctrl.sim.scenario import load_scenario, parse_scenario
from plc_ctrl.control.tasks import load_task

from tests.conftest import CONFIG_DIR, assert_angles_equal, config_path, lockstep

pytestmark = pytest.mark.slow  # (one pipe insertion, shared: ~14 s)

SCENARIO = CONFIG_DIR / "scenarios" / "pipe_insert.yaml"
TASK = CONFIG_DIR / "tasks" / "pipe_insert_and_screw.yaml"


def test_the_wall_pushes_a_unit_back_towards_the_centreline_and_nothing_beyond_the_ends():
    pipe = Pipe("pipe", ((0, 0, 0), (0, 0, 100)), radius_mm=5.0)
    pts = np.array([[8.0, 0, 50], [0, 3.0, 50], [0, 9.0, -10], [0, 9.0, 120]])
    e, inward = wall_penetration_mm(pipe, pts)
    assert e.tolist() == pytest.approx([3.0, 0.0, 0.0, 0.0])
    assert inward[0] == pytest.approx([-1.0, 0.0, 0.0])


def test_the_wall_turns_free_joints_out_of_it_and_leaves_locked_ones():
    cfg = load_config(config_path("pipe_robot.yaml"))
    g = cfg.chain("pipe").geometry()
    sc = load_scenario(SCENARIO)
    pipe = sc.pipe
    q = np.radians([0, 180] * 8)
    fed = 150.0 * pipe.entry_direction()  # the front in the bend
    e0, _ = wall_penetration_mm(pipe, unit_exits_robot_mm(g, q, fed))
    assert e0.max() > 1.0  # the straight robot does not fit the bend
    free = np.array([True] * 13 + [False] * 3)
    qs = q.copy()
    for _ in range(400):
        qs = qs + conform_step_rad(pipe, g, qs, free, fed, 2000.0, 20.0, 0.002)
    e1, _ = wall_penetration_mm(pipe, unit_exits_robot_mm(g, qs, fed))
    assert e1.max() < 0.1 * e0.max() and e1.max() < 0.1  # conformed: (nearly) inside
    assert np.array_equal(qs[13:], q[13:])  # the locked front was not turned
    assert np.abs(qs[:13] - q[:13]).max() > math.radians(3)  # the rear did turn


def test_a_locked_unit_against_the_wall_is_an_opening_load_on_its_proximal_joints_only():
    cfg = load_config(config_path("pipe_robot.yaml"))
    g = cfg.chain("pipe").geometry()
    pipe = load_scenario(SCENARIO).pipe
    q = np.radians([0, 180] * 8)
    w = wall_push(pipe, g, q, 150.0 * pipe.entry_direction())
    touching = np.flatnonzero(np.linalg.norm(w.force_n, axis=1) > 0)
    assert len(touching)
    last = touching.max()  # 0-based unit: joints 0..last carry it, the ones beyond do not
    assert np.all(w.opening_nmm[last + 1:] == 0.0) and w.opening_nmm[last] > 0.0
    assert np.all(w.opening_k_nmm_per_rad[: last + 1] > 0.0)
    # the force is wall stiffness × how far in
    e, _ = wall_penetration_mm(pipe, unit_exits_robot_mm(g, q, 150.0 * pipe.entry_direction()))
    assert np.linalg.norm(w.force_n, axis=1) == pytest.approx(pipe.wall_stiffness_n_per_mm * e)


@pytest.fixture(scope="module")
def insert_and_screw():
    cfg = load_config(config_path("pipe_robot.yaml"))
    task = load_task(TASK, cfg)
    r, session, chk = lockstep(cfg, task.goals, scenario=load_scenario(SCENARIO), max_sim_s=60.0)
    return cfg, r, session.sim.chains["pipe"], chk


def test_insert_and_screw_ends_seated_with_the_rear_uncertain_and_the_front_right(insert_and_screw):
    cfg, r, plant, chk = insert_and_screw
    assert r["state"] == "STOPPED" and r["fault"] is None
    assert [g["outcome"] for g in r["goals"]] == ["done"] * 6
    screw = r["goals"][-1]
    assert screw["kind"] == "screw" and screw["seated"] is True and screw["torque_reached_nmm"] >= 150
    assert r["uncertain_joints"] == list(range(1, 14))  # the rear conformed: not dead reckoned
    assert all("made slack (compliant)" in why for why in r["uncertain_reasons"].values())
    assert_angles_equal(r["q_deg_estimated"][13:], r["q_deg_true"][13:])  # 14, 15, 16 known and right
    assert r["q_deg_true"][13:15] == pytest.approx([216.0, 144.0])  # the approach the task set
    assert chk.known_checks > 1000 and chk.ticks > 5000


def test_the_rear_conformed_to_the_bend_and_relocked_on_teeth(insert_and_screw):
    cfg, r, plant, chk = insert_and_screw
    turned = np.degrees(plant.wall_turned_rad)
    assert turned[:13].max() > 10.0 and np.all(turned[13:] == 0.0)  # only the slack rear gave
    start = np.array([0, 180] * 8, float)
    true = np.array(r["q_deg_true"])
    assert np.any(np.abs((true[:13] - start[:13] + 180) % 360 - 180) >= 36 - 1e-6)  # a tooth or more away
    teeth = true / 36.0
    assert np.allclose(teeth[:13], np.round(teeth[:13]), atol=0.15)  # relocked on (or just up) its teeth
    assert plant.slip_events == []
    # and inside the pipe at the end
    g = cfg.chain("pipe").geometry()
    e, _ = wall_penetration_mm(plant.pipe, unit_exits_robot_mm(g, plant.q_rad, plant._fed_mm(r["sim_s"])))
    assert e.max() < 1.0


@pytest.mark.parametrize("change, message", [
    ({"centerline_mm": [[0, 0, 0]]}, "pipe.centerline_mm: needs at least two points [x, y, z], got 1"),
    ({"centerline_mm": [[0, 0, 0], [0, 0, 0]]}, "pipe.centerline_mm[1]: repeats the point before it"),
    ({"centerline_mm": [[0, 0, 0], [0, 0]]}, "pipe.centerline_mm[1]: must be [x, y, z] mm, got"),
    ({"radius_mm": 0}, "pipe.radius_mm: must be in (0, 1000], got 0"),
    ({"feed": [[1, 0], [0.5, 10]]}, "pipe.feed[1]: times must increase, got 0.5 after 1"),
    ({"chain": "arm"}, "pipe.chain: no chain 'arm' (chains: pipe)"),
    ({"colour": "red"}, "pipe: unknown key 'colour'"),
])
def test_bad_pipes_get_one_line_naming_the_key(change, message):
    from plc_ctrl.sim.scenario import check_scenario

    pipe = {"chain": "pipe", "centerline_mm": [[0, 0, 0], [0, 0, 100]], "radius_mm": 10}
    pipe.update(change)
    with pytest.raises(ConfigError) as e:
        sc = parse_scenario({"description": "t", "pipe": pipe}, "s.yaml")
        check_scenario(sc, load_config(config_path("pipe_robot.yaml")))
    assert str(e.value).startswith(f"s.yaml: {message}"), str(e.value)
    assert "\n" not in str(e.value)
