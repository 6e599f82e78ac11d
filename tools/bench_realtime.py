"""Benchmark: the real-time loop. Prints JSON.

plcd's real-time loop (``daemon.run_realtime``, python-can's virtual bus, the simulated robot)
on the pipe robot at 500 Hz for ``--ticks`` ticks (10⁴: 20 s), idle once started: the lateness
of each wake-up after its deadline and the compute time per tick (p50 / p99 / max), overruns,
and the loop thread's CPU use in % of one core; ``controller_step``: the part of the compute that is
Controller.step (the rest is the simulator, python-can and the shell). ``--rt`` / ``--cpu N`` as for plcd. With
``--compare`` (the default) the same run is repeated with the loop's old wait (asyncio.sleep to
1.5 ms before the deadline, spin the rest) as ``old_wait``. The machine's load average is
printed with it: on a shared machine the figures are the machine's as much as the loop's.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
from pathlib import Path

import numpy as np

from plc_ctrl.config import load_config
from plc_ctrl.daemon import run_realtime
from plc_ctrl.realtime import RealtimeRequest
from plc_ctrl.runtime import Session, SessionOptions

from bench_controller import time_controller_step  # (tools/ is on the path: these run as scripts)

ROOT = Path(__file__).resolve().parents[1]


def one_loop(ticks: int, rt: RealtimeRequest) -> dict:
    cfg = load_config(ROOT / "config" / "pipe_robot.yaml")
    session = Session(cfg, SessionOptions(bus="python-can"))
    step_s = time_controller_step(session)
    load_before = os.getloadavg()[0]
    try:
        timing = asyncio.run(run_realtime(session, ticks * cfg.period_s, rt=RealtimeRequest(
            rt=rt.rt, cpu=rt.cpu, priority=cfg.realtime.priority, timerfd=rt.timerfd)))
    finally:
        session.close()
    r = timing.report()
    ms = np.asarray(step_s) * 1e3
    # of the compute, the controller's own part (the rest: the simulator, python-can, the journal)
    r["controller_step"] = {"p50_ms": round(float(np.median(ms)), 3), "p99_ms": round(float(np.percentile(ms, 99)), 3),
                            "max_ms": round(float(ms.max()), 3)}
    r["state"] = session.controller.state
    r["load_average_1min"] = [round(load_before, 2), round(os.getloadavg()[0], 2)]  # before, after
    return r


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--ticks", type=int, default=10_000)
    p.add_argument("--rt", action="store_true", help="SCHED_FIFO, memory locked, GC frozen (as plcd --rt)")
    p.add_argument("--cpu", type=int, help="pin the loop to this CPU")
    p.add_argument("--no-compare", dest="compare", action="store_false", help="skip the old wait's run")
    args = p.parse_args()
    out = {"bench": "realtime", "config": "pipe_robot.yaml", "control_rate_hz": 500, "cpus": os.cpu_count(),
           "loop": one_loop(args.ticks, RealtimeRequest(rt=args.rt, cpu=args.cpu))}
    if args.compare:
        out["old_wait"] = one_loop(args.ticks, RealtimeRequest(rt=args.rt, cpu=args.cpu, timerfd=False))
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
