import argparse
import json
import math

import numpy as np
import pytest

from plc_ctrl.model import ChainGeometry
from plc_ctrl.commands.model_cli import register


def make_parser(geoms):
    def load_chain(config_path, chain):
        if config_path == "missing.yaml":
            raise FileNotFoundError("no such file")
        if chain is None:
            if len(geoms) != 1:
                raise ValueError("config has several chains: pass --chain")
            return next(iter(geoms.values()))
        if chain not in geoms:
            raise ValueError(f"no chain {chain!r}")
        return geoms[chain]

    ap = argparse.ArgumentParser(prog="plc")
    register(ap.add_subparsers(dest="command", required=True), load_chain)
    return ap


ARM = ChainGeometry.paper_arm(5, tool_mm=[0, 0, 5.0])
PIPE = ChainGeometry(name="pipe", length_mm=np.full(6, 30.0), beta_rad=math.radians(30),
                     joint_groups=((0, 1, 2, 3), (4,), (5,)), lock_tension_n=[35, 35, 35, 35, 30, 30])


def run(capsys, argv, geoms=None):
    ap = make_parser(geoms or {"arm": ARM})
    args = ap.parse_args(argv)
    rc = args.func(args)
    out, err = capsys.readouterr()
    return rc, out, err


def test_fk_json(capsys):
    rc, out, err = run(capsys, ["fk", "--config", "c.yaml", "--q-deg", "0", "36", "72", "0", "324", "--json"])
    assert rc == 0 and err == ""
    d = json.loads(out)
    R, p = ARM.fk(np.radians([0, 36, 72, 0, 324]))
    np.testing.assert_allclose(d["position_mm"], p, atol=1e-8)
    np.testing.assert_allclose(d["rotation"], R, atol=1e-8)
    assert set(d) >= {"position_mm", "rotation"}


def test_fk_human_and_bad_input(capsys):
    rc, out, _ = run(capsys, ["fk", "--config", "c.yaml", "--q-deg", "0", "0", "0", "0", "0"])
    assert rc == 0 and "tip at" in out and "mm" in out
    rc, out, err = run(capsys, ["fk", "--config", "c.yaml", "--q-deg", "0", "36"])
    assert rc == 2 and out == "" and "expected 5 angles" in err and "Traceback" not in err
    rc, _, err = run(capsys, ["fk", "--config", "c.yaml", "--q-deg", "nan", "0", "0", "0", "0"])
    assert rc == 2 and "finite" in err
    rc, _, err = run(capsys, ["fk", "--config", "missing.yaml", "--q-deg", "0"])
    assert rc == 2 and "missing.yaml" in err
    rc, _, err = run(capsys, ["fk", "--config", "c.yaml", "--chain", "nope", "--q-deg", "0"])
    assert rc == 2 and "nope" in err


@pytest.mark.slow
def test_ik_json_reachable_target(capsys, tmp_path):
    q = [36, 288, 0, 144, 324]
    _, p = ARM.fk(np.radians(q))
    argv = ["ik", "--config", "c.yaml", "--target-mm", *map(str, p), "--reference-deg", *map(str, q), "--json"]
    rc, out, _ = run(capsys, argv)
    assert rc == 0
    d = json.loads(out)
    assert set(d) >= {"q_deg", "position_mm", "error_mm", "method", "solutions"}
    np.testing.assert_allclose(d["q_deg"], q, atol=1e-9)
    assert d["error_mm"] == pytest.approx(0.0, abs=1e-8) and d["method"] == "kdtree" and d["solutions"] >= 1
    # with a cache file, twice, and via mitm: same answer
    cache = str(tmp_path / "ws.npz")
    for extra in (["--cache", cache], ["--cache", cache], ["--method", "mitm"]):
        rc, out, _ = run(capsys, argv + extra)
        assert rc == 0
        np.testing.assert_allclose(json.loads(out)["q_deg"], q, atol=1e-9)
    assert (tmp_path / "ws.npz").exists()


def test_ik_costs_and_errors(capsys):
    base = ["ik", "--config", "c.yaml", "--target-mm", "30", "0", "120"]
    rc, out, _ = run(capsys, base + ["--cost", "stiffness", "--direction", "1", "0", "0", "--json"])
    assert rc == 0 and json.loads(out)["cost"] == "stiffness"
    rc, _, err = run(capsys, base + ["--cost", "stiffness"])
    assert rc == 2 and "--direction" in err
    rc, _, err = run(capsys, base + ["--reference-deg", "0", "0"])
    assert rc == 2 and "expected 5 angles" in err
    rc, out, _ = run(capsys, base + ["--cost", "moves"])
    assert rc == 0 and "error" in out


def test_ik_groups_need_current_angles(capsys):
    geoms = {"pipe": PIPE}
    q_now = [36, 72, 0, 180, 0, 0]
    _, p = PIPE.fk(np.radians([36, 72, 0, 180, 144, 252]))
    base = ["ik", "--config", "p.yaml", "--target-mm", *map(str, p)]
    rc, _, err = run(capsys, base, geoms)
    assert rc == 2 and "--reference-deg" in err
    rc, out, _ = run(capsys, base + ["--reference-deg", *map(str, q_now), "--json"], geoms)
    assert rc == 0
    np.testing.assert_allclose(json.loads(out)["q_deg"], [36, 72, 0, 180, 144, 252], atol=1e-9)


def test_stiffness_json(capsys):
    rc, out, _ = run(capsys, ["stiffness", "--config", "c.yaml", "--q-deg", "0", "36", "72", "0", "0",
                              "--tension-n", "40", "--json"])
    assert rc == 0
    d = json.loads(out)
    C = np.array(d["compliance_mm_per_n"])
    assert C.shape == (3, 3)
    np.testing.assert_allclose([d["stiffness_n_per_mm"][a] for a in "xyz"], 1 / np.diag(C), rtol=1e-9)
    assert len(d["loosening_threshold_n"]) == 5 and all(f > 0 for f in d["loosening_threshold_n"])
    assert d["tension_n"] == [40.0] * 5
    # default tension: the chain's lock tension; per-group values
    rc, out, _ = run(capsys, ["stiffness", "--config", "p.yaml", "--q-deg", *["0"] * 6, "--json"], {"pipe": PIPE})
    assert json.loads(out)["tension_n"] == [35, 35, 35, 35, 30, 30]
    rc, _, err = run(capsys, ["stiffness", "--config", "c.yaml", "--q-deg", "0", "0", "0", "0", "0",
                              "--tension-n", "-3"])
    assert rc == 2 and "tension" in err
    rc, out, _ = run(capsys, ["stiffness", "--config", "c.yaml", "--q-deg", "0", "0", "0", "0", "0",
                              "--model", "beam"])
    assert rc == 0 and "N/mm" in out


@pytest.mark.slow
def test_workspace_json_and_plot(capsys, tmp_path):
    small = ChainGeometry.paper_arm(3, name="small")
    png = tmp_path / "ws.png"
    rc, out, _ = run(capsys, ["workspace", "--config", "c.yaml", "--json", "--plot", str(png)], {"small": small})
    assert rc == 0
    d = json.loads(out)
    assert d["configurations"] == 1000 and d["unique_positions"] == 1000
    assert d["resolution_mm"] > 0 and d["omnivariance_mm2"] > 0 and d["build_s"] >= 0
    assert png.exists() and png.stat().st_size > 1000
    big = ChainGeometry.paper_arm(16, name="big")
    rc, _, err = run(capsys, ["workspace", "--config", "c.yaml"], {"big": big})
    assert rc == 2 and "configurations" in err


@pytest.mark.slow
def test_stiffness_plot(capsys, tmp_path):
    small = ChainGeometry.paper_arm(3, name="small")
    png = tmp_path / "a.png"
    rc, out, _ = run(capsys, ["stiffness", "--config", "c.yaml", "--q-deg", "0", "36", "0", "--plot", str(png)],
                     {"small": small})
    assert rc == 0 and png.exists()


def test_missing_matplotlib_message(capsys, tmp_path, monkeypatch):
    import builtins

    real_import = builtins.__import__

    def fake_import(name, *a, **kw):
        if name == "matplotlib" or name.startswith("matplotlib."):
            raise ImportError("no matplotlib")
        return real_import(name, *a, **kw)

    monkeypatch.setattr(builtins, "__import__", fake_import)
    small = ChainGeometry.paper_arm(2, name="small")
    rc, _, err = run(capsys, ["workspace", "--config", "c.yaml", "--plot", str(tmp_path / "x.png")], {"s": small})
    assert rc == 1
    assert "matplotlib is not installed: pip install -e '.[plots]'" in err


# --------------------------------------------------------------------------- batch, reach, limits
@pytest.mark.slow
def test_ik_targets_file_equals_one_by_one(capsys, tmp_path):
    rng = np.random.default_rng(8)
    tips = ARM.fk(rng.integers(0, 10, (6, 5)) * math.radians(36))[1] + rng.normal(0, 1.0, (6, 3))
    tips = np.vstack([tips, [[0.0, 0.0, ARM.fk(np.zeros(5))[1][2]]]]).tolist()  # on the axis: many ties
    f = tmp_path / "targets.txt"
    f.write_text("# x y z\n" + "\n".join(" ".join(repr(v) for v in t) for t in tips[:4]) + "\n\n"
                 + "\n".join(", ".join(repr(v) for v in t) for t in tips[4:]) + "\n")
    ref = ["0", "36", "0", "36", "0"]
    rc, out, err = run(capsys, ["ik", "--config", "c.yaml", "--targets", str(f), "--reference-deg", *ref, "--json"])
    assert rc == 0
    d = json.loads(out)
    assert d["targets"] == len(tips) == len(d["results"])
    for t, res in zip(tips, d["results"]):
        rc, one, _ = run(capsys, ["ik", "--config", "c.yaml", "--target-mm", *map(repr, t), "--reference-deg", *ref,
                                  "--json"])
        single = json.loads(one)
        assert {k: single[k] for k in res} == res


@pytest.mark.slow
def test_ik_far_target_answers_but_is_not_reachable(capsys, tmp_path):
    rc, out, err = run(capsys, ["ik", "--config", "c.yaml", "--target-mm", "0", "0", "600", "--json"])
    d = json.loads(out)
    assert rc == 0 and d["reachable"] is False and d["error_mm"] > 400
    assert d["reach_tolerance_mm"] == 5.0 and d["reach_tolerance_from"] == "default"
    assert err.startswith("plc ik: warning: target (0, 0, 600) is out of reach") and err.count("\n") == 1
    q = [36, 288, 0, 144, 324]
    _, p = ARM.fk(np.radians(q))
    rc, out, err = run(capsys, ["ik", "--config", "c.yaml", "--target-mm", *map(str, p + 0.5), "--json"])
    assert json.loads(out)["reachable"] is True and err == ""
    # a cache changes nothing of the rule (one rule, whatever the method or cache)
    cache = str(tmp_path / "ws.npz")
    run(capsys, ["ik", "--config", "c.yaml", "--target-mm", "0", "0", "100", "--cache", cache])
    rc, out, err = run(capsys, ["ik", "--config", "c.yaml", "--target-mm", "0", "0", "600", "--cache", cache, "--json"])
    d = json.loads(out)
    assert d["reach_tolerance_from"] == "default" and d["reach_tolerance_mm"] == 5.0
    f = tmp_path / "t.txt"
    f.write_text("0 0 600\n" + " ".join(str(v) for v in (p + 0.5).tolist()) + "\n")
    rc, out, err = run(capsys, ["ik", "--config", "c.yaml", "--targets", str(f), "--json"])
    d = json.loads(out)
    assert [r["reachable"] for r in d["results"]] == [False, True] and d["reachable"] == 1
    assert "1 of 2 targets are out of reach" in err and "lines 1" in err


@pytest.mark.parametrize("text, message", [
    ("1 2\n", "t.txt:1: expected 3 numbers x y z"),
    ("0 0 100\n0 0 x\n", "t.txt:2: expected 3 numbers"),
    ("0 0 nan\n", "t.txt:1: values must be finite"),
    ("0 0 1e9\n", "t.txt:1: [0.0, 0.0, 1000000000.0] is more than"),
    ("# nothing\n\n", "no targets"),
])
def test_ik_targets_file_errors(capsys, tmp_path, text, message):
    f = tmp_path / "t.txt"
    f.write_text(text)
    rc, out, err = run(capsys, ["ik", "--config", "c.yaml", "--targets", str(f)])
    assert rc == 2 and out == "" and message in err and err.count("\n") == 1


def test_ik_target_and_targets_are_exclusive(capsys, tmp_path):
    with pytest.raises(SystemExit):
        run(capsys, ["ik", "--config", "c.yaml", "--target-mm", "0", "0", "1", "--targets", str(tmp_path)])
    rc, _, err = run(capsys, ["ik", "--config", "c.yaml", "--targets", str(tmp_path / "missing.txt")])
    assert rc == 2 and "--targets" in err and "No such file" in err


def test_stiffness_refuses_tension_above_the_tendon_limit(capsys):
    limited = ChainGeometry.paper_arm(3, name="limited", max_tension_n=[80, 80, 60])
    base = ["stiffness", "--config", "c.yaml", "--q-deg", "0", "0", "0"]
    rc, out, err = run(capsys, base + ["--tension-n", "70"], {"limited": limited})
    assert rc == 2 and out == ""
    assert "--tension-n: 70 N is above the maximum tendon tension of chain 'limited' (60 N, joint 3's tendon)" in err
    rc, out, _ = run(capsys, base + ["--tension-n", "60", "--json"], {"limited": limited})
    assert rc == 0 and json.loads(out)["tension_n"] == [60.0] * 3


def test_pipe_config_carries_the_tendon_limits():
    from plc_ctrl.commands.cli import load_chain

    g = load_chain("config/pipe_robot.yaml", None)
    np.testing.assert_array_equal(g.max_tension_n, [80.0] * 13 + [60.0] * 3)


@pytest.mark.parametrize("argv, message", [
    (["fk", "--q-deg", "0", "0", "400", "0", "0"], "--q-deg: joint 3: 400 deg is outside [-360, 360]"),
    (["fk", "--q-deg", "0", "0", "0", "0", "inf"], "--q-deg: values must be finite"),
    (["ik", "--target-mm", "0", "0", "inf"], "--target-mm: values must be finite"),
    (["ik", "--target-mm", "0", "0", "100", "--reference-deg", "0", "0", "0", "0", "-1000"], "--reference-deg: joint 5"),
    (["ik", "--target-mm", "0", "0", "100", "--cost", "stiffness", "--direction", "1e300", "0", "0"], "--direction"),
    (["ik", "--target-mm", "0", "0", "100", "--cost", "stiffness", "--direction", "0", "0", "nan"], "--direction"),
    (["stiffness", "--q-deg", "0", "0", "0", "0", "0", "--tension-n", "nan"], "--tension-n: must be a finite number"),
    (["stiffness", "--q-deg", "0", "0", "0", "0", "0", "--load-dir", "0", "0", "0"], "--load-dir: direction must be non-zero"),
    (["stiffness", "--q-deg", "0", "0", "0", "0", "720"], "--q-deg: joint 5"),
    (["workspace", "--max-configurations", "0"], "--max-configurations: must be in [1,"),
    (["workspace", "--q-deg", "0", "0", "nan", "0", "0"], "--q-deg: values must be finite"),
    (["locate", "--tip-mm", "0", "0", "inf"], "--tip-mm: values must be finite"),
])
def test_numeric_arguments_are_checked(capsys, argv, message):
    rc, out, err = run(capsys, [argv[0], "--config", "c.yaml", *argv[1:]])
    assert rc == 2 and out == "" and message in err, err
    assert err.count("\n") == 1 and "Traceback" not in err


@pytest.mark.slow
def test_json_never_holds_nan_or_infinity(capsys):
    def strict(text):
        return json.loads(text, parse_constant=lambda c: pytest.fail(f"JSON constant {c}"))

    # a load straight along the chain cannot open some joints: infinite thresholds become null
    straight = ChainGeometry(name="straight", length_mm=[30.0, 30.0], beta_rad=[0.0, 0.0])
    rc, out, _ = run(capsys, ["stiffness", "--config", "c.yaml", "--q-deg", "0", "0", "--load-dir", "0", "0", "-1",
                              "--json"], {"s": straight})
    d = strict(out)
    assert rc == 0 and None in d["loosening_threshold_n"]
    for argv in (["fk", "--q-deg", "0", "0", "0", "0", "0"], ["ik", "--target-mm", "0", "0", "900"],
                 ["locate", "--tip-mm", "0", "0", "900"], ["workspace", "--max-configurations", "1000000"]):
        rc, out, _ = run(capsys, [argv[0], "--config", "c.yaml", *argv[1:], "--json"])
        assert rc == 0
        strict(out)
