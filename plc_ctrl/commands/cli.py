"""plc: model commands (fk, ik, stiffness, workspace), bus budget, task checks and plans, state
diagrams, the robot's DBC, replay of a recording, and the client of a running plcd (status, submit, …).

Every subcommand takes ``--config``; ``--chain`` may be left out when the config has one chain.
Bad input prints one line naming what and where on stderr and exits 2.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from plc_ctrl import __version__
from plc_ctrl.commands import client


def load_chain(config_path: str, chain: str | None):
    """config file + optional chain name → plc_ctrl.model.ChainGeometry (ConfigError if bad)."""
    from plc_ctrl.config import load_config

    return load_config(config_path).chain(chain).geometry()


def _cmd_check_task(args: argparse.Namespace) -> int:
    from plc_ctrl.config import ConfigError, load_config
    from plc_ctrl.io.journal import JournalError
    from plc_ctrl.shell.session import starting_estimate
    from plc_ctrl.control.tasks import load_task

    try:
        cfg = load_config(args.config)
        start, _ = starting_estimate(cfg, args.state_dir)  # from the journal, as plcd --state-dir would
        task = load_task(args.task, cfg, start)
    except (ConfigError, JournalError) as e:
        print(f"plc: {e}", file=sys.stderr)
        return 2
    out = {"task": task.name, "steps": len(task.goals), "joint_moves": task.joint_moves, "ok": True,
           "plan": [p.as_dict() for p in task.plan]}
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"{args.task}: ok: {len(task.goals)} steps, {task.joint_moves} joint moves")
    for p in task.plan:
        line = f"  {p.where} {p.kind}"
        if p.moves:
            line += ": " + ", ".join(f"joint {j} {d:+d} teeth" for j, d in p.moves)
        if p.tension_n:
            line += ": " + ", ".join(f"{g} → {t if isinstance(t, str) else f'{t:g} N'} ({p.duration_s[g]:.2f} s)"
                                     for g, t in p.tension_n.items())
        if p.uncertain_after:
            line += f"; uncertain after: joints {list(p.uncertain_after)}"
        print(line)
    return 0


def build_parser() -> argparse.ArgumentParser:
    from plc_ctrl.commands import busload, diagram, experiments, model_cli, plans

    p = argparse.ArgumentParser(prog="plc", description="PLC robot tools: models, bus budget, task checks")
    p.add_argument("--version", action="version", version=f"plc {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    model_cli.register(sub, load_chain)
    client.register(sub)
    client.extend_locate(sub.choices["locate"])
    busload.register(sub)
    experiments.register(sub)
    diagram.register(sub)
    plans.register(sub)  # plc plan
    ct = sub.add_parser("check-task", help="validate a task file against a robot config (dry run)")
    ct.add_argument("--config", required=True)
    ct.add_argument("task")
    ct.add_argument("--state-dir", type=Path, help="dry-run from this plcd state directory's journal (its doubts too)")
    ct.add_argument("--json", action="store_true")
    ct.set_defaults(func=_cmd_check_task)
    d = sub.add_parser("dbc", help="the DBC with every node's frames of a robot (for cantools decode of a recording)")
    d.add_argument("--config", required=True)
    d.add_argument("--out", metavar="FILE", help="write it here (default: standard output)")
    d.set_defaults(func=_cmd_dbc)
    r = sub.add_parser("replay", help="rerun a plcd --record directory through a fresh controller; the first tick that differs")
    r.add_argument("dir", type=Path)
    r.add_argument("--json", action="store_true")
    r.set_defaults(func=_cmd_replay)
    sub.add_parser("sim-robot", add_help=False,
                   help="the simulated robot alone, in real time on a plc_unix bus (plc sim-robot --help)")
    return p


def _cmd_dbc(args: argparse.Namespace) -> int:
    from plc_ctrl.config import load_config
    from plc_ctrl.commands.robot_dbc import robot_dbc

    text = robot_dbc(load_config(args.config))
    if not args.out:
        sys.stdout.write(text)
        return 0
    try:
        Path(args.out).write_text(text, encoding="utf-8")
    except OSError as e:
        print(f"plc dbc: --out {args.out}: cannot write: {e.strerror or e}", file=sys.stderr)
        return 2
    return 0


def _cmd_replay(args: argparse.Namespace) -> int:
    from plc_ctrl.commands.replay import replay

    r = replay(args.dir)  # a ReplayError is a ConfigError: one line, exit 2
    if args.json:
        print(json.dumps(r))
    elif r["differs"] is None:
        print(f"{args.dir}: {r['ticks']} ticks replayed, every outbound frame as recorded "
              f"({r['frames_in']} frames in, {r['frames_out']} out)")
    else:
        d = r["differs"]
        print(f"{args.dir}: tick {d['tick']} (t={d['t']:.6f} s) differs from frame {d['first_frame']} on:\n"
              f"  recorded {' '.join(d['recorded'][d['first_frame']:][:4])}\n"
              f"  replayed {' '.join(d['replayed'][d['first_frame']:][:4])}")
    return 0 if r["differs"] is None else 1


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if client.wants_client(argv):  # a running plcd's client: stdlib only, so it starts at once
        return client.main(argv)
    if argv[:1] == ["sim-robot"]:  # its own process and signals: plc_ctrl/shell/simproc.py
        from plc_ctrl.shell import simproc

        return simproc.main(argv[1:])
    from plc_ctrl.config import ConfigError

    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ConfigError as e:
        print(f"plc: {e}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # `plc … | head`: the reader left; say nothing more, and no traceback at exit
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
