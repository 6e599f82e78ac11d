"""The simulated robot in a process of its own: ``plc sim-robot``, and ``plcd --sim-process``.

On a robot computer the control process shares nothing with the nodes: they are across a CAN
bus. ``plc sim-robot --config C --channel DIR`` gives the simulator the same place: its nodes and
plant run in their own real-time loop at the config's control rate (read the bus → nodes and
plant step → write the bus), on python-can's ``plc_unix`` interface (``io/unixbus.py``: Unix
sockets in the directory DIR, never a network interface, never multicast). ``plcd --interface
plc_unix --channel DIR`` then drives it as it would drive hardware; ``plcd --sim --sim-process``
does both, on a private channel directory of its own.

A scenario's plant faults, loads, screws, objects and pipe act here (their times count from this
process's start); its bus faults act on the host's bus, in plcd. At SIGTERM or SIGINT (or after
``--duration-s``) it prints one JSON line: the true joint angles and what the plant saw.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

READY_TIMEOUT_S = 60.0


# -- plcd's side: the child --------------------------------------------------------------------
class SimProcess:
    """``plcd --sim-process``: the simulated robot as a child process on a private channel."""

    interface = "plc_unix"

    def __init__(self, config_path: str, scenario_path: str | None = None, state_dir: Path | None = None,
                 q_rad: dict[str, list[float]] | None = None):
        self.config_path = config_path
        self.scenario_path = scenario_path
        self.q_rad = q_rad
        self.directory: str | None = None
        self.proc: subprocess.Popen | None = None
        self._said_ended = False

    @property
    def channel(self) -> str:
        assert self.directory is not None
        return os.path.join(self.directory, "bus")

    def start(self) -> "SimProcess":
        self.directory = tempfile.mkdtemp(prefix="plc-sim-")  # 0700
        argv = [sys.executable, "-m", "plc_ctrl.shell.simproc", "--config", self.config_path,
                "--channel", self.channel, "--ready-line", "--remove-dir", self.directory]
        if self.scenario_path:
            argv += ["--scenario", self.scenario_path]
        if self.q_rad is not None:
            argv += ["--q-deg-json", json.dumps({k: [math.degrees(x) for x in v] for k, v in self.q_rad.items()})]
        self.proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, text=True)
        line = _read_line(self.proc, READY_TIMEOUT_S)
        if line.strip() != "ready":
            self.finish()
            raise RuntimeError(f"the simulated robot's process did not start ({line.strip() or 'no answer'})")
        return self

    def watch(self, log: Any) -> None:
        """Once a second in plcd's loop: a simulated robot's process that ended is said, once (its
        nodes are gone: the robot faults on their silence)."""
        proc = self.proc
        if proc is None or self._said_ended or proc.poll() is None:
            return
        self._said_ended = True
        log({"event": "sim_process_ended", "level": "error", "pid": proc.pid, "exit": proc.returncode,
             "why": "the simulated robot's process ended: its nodes are gone"})

    def finish(self) -> dict[str, Any]:
        """Stop the child; the result fields it reports (``q_deg_true``, ``sim``)."""
        out: dict[str, Any] = {}
        proc, self.proc = self.proc, None
        if proc is not None:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
            try:
                text, _ = proc.communicate(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                text, _ = proc.communicate()
            for line in (text or "").splitlines():
                if line.startswith("{"):
                    report = json.loads(line)
                    q = report["q_deg"]
                    out = {"q_deg_true": q[next(iter(q))] if len(q) == 1 else q, "sim": report["sim"],
                           "sim_process": {"pid": proc.pid, "exit": proc.returncode, "loop": report["loop"]}}
            if not out:  # it ended without its report (killed): say so in the result
                out = {"sim_process": {"pid": proc.pid, "exit": proc.returncode, "loop": None,
                                       "note": "ended without its report: the true angles are unknown"}}
        if self.directory is not None:
            shutil.rmtree(self.directory, ignore_errors=True)
            self.directory = None
        return out


def _read_line(proc: subprocess.Popen, timeout_s: float) -> str:
    import select

    assert proc.stdout is not None
    ready, _, _ = select.select([proc.stdout], [], [], timeout_s)
    return proc.stdout.readline() if ready else ""


# -- the simulated robot's process ---------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="plc sim-robot", description="the simulated robot alone, in real time, "
                                "on a plc_unix bus (drive it with plcd --interface plc_unix --channel DIR)")
    p.add_argument("--config", required=True, help="robot config YAML")
    p.add_argument("--channel", required=True, help="the plc_unix bus: a directory only you can enter (made 0700)")
    p.add_argument("--scenario", help="faults, loads, screws, objects, a pipe (its bus faults are the host's)")
    p.add_argument("--q-deg-json", help='starting joint angles, {"chain": [deg, …]} (default: the config\'s)')
    p.add_argument("--duration-s", type=float, help="stop by itself after this long")
    p.add_argument("--ready-line", action="store_true", help="print 'ready' once the bus is open")
    p.add_argument("--remove-dir", help=argparse.SUPPRESS)  # plcd --sim-process: its private directory, at exit
    return p


def main(argv: list[str] | None = None) -> int:
    from plc_ctrl.config import ConfigError, load_config
    from plc_ctrl.reader import argument_problem

    args = build_parser().parse_args(argv)
    stop = {"asked": False}

    def on_stop(signum: int, frame: Any) -> None:
        stop["asked"] = True

    signal.signal(signal.SIGTERM, on_stop)
    signal.signal(signal.SIGINT, on_stop if not args.ready_line else signal.SIG_IGN)  # under plcd: plcd's Ctrl-C
    signal.signal(signal.SIGHUP, signal.SIG_IGN)
    if args.ready_line:  # started by plcd: it goes when plcd goes, however plcd ends
        _die_with_parent(signal.SIGTERM)
    problem = argument_problem("--duration-s", args.duration_s, lo=0, lo_open=True)
    if problem:
        print(f"plc sim-robot: {problem}", file=sys.stderr)
        return 2
    try:
        cfg = load_config(args.config)
        sim = _sim_robot(cfg, args)
    except (ConfigError, ValueError) as e:
        print(f"plc sim-robot: {e}", file=sys.stderr)
        return 2
    import can

    try:
        bus = can.Bus(interface="plc_unix", channel=args.channel)
    except can.CanError as e:
        print(f"plc sim-robot: {e}", file=sys.stderr)
        return 2
    try:
        if args.ready_line:
            print("ready", flush=True)
        loop = _run(cfg, sim, bus, args.duration_s, stop)
    finally:
        bus.shutdown()
        if args.remove_dir:
            shutil.rmtree(args.remove_dir, ignore_errors=True)
    print(json.dumps({"q_deg": sim.q_deg(), "loop": loop, "sim": {
        "slips": [{"t": t, "chain": name, "joint": j, "teeth": k}
                  for name, ch in sim.chains.items() for (t, j, k) in ch.slip_events],
        "ambiguous_shaft_moves": sum(len(ch.ambiguous_events) for ch in sim.chains.values()),
        "bad_frames": sim.bad_frames, "bus_overflows": bus.overflows}}), flush=True)
    return 0


def _die_with_parent(sig: int) -> None:
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, sig, 0, 0, 0)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _sim_robot(cfg: Any, args: argparse.Namespace) -> Any:
    import numpy as np

    from plc_ctrl.sim import SimRobot
    from plc_ctrl.sim.scenario import apply_to_sim, check_scenario, load_scenario

    q0 = None
    if args.q_deg_json:
        given = json.loads(args.q_deg_json)
        q0 = {c.name: np.radians(np.asarray(given[c.name], float)) for c in cfg.chains if c.name in given}
    sim = SimRobot(cfg, q0)
    if args.scenario:
        scenario = load_scenario(args.scenario)
        check_scenario(scenario, cfg)
        apply_to_sim(scenario, sim)
    return sim


def _run(cfg: Any, sim: Any, bus: Any, duration_s: float | None, stop: dict[str, bool]) -> dict[str, Any]:
    from plc_ctrl.io.bus import from_message, to_message

    from .gc_policy import GcPolicy
    from .pacing import LoopTiming, Pacer, paced_loop

    pacer, timing, gc = Pacer(), LoopTiming(cfg.period_s), GcPolicy()
    recv = bus.recv

    def tick(now_s: float, next_wake_mono: float) -> bool:
        frames = []
        while True:
            m = recv(timeout=0.0)
            if m is None:
                break
            f = from_message(m)
            if f is not None:
                frames.append(f)
        sim.receive(frames, now_s)
        for f in sim.step(now_s):
            bus.send(to_message(f))
        gc.in_slack(next_wake_mono - time.monotonic())
        return not stop["asked"] and (duration_s is None or now_s < duration_s)

    gc.start()
    try:
        paced_loop(cfg.period_s, pacer, timing, tick)
    finally:
        gc.stop()
        pacer.close()
    r = timing.report()
    return {k: r[k] for k in ("ticks", "lateness", "compute", "overruns", "cpu_percent")}


if __name__ == "__main__":
    sys.exit(main())
