"""``plc experiment ...``: simulated versions of the paper's experiments."""

from __future__ import annotations

import argparse
import math
import sys

from plc_ctrl.config import ConfigError, load_config
from plc_ctrl.jsonout import dumps
from plc_ctrl.paths import shipped
from plc_ctrl.reader import argument_problem
from plc_ctrl.commands.plots import bench_push as plot_bench_push
from plc_ctrl.sim.bench import DEFAULT_JOINT_FRICTION_NMM, PAPER_TENSIONS_N, simulate_bench_push

DEFAULT_BENCH_CONFIG = str(shipped("config/bench_single_unit.yaml"))
MAX_PUSH_MM = 100.0  # the push is simulated in 0.01 mm steps
MAX_HEIGHT_MM = 1000.0
MAX_FRICTION_NMM = 1e4
MAX_CURVE_POINTS = 1_000_000


def register(subparsers) -> None:
    p = subparsers.add_parser("experiment", help="simulated experiments from the paper")
    exp = p.add_subparsers(dest="experiment", required=True)
    b = exp.add_parser("bench-push", help="one unit pushed 0 → 8 mm and back (force–deformation)")
    b.add_argument("--config", default=DEFAULT_BENCH_CONFIG, help=f"robot config (default {DEFAULT_BENCH_CONFIG})")
    b.add_argument("--chain", help="which chain (needed where the config has several)")
    b.add_argument("--tension-n", type=float, nargs="+", default=None,
                   help="tendon tension(s), N (default: the paper's 0 30 40 50)")
    b.add_argument("--height-mm", type=float, help="push height above the fulcrum (default: the unit's fulcrum_height_mm)")
    b.add_argument("--max-deflection-mm", type=float, default=8.0,
                   help=f"how far the unit is pushed before coming back, mm (default 8, at most {MAX_PUSH_MM:g})")
    b.add_argument("--joint-friction-nmm", type=float, default=DEFAULT_JOINT_FRICTION_NMM,
                   help=f"the joint's friction torque, N·mm (default {DEFAULT_JOINT_FRICTION_NMM:g})")
    b.add_argument("--curve-points", type=int, default=200, help="points of the curve in the JSON (0: all)")
    b.add_argument("--plot", metavar="FILE.png", help="draw the force–deformation curves (with the paper's tensions)")
    b.add_argument("--json", action="store_true", help="print JSON (the curve too)")
    b.set_defaults(func=cmd_bench_push)


PREFIX = "plc experiment bench-push"  # every error line: "plc experiment bench-push: <what>: <why>"


def cmd_bench_push(args: argparse.Namespace) -> int:
    try:
        cfg = load_config(args.config)
        chain = cfg.chain(args.chain)
    except ConfigError as e:
        print(f"{PREFIX}: {e}", file=sys.stderr)
        return 2
    geometry = chain.geometry()
    tensions = args.tension_n if args.tension_n else list(PAPER_TENSIONS_N)
    problem = _bench_push_problem(args, tensions, chain, cfg.path)
    if problem:
        print(f"{PREFIX}: {problem}", file=sys.stderr)
        return 2

    def run(t: float):
        return simulate_bench_push(geometry, t, height_mm=args.height_mm, max_deflection_mm=args.max_deflection_mm,
                                   joint_friction_nmm=args.joint_friction_nmm)

    runs = [run(t) for t in tensions]
    if args.plot:
        shown = sorted(set(tensions) | set(PAPER_TENSIONS_N))
        by_t = {r.tension_n: r for r in runs}
        try:
            plot_bench_push([by_t.get(t) or run(t) for t in shown], args.plot)
        except RuntimeError as e:  # matplotlib missing
            print(f"{PREFIX}: {e}", file=sys.stderr)
            return 2
        except OSError as e:
            print(f"{PREFIX}: --plot {args.plot}: cannot write: {e.strerror or e}", file=sys.stderr)
            return 2
    if args.json:
        body = [r.as_json(args.curve_points or None) for r in runs]
        if len(body) == 1:
            print(dumps(body[0], reasons=runs[0].null_reasons()))
        else:
            reasons = {f"runs[{i}].{k}": why for i, r in enumerate(runs) for k, why in r.null_reasons().items()}
            print(dumps({"runs": body}, reasons=reasons))
    else:
        for r in runs:
            print(f"T = {r.tension_n:5.1f} N: firmed {_figure(r.firmed_stiffness_n_per_mm, 6)} N/mm, "
                  f"separation {_figure(r.separation_force_n, 6)} N, "
                  f"loosening {_figure(r.loosening_stiffness_n_per_mm, 5)} N/mm")
            for why in r.null_reasons().values():
                print(f"  note: {why}")
        if args.plot:
            print(f"plot: {args.plot}")
    return 0


def _figure(x: float, width: int) -> str:
    return f"{x:{width}.2f}" if math.isfinite(x) else f"{'—':>{width}}"


def _bench_push_problem(args: argparse.Namespace, tensions: list[float], chain, config_path: str) -> str | None:
    """One line saying which argument is wrong, or None."""
    group = min(chain.groups, key=lambda g: g.max_tension_n)
    for t in tensions:
        if not (math.isfinite(t) and 0.0 <= t <= group.max_tension_n):
            return (f"--tension-n: tensions must be >= 0 and at most max_tension_n ({group.max_tension_n:g} N, "
                    f"group {group.name} in {config_path}), got {t:g}")
    return (argument_problem("--max-deflection-mm", args.max_deflection_mm, lo=0, lo_open=True, hi=MAX_PUSH_MM)
            or argument_problem("--height-mm", args.height_mm, lo=0, lo_open=True, hi=MAX_HEIGHT_MM)
            or argument_problem("--joint-friction-nmm", args.joint_friction_nmm, lo=0, hi=MAX_FRICTION_NMM)
            or argument_problem("--curve-points", args.curve_points, lo=0, hi=MAX_CURVE_POINTS))
