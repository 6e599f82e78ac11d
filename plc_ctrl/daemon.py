"""plcd: the asyncio shell around the deterministic Controller.

- ``--sim --run TASK``: lockstep on a virtual clock, as fast as the CPU allows; exits when done.
- otherwise: real time on ``time.monotonic()``, one tick per control period at absolute
  deadlines (read → update → write), lateness and compute time measured, overruns counted and
  skipped (never bunched); SIGINT/SIGTERM stop cleanly with all joints locked. The loop sleeps
  until ~200 µs before each deadline (a timerfd, plc_ctrl/realtime.py) and spins the rest;
  ``--rt`` asks for SCHED_FIFO, locked memory and a frozen GC, ``--cpu N`` pins it.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import signal
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from plc_ctrl.config import ConfigError, load_config
from plc_ctrl.io.eventlog import EventLog, session_start_record
from plc_ctrl.io.journal import JournalError
from plc_ctrl.jsonout import dumps
from plc_ctrl.realtime import RealtimeGrant, RealtimeRequest, Waker, apply_realtime, collect_garbage_if_due
from plc_ctrl.reader import argument_problem
from plc_ctrl.runtime import Session, SessionOptions, run_lockstep, starting_estimate
from plc_ctrl.services import ServiceOptions, start_services
from plc_ctrl.signals import Signals
from plc_ctrl.tasks import Task, load_task

EXIT_OK = 0
EXIT_FAULT = 1
EXIT_USAGE = 2


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="plcd", description="PLC robot control daemon")
    p.add_argument("--config", required=True, help="robot config YAML (config/*.yaml)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--sim", action="store_true", help="simulated firmware on a virtual CAN bus")
    src.add_argument("--interface", help="python-can interface for hardware, e.g. socketcan")
    p.add_argument("--channel", help="CAN channel, e.g. can0 (with --interface)")
    p.add_argument("--run", metavar="TASK", help="task file to execute, then exit")
    p.add_argument("--scenario", metavar="FILE", help="with --sim: faults, loads and screws to inject (YAML)")
    p.add_argument("--clear-faults", action="store_true",
                   help="clear faults the nodes latched before plcd started (after you have checked why)")
    p.add_argument("--state-dir", type=Path, help="directory for events.jsonl and journal.json")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    p.add_argument("--realtime", action="store_true", help="with --sim --run: run on the wall clock, not lockstep")
    p.add_argument("--duration-s", type=float, help="real-time mode: stop by itself after this long")
    p.add_argument("--max-sim-s", type=float, default=600.0, help="lockstep: give up after this much virtual time")
    p.add_argument("--socket", type=Path, help="serve the API here (default in real time: STATE_DIR/plcd.sock)")
    p.add_argument("--record", metavar="DIR", type=Path,
                   help="record the bus (DIR/can.log, candump format) and telemetry (DIR/telemetry.mcap)")
    p.add_argument("--rt", action="store_true",
                   help="real-time loop: SCHED_FIFO at the config's realtime.priority, memory locked, GC frozen "
                        "(each refused with one line when not permitted; plcd carries on without it)")
    p.add_argument("--cpu", type=int, metavar="N", help="real-time loop: pin it to CPU N")
    return p


class LoopTiming:
    """Per tick: lateness (woken after the deadline), compute time, and the time spun before the
    deadline (percentiles over the last ``window`` ticks, kept in arrays allocated up front; the
    maxima over the whole run); overruns counted; the loop thread's CPU use between ``start`` and
    ``stop``."""

    PARTS = ("lateness", "compute", "spin")

    def __init__(self, period_s: float, window: int = 1 << 19):
        self.period_s = period_s
        self.ticks = 0
        self._s = np.zeros((len(self.PARTS), window))
        self._max_s = np.zeros(len(self.PARTS))
        self.overruns = 0
        self.skipped_ticks = 0
        self.waker = ""
        self.grant: RealtimeGrant | None = None
        self._wall_s = self._cpu_s = 0.0

    def start(self) -> None:
        self._wall_s, self._cpu_s = time.monotonic(), time.thread_time()

    def stop(self) -> None:
        self._wall_s, self._cpu_s = time.monotonic() - self._wall_s, time.thread_time() - self._cpu_s

    def record(self, lateness_s: float, compute_s: float, spin_s: float) -> None:
        column = self._s[:, self.ticks % self._s.shape[1]]
        column[:] = (lateness_s, compute_s, spin_s)
        np.maximum(self._max_s, column, out=self._max_s)
        self.ticks += 1

    def recent_s(self, part: str, count: int) -> np.ndarray:
        """The last ``count`` (or fewer) samples of one part, oldest first (the API's window)."""
        n = min(self.ticks, self._s.shape[1], count)
        columns = np.arange(self.ticks - n, self.ticks) % self._s.shape[1]
        return self._s[self.PARTS.index(part), columns]

    def report(self) -> dict[str, Any]:
        n = min(self.ticks, self._s.shape[1])

        def pct(i: int) -> dict[str, float]:
            if not n:
                return {}
            a = self._s[i, :n] * 1e3
            return {"p50_ms": round(float(np.percentile(a, 50)), 3), "p99_ms": round(float(np.percentile(a, 99)), 3),
                    "max_ms": round(float(self._max_s[i]) * 1e3, 3)}

        out: dict[str, Any] = {"period_ms": round(self.period_s * 1e3, 3), "ticks": self.ticks}
        out.update({part: pct(i) for i, part in enumerate(self.PARTS)})
        out.update({
            "overruns": self.overruns, "skipped_ticks": self.skipped_ticks,
            "cpu_percent": round(100.0 * self._cpu_s / self._wall_s, 1) if self._wall_s > 0 else None,
            "waker": self.waker})
        if n < self.ticks:
            out["percentiles_over_last_ticks"] = n
        if self.grant is not None:
            out["realtime"] = self.grant.report()
        return out


async def _sleep_until(deadline: float, waker: Waker) -> float:
    """Sleep to ``waker.margin_s`` before the deadline, spin the rest; how long it spun."""
    # always yield once, so signal handlers and other tasks run even when every tick is tight
    await waker.wait_until(deadline - waker.margin_s)
    spin_from = time.monotonic()
    while time.monotonic() < deadline:
        pass
    return max(0.0, deadline - spin_from)


def _start_realtime(session: Session, rt: RealtimeRequest | None, timing: LoopTiming) -> tuple[RealtimeGrant, Waker]:
    """The loop's kernel requests (each refusal one line on stderr and in the log) and its waker."""
    grant = apply_realtime(rt or RealtimeRequest())
    for line in grant.refused:
        print(f"plcd: {line}", file=sys.stderr)
        session._log({"t": 0.0, "event": "realtime_refused", "level": "warning", "message": line})
    waker = Waker(grant.request.timerfd)
    timing.grant, timing.waker = grant, waker.kind
    return grant, waker


async def run_realtime(session: Session, duration_s: float | None = None, signals: Signals | None = None,
                       rt: RealtimeRequest | None = None, services: ServiceOptions | None = None) -> LoopTiming:
    c = session.controller
    period = session.cfg.period_s
    timing = LoopTiming(period)
    grant, waker = _start_realtime(session, rt, timing)
    loop = asyncio.get_running_loop()
    signals = signals or Signals()

    def on_signal() -> None:
        signals.stops += 1
        c.request_stop()
        session._log({"t": time.monotonic() - t0, "event": "signal", "level": "info", "count": signals.stops})
        if signals.stops > 1:
            _say_still_stopping(session)

    def on_clear() -> None:
        signals.clears += 1
        c.request_clear_faults()
        session._log({"t": time.monotonic() - t0, "event": "signal", "level": "info", "signal": "SIGUSR1",
                      "action": "clear faults"})

    if signals.stops:  # one came during start-up
        c.request_stop()
    if signals.clears:
        c.request_clear_faults()

    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, on_signal)
    loop.add_signal_handler(signal.SIGUSR1, on_clear)
    t0 = time.monotonic()
    beside = await start_services(session, timing, services)  # the API, systemd: beside the tick, never in it
    k = 0
    fault_since: float | None = None
    timing.start()
    try:
        while True:
            deadline = t0 + k * period
            spun = await _sleep_until(deadline, waker)
            woke = time.monotonic()
            session.tick(woke - t0)
            done = time.monotonic()
            timing.record(woke - deadline, done - woke, spun)
            if c.state == "STOPPED":
                break
            if c.state == "FAULT":
                if signals.stops or (duration_s is not None and woke - t0 >= duration_s):
                    break  # a held robot stops where it is
                if getattr(session, "exit_when_idle", False):  # a task run ends on a fault, after a short hold
                    fault_since = woke if fault_since is None else fault_since
                    if woke - fault_since > 0.5:
                        break
            else:
                fault_since = None
            if duration_s is not None and woke - t0 >= duration_s:
                c.request_stop()
            if session.opts.sim and c.state == "IDLE" and not c.busy and getattr(session, "exit_when_idle", False):
                c.request_stop()
            k += 1
            if done > t0 + k * period:  # overrun: this tick ran past the next deadline
                timing.overruns += 1
                missed = int((done - t0) / period) - k + 1  # deadlines already gone: skip, never bunch
                timing.skipped_ticks += missed
                k += missed
            else:
                collect_garbage_if_due(grant, t0 + k * period - waker.margin_s - time.monotonic())
    finally:
        timing.stop()
        waker.close()
        grant.restore()
        await beside.close()
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGUSR1):
            loop.remove_signal_handler(sig)
    return timing


def _say_still_stopping(session: Session) -> None:
    """A second SIGINT while stopping: say what the stop waits for (it is bounded)."""
    from plc_ctrl.live import waiting_for

    what = waiting_for(session.controller)
    print(f"plcd: stopping: waiting for {what}", file=sys.stderr, flush=True)
    session._log({"t": session.now_s, "event": "still_stopping", "level": "warning", "waiting_for": what})


def _print_human(result: dict[str, Any], task: Task | None) -> None:
    name = result["robot"]
    print(f"plcd: {name}: {'task ' + repr(task.name) if task else 'session'} ended in state {result['state']}"
          + (f" — FAULT: {result['fault']}" if result.get("fault") else ""))
    est, true = result["q_deg_estimated"], result["q_deg_true"]
    if isinstance(est, dict):
        for ch in est:
            print(f"  {ch}: estimated {_deg(est[ch])}" + (f", simulator {_deg(true[ch])}" if true else "")
                  + f", tip {result['tip_mm'][ch]} mm")
    else:
        print(f"  joints estimated {_deg(est)}" + (f", simulator {_deg(true)}" if true else ""))
        print(f"  tip {result['tip_mm']} mm")
    timing = f"{result['ticks']} ticks"
    if "sim_s" in result:
        timing += f", {result['sim_s']:.2f} s simulated"
    timing += f", {result['wall_s']:.2f} s wall"
    print(f"  {timing}; all joints locked: {result['all_locked']}")
    unc, why = result["uncertain_joints"], result["uncertain_reasons"]
    per_chain = unc.items() if isinstance(unc, dict) else [(None, unc)]
    for ch, joints in per_chain:
        reasons = why[ch] if ch is not None else why
        for j in joints:
            print(f"  uncertain: {(ch + ' ') if ch else ''}joint {j}: {reasons[str(j)]}")
    for g in result.get("goals", []):
        if g["outcome"] != "done":
            print(f"  goal {g['where'] or g['kind']} ({g['kind']}) {g['outcome']}" + (f": {g['error']}" if g.get("error") else ""))
    dropped = {k: n for k, n in result.get("dropped", {}).items() if n}
    if dropped:
        print(f"  the oldest records were dropped ({', '.join(f'{n} {k}' for k, n in dropped.items())}): the event log has every goal")
    for n in result.get("nodes_not_disabled", []):
        print(f"  not disabled at stop: {n} (its watchdog will trip; check the bus)")
    for n in result.get("notes", []):
        print(f"  note: {n}")


def _deg(q: list[float]) -> str:
    return "[" + ", ".join(f"{x:.1f}" for x in q) + "]"


def _argument_problem(args: argparse.Namespace) -> str | None:
    """One line saying what is wrong with the numeric and path arguments, or None."""
    problem = (argument_problem("--duration-s", args.duration_s, lo=0, lo_open=True)
               or argument_problem("--max-sim-s", args.max_sim_s, lo=0, lo_open=True) or _realtime_flags_problem(args))
    problem = problem or (_state_dir_problem(args.state_dir) if args.state_dir is not None else None)
    if problem is None and args.socket is not None and _lockstep(args):
        problem = "--socket: a lockstep run (--sim --run) has no API: add --realtime, or drop --socket"
    if problem is None and _socket_path(args) is not None:
        from plc_ctrl.api import socket_problem

        problem = socket_problem(_socket_path(args))
    if problem is None and args.record is not None:
        from plc_ctrl.io.record import record_dir_problem

        problem = record_dir_problem(args.record)
    return problem


def _start_recording(session: Session, directory: Path):
    from plc_ctrl.io.record import Recorder

    return Recorder(session, directory)


def _lockstep(args: argparse.Namespace) -> bool:
    return bool(args.sim and args.run and not args.realtime)


def _socket_path(args: argparse.Namespace) -> Path | None:
    """--socket, or STATE_DIR/plcd.sock in real time; None in lockstep."""
    from plc_ctrl.api import default_socket

    if _lockstep(args):
        return None
    return args.socket if args.socket is not None else default_socket(args.state_dir)


def _realtime_flags_problem(args: argparse.Namespace) -> str | None:
    if not (args.rt or args.cpu is not None):
        return None
    if _lockstep(args):
        return f"{'--rt' if args.rt else '--cpu'} is for the real-time loop; a --sim --run task runs lockstep (add --realtime)"
    allowed = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    if args.cpu is not None and args.cpu not in allowed:
        return f"--cpu {args.cpu}: not a CPU plcd may run on (allowed: {', '.join(map(str, allowed)) or 'none'})"
    return None


def _state_dir_problem(state_dir: Path) -> str | None:
    if state_dir.exists() and not state_dir.is_dir():
        return f"--state-dir {state_dir}: is a file, not a directory"
    try:
        state_dir.mkdir(mode=0o700, parents=True, exist_ok=True)
    except OSError as e:
        return f"--state-dir {state_dir}: cannot create the directory: {e.strerror or e}"
    if not os.access(state_dir, os.W_OK | os.X_OK):
        return f"--state-dir {state_dir}: not writable"
    return None


def main(argv: list[str] | None = None) -> int:
    """plcd, with its signals from here on (``plc_ctrl.plcd.main`` installs them before this
    module's imports)."""
    signals = Signals()
    signals.install()
    try:
        return run(argv, signals)
    finally:
        signals.restore()


def run(argv: list[str] | None, signals: Signals) -> int:
    args = build_parser().parse_args(argv)
    if args.interface and not args.channel:
        print("plcd: --interface needs --channel (e.g. --interface socketcan --channel can0)", file=sys.stderr)
        return EXIT_USAGE
    if args.scenario and not args.sim:
        print("plcd: --scenario needs --sim (faults are injected into the simulator)", file=sys.stderr)
        return EXIT_USAGE
    problem = _argument_problem(args)
    if problem:
        print(f"plcd: {problem}", file=sys.stderr)
        return EXIT_USAGE
    try:
        cfg = load_config(args.config)
        start, _ = starting_estimate(cfg, args.state_dir)  # the dry run starts where the robot is
        task = load_task(args.run, cfg, start) if args.run else None
        scenario = None
        if args.scenario:
            from plc_ctrl.sim.scenario import check_scenario, load_scenario

            scenario = load_scenario(args.scenario)
            check_scenario(scenario, cfg)
    except (ConfigError, JournalError) as e:
        print(f"plcd: {e}", file=sys.stderr)
        return EXIT_USAGE

    log_path = args.state_dir / "events.jsonl" if args.state_dir else None
    log = EventLog(log_path, args.log_level)
    log.emit(session_start_record(args.config, sys.argv[1:] if argv is None else list(argv)))
    limit_hit: list[dict[str, Any]] = []
    log.listeners.append(lambda e: limit_hit.append(e) if e.get("event") == "sim_time_limit" else None)
    wall0 = time.monotonic()
    lockstep = bool(args.sim and task and not args.realtime)
    try:
        # real time keeps python-can's virtual bus even with the simulator: the stack hardware uses
        session = Session(cfg, SessionOptions(sim=args.sim, interface=args.interface or "virtual",
                                              channel=args.channel, state_dir=args.state_dir, log=log,
                                              scenario=scenario, clear_node_faults_at_start=args.clear_faults,
                                              bus="auto" if lockstep else "python-can"))
    except JournalError as e:
        log.close()  # (its lines first: the error is the last line on stderr)
        print(f"plcd: {e}", file=sys.stderr)
        return EXIT_USAGE
    except Exception as e:  # the bus could not be opened, etc.
        hint = ""
        if args.interface == "socketcan":
            hint = (f" (is {args.channel} there and up? ip link set {args.channel} up type can "
                    f"bitrate {cfg.bus.bitrate})")
        where = f"{args.interface} channel {args.channel}: " if args.interface else ""
        log.close()
        print(f"plcd: cannot start: {where}{type(e).__name__}: {e}{hint}", file=sys.stderr)
        return EXIT_FAULT
    recorder = _start_recording(session, args.record) if args.record else None
    try:
        if task:
            session.submit(list(task.goals))
        if lockstep:
            result = run_lockstep(session, args.max_sim_s, signals)
            result["time_limit_reached"] = bool(limit_hit)
            if limit_hit:
                result["notes"].append(f"time limit reached: --max-sim-s {args.max_sim_s:g} s of simulated time")
        else:
            session.exit_when_idle = task is not None  # type: ignore[attr-defined]
            rt = RealtimeRequest(rt=args.rt, cpu=args.cpu, priority=cfg.realtime.priority)
            timing = asyncio.run(run_realtime(session, args.duration_s, signals, rt,
                                              ServiceOptions(socket=_socket_path(args))))
            result = session.summary()
            result["loop"] = timing.report()
        result["wall_s"] = round(time.monotonic() - wall0, 3)
        if task:
            result["task"] = task.name
    finally:
        if recorder is not None:
            for problem in recorder.close():
                print(f"plcd: --record {args.record}: {problem}", file=sys.stderr)
        session.close()
        log.close()

    if args.json:
        print(dumps(result))
    else:
        _print_human(result, task)
    # a refused goal counts as failed; a joint a goal relied on that ends uncertain fails the run too
    ok = (result["state"] == "STOPPED" and result["goals_failed"] == 0 and result["goals_aborted"] == 0
          and not any(result["needed_uncertain"].values()) and not result["nodes_not_disabled"]
          and not result.get("time_limit_reached"))
    return EXIT_OK if ok else EXIT_FAULT


if __name__ == "__main__":
    sys.exit(main())
