"""The benchmarks' JSON keeps its shape (figures are not checked: they are the machine's)."""

from __future__ import annotations

import importlib
import sys

import pytest

from .conftest import ROOT

sys.path.insert(0, str(ROOT / "tools"))  # the benchmarks import each other as plain modules
bench_controller = importlib.import_module("bench_controller")
bench_scale = importlib.import_module("bench_scale")
bench_realtime = importlib.import_module("bench_realtime")

STEP = {"median_us", "p99_us", "max_us"}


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


def test_bench_realtime_reports_the_loop():
    from plc_ctrl.realtime import RealtimeRequest

    r = bench_realtime.one_loop(100, RealtimeRequest())
    assert r["state"] == "STOPPED" and r["period_ms"] == 2.0
    assert {"lateness", "compute", "spin", "overruns", "cpu_percent", "load_average_1min", "controller_step"} <= set(r)
    assert 0 < r["controller_step"]["p50_ms"] <= r["compute"]["max_ms"]  # a part of the tick's compute
