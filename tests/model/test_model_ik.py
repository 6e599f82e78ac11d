import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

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


@pytest.mark.slow
def test_kdtree_and_mitm_agree_with_bruteforce_n5(arm5, ws5):
    rng = np.random.default_rng(5)
    _check_against_bruteforce(arm5, ws5, _targets(ws5, rng, 30), rng)


@pytest.mark.slow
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


@pytest.mark.slow
def test_wrap_aware_tie_break_in_a_chain():
    # unit 1 straight: the tip depends only on q1 + q2, so (q1, q2) with q1+q2 = 324 all tie
    g = ChainGeometry(name="dup", length_mm=[30.0, 30.0], beta_rad=[0.0, math.radians(30)])
    t = g.fk(np.radians([0.0, 324.0]))[1]
    r = solve_ik(g, t, np.zeros(2), method="kdtree")
    assert r.solutions == 10
    assert math.degrees(reference_cost(r.q_rad[None], np.zeros(2))[0]) == pytest.approx(36.0)
    assert sorted(np.round(np.degrees(r.q_rad)) % 360) == [0.0, 324.0]


@pytest.mark.slow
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


@pytest.mark.slow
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


# --------------------------------------------------------------------------- fast paths
def _same(a, b):
    assert np.array_equal(a.q_rad, b.q_rad), (a.q_rad, b.q_rad)
    assert np.array_equal(a.position_mm, b.position_mm)
    assert a.error_mm == b.error_mm and a.solutions == b.solutions and a.method == b.method


def _mixed_targets(ws, rng, k):
    """Near points (some almost on them), uniform in the box, and on the z axis (many ties)."""
    P = ws.unique_positions_mm
    on = P[rng.choice(len(P), k)] + rng.normal(0, 0.01, (k, 3))
    near = P[rng.choice(len(P), k)] + rng.normal(0, 2.0, (k, 3))
    box = rng.uniform(P.min(0) - 20, P.max(0) + 20, (k, 3))
    axis = np.c_[np.zeros((k, 2)), rng.uniform(0, P[:, 2].max(), k)]
    return np.vstack([on, near, box, axis, P[:5]])


@pytest.mark.slow
@pytest.mark.parametrize("which", ["ws5", "ws6"])
def test_single_target_fast_path_equals_the_tree_path(which, request):
    from plc_ctrl.model.ik import _ik_kdtree_tree

    ws = request.getfixturevalue(which)
    rng = np.random.default_rng(7)
    targets = _mixed_targets(ws, rng, 150)
    fast = 0
    for t in targets:
        ref = rng.integers(0, 10, ws.n) * math.radians(36)
        hit = ws.cell_index.nearest(t, 1e-6 + ws.quantum_mm)
        fast += hit is not None and hit[2] == 1
        _same(ik_kdtree(ws, t, ref), _ik_kdtree_tree(ws, t, ref, "reference", tol_mm=1e-6, teeth=None,
                                                     stiffness_fn=None, direction=None))
    assert fast > len(targets) // 3  # the fast path was exercised


def test_fast_path_on_a_degenerate_chain_with_duplicates():
    g = ChainGeometry(name="dup", length_mm=[30.0, 30.0, 20.0], beta_rad=[0.0, math.radians(30), 0.4])
    ws = build_workspace(g)
    from plc_ctrl.model.ik import _ik_kdtree_tree

    for t in _mixed_targets(ws, np.random.default_rng(2), 40):
        _same(ik_kdtree(ws, t, np.zeros(3)),
              _ik_kdtree_tree(ws, t, np.zeros(3), "reference", tol_mm=1e-6, teeth=None, stiffness_fn=None,
                              direction=None))


@pytest.mark.parametrize("cost", ["reference", "moves", "stiffness"])
def test_batch_equals_one_by_one(arm5, ws5, cost):
    from plc_ctrl.model.ik import ik_kdtree_batch

    rng = np.random.default_rng(11)
    targets = _mixed_targets(ws5, rng, 60)
    refs = rng.integers(0, 10, (len(targets), 5)) * math.radians(36)
    kw = {}
    if cost == "stiffness":
        kw = dict(stiffness_fn=lambda q: firmed_compliance_q(arm5, q), direction=[1.0, 0.0, 0.5])
    batch = ik_kdtree_batch(ws5, targets, refs, cost, **kw)
    assert len(batch) == len(targets)
    for i, t in enumerate(targets):
        _same(batch.result(i), ik_kdtree(ws5, t, refs[i], cost, **kw))
    common = ik_kdtree_batch(ws5, targets, refs[0], cost, **kw)  # one reference for all
    for i, t in enumerate(targets):
        _same(common.result(i), ik_kdtree(ws5, t, refs[0], cost, **kw))


def test_solve_ik_batch_equals_solve_ik_for_both_methods(arm5, ws5):
    from plc_ctrl.model.ik import solve_ik_batch

    rng = np.random.default_rng(4)
    targets = _mixed_targets(ws5, rng, 4)
    ref = np.radians([0, 36, 0, 36, 0.0])
    for method in ("kdtree", "mitm"):
        batch = solve_ik_batch(arm5, targets, ref, method=method, workspace=ws5)
        assert batch.method == method
        for i, t in enumerate(targets):
            _same(batch.result(i), solve_ik(arm5, t, ref, method=method, workspace=ws5))


@pytest.mark.slow
@pytest.mark.parametrize("which", ["ws5", "ws6"])
def test_mitm_near_mask_path_agrees_with_brute_force(which, request, monkeypatch):
    """Force the near-mask onto small chains (it is only built for >= 10^4 proximal rows)."""
    from plc_ctrl.model import grid, ik as ik_module

    monkeypatch.setattr(ik_module, "MITM_MASK_MIN_ROWS", 1)
    monkeypatch.setattr(ik_module, "MITM_SEED_MORE", 8)
    used = []
    real = grid.NearMask.near_cells
    monkeypatch.setattr(grid.NearMask, "near_cells", lambda self, x: used.append(1) or real(self, x))
    ws = request.getfixturevalue(which)
    geom = ChainGeometry.paper_arm(ws.n, tool_mm=ws.tool_mm)
    all_q = ws.all_q_rad()
    rng = np.random.default_rng(21)
    for split in (None, 2):
        solver = MitmSolver(geom.length_mm, geom.beta_rad, joint_angle_sets(geom), geom.tool_mm, split=split)
        assert solver.mask is not None
        for t in _mixed_targets(ws, rng, 6):
            ref = rng.integers(0, 10, ws.n) * math.radians(36)
            d_bf, idx = brute_force_nearest(ws.positions_mm, t)
            r = solver.solve(t, ref)
            assert r.error_mm == pytest.approx(d_bf, abs=1e-9) and r.solutions == len(idx)
            np.testing.assert_allclose(r.q_rad, all_q[idx[select_configuration(all_q[idx], ref)]], atol=1e-12)
    assert used  # the masked path ran


def test_unknown_cost_is_refused_on_the_fast_path(ws5):
    t = ws5.unique_positions_mm[10]
    with pytest.raises(ValueError, match="unknown cost"):
        ik_kdtree(ws5, t, np.zeros(5), "cheapest")


@pytest.mark.slow
@pytest.mark.parametrize("geom", [
    ChainGeometry(name="one", length_mm=[30.0], beta_rad=[0.5], teeth=2),  # 2 points: k=4 finds fewer
    ChainGeometry(name="still", length_mm=[30.0, 20.0], beta_rad=[0.5, 0.3], teeth=1),  # 1 point
    ChainGeometry(name="dup", length_mm=[30.0, 30.0], beta_rad=[0.0, math.radians(30)]),  # 10 per point
])
def test_batch_on_tiny_and_degenerate_workspaces(geom):
    from plc_ctrl.model.ik import ik_kdtree_batch

    ws = build_workspace(geom)
    targets = np.random.default_rng(1).normal(0, 40, (25, 3)) + geom.fk(np.zeros(geom.n))[1]
    batch = ik_kdtree_batch(ws, targets, np.zeros(geom.n))
    for i, t in enumerate(targets):
        _same(batch.result(i), ik_kdtree(ws, t, np.zeros(geom.n)))


# --------------------------------------------------------------------------- fast path = general path (property)
# A target is drawn as (kind, three numbers in [0, 1], an offset in mm, its scale) and placed
# in the workspace under test: on or near a reachable tip, on the z axis (tips that several
# configurations share), or anywhere in the bounding box widened by 20 mm.
_unit = st.floats(0.0, 1.0)
_target = st.tuples(st.sampled_from(["near", "axis", "box"]), st.tuples(_unit, _unit, _unit),
                    st.tuples(*[st.floats(-3.0, 3.0)] * 3), st.sampled_from([0.0, 1e-7, 1e-3, 0.3, 1.0]))


def _place(ws, drawn):
    kind, u, offset, scale = drawn
    P = ws.unique_positions_mm
    if kind == "near":
        return P[min(int(u[0] * len(P)), len(P) - 1)] + scale * np.array(offset)
    if kind == "axis":
        return np.array([scale, -scale, u[2] * P[:, 2].max()])
    lo, hi = P.min(0) - 20.0, P.max(0) + 20.0
    return lo + (hi - lo) * np.array(u)


def _identical(a, b):
    """Every field of two IK results, to the last bit (arrays by value)."""
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray) or isinstance(y, np.ndarray):
            assert np.array_equal(x, y), (f.name, x, y)
        else:
            assert x == y and type(x) is type(y), (f.name, x, y)


def _check_paths_agree(ws, rows, cost, kw):
    """ik_kdtree (cell-index fast path) and ik_kdtree_batch (one k = 2 query, vectorised
    selection) against the general tree path, target by target."""
    from plc_ctrl.model.ik import _ik_kdtree_tree, ik_kdtree_batch

    targets = np.array([_place(ws, d) for d, _ in rows])
    refs = np.array([t for _, t in rows]) * math.radians(36)
    general = [_ik_kdtree_tree(ws, t, r, cost, tol_mm=1e-6, teeth=None, **kw) for t, r in zip(targets, refs)]
    batch = ik_kdtree_batch(ws, targets, refs, cost, **kw)
    for i, (t, r, g) in enumerate(zip(targets, refs, general)):
        _identical(ik_kdtree(ws, t, r, cost, **kw), g)
        _same(batch.result(i), g)


@pytest.mark.slow
@settings(max_examples=150, deadline=None)
@given(st.lists(st.tuples(_target, st.lists(st.integers(0, 9), min_size=5, max_size=5)), min_size=1, max_size=12),
       st.sampled_from(["reference", "moves", "stiffness"]))
def test_fast_paths_equal_the_general_path_on_random_targets(arm5, ws5, rows, cost):
    kw = dict(stiffness_fn=None, direction=None)
    if cost == "stiffness":
        kw = dict(stiffness_fn=lambda q: firmed_compliance_q(arm5, q), direction=[1.0, 0.0, 0.5])
    _check_paths_agree(ws5, rows, cost, kw)


@pytest.fixture(scope="module")
def ws_shared():
    return build_workspace(ChainGeometry(name="dup", length_mm=[30.0, 30.0, 20.0, 25.0],
                                         beta_rad=[0.4, 0.0, math.radians(30), 0.3]))


@pytest.mark.slow
@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(_target, st.lists(st.integers(0, 9), min_size=4, max_size=4)), min_size=1, max_size=8),
       st.sampled_from(["reference", "moves"]))
def test_fast_paths_equal_the_general_path_where_most_tips_are_shared(ws_shared, rows, cost):
    """A straight unit hides joint 2's angle, so most tips have several configurations: the
    batch tie-breaks a lone shared tip without a second query, the single path falls back."""
    assert (ws_shared.lone_configuration < 0).mean() > 0.5
    _check_paths_agree(ws_shared, rows, cost, dict(stiffness_fn=None, direction=None))
