import math

import numpy as np
import pytest

from plc_ctrl.model.kinematics import ChainGeometry, chain_fk, tooth_angles_rad
from plc_ctrl.model.workspace import (
    build_workspace, enumerate_tips, load_or_build_workspace, load_workspace,
    local_omnivariance_mm2, omnivariance_mm2, reach_resolution_mm, save_workspace,
)


def test_five_unit_arm_has_1e5_configurations(ws5):
    assert ws5.configurations == 10**5  # the paper's 10^5 configurations
    assert ws5.positions_mm.shape == (10**5, 3)
    assert 90_000 < ws5.unique_positions <= 10**5


def test_enumeration_equals_fk(arm5, ws5):
    idx = np.random.default_rng(0).choice(10**5, 300, replace=False)
    idx = np.r_[idx, 0, 99_999, 12_345]
    q = ws5.q_rad(idx)
    _, p = arm5.fk(q)
    np.testing.assert_allclose(ws5.positions_mm[idx], p, atol=1e-11)
    # lexicographic order: joint 1 most significant
    np.testing.assert_allclose(ws5.q_rad([12_345])[0], np.radians([36, 72, 108, 144, 180]))


def test_mixed_angle_sets_and_straight_units():
    sets = (tooth_angles_rad(4), np.array([0.3]), tooth_angles_rad(3))
    L, b = [30.0, 20.0, 25.0], [0.5, 0.0, 0.2]
    pts = enumerate_tips(L, b, sets, [1.0, 0.0, 2.0])
    assert pts.shape == (12, 3)
    grid = np.stack(np.meshgrid(*sets, indexing="ij"), -1).reshape(-1, 3)
    _, p = chain_fk(grid, L, b, [1.0, 0.0, 2.0])
    np.testing.assert_allclose(pts, p, atol=1e-12)


def test_duplicate_positions_map_to_all_configurations():
    # unit 1 straight: q1 only spins the chain about its own axis, so tips depend on q1+q2
    g = ChainGeometry(name="dup", length_mm=[30.0, 30.0], beta_rad=[0.0, math.radians(30)], teeth=10)
    ws = build_workspace(g)
    assert ws.configurations == 100 and ws.unique_positions == 10
    for u in range(ws.unique_positions):
        cfg = ws.configs_of_unique(u)
        assert len(cfg) == 10
        np.testing.assert_allclose(ws.positions_mm[cfg] - ws.unique_positions_mm[u], 0.0, atol=1e-9)
    _, p = g.fk(np.radians([36.0, 0.0]))
    cfg = ws.configurations_at(p)
    q = np.degrees(ws.q_rad(cfg))
    np.testing.assert_allclose(np.round(q.sum(axis=1)) % 360, 36)
    assert len(cfg) == 10
    # CSR is consistent
    assert ws.starts[-1] == ws.configurations
    np.testing.assert_array_equal(ws.inverse[ws.order[ws.starts[:-1]]], np.arange(10))
    assert ws.position_key(p) == ws.position_key(p + 1e-9)


def test_resolution_metric_matches_bruteforce():
    pts = np.random.default_rng(3).normal(size=(400, 3)) * 10
    d = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    assert reach_resolution_mm(pts) == pytest.approx(d.min(axis=1).max())


def test_omnivariance_of_known_cloud():
    # box of half-widths a, b, c uniform on a grid: covariance diag(a^2, b^2, c^2) (1/N)
    pts = np.array([[x, y, z] for x in (-1, 1) for y in (-2, 2) for z in (-3, 3)], float)
    assert omnivariance_mm2(pts) == pytest.approx((1 * 4 * 9) ** (1 / 3))
    # rotation invariant
    th = 0.7
    R = np.array([[math.cos(th), -math.sin(th), 0], [math.sin(th), math.cos(th), 0], [0, 0, 1]])
    assert omnivariance_mm2(pts @ R.T) == pytest.approx((36) ** (1 / 3))
    # a planar cloud has zero omnivariance
    assert omnivariance_mm2(pts * [1, 1, 0]) == pytest.approx(0.0, abs=1e-12)
    loc = local_omnivariance_mm2(pts, k=8)
    np.testing.assert_allclose(loc, 36 ** (1 / 3))


def test_five_unit_metrics(ws5):
    r = ws5.resolution_mm()
    assert 1.0 < r < 10.0
    o = ws5.omnivariance_mm2()
    assert 1000 < o < 3000


def test_cache_roundtrip(tmp_path, arm5):
    g = ChainGeometry.paper_arm(3)
    path = tmp_path / "cache" / "ws.npz"
    ws, loaded = load_or_build_workspace(g, path)
    assert not loaded and path.exists()
    ws2, loaded2 = load_or_build_workspace(g, path)
    assert loaded2
    np.testing.assert_array_equal(ws2.unique_positions_mm, ws.unique_positions_mm)
    np.testing.assert_array_equal(ws2.order, ws.order)
    assert ws2.tree.query([10.0, 0.0, 40.0])[1] == ws.tree.query([10.0, 0.0, 40.0])[1]
    # another geometry does not load the stale cache
    g2 = ChainGeometry.paper_arm(3, tool_mm=[0, 0, 2])
    assert load_workspace(path, expected_key=build_workspace(g2).key) is None
    ws3, loaded3 = load_or_build_workspace(g2, path)
    assert not loaded3 and ws3.key != ws.key
    # garbage file -> rebuild, no crash
    path.write_bytes(b"not a zip")
    assert load_workspace(path) is None
    save_workspace(ws, path)
    assert load_workspace(path, ws.key) is not None


def test_refuses_huge_enumeration():
    with pytest.raises(ValueError, match="mitm"):
        build_workspace(ChainGeometry.paper_arm(10))
