"""Benchmark: plcd's control loop in real time, beside a null loop measured in the same run. JSON.

This machine loses whole milliseconds to its hypervisor, so a loop's lateness means nothing
alone. First a **null loop** — the control process's own pacer (timerfd to 50 µs before each
deadline, then a spin) with nothing to do — runs ``--ticks`` ticks at the config's rate in this
process (``null_loop``); then ``plcd`` runs the same number of ticks on the simulated robot (by
default in a process of its own, ``--sim-process``, so the control process holds what it holds on
a robot computer): **idle** once ready, and again **loaded** — 4 clients subscribed to telemetry at
50 Hz, ``--record`` on, and a ``reach`` task submitted every 2 s through the API. Beside each plcd
run a second null loop runs at the same time in a process of its own (``null_loop_beside``): the
hypervisor's steal rises with what the guest asks of it (measured: 0.6 % of the CPU time during
the null loop alone, 11–22 % during plcd's runs), so only a baseline taken in the same seconds
sees the same machine. Each part reports ``lateness``, ``compute``, ``overruns``,
``late_by_a_period``, ``cpu_percent`` (of one core: the control process, all its threads) and the
``steal_percent`` seen meanwhile; the ``verdict`` holds each plcd run against both null loops
(overruns over the null loop's, in % of the ticks; p99 lateness over the null loop's, in ms).

    .venv/bin/python tools/bench_realtime.py [--ticks 100000] [--config pipe_robot.yaml] [--rt] [--in-process-sim]
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from plc_ctrl.config import load_config  # noqa: E402
from plc_ctrl.shell.pacing import null_loop  # noqa: E402


class Conn:
    def __init__(self, path: Path):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.settimeout(30)
        self.sock.connect(str(path))
        self.file = self.sock.makefile("rb")
        self.n = 0

    def ask(self, op: str, **fields) -> dict:
        self.n += 1
        self.sock.sendall((json.dumps({"id": self.n, "op": op, **fields}) + "\n").encode())
        while True:
            msg = json.loads(self.file.readline())
            if "stream" not in msg and msg.get("id") == self.n:
                return msg


NULL_BESIDE = """
import json, sys
from plc_ctrl.shell.pacing import null_loop
print(json.dumps(null_loop(int(sys.argv[1]), float(sys.argv[2]))))
"""


def reach_targets(cfg) -> list[list[float]]:
    """Two tips the chain's free joints reach from where it starts, to go back and forth between."""
    import numpy as np

    chain = cfg.chains[0]
    g = chain.geometry()
    q = np.asarray(chain.initial_q_rad, float)
    out = []
    for k in (1, 0):
        qk = q.copy()
        qk[-1] = k * chain.tooth_rad
        if chain.n_joints > 1:
            qk[-2] = q[-2] + k * chain.tooth_rad
        _, p = g.robot_fk(qk)
        out.append([round(float(x), 4) for x in p])
    return out


def load(sock: Path, cfg, stop: threading.Event, counts: dict) -> None:
    """4 telemetry subscribers at 50 Hz, and a reach submitted every 2 s."""
    def subscriber() -> None:
        c = Conn(sock)
        c.ask("subscribe", events=True, telemetry_hz=50)
        while not stop.is_set():
            if json.loads(c.file.readline()).get("stream") == "telemetry":
                counts["telemetry"] += 1

    def submitter() -> None:
        c = Conn(sock)
        targets = reach_targets(cfg)
        k = 0
        while not stop.wait(2.0):
            r = c.ask("submit", steps=[{"reach": {"target_mm": targets[k % 2], "tolerance_mm": 1.0}}])
            counts["reach_accepted" if r["ok"] else "reach_refused"] += 1
            if not r["ok"]:
                counts["last_refusal"] = r["error"]
            k += 1

    for f in [subscriber] * 4 + [submitter]:
        threading.Thread(target=f, daemon=True).start()


def plcd_run(cfg_path: Path, ticks: int, loaded: bool, rt: bool, sim_process: bool) -> dict:
    cfg = load_config(cfg_path)
    with tempfile.TemporaryDirectory() as tmp:
        state = Path(tmp) / "state"
        sock = state / "plcd.sock"
        argv = [sys.executable, "-m", "plc_ctrl.shell.daemon", "--config", str(cfg_path), "--sim", "--json",
                "--state-dir", str(state), "--duration-s", str(ticks * cfg.period_s + 60.0)]
        if sim_process:
            argv.append("--sim-process")
        if rt:
            argv.append("--rt")
        if loaded:
            argv += ["--record", str(Path(tmp) / "rec")]
        p = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, cwd=ROOT, text=True)
        stop = threading.Event()
        counts = {"telemetry": 0, "reach_accepted": 0, "reach_refused": 0}
        try:
            deadline = time.monotonic() + 120
            while True:
                assert time.monotonic() < deadline and p.poll() is None, "plcd did not get ready"
                try:
                    if sock.exists() and Conn(sock).ask("status")["result"]["state"] == "IDLE":
                        break
                except (OSError, KeyError, ValueError):
                    pass
                time.sleep(0.2)
            if loaded:
                load(sock, cfg, stop, counts)
            beside = subprocess.Popen([sys.executable, "-c", NULL_BESIDE, str(ticks), str(cfg.period_s)],
                                      stdout=subprocess.PIPE, text=True, cwd=ROOT)
            before = Conn(sock).ask("status")["result"]["loop"]["ticks"]
            while Conn(sock).ask("status")["result"]["loop"]["ticks"] - before < ticks:
                time.sleep(min(0.5, ticks * cfg.period_s / 4))
            stop.set()
            null_beside = json.loads(beside.communicate(timeout=ticks * cfg.period_s + 120)[0])
            Conn(sock).ask("stop")
            out, _ = p.communicate(timeout=120)
        finally:
            stop.set()
            if p.poll() is None:
                p.kill()
    r = json.loads(out)
    loop = r["loop"]["since_ready"]  # start-up (connect, configure, enable) left out
    for k in ("waker", "margin_ms", "realtime", "gc", "longest_gap_ms"):
        loop[k] = r["loop"][k]
    loop["null_loop_beside"] = null_beside
    if loaded:
        loop["load"] = counts
    loop["state"] = r["state"]
    loop["fault"] = r["fault"]
    return loop


def verdict(null: dict, run: dict) -> dict:
    out = {"overruns_over_null_percent_of_ticks": round(100.0 * (run["overruns"] / run["ticks"]
                                                                 - null["overruns"] / null["ticks"]), 3),
           "p99_lateness_over_null_ms": round(run["lateness"]["p99_ms"] - null["lateness"]["p99_ms"], 3),
           "cpu_percent": run["cpu_percent"], "fault": run["fault"]}
    beside = run.get("null_loop_beside")
    if beside:
        out["overruns_over_null_beside_percent_of_ticks"] = round(
            100.0 * (run["overruns"] / run["ticks"] - beside["overruns"] / beside["ticks"]), 3)
        out["p99_lateness_over_null_beside_ms"] = round(run["lateness"]["p99_ms"] - beside["lateness"]["p99_ms"], 3)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ticks", type=int, default=10_000)
    ap.add_argument("--config", default="pipe_robot.yaml")
    ap.add_argument("--rt", action="store_true", help="plcd --rt (SCHED_FIFO and locked memory where granted)")
    ap.add_argument("--in-process-sim", action="store_true", help="the simulator in the control process (no --sim-process)")
    ap.add_argument("--no-load", action="store_true", help="skip the loaded run")
    args = ap.parse_args()
    cfg_path = ROOT / "config" / args.config
    cfg = load_config(cfg_path)
    out = {"bench": "realtime", "config": args.config, "control_rate_hz": cfg.control_rate_hz, "ticks": args.ticks,
           "cpus": os.cpu_count(), "rt": args.rt, "sim_process": not args.in_process_sim,
           "load_average_1min": round(os.getloadavg()[0], 2)}
    out["null_loop"] = null_loop(args.ticks, cfg.period_s)
    out["idle"] = plcd_run(cfg_path, args.ticks, False, args.rt, not args.in_process_sim)
    if not args.no_load:
        out["loaded"] = plcd_run(cfg_path, args.ticks, True, args.rt, not args.in_process_sim)
    out["verdict"] = {k: verdict(out["null_loop"], out[k]) for k in ("idle", "loaded") if k in out}
    out["load_average_1min_after"] = round(os.getloadavg()[0], 2)
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
