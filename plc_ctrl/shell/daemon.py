"""plcd: the shell around the deterministic Controller.

- ``--sim --run TASK``: lockstep on a virtual clock, as fast as the CPU allows, in one process;
  exits when done.
- otherwise: real time, in two processes (``plc_ctrl/shell/``). This process is the **control
  process**: the controller, the bus and the journal's durability, one tick per control period
  at absolute deadlines (read → update → write), lateness and compute time measured, overruns
  counted and skipped (never bunched), its garbage collector frozen after start-up. The
  **service process** it starts serves the API, runs dry runs (in a worker process, with a time
  limit), writes the event log and the recording, and fans out telemetry. SIGINT/SIGTERM stop
  cleanly with all joints locked; SIGHUP reopens the event log; SIGUSR1 clears a fault.
  ``--rt`` asks for SCHED_FIFO and locked memory, ``--cpu N`` pins the loop.
- ``--sim-process``: the simulated robot in a process of its own, across a python-can bus that
  stays on this machine (``plc_unix``), so the control process holds what it holds on a robot.
"""

from __future__ import annotations

import argparse
import getpass
import os
import stat
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, NoReturn

from plc_ctrl import __version__
from plc_ctrl.shell.api import IDLE_TIMEOUT_S
from plc_ctrl.config import ConfigError, load_config_with_text
from plc_ctrl.io.eventlog import EventLog, session_start_record
from plc_ctrl.io.journal import JournalError
from plc_ctrl.jsonout import dumps
from plc_ctrl.shell.realtime import RealtimeRequest
from plc_ctrl.reader import argument_problem
from plc_ctrl.shell.session import MAX_SIM_S, Progress, Session, SessionOptions, run_lockstep, starting_estimate
from plc_ctrl.shell.lock import LockError, daemon_locks
from plc_ctrl.shell.signals import Signals
from plc_ctrl.control.tasks import Task, load_task

EXIT_OK = 0
EXIT_FAULT = 1
EXIT_USAGE = 2
DRY_RUN_LIMIT_S = 10.0


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        """A bad argument in one line (argparse's usage block is for --help), exit 2."""
        _say(f"plcd: {message} (plcd --help)")
        raise SystemExit(EXIT_USAGE)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="plcd", description="PLC robot control daemon")
    p.add_argument("--version", action="version", version=f"plcd {__version__}")
    p.add_argument("--config", required=True, help="robot config YAML (config/*.yaml)")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--sim", action="store_true", help="simulated firmware on a virtual CAN bus")
    src.add_argument("--interface", help="python-can interface for hardware, e.g. socketcan")
    p.add_argument("--channel", help="CAN channel, e.g. can0 (with --interface)")
    p.add_argument("--sim-process", action="store_true",
                   help="with --sim in real time: the simulated robot in a process of its own, over a python-can "
                        "bus that stays on this machine (plc_unix)")
    p.add_argument("--run", metavar="TASK", help="task file to execute, then exit")
    p.add_argument("--scenario", metavar="FILE", help="with --sim: faults, loads and screws to inject (YAML)")
    p.add_argument("--clear-faults", action="store_true",
                   help="clear faults the nodes latched before plcd started (after you have checked why)")
    p.add_argument("--state-dir", type=Path, help="directory for events.jsonl, journal.json, the API socket and "
                                                  "the lock that keeps a second plcd off this robot")
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    p.add_argument("--realtime", action="store_true", help="with --sim --run: run on the wall clock, not lockstep")
    p.add_argument("--duration-s", type=float, help="real time (not a lockstep --sim --run): stop by itself after "
                                                    "this long")
    p.add_argument("--max-sim-s", type=float, help=f"lockstep (--sim --run): cut the run off after this much "
                                                   f"simulated time (default {MAX_SIM_S:g})")
    p.add_argument("--progress", action=argparse.BooleanOptionalAction, default=None,
                   help="lockstep (--sim --run): a progress line on stderr every few seconds of wall time "
                        "(default: when stderr is a terminal)")
    p.add_argument("--socket", type=Path, help="serve the API here (default in real time: STATE_DIR/plcd.sock); "
                                               "the control socket (estop, stop, status) is beside it")
    p.add_argument("--record", metavar="DIR", type=Path,
                   help="record the bus (DIR/can.log, candump format) and telemetry (DIR/telemetry.mcap)")
    p.add_argument("--foxglove", metavar="[HOST:]PORT",
                   help="real time: a live view for Foxglove at ws://HOST:PORT (host 127.0.0.1 unless given; port 0: "
                        "any free one, said on stderr): the recording's telemetry channels "
                        "(needs pip install 'foxglove-sdk>=0.30,<0.31')")
    p.add_argument("--dry-run-limit-s", type=float,
                   help=f"real time: a submitted task's dry run is stopped after this long (default {DRY_RUN_LIMIT_S:g})")
    p.add_argument("--idle-timeout-s", type=float,
                   help=f"real time: an API connection that sends nothing this long (with no subscription and no "
                        f"pending wait) is closed (default {IDLE_TIMEOUT_S:g})")
    p.add_argument("--rt", action="store_true",
                   help="real-time loop: SCHED_FIFO at the config's realtime.priority and memory locked "
                        "(each refused with one line when not permitted; plcd carries on without it)")
    p.add_argument("--cpu", type=int, metavar="N", help="real-time loop: pin it to CPU N")
    return p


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
    """Angles as a person reads them: wrapped to [0, 360), one decimal, never -0.0."""
    return "[" + ", ".join(f"{wrapped_deg(x):.1f}" for x in q) + "]"


def wrapped_deg(x: float, decimals: int = 1) -> float:
    """An angle in degrees, rounded to ``decimals`` and wrapped to [0, 360), never -0.0 — as the
    summary prints it (rounded first: 359.96 is 0.0, not 360.0; -0.04 is 0.0, not -0.0)."""
    w = round(float(x), decimals) % 360.0
    return w + 0.0  # (+0.0: a -0.0 the modulo leaves becomes 0.0)


def _argument_problem(args: argparse.Namespace) -> str | None:
    """One line saying what is wrong with the numeric and path arguments, or None."""
    problem = (argument_problem("--duration-s", args.duration_s, lo=0, lo_open=True)
               or argument_problem("--max-sim-s", args.max_sim_s, lo=0, lo_open=True)
               or argument_problem("--dry-run-limit-s", args.dry_run_limit_s, lo=0, lo_open=True, hi=3600)
               or argument_problem("--idle-timeout-s", args.idle_timeout_s, lo=0, lo_open=True, hi=86400)
               or _mode_flags_problem(args)
               or _realtime_flags_problem(args))
    if problem is None and args.sim_process and (not args.sim or _lockstep(args)):
        problem = ("--sim-process: the simulated robot in its own process runs in real time with --sim "
                   "(a lockstep --sim --run keeps it in process: add --realtime)")
    problem = problem or (_state_dir_problem(args.state_dir) if args.state_dir is not None else None)
    if problem is None and args.socket is not None and _lockstep(args):
        problem = "--socket: a lockstep run (--sim --run) has no API: add --realtime, or drop --socket"
    if problem is None and _socket_path(args) is not None:  # before its lock file is made beside it
        problem = _socket_dir_problem(_socket_path(args), given=args.socket is not None)
    return problem


def _place_problem(args: argparse.Namespace) -> str | None:
    """Where plcd would serve and record (checked once it holds its locks: a live plcd's socket is
    named by the lock, with its pid)."""
    problem = None
    path = _socket_path(args)
    if path is not None:
        from plc_ctrl.shell.api import socket_problem

        problem = socket_problem(path)
    if problem is None and args.record is not None:
        from plc_ctrl.io.record import record_dir_problem

        problem = record_dir_problem(args.record)
    if problem is None and args.foxglove is not None:
        from plc_ctrl.shell.foxglove_view import foxglove_problem

        problem = foxglove_problem(args.foxglove, lockstep=_lockstep(args))
    return problem


def _mode_flags_problem(args: argparse.Namespace) -> str | None:
    """An option of the other mode (lockstep or real time), which would be ignored: refused."""
    if _lockstep(args):
        if args.duration_s is not None:
            return ("--duration-s: a lockstep run (--sim --run) ends when its task does, on simulated time: "
                    "limit it with --max-sim-s, or add --realtime to run it on the wall clock")
        for flag, value in (("--dry-run-limit-s", args.dry_run_limit_s), ("--idle-timeout-s", args.idle_timeout_s)):
            if value is not None:
                return f"{flag}: a lockstep run (--sim --run) has no API: add --realtime, or drop {flag}"
        return None
    if args.max_sim_s is not None:
        return ("--max-sim-s: the simulated-time limit of a lockstep run (--sim --run); in real time "
                "give --duration-s")
    if args.progress:
        return ("--progress: the progress line is for a lockstep run (--sim --run); in real time ask plc status "
                "(or plc watch)")
    return None


def _socket_dir_problem(path: Path, given: bool = True) -> str | None:
    """A socket's directory that is not plcd's alone (say /tmp): refused with a place that works —
    a directory of its own, which plcd makes (mode 0700) — never "chmod" a directory others use
    (only plcd's own: its state directory, when the socket is the default STATE_DIR/plcd.sock)."""
    directory = path.parent
    try:
        st = os.stat(directory)
    except OSError:
        return None  # not there yet: made private (0700) by socket_problem, or it says why not
    if st.st_uid == os.getuid() and not st.st_mode & 0o077:
        return None
    why = (f"its directory {directory} belongs to uid {st.st_uid}, not to plcd's ({os.getuid()})"
           if st.st_uid != os.getuid() else
           f"others can enter its directory {directory} (mode {stat.S_IMODE(st.st_mode):04o})")
    own = _private_socket_dir() / path.name
    mine = st.st_uid == os.getuid()
    if not given:  # STATE_DIR/plcd.sock: the state directory is plcd's own
        fix = (f"chmod 700 {directory} (plcd's state directory)" if mine
               else f"run plcd as its owner (uid {st.st_uid})") + f", or give --socket {own}"
    elif own.parent == directory:  # plcd's own directory for sockets, opened or someone else's
        fix = (f"chmod 700 {directory} (plcd's own)" if mine else f"remove {directory} (plcd makes it again, 0700)"
               ) + ", or leave --socket out (with --state-dir it is STATE_DIR/plcd.sock)"
    else:
        fix = (f"give --socket {own} (plcd makes {own.parent}, mode 0700), or leave --socket out "
               f"(with --state-dir it is STATE_DIR/plcd.sock)")
    return f"--socket {path}: {why}: the socket needs a directory only plcd's user can enter — {fix}"


def _private_socket_dir() -> Path:
    """$TMPDIR/plcd-USER: a directory of plcd's own for a socket, made 0700 when first used."""
    try:
        user = getpass.getuser()
    except (KeyError, OSError):
        user = str(os.getuid())
    return Path(tempfile.gettempdir()) / f"plcd-{user}"


def _lockstep(args: argparse.Namespace) -> bool:
    return bool(args.sim and args.run and not args.realtime)


def _socket_path(args: argparse.Namespace) -> Path | None:
    """--socket, or STATE_DIR/plcd.sock in real time; None in lockstep."""
    from plc_ctrl.shell.api import default_socket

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
    """plcd, with its signals from here on (``plc_ctrl.shell.plcd.main`` installs them before this
    module's imports)."""
    signals = Signals()
    signals.install()
    try:
        return run(argv, signals)
    finally:
        signals.restore()


def _say(line: str) -> None:
    try:  # one write a line: the lockstep event log's thread writes stderr too
        sys.stderr.write(line + "\n")
        sys.stderr.flush()
    except (OSError, ValueError):
        pass


def run(argv: list[str] | None, signals: Signals) -> int:
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as e:  # --version, --help (0) or a bad argument (2, said in one line)
        return e.code if isinstance(e.code, int) else EXIT_USAGE
    if args.interface and not args.channel:
        _say("plcd: --interface needs --channel (e.g. --interface socketcan --channel can0)")
        return EXIT_USAGE
    if args.scenario and not args.sim:
        _say("plcd: --scenario needs --sim (faults are injected into the simulator)")
        return EXIT_USAGE
    problem = _argument_problem(args)
    if problem:
        _say(f"plcd: {problem}")
        return EXIT_USAGE
    locks = []
    try:
        cfg, config_text = load_config_with_text(args.config)
        for lock in daemon_locks(args.state_dir, _socket_path(args)):  # before the journal is read
            locks.append(lock.acquire())
        problem = _place_problem(args)
        if problem:
            raise LockError(problem)
        start, _ = starting_estimate(cfg, args.state_dir)  # the dry run starts where the robot is
        task = load_task(args.run, cfg, start) if args.run else None
        scenario = None
        if args.scenario:
            from plc_ctrl.sim.scenario import check_scenario, load_scenario

            scenario = load_scenario(args.scenario)
            check_scenario(scenario, cfg)
    except (ConfigError, JournalError, LockError) as e:
        for lock in locks:
            lock.release()
        _say(f"plcd: {e}")
        return EXIT_USAGE
    try:
        return _run(args, argv, signals, cfg, config_text, task, scenario, start)
    finally:
        for lock in locks:
            lock.release()


def _run(args: argparse.Namespace, argv: list[str] | None, signals: Signals, cfg: Any, config_text: str,
         task: Task | None, scenario: Any, start: Any) -> int:
    from plc_ctrl.shell.endpoint import ForwardLog

    lockstep = _lockstep(args)
    log_path = args.state_dir / "events.jsonl" if args.state_dir else None
    log: Any = EventLog(log_path, args.log_level) if lockstep else ForwardLog(args.log_level)
    log.emit(session_start_record(args.config, sys.argv[1:] if argv is None else list(argv)))
    limit_hit: list[dict[str, Any]] = []
    log.listeners.append(lambda e: limit_hit.append(e) if e.get("event") == "sim_time_limit" else None)
    wall0 = time.monotonic()
    sim_proc = None
    try:
        if args.sim_process:
            from plc_ctrl.shell.simproc import SimProcess

            sim_proc = SimProcess(args.config, scenario_path=args.scenario, q_rad=start.q_rad).start()
        if not lockstep:
            signals.defer()  # before any thread starts: the loop takes them once a tick
        # real time keeps python-can's virtual bus even with the simulator: the stack hardware uses
        session = Session(cfg, SessionOptions(
            sim=args.sim and sim_proc is None, interface=sim_proc.interface if sim_proc else (args.interface or "virtual"),
            channel=sim_proc.channel if sim_proc else args.channel, state_dir=args.state_dir, log=log,
            scenario=scenario, clear_node_faults_at_start=args.clear_faults,
            bus="auto" if lockstep else "python-can", plan_in_tick=lockstep,
            sim_scenario_elsewhere=sim_proc is not None))
    except JournalError as e:
        _close_early(log, sim_proc)
        _say(f"plcd: {e}")
        return EXIT_USAGE
    except Exception as e:  # the bus could not be opened, the simulator process did not start, etc.
        hint = ""
        if args.interface == "socketcan":
            hint = (f" (is {args.channel} there and up? ip link set {args.channel} up type can "
                    f"bitrate {cfg.bus.bitrate})")
        where = f"{args.interface} channel {args.channel}: " if args.interface else ""
        _close_early(log, sim_proc)
        _say(f"plcd: cannot start: {where}{type(e).__name__}: {e}{hint}")
        return EXIT_FAULT
    recorder = None
    try:
        if lockstep:
            if args.record:
                from plc_ctrl.shell.recording import Recorder

                recorder = Recorder(session, args.record, config_text=config_text)
            if task:
                session.submit(list(task.goals))
            max_sim_s = MAX_SIM_S if args.max_sim_s is None else args.max_sim_s
            show = sys.stderr.isatty() if args.progress is None else args.progress
            result = run_lockstep(session, max_sim_s, signals, progress=Progress(_say) if show else None,
                                  prefix=f"plcd: {cfg.name}: ")
            result["time_limit_reached"] = bool(limit_hit)
            if limit_hit:
                result["notes"].append(f"time limit reached: --max-sim-s {max_sim_s:g} s of simulated time")
        else:
            result = _run_realtime(args, session, cfg, config_text, log_path, task, signals,
                                   sim_proc.watch if sim_proc is not None else None)
            if sim_proc is not None:
                result.update(sim_proc.finish())
                sim_proc = None
        result["wall_s"] = round(time.monotonic() - wall0, 3)
        if task:
            result["task"] = task.name
    finally:
        if recorder is not None:
            for problem in recorder.close():
                _say(f"plcd: --record {args.record}: {problem}")
        session.close()
        log.close()
        if sim_proc is not None:
            sim_proc.finish()

    try:
        if args.json:
            print(dumps(result), flush=True)
        else:
            _print_human(result, task)
            sys.stdout.flush()
    except OSError:
        pass  # a terminal that hung up: the result is in the event log
    # a refused goal counts as failed; a joint a goal relied on that ends uncertain fails the run too
    ok = (result["state"] == "STOPPED" and result["goals_failed"] == 0 and result["goals_aborted"] == 0
          and not any(result["needed_uncertain"].values()) and not result["nodes_not_disabled"]
          and not result.get("time_limit_reached"))
    return EXIT_OK if ok else EXIT_FAULT


def _close_early(log: Any, sim_proc: Any) -> None:
    if sim_proc is not None:
        sim_proc.finish()
    if isinstance(log, EventLog):
        log.close()  # (its lines first: the error is the last line on stderr)
    else:
        for e in log.take():  # no service process yet: what was said goes to stderr
            if e.get("level") in ("warning", "error"):
                _say(f"plcd: {e.get('event')}: {e.get('message', '')}")


def _run_realtime(args: argparse.Namespace, session: Session, cfg: Any, config_text: str, log_path: Path | None,
                  task: Task | None, signals: Signals, on_second: Any = None) -> dict[str, Any]:
    from plc_ctrl.shell.recording import recording_channel
    from plc_ctrl.shell.control import RealtimeOptions, default_service_spec, run_realtime
    from plc_ctrl.shell.controlsock import control_socket_path

    socket_path = _socket_path(args)
    dry_run_limit_s = DRY_RUN_LIMIT_S if args.dry_run_limit_s is None else args.dry_run_limit_s
    idle_timeout_s = IDLE_TIMEOUT_S if args.idle_timeout_s is None else args.idle_timeout_s
    spec = default_service_spec(cfg, config_text=config_text, socket=socket_path, log_path=log_path,
                                log_level=args.log_level, record_dir=args.record,
                                record_channel=recording_channel(session), dry_run_limit_s=dry_run_limit_s,
                                api={"idle_timeout_s": idle_timeout_s})
    spec["foxglove"] = args.foxglove
    opts = RealtimeOptions(duration_s=args.duration_s, exit_when_idle=task is not None,
                           goals=list(task.goals) if task else [], on_second=on_second,
                           rt=RealtimeRequest(rt=args.rt, cpu=args.cpu, priority=cfg.realtime.priority), service=spec,
                           control_socket=control_socket_path(socket_path) if socket_path is not None else None)
    loop = run_realtime(session, opts, signals)
    result = session.summary()
    result["loop"] = loop.report()
    result["service"] = loop.service_report()
    return result


if __name__ == "__main__":
    sys.exit(main())
