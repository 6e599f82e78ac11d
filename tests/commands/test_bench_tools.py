"""The benchmarks' JSON keeps its shape (figures are not checked: they are the machine's)."""

from __future__ import annotations

import importlib
import sys

import pytest

from tests.conftest import ROOT

sys.path.insert(0, str(ROOT / "tools"))  # the benchmarks import each other as plain modules
bench_controller = importlib.import_module("bench_controller")
bench_scale = importlib.import_module("bench_scale")
bench_realtime = importlib.import_module("bench_realtime")

STEP = {"median_us", "p99_us", "max_us"}


@pytest.mark.slow
def test_bench_controller_results_and_triggers():
    r = bench_controller.bench(ROOT / "config" / "gripper.yaml", runs=1)
    assert r["state"] == "STOPPED" and r["config"] == "gripper.yaml"
    assert set(r["controller_step"]) == set(r["whole_tick"]) == set(r["whole_tick_python_can"]) == STEP
    assert r["lockstep_speedup"] > 0 and r["lockstep_speedup_python_can"] > 0
    t = bench_controller.bench_task(ROOT / "config" / "tasks" / "gripper_fingertip.yaml", runs=1)
    assert t["config"] == "gripper" and t["lockstep_speedup"] > 0 and t["lockstep_speedup_python_can"] > 0
    parts = t["parts_us_per_tick"]
    assert set(parts) == {"controller_step", "sim_receive", "plant_step", "node_ticks", "whole_tick"}
    assert all(v > 0 for v in parts.values())
    assert sum(v for k, v in parts.items() if k != "whole_tick") < parts["whole_tick"]  # parts of the tick
    assert t["speedup_if_only_controller_step"] > 0
    trig = bench_controller.bench_triggers(rounds=8)
    assert set(trig) == {f"{k}{s}" for k in ("robot_hsm_trigger_us", "joint_machine_trigger_us", "group13_trigger_us")
                         for s in ("", "_transitions")}


def test_bench_scale_generates_chains_past_the_bus_budget():
    from plc_ctrl.busload import check_bus_budget
    from plc_ctrl.config import ConfigError

    cfg = bench_scale.chain_config(64)
    assert (cfg.chains[0].n_joints, len(cfg.node_ids)) == (64, 65)
    with pytest.raises(ConfigError):
        check_bus_budget(cfg)  # which is why the bench bypasses it
    r = bench_scale.bench(5, runs=1)
    assert (r["units"], r["nodes"], r["state"]) == (5, 6, "STOPPED")
    assert r["us_per_node_per_tick"] > 0


@pytest.mark.slow
def test_bench_realtime_puts_plcd_beside_a_null_loop_of_the_same_pacer():
    from plc_ctrl.config import load_config
    from plc_ctrl.shell.pacing import null_loop

    cfg = ROOT / "config" / "five_unit_arm.yaml"
    null = null_loop(50, load_config(cfg).period_s)
    run = bench_realtime.plcd_run(cfg, 100, loaded=False, rt=False, sim_process=True)
    parts = {"lateness", "compute", "spin", "overruns", "late_by_a_period", "cpu_percent", "steal_percent"}
    assert parts <= set(null) and parts <= set(run)
    assert (null["ticks"], null["waker"]) == (50, run["waker"])  # the same waker, its baseline
    assert run["ticks"] >= 100 and run["state"] == "STOPPED" and run["fault"] is None
    assert run["gc"]["frozen"] is True
    assert parts <= set(run["null_loop_beside"]) and run["null_loop_beside"]["ticks"] == 100  # at the same time
    v = bench_realtime.verdict(null, run)
    assert set(v) == {"overruns_over_null_percent_of_ticks", "p99_lateness_over_null_ms", "cpu_percent", "fault",
                      "overruns_over_null_beside_percent_of_ticks", "p99_lateness_over_null_beside_ms"}
