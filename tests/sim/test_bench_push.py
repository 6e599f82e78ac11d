"""The paper's bench experiment on the simulator: the numbers of §VI and the figure's shape."""

from __future__ import annotations

import json

import numpy as np
import pytest

from plc_ctrl.commands import cli
from plc_ctrl.config import load_config
from plc_ctrl.sim.bench import simulate_bench_push

from tests.conftest import config_path

MEASURED_SEPARATION_N = {30.0: (14.0, 19.0), 40.0: (24.0, 26.0), 50.0: (28.0, 33.0)}


@pytest.fixture(scope="module")
def geometry():
    return load_config(config_path("bench_single_unit.yaml")).chain(None).geometry()


@pytest.mark.parametrize("tension_n", [30.0, 40.0, 50.0])
def test_separation_force_in_the_measured_interval(geometry, tension_n):
    r = simulate_bench_push(geometry, tension_n)
    lo, hi = MEASURED_SEPARATION_N[tension_n]
    assert lo <= r.separation_force_n <= hi
    assert r.separation_force_n == pytest.approx(0.6 * tension_n, rel=0.05)  # the lever model's 0.6 T


def test_firmed_slope_is_15_n_per_mm(geometry):
    for t in (30.0, 40.0, 50.0):
        assert simulate_bench_push(geometry, t).firmed_stiffness_n_per_mm == pytest.approx(15.0, abs=0.5)


def test_post_separation_slopes_are_parallel_and_lower(geometry):
    slopes = [simulate_bench_push(geometry, t).loosening_stiffness_n_per_mm for t in (30.0, 40.0, 50.0)]
    assert max(slopes) - min(slopes) < 0.01 * np.mean(slopes)
    assert all(1.0 < s < 15.0 for s in slopes)


def test_zero_tension_curve_is_flat(geometry):
    r = simulate_bench_push(geometry, 0.0)
    assert r.separation_force_n < 1.0
    assert r.loosening_stiffness_n_per_mm < 1.0
    assert r.force_n.max() < 8.0
    # the paper's stiffness ratio: firmed vs the slack joint, ≈ 8.07 / 0.85
    assert 5.0 < 15.0 / r.loosening_stiffness_n_per_mm < 25.0


def test_return_path_shows_hysteresis(geometry):
    r = simulate_bench_push(geometry, 40.0)
    out_f = np.interp(5.0, r.deflection_mm[r.outbound], r.force_n[r.outbound])
    back_d, back_f = r.deflection_mm[~r.outbound][::-1], r.force_n[~r.outbound][::-1]
    assert np.interp(5.0, back_d, back_f) < out_f - 0.3
    assert r.force_n[-1] == 0.0 and r.opening_rad[-1] == 0.0  # the teeth reseat at the end


@pytest.mark.slow
def test_cli_json_and_plot(tmp_path, capsys):
    png = tmp_path / "push.png"
    rc = cli.main(["experiment", "bench-push", "--config", str(config_path("bench_single_unit.yaml")),
                   "--tension-n", "40", "--json", "--plot", str(png)])
    assert rc == 0
    r = json.loads(capsys.readouterr().out)
    for key in ("firmed_stiffness_n_per_mm", "separation_force_n", "loosening_stiffness_n_per_mm", "curve"):
        assert key in r
    assert 24.0 <= r["separation_force_n"] <= 26.0
    assert r["curve"][0] == {"deflection_mm": 0.0, "force_n": 0.0, "direction": "out"}
    assert {p["direction"] for p in r["curve"]} == {"out", "back"}
    assert png.stat().st_size > 10_000


def test_cli_bad_input(capsys):
    assert cli.main(["experiment", "bench-push", "--config", str(config_path("bench_single_unit.yaml")),
                     "--tension-n", "-5"]) == 2
    assert "tensions must be >= 0" in capsys.readouterr().err
    assert cli.main(["experiment", "bench-push", "--config", "nope.yaml"]) == 2
    assert "nope.yaml: cannot read" in capsys.readouterr().err
