"""locate_configurations and `plc locate`: every tooth configuration that fits a measured tip."""

import argparse
import itertools
import json
import math
import tracemalloc

import numpy as np
import pytest

from plc_ctrl.model import ChainGeometry
from plc_ctrl.model import locate
from plc_ctrl.model.locate import (
    _MitmLocator, _result, known_angle_sets, locate_configurations,
)
from plc_ctrl.commands.model_cli import register

STEP = math.radians(36.0)


def brute_force(geom, tip, tol, known):
    """Every configuration by plain FK: (count, sorted q, sorted errors, best error, nearest tip)."""
    N = geom.teeth
    teeth = np.array(list(itertools.product(range(N), repeat=geom.n)))
    q = teeth * (2 * math.pi / N)
    fixed = ~np.isnan(known)
    keep = np.all(np.isclose(q[:, fixed], np.mod(known[fixed], 2 * math.pi)), axis=1)
    q, teeth = q[keep], teeth[keep]
    tips = geom.fk(q)[1]
    err = np.linalg.norm(tips - tip, axis=1)
    order = np.lexsort(tuple(teeth[:, j] for j in range(geom.n - 1, -1, -1)) + (np.round(err, 9),))
    inside = order[err[order] <= tol + 1e-9]
    return len(inside), q[inside], err[inside], float(err[order[0]]), tips[order[0]]


def check_against_brute_force(geom, tip, tol, known, result, max_listed=20):
    count, q_bf, err_bf, best, nearest = brute_force(geom, tip, tol, known)
    assert result.count == count
    assert result.exact_count and result.complete
    assert result.truncated == (count > max_listed)
    np.testing.assert_allclose(result.q_rad, q_bf[:max_listed], atol=1e-12)
    np.testing.assert_allclose(result.error_mm, err_bf[:max_listed], atol=1e-9)
    assert result.best_error_mm == pytest.approx(best, abs=1e-9)
    np.testing.assert_allclose(result.nearest_tip_mm, nearest, atol=1e-9)


SMALL_CHAINS = [
    ChainGeometry.paper_arm(3, name="arm3"),
    ChainGeometry.paper_arm(4, name="arm4", tool_mm=[0.0, 0.0, 5.0]),
    ChainGeometry(name="odd4", length_mm=[30, 25, 20, 35.0], beta_rad=np.radians([30, 45, 0, 20.0]),
                  teeth=6, tool_mm=[3, -2, 10]),
    ChainGeometry.paper_arm(5, name="arm5"),
]


@pytest.mark.slow
@pytest.mark.parametrize("geom", SMALL_CHAINS, ids=lambda g: g.name)
def test_matches_brute_force_with_some_joints_known(geom):
    rng = np.random.default_rng(geom.n)
    N = geom.teeth
    for _ in range(6):
        truth = rng.integers(0, N, geom.n) * (2 * math.pi / N)
        known = truth.copy()
        known[rng.choice(geom.n, rng.integers(1, geom.n + 1), replace=False)] = np.nan
        tip = geom.fk(truth)[1] + rng.normal(0.0, 2.0, 3)
        tol = float(rng.choice([0.5, 3.0, 15.0]))
        for method in ("enumerate", "mitm"):
            r = locate_configurations(geom, tip, tol, known, method=method)
            assert r.method == method
            check_against_brute_force(geom, tip, tol, known, r)


def test_every_mitm_split_gives_the_same_answer():
    geom = SMALL_CHAINS[2]
    rng = np.random.default_rng(1)
    known = np.array([np.nan, np.nan, math.radians(120), np.nan])
    tip = geom.fk(np.radians([60, 0, 120, 300]))[1] + rng.normal(0, 1.0, 3)
    sets = known_angle_sets(geom, known)
    for split in [(0, 1), (0, 2), (1, 2), (1, 3), (2, 3), (0, 3), (3, 3)]:
        found = _MitmLocator(geom, sets, split).search(tip, 8.0, 20, max_count=10**9, max_rows=10**9)
        check_against_brute_force(geom, tip, 8.0, known, _result(geom, tip, 8.0, 20, found, "mitm", 0, ()))


def test_unique_answer_for_a_generic_arm_configuration():
    arm = ChainGeometry.paper_arm(5, tool_mm=[0.0, 0.0, 5.0])
    truth = np.radians([36, 288, 0, 144, 324.0])
    tip = arm.fk(truth)[1] + np.array([0.2, -0.1, 0.15])
    for unknown in ([1], [3], [0, 4], [2, 3]):
        known = truth.copy()
        known[unknown] = np.nan
        r = locate_configurations(arm, tip, 0.5, known)
        assert r.count == 1 and r.exact_count and not r.truncated
        np.testing.assert_allclose(r.q_rad, truth[None], atol=1e-12)
        np.testing.assert_allclose(r.nearest_q_rad, truth, atol=1e-12)
        assert r.best_error_mm == pytest.approx(np.linalg.norm([0.2, -0.1, 0.15]), abs=1e-9)
        assert r.unknown_joints == tuple(unknown) and r.candidates == 10 ** len(unknown)


def test_several_answers_when_the_tolerance_is_large():
    arm = ChainGeometry.paper_arm(5)
    truth = np.radians([0, 72, 144, 216, 288.0])
    known = np.full(5, np.nan)
    r = locate_configurations(arm, arm.fk(truth)[1], 20.0, known, max_listed=7)
    assert r.count > 7 and r.truncated and len(r.q_rad) == 7
    assert np.all(np.diff(r.error_mm) >= -1e-12)  # sorted by tip error
    np.testing.assert_allclose(r.q_rad[0], truth, atol=1e-12)  # the truth has error 0
    assert np.all(r.error_mm <= 20.0)


def test_nothing_within_tolerance_still_reports_the_nearest_tip():
    arm = ChainGeometry.paper_arm(4)
    known = np.array([np.nan, 0.0, np.nan, np.nan])
    tip = np.array([0.0, 0.0, 1000.0])
    for method in ("enumerate", "mitm"):
        r = locate_configurations(arm, tip, 1.0, known, method=method)
        assert r.count == 0 and r.exact_count and len(r.q_rad) == 0 and not r.truncated
        check_against_brute_force(arm, tip, 1.0, known, r)
        assert r.best_error_mm > 800.0
        assert np.linalg.norm(r.nearest_tip_mm - tip) == pytest.approx(r.best_error_mm)


def test_known_joints_are_always_respected():
    arm = ChainGeometry.paper_arm(5)
    known = np.radians([72.0, np.nan, 324.0, np.nan, np.nan])
    tip = arm.fk(np.radians([0, 36, 0, 36, 0.0]))[1]  # reached with other joints 1 and 3
    for method in ("enumerate", "mitm"):
        r = locate_configurations(arm, tip, 25.0, known, max_listed=1000, method=method)
        assert r.count > 0
        np.testing.assert_allclose(r.q_rad[:, [0, 2]], np.radians([[72.0, 324.0]] * r.count), atol=1e-12)
        np.testing.assert_allclose(r.nearest_q_rad[[0, 2]], np.radians([72.0, 324.0]), atol=1e-12)
    # -36 deg is the tooth at 324 deg
    r2 = locate_configurations(arm, tip, 25.0, np.radians([72.0, np.nan, -36.0, np.nan, np.nan]))
    assert r2.count == r.count


PIPE = ChainGeometry.paper_arm(16, name="pipe")


@pytest.mark.slow
def test_pipe_robot_with_the_rear_group_unknown_is_exact_and_bounded():
    truth = np.random.default_rng(16).integers(0, 10, 16) * STEP
    known = truth.copy()
    known[:13] = np.nan  # 10^13 candidates
    tracemalloc.start()
    r = locate_configurations(PIPE, PIPE.fk(truth)[1], 0.5, known)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert r.method == "mitm" and r.candidates == 10**13
    assert r.complete and r.exact_count and r.count > 1
    assert r.best_error_mm < 1e-9
    np.testing.assert_allclose(r.q_rad[0], truth, atol=1e-12)
    np.testing.assert_allclose(r.q_rad[:, 13:], np.tile(truth[13:], (len(r.q_rad), 1)), atol=1e-12)
    assert peak < 256 * 2**20


@pytest.mark.slow
def test_caps_say_at_least(monkeypatch):
    # small blocks and chunks, so that counting can stop between them
    monkeypatch.setattr(locate, "MAX_INNER_CONFIGURATIONS", 100)
    monkeypatch.setattr(locate, "CHUNK_ROWS", 500)
    arm8 = ChainGeometry.paper_arm(8)  # 10^8 candidates: meet in the middle, 10^4 rows of 10^4 tips
    truth = np.random.default_rng(3).integers(0, 10, 8) * STEP
    tip = arm8.fk(truth)[1]
    known = np.full(8, np.nan)
    full = locate_configurations(arm8, tip, 3.0, known)
    assert full.method == "mitm" and full.exact_count and full.count > 10
    capped = locate_configurations(arm8, tip, 3.0, known, max_count=5)
    assert not capped.exact_count and capped.complete and 5 <= capped.count < full.count
    np.testing.assert_allclose(capped.q_rad, full.q_rad, atol=1e-12)  # the list stays exact
    assert capped.best_error_mm == full.best_error_mm
    cut = locate_configurations(arm8, tip, 3.0, known, max_rows=5_000)  # less than one block
    assert not cut.exact_count and not cut.complete and cut.count <= full.count
    assert cut.best_error_mm >= full.best_error_mm  # the best found so far: an upper bound
    all_unknown = locate_configurations(PIPE, PIPE.fk(np.zeros(16))[1], 1.0, np.full(16, np.nan),
                                        max_rows=300_000)
    assert all_unknown.candidates == 10**16 and not all_unknown.complete and not all_unknown.exact_count
    assert all_unknown.count >= 0 and len(all_unknown.nearest_q_rad) == 16


@pytest.mark.parametrize("kwargs, message", [
    (dict(known_q_rad=np.zeros(4)), "expected 5 angles"),
    (dict(tip_mm=[0.0, np.nan, 100.0]), "tip_mm: values must be finite"),
    (dict(tip_mm=[0.0, 100.0]), "tip_mm: expected 3 values"),
    (dict(tolerance_mm=-1.0), "tolerance_mm: must be a finite number >= 0"),
    (dict(tolerance_mm=math.inf), "tolerance_mm"),
    (dict(known_q_rad=np.radians([0, 35, 0, 0, 0.0])), "joint 2 at 35 deg is not on a tooth"),
    (dict(known_q_rad=[0, math.inf, 0, 0, 0]), "joint 2 is infinite"),
    (dict(max_listed=-1), "max_listed"),
    (dict(method="guess"), "unknown locate method"),
])
def test_bad_input_is_one_clear_value_error(kwargs, message):
    args = dict(geometry=ChainGeometry.paper_arm(5), tip_mm=[0.0, 0.0, 100.0], tolerance_mm=1.0,
                known_q_rad=np.full(5, np.nan))
    args.update(kwargs)
    with pytest.raises(ValueError, match=message.replace("(", r"\(")):
        locate_configurations(**args)


# --------------------------------------------------------------------------- CLI
ARM = ChainGeometry.paper_arm(5, tool_mm=[0, 0, 5.0])


def run(capsys, argv, geom=ARM):
    ap = argparse.ArgumentParser(prog="plc")
    register(ap.add_subparsers(dest="command", required=True), lambda path, chain: geom)
    args = ap.parse_args(argv)
    rc = args.func(args)
    out, err = capsys.readouterr()
    return rc, out, err


def test_cli_unique_answer_json(capsys):
    truth = [36, 288, 0, 144, 324]
    tip = ARM.fk(np.radians(truth))[1]
    rc, out, err = run(capsys, ["locate", "--config", "c.yaml", "--tip-mm", *map(str, tip), "--tolerance-mm", "0.5",
                                "--known-deg", "36", "?", "0", "nan", "324", "--json"])
    assert rc == 0 and err == ""
    d = json.loads(out)
    assert d["matches"] == 1 and d["exact_count"] is True and d["listed"] == 1
    np.testing.assert_allclose(d["q_deg"], truth, atol=1e-9)
    assert d["configurations"][0]["error_mm"] == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(d["nearest_tip_mm"], tip, atol=1e-8)
    assert d["method"] == "enumerate" and d["unknown_joints"] == [2, 4]


@pytest.mark.slow
def test_cli_many_and_none(capsys):
    rc, out, _ = run(capsys, ["locate", "--config", "c.yaml", "--tip-mm", "40", "20", "110", "--tolerance-mm", "15",
                              "--json"])
    d = json.loads(out)
    assert rc == 0 and d["matches"] > 20 and d["listed"] == 20 and "q_deg" not in d
    assert d["matches"] == brute_force(ARM, np.array([40, 20, 110.0]), 15.0, np.full(5, np.nan))[0]
    rc, out, _ = run(capsys, ["locate", "--config", "c.yaml", "--tip-mm", "0", "0", "900"])
    assert rc == 0 and "no configuration within 1 mm" in out and "nearest tip" in out
    rc, out, _ = run(capsys, ["locate", "--config", "c.yaml", "--tip-mm", "0", "0", "900", "--json"])
    d = json.loads(out)
    assert d["matches"] == 0 and d["configurations"] == [] and d["best_error_mm"] > 700


@pytest.mark.parametrize("extra, message", [
    (["--known-deg", "0", "0"], "--known-deg: expected 5 values"),
    (["--known-deg", "0", "x", "0", "0", "0"], "joint 2: 'x' is neither a number nor '?'"),
    (["--known-deg", "0", "35", "0", "0", "0"], "joint 2: 35 deg is not on a tooth"),
    (["--known-deg", "0", "inf", "0", "0", "0"], "joint 2: inf is not a finite angle"),
    (["--tolerance-mm", "-1"], "--tolerance-mm: must be a finite number in (0"),
    (["--tolerance-mm", "nan"], "--tolerance-mm"),
    (["--max-listed", "-2"], "--max-listed"),
])
def test_cli_bad_input(capsys, extra, message):
    rc, out, err = run(capsys, ["locate", "--config", "c.yaml", "--tip-mm", "0", "0", "100", *extra])
    assert rc == 2 and out == "" and message in err
    assert err.count("\n") == 1 and "Traceback" not in err
    rc, _, err = run(capsys, ["locate", "--config", "c.yaml", "--tip-mm", "0", "nan", "100"])
    assert rc == 2 and "--tip-mm" in err
