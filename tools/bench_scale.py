"""Benchmark: how the tick grows with the chain. Prints JSON.

One chain of N units (N = 5, 16, 32, 64), every joint its own tendon node plus the shaft node
(N + 1 nodes), at 250 Hz, generated here; the bus-budget check is bypassed (a 64-unit chain's
setpoints would take more than the 1 Mbit/s bus: this measures the software, not the bus). A
lockstep run of a one-tooth move of the last joint, through the exchange lockstep uses: the
whole tick (sim + controller) and Controller.step alone, median / p99 µs, and the median per node
(µs per node per tick). Each figure is a tick's median over ``--runs`` runs of the same
(deterministic) ticks.
"""

from __future__ import annotations

import argparse
import json
import os

import numpy as np
from bench_controller import one_run  # (tools/ is the script's directory)

from plc_ctrl.config import RobotConfig, parse_config

SIZES = (5, 16, 32, 64)
TENDON = {"released_position_mm": 0.0, "slack_position_mm": 2.0, "locked_position_mm": 4.0,
          "stiffness_n_per_mm": 20, "engage_tension_n": 10, "lock_tension_min_n": 30, "max_tension_n": 60,
          "max_speed_mm_s": 20, "max_accel_mm_s2": 200, "max_jerk_mm_s3": 4000}


def chain_config(n_units: int) -> RobotConfig:
    """A five-unit arm grown to ``n_units`` (parse_config: no bus-budget check)."""
    return parse_config({
        "name": f"chain_{n_units}", "control_rate_hz": 250,
        "bus": {"bitrate": 1_000_000, "status_rate_hz": 125, "heartbeat_rate_hz": 10, "node_watchdog_s": 0.1},
        "safety": {"heartbeat_timeout_s": 0.35, "telemetry_timeout_s": 0.05},
        "chains": [{
            "name": "arm", "unit_defaults": {"length_mm": 30, "beta_deg": 30, "teeth": 10},
            "units": [{} for _ in range(n_units)],
            "shaft": {"node_id": 127, "max_speed_deg_s": 180, "max_accel_deg_s2": 720, "max_jerk_deg_s3": 7200,
                      "torque_limit_nmm": 200},
            "tendon_groups": [{"name": f"j{j}", "joints": [j], "node_id": j, **TENDON}
                              for j in range(1, n_units + 1)],
        }],
    }, f"<generated {n_units}-unit chain>")


def bench(n_units: int, runs: int) -> dict:
    cfg = chain_config(n_units)
    got = [one_run(cfg, "auto") for _ in range(runs)]
    step = np.median([g[0] for g in got], axis=0) * 1e6
    tick = np.median([g[1] for g in got], axis=0) * 1e6
    nodes = n_units + 1
    return {"units": n_units, "nodes": nodes, "ticks": len(tick), "state": got[0][4],
            "whole_tick_us": {"median": round(float(np.median(tick)), 1), "p99": round(float(np.percentile(tick, 99)), 1)},
            "controller_step_us": {"median": round(float(np.median(step)), 1),
                                   "p99": round(float(np.percentile(step, 99)), 1)},
            "us_per_node_per_tick": round(float(np.median(tick)) / nodes, 2),
            "controller_us_per_node_per_tick": round(float(np.median(step)) / nodes, 2),
            "lockstep_speedup": round(cfg.period_s * 1e6 / float(np.mean(tick)), 1)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=3, help="lockstep runs per size (default 3)")
    args = p.parse_args()
    print(json.dumps({"bench": "scale", "control_rate_hz": 250, "runs": args.runs,
                      "load_average_1min": round(os.getloadavg()[0], 2),
                      "results": [bench(n, args.runs) for n in SIZES]}, indent=2))


if __name__ == "__main__":
    main()
