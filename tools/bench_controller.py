"""Benchmark: the control loop's cost. Prints JSON.

For every shipped config (``results``), lockstep runs of a one-tooth move of each chain's last
joint: controller compute per tick (Controller.step alone, median / p99 / max), the whole tick
(sim + bus + controller), and how much faster than real time lockstep runs — through the
in-process exchange lockstep uses, and through python-can's virtual bus (the old path,
``..._python_can``) in the same run. Lockstep is deterministic, so the runs repeat the same ticks:
a tick's figure is its median over the runs (the machine is shared: this drops a tick preempted
in one run), a speedup is the best run's. ``tasks``: the same two speedups for the shipped task
files, and where a task's tick goes (``parts_us_per_tick``: Controller.step, the simulator's
receive, the plants' steps, the nodes' ticks, the whole tick) with the speedup lockstep would reach
if everything but Controller.step cost nothing. ``triggers``: one trigger of each state machine through the trigger tables the controller
uses and through transitions itself (``..._transitions``), and the trigger of a 13-joint tendon
group (the pipe robot's rear group) both ways.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np

from plc_ctrl.config import RobotConfig, load_config
from plc_ctrl.control.goals import MoveJoint
from plc_ctrl.shell.session import Session, SessionOptions, run_lockstep, starting_estimate
from plc_ctrl.control.tasks import load_task

ROOT = Path(__file__).resolve().parents[1]
BUSES = {"exchange": "auto", "python_can": "python-can"}


def stats(xs) -> dict:
    a = np.asarray(xs) * 1e6
    return {"median_us": round(float(np.median(a)), 1), "p99_us": round(float(np.percentile(a, 99)), 1),
            "max_us": round(float(a.max()), 1)}


def time_controller_step(session: Session) -> list[float]:
    """Wrap the session's Controller.step to time each call (s); the list fills as it runs."""
    c, got = session.controller, []
    inner = c.step

    def timed(now_s, frames):
        t0 = time.perf_counter()
        out = inner(now_s, frames)
        got.append(time.perf_counter() - t0)
        return out

    c.step = timed  # type: ignore[method-assign]
    return got


def one_run(cfg: RobotConfig, bus: str) -> tuple[list[float], list[float], int, float, str]:
    """(Controller.step per tick, whole tick per tick, ticks, wall s, end state) of one lockstep run."""
    session = Session(cfg, SessionOptions(bus=bus))
    c = session.controller
    step_s = time_controller_step(session)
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
    return step_s, tick_s, k, wall, c.state


def bench(config: Path, runs: int) -> dict:
    cfg = load_config(config)
    got: dict[str, list] = {name: [] for name in BUSES}
    for _ in range(runs):  # interleaved, so both paths see the same machine
        for name, bus in BUSES.items():
            got[name].append(one_run(cfg, bus))
    step, tick, k, _, state = got["exchange"][0]
    per_tick = {name: (np.median([r[0] for r in rs], axis=0), np.median([r[1] for r in rs], axis=0))
                for name, rs in got.items()}
    best = {name: max(k * cfg.period_s / r[3] for r in rs) for name, rs in got.items()}
    return {"config": config.name, "control_rate_hz": cfg.control_rate_hz, "ticks": k, "state": state,
            "controller_step": stats(per_tick["exchange"][0]), "whole_tick": stats(per_tick["exchange"][1]),
            "whole_tick_python_can": stats(per_tick["python_can"][1]),
            "period_us": round(1e6 * cfg.period_s, 1),
            "lockstep_speedup": round(best["exchange"], 1),
            "lockstep_speedup_python_can": round(best["python_can"], 1)}


# the tasks timed (the paper's runs and grasps need their scenarios, and would only make the bench longer)
TASK_CONFIGS = {"arm_reconfigure": "five_unit_arm.yaml", "gripper_fingertip": "gripper.yaml",
                "pipe_front": "pipe_robot.yaml", "pipe_screw": "pipe_robot.yaml"}


def tick_parts(session: Session) -> dict[str, float]:
    """Wrap the parts of a lockstep tick to time them (s, summed); the dict fills as it runs."""
    spent = {"controller_step": 0.0, "sim_receive": 0.0, "plant_step": 0.0, "node_ticks": 0.0}
    clock = time.perf_counter

    def timed(obj, name: str, part: str) -> None:
        inner = getattr(obj, name)

        def run(*args):
            t0 = clock()
            out = inner(*args)
            spent[part] += clock() - t0
            return out
        setattr(obj, name, run)

    timed(session.controller, "step", "controller_step")
    timed(session.sim, "receive", "sim_receive")
    for chain in session.sim.chains.values():
        timed(chain, "step", "plant_step")
    for node in session.sim.nodes.values():
        timed(node, "tick", "node_ticks")
    return spent


def task_parts(cfg: RobotConfig, goals) -> dict:
    """Where a task's lockstep tick goes (µs a tick, a run of its own: the timers cost a little), and
    the speedup lockstep could reach were everything but Controller.step free."""
    session = Session(cfg, SessionOptions(bus="auto"))
    spent = tick_parts(session)
    session.submit(list(goals))
    t0 = time.perf_counter()
    r = run_lockstep(session)
    wall = time.perf_counter() - t0
    session.close()
    per_tick = {k: round(1e6 * v / r["ticks"], 1) for k, v in spent.items()}
    per_tick["whole_tick"] = round(1e6 * wall / r["ticks"], 1)
    return {"parts_us_per_tick": per_tick,
            "speedup_if_only_controller_step": round(1e6 * cfg.period_s / per_tick["controller_step"], 1)}


def bench_task(task_path: Path, runs: int) -> dict:
    cfg = load_config(ROOT / "config" / TASK_CONFIGS[task_path.stem])
    task = load_task(task_path, cfg, starting_estimate(cfg, None)[0])
    best: dict[str, float] = {}
    for _ in range(runs):
        for name, bus in BUSES.items():
            session = Session(cfg, SessionOptions(bus=bus))
            session.submit(list(task.goals))
            t0 = time.perf_counter()
            r = run_lockstep(session)
            wall = time.perf_counter() - t0
            session.close()
            assert r["state"] == "STOPPED", (task_path.name, r["fault"])
            best[name] = max(best.get(name, 0.0), r["sim_s"] / wall)
    return {"task": task_path.name, "config": cfg.name, "sim_s": r["sim_s"], "ticks": r["ticks"],
            "lockstep_speedup": round(best["exchange"], 1),
            "lockstep_speedup_python_can": round(best["python_can"], 1), **task_parts(cfg, task.goals)}


def _per_trigger_us(fire, rounds: int) -> float:
    t0 = time.perf_counter()
    for _ in range(rounds):
        fire()
    return (time.perf_counter() - t0) / rounds * 1e6


def bench_triggers(rounds: int = 2000) -> dict:
    """What one trigger costs: the robot's hierarchical machine (a phase change), one joint of a
    16-joint model list, and a 13-joint group (fire_group), through the tables and through
    transitions."""
    from plc_ctrl.control.states import JointModel, RobotModel, fire_group, make_joint_machine, make_robot_machine

    out: dict[str, float] = {}
    for fast, suffix in ((True, ""), (False, "_transitions")):
        robot = RobotModel()
        make_robot_machine(robot, fast=fast)
        for t in ("connected", "configured", "enabled", "prepared"):
            robot.trigger(t)
        cycle = ("begin_reconfigure", "reconfigure_release", "reconfigure_rotate", "reconfigure_lock",
                 "reconfigure_verify", "finish")

        def robot_cycle():
            for t in cycle:
                robot.trigger(t)
            robot.history.clear()

        joints = [JointModel("c", j) for j in range(1, 17)]
        make_joint_machine(joints, fast=fast)
        jm = joints[0]
        cycle_j = ("release", "freed", "rotate", "lock", "locked")

        def joint_cycle():
            for t in cycle_j:
                jm.trigger(t)
            jm.history.clear()

        group = joints[:13]
        cycle_g = ("release", "freed", "lock", "locked")

        def group_cycle():
            for t in cycle_g:
                fire_group(group, t)
            for j in group:
                j.history.clear()

        out[f"robot_hsm_trigger_us{suffix}"] = round(_per_trigger_us(robot_cycle, rounds) / len(cycle), 1)
        out[f"joint_machine_trigger_us{suffix}"] = round(_per_trigger_us(joint_cycle, rounds) / len(cycle_j), 1)
        out[f"group13_trigger_us{suffix}"] = round(_per_trigger_us(group_cycle, rounds // 4) / len(cycle_g), 1)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=3, help="lockstep runs per config and path (default 3)")
    args = p.parse_args()
    print(json.dumps({"bench": "controller", "runs": args.runs, "load_average_1min": round(os.getloadavg()[0], 2),
                      "results": [bench(c, args.runs) for c in sorted((ROOT / "config").glob("*.yaml"))],
                      "tasks": [bench_task(ROOT / "config" / "tasks" / f"{t}.yaml", args.runs) for t in sorted(TASK_CONFIGS)],
                      "triggers": bench_triggers()}, indent=2))


if __name__ == "__main__":
    main()
