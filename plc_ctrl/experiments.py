"""``plc experiment ...``: simulated versions of the paper's experiments."""

from __future__ import annotations

import argparse
import json
import sys

from plc_ctrl.config import ConfigError, load_config
from plc_ctrl.sim.bench import DEFAULT_JOINT_FRICTION_NMM, PAPER_TENSIONS_N, plot_bench_push, simulate_bench_push

DEFAULT_BENCH_CONFIG = "config/bench_single_unit.yaml"


def register(subparsers) -> None:
    p = subparsers.add_parser("experiment", help="simulated experiments from the paper")
    exp = p.add_subparsers(dest="experiment", required=True)
    b = exp.add_parser("bench-push", help="one unit pushed 0 → 8 mm and back (force–deformation)")
    b.add_argument("--config", default=DEFAULT_BENCH_CONFIG, help=f"robot config (default {DEFAULT_BENCH_CONFIG})")
    b.add_argument("--chain")
    b.add_argument("--tension-n", type=float, nargs="+", default=None,
                   help="tendon tension(s), N (default: the paper's 0 30 40 50)")
    b.add_argument("--height-mm", type=float, help="push height above the fulcrum (default: the unit's fulcrum_height_mm)")
    b.add_argument("--max-deflection-mm", type=float, default=8.0)
    b.add_argument("--joint-friction-nmm", type=float, default=DEFAULT_JOINT_FRICTION_NMM)
    b.add_argument("--curve-points", type=int, default=200, help="points of the curve in the JSON (0: all)")
    b.add_argument("--plot", metavar="FILE.png", help="draw the force–deformation curves (with the paper's tensions)")
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=cmd_bench_push)


def cmd_bench_push(args: argparse.Namespace) -> int:
    try:
        geometry = load_config(args.config).chain(args.chain).geometry()
    except ConfigError as e:
        print(f"plc: {e}", file=sys.stderr)
        return 2
    tensions = args.tension_n if args.tension_n else list(PAPER_TENSIONS_N)
    bad = [t for t in tensions if t < 0]
    if bad or args.max_deflection_mm <= 0 or (args.height_mm is not None and args.height_mm <= 0):
        print("plc: experiment bench-push: tensions must be >= 0 and lengths > 0", file=sys.stderr)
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
            print(f"plc: {e}", file=sys.stderr)
            return 2
    if args.json:
        body = [r.as_json(args.curve_points or None) for r in runs]
        print(json.dumps(body[0] if len(body) == 1 else {"runs": body}))
    else:
        for r in runs:
            print(f"T = {r.tension_n:5.1f} N: firmed {r.firmed_stiffness_n_per_mm:6.2f} N/mm, "
                  f"separation {r.separation_force_n:6.2f} N, loosening {r.loosening_stiffness_n_per_mm:5.2f} N/mm")
        if args.plot:
            print(f"plot: {args.plot}")
    return 0
