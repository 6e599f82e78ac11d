"""plc: model commands (fk, ik, stiffness, workspace), bus budget, task checks and plans, state diagrams.

Every subcommand takes ``--config``; ``--chain`` may be left out when the config has one chain.
Bad input prints one line naming what and where on stderr and exits 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from plc_ctrl.config import ConfigError, load_config


def load_chain(config_path: str, chain: str | None):
    """config file + optional chain name → plc_ctrl.model.ChainGeometry (ConfigError if bad)."""
    return load_config(config_path).chain(chain).geometry()


def _cmd_check_task(args: argparse.Namespace) -> int:
    from plc_ctrl.io.journal import JournalError
    from plc_ctrl.runtime import starting_estimate
    from plc_ctrl.tasks import load_task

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
    from plc_ctrl import busload, diagram, experiments, model_cli, plans

    p = argparse.ArgumentParser(prog="plc", description="PLC robot tools: models, bus budget, task checks")
    sub = p.add_subparsers(dest="command", required=True)
    model_cli.register(sub, load_chain)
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
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ConfigError as e:
        print(f"plc: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
