import math

import numpy as np
import pytest

from plc_ctrl.model.ik import (
    MitmSolver, brute_force_nearest, ik_kdtree, joint_angle_sets, moves_cost, reference_cost,
    select_configuration, solve_ik,
)
from plc_ctrl.model.kinematics import ChainGeometry, tooth_angles_rad
from plc_ctrl.model.stiffness import directional_stiffness_n_per_mm, firmed_compliance_q
from plc_ctrl.model.workspace import build_workspace


def _targets(ws, rng, k):
    """Half near reachable points (perturbed), half uniform in the bounding box."""
    lo, hi = ws.unique_positions_mm.min(0), ws.unique_positions_mm.max(0)
    near = ws.unique_positions_mm[rng.choice(ws.unique_positions, k // 2)] + rng.normal(0, 1.5, (k // 2, 3))
    far = rng.uniform(lo, hi, (k - k // 2, 3))
    return np.vstack([near, far])


def _check_against_bruteforce(geom, ws, targets, rng):
    all_q = ws.all_q_rad()
    mitm = MitmSolver(geom.length_mm, geom.beta_rad, joint_angle_sets(geom), geom.tool_mm)
    for t in targets:
        ref = rng.choice(tooth_angles_rad(10), geom.n)
        d_bf, idx = brute_force_nearest(ws.positions_mm, t)
        best_bf = idx[select_configuration(all_q[idx], ref, "reference")]
        a = ik_kdtree(ws, t, ref)
        b = mitm.solve(t, ref)
        assert a.error_mm == pytest.approx(d_bf, abs=1e-9)
        assert b.error_mm == pytest.approx(d_bf, abs=1e-9)
        assert a.solutions == len(idx) == b.solutions
        np.testing.assert_allclose(a.q_rad, all_q[best_bf], atol=1e-12)
        np.testing.assert_allclose(b.q_rad, all_q[best_bf], atol=1e-12)
        np.testing.assert_allclose(geom.fk(a.q_rad)[1], a.position_mm, atol=1e-9)


def test_kdtree_and_mitm_agree_with_bruteforce_n5(arm5, ws5):
    rng = np.random.default_rng(5)
    _check_against_bruteforce(arm5, ws5, _targets(ws5, rng, 30), rng)


def test_kdtree_and_mitm_agree_with_bruteforce_n6(arm6, ws6):
    rng = np.random.default_rng(6)
    _check_against_bruteforce(arm6, ws6, _targets(ws6, rng, 12), rng)


def test_reachable_target_gives_zero_error(arm5, ws5):
    q = np.radians([36, 288, 0, 144, 324.0])
    t = arm5.fk(q)[1]
    for method in ("kdtree", "mitm", "auto"):
        r = solve_ik(arm5, t, q, method=method, workspace=ws5)
        assert r.error_mm == pytest.approx(0.0, abs=1e-9)
        np.testing.assert_allclose(r.q_rad, q, atol=1e-12)  # reference is itself a solution
        assert r.method == ("kdtree" if method == "auto" else method)


def test_wrap_aware_tie_break_picks_324_over_72():
    cands = np.radians([[72.0], [324.0]])
    assert select_configuration(cands, [0.0], "reference") == 1
    # the paper's plain L2 on degrees would have picked 72
    assert np.argmin(np.linalg.norm(np.degrees(cands) - 0.0, axis=1)) == 0
    assert reference_cost(np.radians([[324.0, 0.0]]), [0.0, 0.0])[0] == pytest.approx(math.radians(36))


def test_wrap_aware_tie_break_in_a_chain():
    # unit 1 straight: the tip depends only on q1 + q2, so (q1, q2) with q1+q2 = 324 all tie
    g = ChainGeometry(name="dup", length_mm=[30.0, 30.0], beta_rad=[0.0, math.radians(30)])
    t = g.fk(np.radians([0.0, 324.0]))[1]
    r = solve_ik(g, t, np.zeros(2), method="kdtree")
    assert r.solutions == 10
    assert math.degrees(reference_cost(r.q_rad[None], np.zeros(2))[0]) == pytest.approx(36.0)
    assert sorted(np.round(np.degrees(r.q_rad)) % 360) == [0.0, 324.0]


def test_moves_cost_prefers_fewer_moves():
    g = ChainGeometry(name="dup", length_mm=[30.0, 30.0], beta_rad=[0.0, math.radians(30)])
    ref = np.radians([36.0, 36.0])
    t = g.fk(np.radians([0.0, 108.0]))[1]  # q1 + q2 = 108
    r_ref = solve_ik(g, t, ref, cost="reference")  # (54, 54)-ish -> (36,72) or (72,36)
    r_mov = solve_ik(g, t, ref, cost="moves")
    assert moves_cost(r_mov.q_rad[None], ref, 10)[0] == 1
    assert moves_cost(np.radians([[0.0, 108.0]]), ref, 10)[0] == 2
    assert moves_cost(r_ref.q_rad[None], ref, 10)[0] == 1
    np.testing.assert_allclose(np.degrees(r_mov.q_rad).sum() % 360, 108.0, atol=1e-9)


def test_stiffness_cost_picks_stiffest_candidate(arm5):
    # find a position with several configurations and check the pick is the stiffest
    ws = build_workspace(arm5)
    counts = np.diff(ws.starts)
    u = int(np.flatnonzero(counts >= 2)[0])
    t = ws.unique_positions_mm[u]
    cand = ws.q_rad(ws.configs_of_unique(u))
    for direction in ([1.0, 0, 0], [0, 0, 1.0]):
        r = solve_ik(arm5, t, np.zeros(5), cost="stiffness", direction=direction, workspace=ws)
        k = directional_stiffness_n_per_mm(firmed_compliance_q(arm5, cand), direction)
        k_r = directional_stiffness_n_per_mm(firmed_compliance_q(arm5, r.q_rad), direction)
        assert k_r == pytest.approx(k.max())
    with pytest.raises(ValueError):
        solve_ik(arm5, t, np.zeros(5), cost="stiffness")


def test_groups_solve_only_individual_joints():
    # pipe-like chain: joints 1-4 share a tendon, 5 and 6 are individual
    g = ChainGeometry(name="pipe", length_mm=np.full(6, 30.0), beta_rad=math.radians(30),
                      joint_groups=((0, 1, 2, 3), (4,), (5,)))
    current = np.radians([36, 72, 0, 180, 0, 0.0])
    target = g.fk(np.radians([36, 72, 0, 180, 144, 252.0]))[1]
    for method in ("kdtree", "mitm", "auto"):
        r = solve_ik(g, target, current, method=method)
        np.testing.assert_allclose(r.q_rad[:4], current[:4], atol=1e-12)
        np.testing.assert_allclose(np.degrees(r.q_rad[4:]), [144, 252], atol=1e-9)
        assert r.error_mm == pytest.approx(0.0, abs=1e-9)
    with pytest.raises(ValueError, match="current angles"):
        solve_ik(g, target, None)


def test_auto_uses_mitm_for_long_chains():
    g = ChainGeometry.paper_arm(8)
    q = np.radians([0, 36, 72, 108, 144, 180, 216, 252.0])
    t = g.fk(q)[1]
    r = solve_ik(g, t, q, method="auto")
    assert r.method == "mitm"
    assert r.error_mm == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(r.q_rad, q, atol=1e-12)


def test_mitm_split_does_not_change_the_answer(arm5):
    sets = joint_angle_sets(arm5)
    t = np.array([20.0, -15.0, 80.0])
    ref = np.radians([0, 36, 0, 36, 0.0])
    res = [MitmSolver(arm5.length_mm, arm5.beta_rad, sets, arm5.tool_mm, split=s).solve(t, ref)
           for s in (1, 2, 3, 4)]
    for r in res[1:]:
        assert r.error_mm == pytest.approx(res[0].error_mm, abs=1e-12)
        np.testing.assert_allclose(r.q_rad, res[0].q_rad)


def test_bad_method_and_cost(arm5):
    with pytest.raises(ValueError):
        solve_ik(arm5, [0, 0, 100.0], np.zeros(5), method="magic")
    with pytest.raises(ValueError):
        select_configuration(np.zeros((2, 5)), np.zeros(5), "cheapest")


def test_mitm_exact_on_irregular_chain():
    # 7 joints, 6 teeth, mixed lengths/bends (one straight unit) and a tool: vs brute force
    g = ChainGeometry(name="odd", length_mm=[30, 25, 30, 20, 35, 30, 28.0],
                      beta_rad=np.radians([30, 45, 0, 30, 20, 30, 60.0]), teeth=6, tool_mm=[3, -2, 10])
    ws = build_workspace(g)
    all_q = ws.all_q_rad()
    rng = np.random.default_rng(11)
    for split in (None, 2, 5):
        solver = MitmSolver(g.length_mm, g.beta_rad, joint_angle_sets(g), g.tool_mm, split=split)
        for t in _targets(ws, rng, 8):
            d_bf, idx = brute_force_nearest(ws.positions_mm, t)
            r = solver.solve(t, np.zeros(7), teeth=6)
            assert r.error_mm == pytest.approx(d_bf, abs=1e-9)
            best = idx[select_configuration(all_q[idx], np.zeros(7), "reference", teeth=6)]
            np.testing.assert_allclose(r.q_rad, all_q[best], atol=1e-12)
