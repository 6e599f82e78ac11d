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
    """config file + optional chain name → plc_ctrl.model.ChainGeometry (ConfigError if bad).
    Without the bus budget: the model commands never touch the bus, and a geometry study may try
    a control rate the bus could not carry (plcd, plan and check-task still refuse it)."""
    from plc_ctrl.config import load_config

    return load_config(config_path, check_budget=False).chain(chain).geometry()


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
    plans.register_check_task(sub)  # plc check-task
    d = sub.add_parser("dbc", help="the DBC with every node's frames of a robot (for cantools decode of a recording)")
    d.add_argument("--config", required=True, help="the robot config (YAML)")
    d.add_argument("--out", metavar="FILE", help="write it here (default: standard output)")
    d.set_defaults(func=_cmd_dbc)
    r = sub.add_parser("replay", help="rerun a plcd --record directory through a fresh controller; the first tick that differs")
    r.add_argument("dir", type=Path, help="the recording's directory (plcd --record DIR)")
    r.add_argument("--json", action="store_true", help="print the comparison as JSON")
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
        print(f"plc {args.command}: {e}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # `plc … | head`: the reader left; say nothing more, and no traceback at exit
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


if __name__ == "__main__":
    sys.exit(main())
