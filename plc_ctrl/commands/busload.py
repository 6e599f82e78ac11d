"""``plc busload --config C [--json]``: the worst-case CAN bus load of a config, as a table or
JSON (the numbers: plc_ctrl/busload.py); exit 1 over the budget, 2 for a bad config."""

from __future__ import annotations

import argparse
import sys

from plc_ctrl.busload import BUDGET_LIMIT, bus_load, format_table, percent
from plc_ctrl.jsonout import dumps
from plc_ctrl.reader import ConfigError

def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", required=True, metavar="FILE", help="robot config (YAML)")
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")


def register(subparsers) -> argparse.ArgumentParser:
    """Add ``busload --config C [--json]``; the parser's ``func`` default is ``run``."""
    p = subparsers.add_parser(
        "busload",
        help="worst-case CAN bus load of a config",
        description="Worst-case CAN bus load of a config (stuffed frame sizes from the DBC, rates from the "
                    f"config); exit 1 if over {100 * BUDGET_LIMIT:g} %% of the bitrate, 2 if the config is bad.",
    )
    _add_arguments(p)
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from plc_ctrl.config import load_config

    try:
        cfg = load_config(args.config, check_budget=False)  # show the breakdown even when over
        load = bus_load(cfg)
    except ConfigError as e:
        print(f"plc busload: {e}", file=sys.stderr)
        return 2
    if args.json:
        print(dumps(load, indent=2))
    else:
        print(format_table(load))
    if not load["ok"]:
        print(f"plc busload: {cfg.path}: bus: over budget: {percent(load['utilization'])} of "
              f"{load['bitrate']} bit/s (limit {100 * load['limit']:g} %)", file=sys.stderr)
        return 1
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="plc busload", description="Worst-case CAN bus load of a config.")
    _add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
