"""Benchmark: the control loop's cost. Prints JSON.

For every shipped config, one lockstep run of a one-tooth move of each chain's last joint:
controller compute per tick (Controller.step alone, median / p99 / max), the whole tick (sim +
bus + controller), and how much faster than real time lockstep runs. Then what one trigger of
each state machine costs (``triggers``): the robot's hierarchical machine fires only on a phase
change, so it shows in p99 and max, not in the median.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from plc_ctrl.config import load_config
from plc_ctrl.control.controller import MoveJoint
from plc_ctrl.runtime import Session, SessionOptions

ROOT = Path(__file__).resolve().parents[1]


def bench(config: Path) -> dict:
    cfg = load_config(config)
    session = Session(cfg, SessionOptions())
    c = session.controller
    step_s: list[float] = []
    inner = c.step

    def timed(now_s, frames):
        t0 = time.perf_counter()
        out = inner(now_s, frames)
        step_s.append(time.perf_counter() - t0)
        return out

    c.step = timed  # type: ignore[method-assign]
    session.submit([MoveJoint(ch.name, ch.n_joints, ch.tooth_rad) for ch in cfg.chains])
    tick_s = []
    k = 0
    wall0 = time.perf_counter()
    while c.state not in ("STOPPED", "FAULT") and k < 100_000:
        t0 = time.perf_counter()
        session.tick(k * cfg.period_s)
        tick_s.append(time.perf_counter() - t0)
        k += 1
        if c.state == "IDLE" and not c.busy:
            c.request_stop()
    wall = time.perf_counter() - wall0
    session.close()

    def stats(xs):
        a = np.asarray(xs) * 1e6
        return {"median_us": round(float(np.median(a)), 1), "p99_us": round(float(np.percentile(a, 99)), 1),
                "max_us": round(float(a.max()), 1)}

    return {"config": config.name, "control_rate_hz": cfg.control_rate_hz, "ticks": k, "state": c.state,
            "controller_step": stats(step_s), "whole_tick": stats(tick_s),
            "period_us": round(1e6 * cfg.period_s, 1),
            "lockstep_speedup": round(k * cfg.period_s / wall, 1)}


def bench_triggers(rounds: int = 2000) -> dict:
    """What one trigger of each machine costs: the robot's hierarchical machine (a phase change)
    and the joints' machine (one joint of a 16-joint model list)."""
    from plc_ctrl.control.states import JointModel, RobotModel, make_joint_machine, make_robot_machine

    robot = RobotModel()
    make_robot_machine(robot)
    for t in ("connected", "configured", "enabled", "prepared"):
        robot.trigger(t)
    cycle = ("begin_reconfigure", "reconfigure_release", "reconfigure_rotate", "reconfigure_lock",
             "reconfigure_verify", "finish")
    t0 = time.perf_counter()
    for _ in range(rounds):
        for t in cycle:
            robot.trigger(t)
        robot.history.clear()
    hsm_us = (time.perf_counter() - t0) / (rounds * len(cycle)) * 1e6
    joints = [JointModel("c", j) for j in range(1, 17)]
    make_joint_machine(joints)
    jm = joints[0]
    cycle_j = ("release", "freed", "rotate", "lock", "locked")
    t0 = time.perf_counter()
    for _ in range(rounds):
        for t in cycle_j:
            jm.trigger(t)
        jm.history.clear()
    joint_us = (time.perf_counter() - t0) / (rounds * len(cycle_j)) * 1e6
    return {"robot_hsm_trigger_us": round(hsm_us, 1), "joint_machine_trigger_us": round(joint_us, 1)}


def main() -> None:
    print(json.dumps({"bench": "controller", "results": [bench(p) for p in sorted((ROOT / "config").glob("*.yaml"))],
                      "triggers": bench_triggers()}, indent=2))


if __name__ == "__main__":
    main()
