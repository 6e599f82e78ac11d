"""Does the API cost the control tick? plcd in real time (--sim, idle), measured from its own
loop timing (the status's window of the last 5 s of ticks): first with no client, then while 8
clients poll ``status`` at 50 Hz and one subscribes to telemetry at 50 Hz. Prints JSON.

    .venv/bin/python tools/bench_api.py [--phase-s 5] [--clients 8] [--hz 50]
"""

from __future__ import annotations

import argparse
import json
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


class Conn:
    def __init__(self, path: Path):
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.settimeout(10)
        self.sock.connect(str(path))
        self.file = self.sock.makefile("rb")

    def ask(self, op: str, **fields) -> dict:
        self.sock.sendall((json.dumps({"id": 1, "op": op, **fields}) + "\n").encode())
        while True:
            msg = json.loads(self.file.readline())
            if "stream" not in msg:
                return msg["result"]


def poller(path: Path, hz: float, stop: threading.Event, counts: list[int], i: int) -> None:
    c = Conn(path)
    period, due = 1.0 / hz, time.monotonic()
    while not stop.is_set():
        c.ask("status")
        counts[i] += 1
        due += period
        time.sleep(max(0.0, due - time.monotonic()))


def subscriber(path: Path, hz: float, stop: threading.Event, counts: list[int], i: int) -> None:
    c = Conn(path)
    c.ask("subscribe", events=True, telemetry_hz=hz)
    while not stop.is_set():
        if json.loads(c.file.readline()).get("stream") == "telemetry":
            counts[i] += 1


def loop_window(path: Path) -> dict:
    s = Conn(path).ask("status")
    loop = s["loop"]
    return {"lateness_ms": loop["lateness"], "compute_ms": loop["compute"], "window_ticks": loop["window_ticks"],
            "overruns_total": loop["overruns"], "state": s["state"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=(
        "Does the API cost the control tick? Starts plcd in real time on the simulated five-unit arm "
        "(--sim, idle) and reads its loop timing (lateness, compute, overruns) from the status over "
        "its last 1250 ticks (5 s at 250 Hz): first with no client, then while CLIENTS clients poll "
        "status at HZ each and one subscribes to telemetry at HZ. Prints JSON."))
    ap.add_argument("--phase-s", type=float, default=5.0,
                    help="seconds of each phase, idle then loaded (default 5)")
    ap.add_argument("--clients", type=int, default=8,
                    help="clients polling status during the loaded phase (default 8)")
    ap.add_argument("--hz", type=float, default=50.0,
                    help="rate of each status poller and of the telemetry subscription, Hz (default 50)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        state = Path(tmp) / "state"
        sock = state / "plcd.sock"
        p = subprocess.Popen([sys.executable, "-m", "plc_ctrl.shell.daemon", "--config", str(ROOT / "config/five_unit_arm.yaml"),
                              "--sim", "--json", "--state-dir", str(state)],
                             stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, cwd=ROOT, text=True)
        try:
            deadline = time.monotonic() + 60
            while not sock.exists() or Conn(sock).ask("status")["state"] != "IDLE":
                assert time.monotonic() < deadline and p.poll() is None, "plcd did not get ready"
                time.sleep(0.1)
            time.sleep(args.phase_s)
            idle = loop_window(sock)
            stop = threading.Event()
            counts = [0] * (args.clients + 1)
            threads = [threading.Thread(target=poller, args=(sock, args.hz, stop, counts, i), daemon=True)
                       for i in range(args.clients)]
            threads.append(threading.Thread(target=subscriber, args=(sock, args.hz, stop, counts, args.clients),
                                            daemon=True))
            for t in threads:
                t.start()
            t0 = time.monotonic()
            time.sleep(args.phase_s)
            loaded = loop_window(sock)
            elapsed = time.monotonic() - t0
            stop.set()
            p.terminate()
            out, _ = p.communicate(timeout=60)
        finally:
            if p.poll() is None:
                p.kill()
    final = json.loads(out)["loop"]
    print(json.dumps({
        "bench": "api_beside_the_tick", "phase_s": args.phase_s, "control_period_ms": final["period_ms"],
        "idle": idle,
        "loaded": {**loaded, "status_clients": args.clients, "status_rate_hz": round(sum(counts[:-1]) / elapsed, 1),
                   "telemetry_rate_hz": round(counts[-1] / elapsed, 1)},
        "overruns_during_load": loaded["overruns_total"] - idle["overruns_total"],
        "overruns_idle_phase": idle["overruns_total"],
        "session_loop": final,
    }, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
