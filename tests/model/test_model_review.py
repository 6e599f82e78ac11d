"""Cases found in review: exact ties, corrupt caches, unwritable paths, far targets."""

from __future__ import annotations

import argparse
import math

import numpy as np
import pytest

from plc_ctrl.commands import model_cli
from plc_ctrl.model import ChainGeometry
from plc_ctrl.model.ik import solve_ik
from plc_ctrl.model.workspace import load_or_build_workspace


def arm():
    return ChainGeometry(name="arm", length_mm=np.full(5, 30.0), beta_rad=np.full(5, math.radians(30)))


@pytest.mark.slow
def test_exact_ties_give_the_same_configuration_in_both_solvers():
    g = arm()
    rng = np.random.default_rng(3)
    # targets on the z axis: many configurations reach the same tips, many tie exactly in cost
    for z in (109.37767, 120.0, 80.0):
        ref = rng.integers(0, 10, 5) * math.radians(36)
        a = solve_ik(g, (0.0, 0.0, z), ref, method="kdtree")
        b = solve_ik(g, (0.0, 0.0, z), ref, method="mitm")
        assert a.solutions == b.solutions
        assert np.allclose(a.q_rad, b.q_rad), (z, np.degrees(a.q_rad), np.degrees(b.q_rad))


def test_reviewed_tie_case():
    g = arm()
    ref = np.radians([0, 0, 0, 36, 288])
    a = solve_ik(g, (0, 0, 109.37767), ref, method="kdtree")
    b = solve_ik(g, (0, 0, 109.37767), ref, method="mitm")
    assert np.allclose(np.degrees(a.q_rad), [0, 108, 108, 0, 0])
    assert np.allclose(a.q_rad, b.q_rad)


@pytest.mark.slow
@pytest.mark.parametrize("content", [b"", b"PK\x03\x04garbage"])
def test_corrupt_cache_is_rebuilt(tmp_path, content):
    path = tmp_path / "ws.npz"
    path.write_bytes(content)
    ws, loaded = load_or_build_workspace(arm(), path)
    assert not loaded and ws.configurations == 100_000
    ws2, loaded2 = load_or_build_workspace(arm(), path)
    assert loaded2 and np.array_equal(ws2.positions_mm, ws.positions_mm)


def _cli(args, capsys):
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers(dest="command", required=True)
    model_cli.register(sub, lambda path, chain: arm())
    ns = parser.parse_args(args)
    rc = ns.func(ns)
    return rc, capsys.readouterr()


@pytest.mark.slow
def test_unwritable_cache_is_a_clear_error(tmp_path, capsys):
    rc, out = _cli(["workspace", "--config", "x.yaml", "--cache", str(tmp_path), "--json"], capsys)
    assert rc == 2
    assert str(tmp_path) in out.err and "Traceback" not in out.err


def test_target_too_far_is_refused(capsys):
    rc, out = _cli(["ik", "--config", "x.yaml", "--target-mm", "1e20", "0", "0", "--json"], capsys)
    assert rc == 2
    assert "--target-mm" in out.err and "no PLC chain reaches that far" in out.err


def test_degenerate_chain_is_refused_not_exhausted():
    g = ChainGeometry(name="s", length_mm=np.full(7, 30.0), beta_rad=np.zeros(7))
    with pytest.raises(ValueError, match="configurations reach the nearest point: a degenerate chain"):
        solve_ik(g, (0.0, 0.0, 100.0), None, method="mitm")
