"""`plc fk | ik | stiffness | workspace | locate`: the model layer at the command line.

``register(subparsers, load_chain)`` adds the five subcommands to an argparse subparsers
object.  ``load_chain(config_path, chain_name_or_None)`` must return a
:class:`plc_ctrl.model.ChainGeometry`.  Every subcommand stores its handler as
``args.func``; ``args.func(args)`` prints the result (JSON with ``--json``, in the shapes
docs/models.md documents, else one human line) and returns the exit code: 0 on success, 2 on bad
input (message on stderr, no traceback), 1 when an optional extra (matplotlib) is missing.

Degrees exist only here (``*_deg``); everything passed to the model is in radians.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np

__all__ = ["register", "CliError"]


class CliError(Exception):
    """Bad input: reported on stderr, exit code 2."""


# --------------------------------------------------------------------------- helpers
def _round(x, nd=9):
    return np.round(np.asarray(x, float), nd).tolist()


def _deg_out(q_rad):
    d = np.degrees(np.asarray(q_rad, float)) % 360.0
    d = np.where(np.isclose(d, 360.0, atol=1e-9), 0.0, d)
    return _round(d + 0.0, 9)


MAX_TARGET_MM = 1e6  # beyond this, float rounding swamps the 1e-6 mm tie tolerance
MAX_ANGLE_DEG = 360.0
MAX_LISTED = 10_000
MAX_ENUMERATED = 50_000_000  # build_workspace's limit


def _finite(values, what):
    a = np.asarray(values, float)
    if not np.all(np.isfinite(a)):
        raise CliError(f"{what}: values must be finite numbers, got {list(values)}")
    return a


def _in_range(value, what, lo, hi, lo_open=False):
    """A finite scalar in [lo, hi] (``(lo, hi]`` with ``lo_open``), or a CliError naming the option."""
    above = value > lo if lo_open else value >= lo
    if not (isinstance(value, (int, float)) and math.isfinite(value) and above and value <= hi):
        raise CliError(f"{what}: must be a finite number in {'(' if lo_open else '['}{lo:g}, {hi:g}], got {value}")
    return value


def _point_mm(values, what):
    p = _finite(values, what)
    if np.linalg.norm(p) > MAX_TARGET_MM:
        raise CliError(f"{what}: {list(values)} is more than {MAX_TARGET_MM:g} mm from the base; "
                       f"no PLC chain reaches that far")
    return p


def _angles(values_deg, geometry, what):
    if values_deg is None:
        return None
    a = _finite(values_deg, what)
    if a.shape != (geometry.n,):
        raise CliError(
            f"{what}: expected {geometry.n} angles for chain '{geometry.name}', got {len(a)}")
    if np.any(np.abs(a) > MAX_ANGLE_DEG):
        j = int(np.argmax(np.abs(a) > MAX_ANGLE_DEG))
        raise CliError(f"{what}: joint {j + 1}: {a[j]:g} deg is outside [-{MAX_ANGLE_DEG:g}, {MAX_ANGLE_DEG:g}]")
    return np.radians(a)


def _known_deg(values, geometry):
    """``--known-deg``: n values, ``?`` or ``nan`` for an unknown joint, the rest on a tooth."""
    if values is None:
        return np.full(geometry.n, np.nan)
    if len(values) != geometry.n:
        raise CliError(f"--known-deg: expected {geometry.n} values for chain '{geometry.name}' "
                       f"(? for an unknown joint), got {len(values)}")
    step = 360.0 / geometry.teeth
    out = np.full(geometry.n, np.nan)
    for j, v in enumerate(values):
        if v.strip().lower() in ("?", "nan"):
            continue
        try:
            x = float(v)
        except ValueError:
            raise CliError(f"--known-deg: joint {j + 1}: {v!r} is neither a number nor '?'") from None
        if not math.isfinite(x) or abs(x) > MAX_ANGLE_DEG:
            raise CliError(f"--known-deg: joint {j + 1}: {v} is not a finite angle in "
                           f"[-{MAX_ANGLE_DEG:g}, {MAX_ANGLE_DEG:g}] deg")
        if abs(x - step * round(x / step)) > 1e-6:
            raise CliError(f"--known-deg: joint {j + 1}: {v} deg is not on a tooth "
                           f"(a multiple of {step:g} deg, {geometry.teeth} teeth)")
        out[j] = math.radians(x)
    return out


def _direction(values, what):
    if values is None:
        return None
    u = _finite(values, what)
    if np.any(np.abs(u) > MAX_TARGET_MM):
        raise CliError(f"{what}: components must be within +-{MAX_TARGET_MM:g}, got {list(values)}")
    n = float(np.linalg.norm(u))
    if n == 0.0:
        raise CliError(f"{what}: direction must be non-zero")
    return u / n


def _targets_file(path):
    """``--targets FILE``: one target ``x y z`` (mm) a line; blank lines and # comments skipped.
    Returns (K, 3) and the line number of every target."""
    try:
        with open(path, encoding="utf-8") as f:
            lines = f.read().splitlines()
    except (OSError, UnicodeDecodeError) as e:
        raise CliError(f"--targets {path}: {getattr(e, 'strerror', None) or e}") from None
    rows, numbers = [], []
    for i, line in enumerate(lines, 1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        parts = text.replace(",", " ").split()
        try:
            xyz = [float(v) for v in parts]
        except ValueError:
            xyz = []
        if len(xyz) != 3:
            raise CliError(f"{path}:{i}: expected 3 numbers x y z (mm), got {text!r}")
        rows.append(_point_mm(xyz, f"{path}:{i}"))
        numbers.append(i)
    if not rows:
        raise CliError(f"{path}: no targets (one 'x y z' a line)")
    return np.array(rows), numbers


def _json_safe(value):
    """Payload with every non-finite float replaced by None (JSON has no NaN/Infinity)."""
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.ndarray):
        return _json_safe(value.tolist())
    return value


def _emit(args, payload, human):
    if getattr(args, "json", False):
        print(json.dumps(_json_safe(payload), allow_nan=False))
    else:
        print(human)


def _load(args, load_chain):
    from plc_ctrl.config import ConfigError

    try:
        geom = load_chain(args.config, args.chain)
    except (CliError, ConfigError):
        raise  # a ConfigError already names the file
    except (OSError, ValueError, KeyError, LookupError) as e:
        raise CliError(f"{args.config}: {e}") from None
    if geom is None:
        raise CliError(f"{args.config}: no chain {args.chain!r}")
    return geom


def _wrap(handler, load_chain, name):
    def run(args) -> int:
        try:
            return int(handler(args, _load(args, load_chain)) or 0)
        except CliError as e:
            print(f"plc {name}: {e}", file=sys.stderr)
            return 2
        except ValueError as e:  # model-level validation of user input (ConfigError included)
            print(f"plc {name}: {e}", file=sys.stderr)
            return 2
        except OSError as e:  # --cache or --plot: a path we cannot write or read
            given = [f"--{k} {getattr(args, k)}" for k in ("cache", "plot") if getattr(args, k, None)]
            print(f"plc {name}: {' / '.join(given) or e.filename}: {e.strerror or e}", file=sys.stderr)
            return 2
        except _MissingExtra as e:
            print(f"plc {name}: {e}", file=sys.stderr)
            return 1

    return run


class _MissingExtra(Exception):
    pass


def _plot(fn, *a, **kw):
    from . import plots

    try:
        return fn(plots)(*a, **kw)
    except plots.MatplotlibMissing as e:
        raise _MissingExtra(str(e)) from None


def _common(p):
    p.add_argument("--config", required=True, help="robot config YAML")
    p.add_argument("--chain", default=None, help="chain name (optional when the config has one)")
    p.add_argument("--json", action="store_true", help="print JSON")


# --------------------------------------------------------------------------- handlers
def _fk(args, geom):
    q = _angles(args.q_deg, geom, "--q-deg")
    R, p = geom.robot_fk(q)  # the robot frame: the chain's base pose from the config
    payload = {"position_mm": _round(p), "rotation": _round(R), "chain": geom.name,
               "q_deg": _deg_out(q)}
    if args.plot:
        _fk_picture(args, geom, q, p)
        payload["plot"] = args.plot
    _emit(args, payload, f"{geom.name}: tip at ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) mm")
    return 0


def _fk_picture(args, geom, q, tip):
    """Every chain of the robot in one picture: this one at ``q``, the others at their initial angles."""
    from . import pictures
    from plc_ctrl.config import load_config

    pictures.check_picture_path(args.plot, pictures.FK_SUFFIXES)
    chains = [(geom, q) if c.name == geom.name else (c.geometry(), np.array(c.initial_q_rad))
              for c in load_config(args.config, check_budget=False).chains]
    title = (f"{geom.name}: q = [{' '.join(f'{a:g}' for a in _deg_out(q))}] deg, "
             f"tip ({tip[0]:.1f}, {tip[1]:.1f}, {tip[2]:.1f}) mm")
    try:
        pictures.write_configuration_picture(chains, args.plot, title=title)
    except pictures.MatplotlibMissing as e:
        raise _MissingExtra(str(e)) from None


def _workspace_sets(geom, held_q_rad):
    from plc_ctrl.model.ik import joint_angle_sets

    if geom.individually_controllable.all():
        return joint_angle_sets(geom)
    return joint_angle_sets(geom, np.zeros(geom.n) if held_q_rad is None else held_q_rad)


def _ik(args, geom):
    from plc_ctrl.model.ik import AUTO_ENUMERATION_LIMIT, reach_tolerance, solve_ik_batch
    from plc_ctrl.model.workspace import build_workspace, load_or_build_workspace

    if args.targets is not None:
        targets, lines = _targets_file(args.targets)
    else:
        targets, lines = _point_mm(args.target_mm, "--target-mm")[None], None
    ref = _angles(args.reference_deg, geom, "--reference-deg")
    if ref is None and not geom.individually_controllable.all():
        raise CliError(
            f"chain '{geom.name}' has multi-joint tendon groups: --reference-deg must give the "
            "current angles of all joints")
    direction = _direction(args.direction, "--direction")
    if args.cost == "stiffness" and direction is None:
        raise CliError("--cost stiffness needs --direction X Y Z")
    ws = None
    sets = _workspace_sets(geom, ref)
    enumerable = math.prod(len(s) for s in sets) <= AUTO_ENUMERATION_LIMIT
    if args.method == "kdtree" or (args.method == "auto" and enumerable):
        if args.cache:
            ws, _ = load_or_build_workspace(geom, args.cache, angle_sets=sets)
        else:
            ws = build_workspace(geom, angle_sets=sets)
    # targets and directions are in the robot frame; the model works in the chain's frame
    chain_dir = None if direction is None else geom.vector_to_chain(direction)
    r = solve_ik_batch(geom, geom.to_chain_mm(targets), ref, method=args.method, cost=args.cost, direction=chain_dir,
                       workspace=ws, stiffness_model=args.model)
    reach_mm, reach_from = reach_tolerance(geom, ref, ws)  # one rule, whatever the method or cache
    results = []
    for i in range(len(r)):
        results.append({"q_deg": _deg_out(r.q_rad[i]), "position_mm": _round(geom.to_robot_mm(r.position_mm[i])),
                        "error_mm": float(np.round(r.error_mm[i], 9)), "method": r.method,
                        "solutions": int(r.solutions[i]), "reachable": bool(r.error_mm[i] <= reach_mm),
                        "cost": args.cost, "chain": geom.name})
    common = {"reach_tolerance_mm": float(np.round(reach_mm, 9)), "reach_tolerance_from": reach_from}
    far = [i for i, res in enumerate(results) if not res["reachable"]]
    if lines is None:
        _warn_out_of_reach(far, results, targets, reach_mm, reach_from, None)
        res = results[0]
        q_txt = " ".join(f"{a:g}" for a in res["q_deg"])
        _emit(args, {**res, **common},
              f"{geom.name}: q = [{q_txt}] deg, error {r.error_mm[0]:.3f} mm ({r.method}, {res['solutions']} "
              f"solution{'s' if res['solutions'] != 1 else ''}{'' if res['reachable'] else ', out of reach'})")
        return 0
    _warn_out_of_reach(far, results, targets, reach_mm, reach_from, lines)
    human = "\n".join(f"{args.targets}:{lines[i]}: q = [{' '.join(f'{a:g}' for a in res['q_deg'])}] deg, "
                      f"error {res['error_mm']:.3f} mm{'' if res['reachable'] else ' (out of reach)'}"
                      for i, res in enumerate(results))
    _emit(args, {"results": results, "targets": len(results), "reachable": len(results) - len(far),
                 "method": r.method, "cost": args.cost, "chain": geom.name, **common}, human)
    return 0


def _warn_out_of_reach(far, results, targets, reach_mm, reach_from, lines):
    if not far:
        return
    rule = f"{reach_mm:.3f} mm {'workspace resolution' if reach_from != 'default' else 'default tolerance'}"
    if lines is None:
        t = targets[0]
        print(f"plc ik: warning: target ({t[0]:g}, {t[1]:g}, {t[2]:g}) is out of reach: the nearest tip is "
              f"{results[0]['error_mm']:.3f} mm away (more than the {rule}); answering with the nearest "
              "configuration", file=sys.stderr)
        return
    shown = ", ".join(str(lines[i]) for i in far[:10]) + (", ..." if len(far) > 10 else "")
    print(f"plc ik: warning: {len(far)} of {len(results)} targets are out of reach (error above the {rule}): "
          f"lines {shown}", file=sys.stderr)


def _stiffness(args, geom):
    from plc_ctrl.model import stiffness as st

    q = _angles(args.q_deg, geom, "--q-deg")
    if args.tension_n is not None:
        T = args.tension_n
        if not math.isfinite(T) or T < 0:
            raise CliError(f"--tension-n: must be a finite number >= 0, got {T}")
        over = np.flatnonzero(T > geom.max_tension_n)
        if len(over):
            j = int(over[np.argmin(geom.max_tension_n[over])])
            raise CliError(f"--tension-n: {T:g} N is above the maximum tendon tension of chain '{geom.name}' "
                           f"({geom.max_tension_n[j]:g} N, joint {j + 1}'s tendon)")
        tension = np.full(geom.n, float(T))
    else:
        tension = np.asarray(geom.lock_tension_n, float)
    direction = _direction(args.load_dir, "--load-dir")
    C = st.firmed_compliance_q(geom, q, model=args.model)
    k = st.stiffness_xyz_n_per_mm(C)
    fth = st.joint_loosening_thresholds_n(geom, q, tension, direction=direction)
    fth_out = [None if not np.isfinite(f) else float(np.round(f, 6)) for f in fth]
    payload = {
        "compliance_mm_per_n": _round(C, 12),
        "stiffness_n_per_mm": {"x": float(k[0]), "y": float(k[1]), "z": float(k[2])},
        "loosening_threshold_n": fth_out,
        "tension_n": _round(tension, 6),
        "load_direction": "worst" if direction is None else _round(direction),
        "model": args.model,
        "chain": geom.name,
    }
    if args.plot:
        _plot(lambda m: m.plot_anisotropy, geom, [q], args.plot, model=args.model)
        payload["plot"] = args.plot
    weakest = int(np.nanargmin(np.where(np.isfinite(fth), fth, np.nan))) if np.isfinite(fth).any() else None
    tail = (f"; weakest joint {weakest + 1} opens at {fth[weakest]:.1f} N" if weakest is not None else "")
    _emit(args, payload, f"{geom.name}: k = ({k[0]:.3f}, {k[1]:.3f}, {k[2]:.3f}) N/mm along x, y, z{tail}")
    return 0


def _workspace(args, geom):
    from plc_ctrl.model.workspace import build_workspace, load_or_build_workspace

    held = _angles(args.q_deg, geom, "--q-deg")
    if not 1 <= args.max_configurations <= MAX_ENUMERATED:
        raise CliError(f"--max-configurations: must be in [1, {MAX_ENUMERATED}], got {args.max_configurations}")
    sets = _workspace_sets(geom, held)
    M = math.prod(len(s) for s in sets)
    if M > args.max_configurations:
        raise CliError(
            f"chain '{geom.name}': {M} configurations exceed --max-configurations "
            f"{args.max_configurations}; IK uses meet-in-the-middle for such chains")
    t0 = time.perf_counter()
    cached = False
    if args.cache:
        ws, cached = load_or_build_workspace(geom, args.cache, angle_sets=sets)
    else:
        ws = build_workspace(geom, angle_sets=sets)
    build_s = time.perf_counter() - t0
    r = ws.resolution_mm()
    o = ws.omnivariance_mm2()
    payload = {"configurations": ws.configurations, "unique_positions": ws.unique_positions,
               "resolution_mm": float(np.round(r, 9)), "omnivariance_mm2": float(np.round(o, 6)),
               "build_s": float(np.round(build_s, 6)), "cached": bool(cached), "chain": geom.name,
               "free_joints": [int(j) + 1 for j in range(geom.n) if len(sets[j]) > 1]}
    if args.plot:
        _plot(lambda m: m.plot_workspace, geom, ws, args.plot, model=args.model)
        payload["plot"] = args.plot
    _emit(args, payload, f"{geom.name}: {ws.configurations} configurations, {ws.unique_positions} "
                         f"unique tips, resolution {r:.3f} mm, omnivariance {o:.1f} mm^2 "
                         f"({build_s:.3f} s{', cached' if cached else ''})")
    return 0


def _locate(args, geom):
    from plc_ctrl.model.locate import locate_configurations

    tip = _point_mm(args.tip_mm, "--tip-mm")
    tol = _in_range(args.tolerance_mm, "--tolerance-mm", 0.0, MAX_TARGET_MM, lo_open=True)
    if not 0 <= args.max_listed <= MAX_LISTED:
        raise CliError(f"--max-listed: must be in [0, {MAX_LISTED}], got {args.max_listed}")
    known = _known_deg(args.known_deg, geom)
    r = locate_configurations(geom, geom.to_chain_mm(tip), tol, known, max_listed=args.max_listed)  # robot frame in
    payload = {"matches": r.count, "exact_count": r.exact_count}
    unique = r.count == 1 and r.exact_count
    if unique:
        payload["q_deg"] = _deg_out(r.nearest_q_rad)
    payload.update({
        "configurations": [{"q_deg": _deg_out(q), "error_mm": float(np.round(e, 9))}
                           for q, e in zip(r.q_rad, r.error_mm)],
        "listed": len(r.q_rad), "truncated": r.truncated,
        "best_error_mm": float(np.round(r.best_error_mm, 9)),
        "nearest_tip_mm": _round(geom.to_robot_mm(r.nearest_tip_mm)),
        "nearest_q_deg": _deg_out(r.nearest_q_rad), "method": r.method, "complete": r.complete,
        "candidates": r.candidates, "unknown_joints": [j + 1 for j in r.unknown_joints],
        "tolerance_mm": tol, "chain": geom.name,
    })
    within = f"within {tol:g} mm of ({tip[0]:g}, {tip[1]:g}, {tip[2]:g})"
    if unique:
        q_txt = " ".join(f"{a:g}" for a in payload["q_deg"])
        human = f"{geom.name}: one configuration {within}: q = [{q_txt}] deg, error {r.best_error_mm:.3f} mm"
    elif r.count == 0 and r.complete:
        human = (f"{geom.name}: no configuration {within}; the nearest tip is {r.best_error_mm:.3f} mm away "
                 "at ({:.3f}, {:.3f}, {:.3f})".format(*geom.to_robot_mm(r.nearest_tip_mm)))
    else:
        at_least = "" if r.exact_count else "at least "
        human = (f"{geom.name}: {at_least}{r.count} configurations {within} (best error "
                 f"{r.best_error_mm:.3f} mm, {len(r.q_rad)} listed with --json, {r.method})")
    _emit(args, payload, human)
    return 0


# --------------------------------------------------------------------------- register
def register(subparsers, load_chain):
    """Add ``fk``, ``ik``, ``stiffness``, ``workspace``, ``locate`` to ``subparsers``."""
    p = subparsers.add_parser("fk", help="forward kinematics: tip pose for joint angles")
    _common(p)
    p.add_argument("--q-deg", type=float, nargs="+", required=True, metavar="Q", help="joint angles (deg)")
    p.add_argument("--plot", metavar="FILE.png",
                   help="the robot's backbone: units, rings, tool; every chain (the others at their initial angles)")
    p.set_defaults(func=_wrap(_fk, load_chain, "fk"))

    p = subparsers.add_parser("ik", help="inverse kinematics: nearest tooth configuration")
    _common(p)
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--target-mm", type=float, nargs=3, metavar=("X", "Y", "Z"),
                       help="the target tool tip in the robot frame (mm)")
    which.add_argument("--targets", metavar="FILE",
                       help="many targets, one 'x y z' (mm) a line; JSON: one result per target, in order")
    p.add_argument("--reference-deg", type=float, nargs="+", metavar="Q",
                   help="reference / current joint angles (deg); default all 0")
    p.add_argument("--method", choices=("auto", "kdtree", "mitm"), default="auto",  # 2,000,000: AUTO_ENUMERATION_LIMIT
                   help="kdtree: the enumerated workspace's k-d tree; mitm: exact meet in the middle; "
                        "auto (default): kdtree up to 2,000,000 configurations, mitm beyond")
    p.add_argument("--cost", choices=("reference", "moves", "stiffness"), default="reference",
                   help="which of the configurations at the nearest tip: nearest --reference-deg (default), "
                        "fewest joints moved, or stiffest along --direction")
    p.add_argument("--direction", type=float, nargs=3, metavar=("X", "Y", "Z"),
                   help="load direction for --cost stiffness")
    p.add_argument("--model", choices=("paper", "beam"), default="paper", help="stiffness model")
    p.add_argument("--cache", metavar="FILE.npz", help="workspace cache file")
    p.set_defaults(func=_wrap(_ik, load_chain, "ik"))

    p = subparsers.add_parser("stiffness", help="firmed stiffness and loosening thresholds")
    _common(p)
    p.add_argument("--q-deg", type=float, nargs="+", required=True, metavar="Q", help="joint angles (deg)")
    p.add_argument("--tension-n", type=float, default=None,
                   help="tendon tension of every joint (N); default the chain's lock tension")
    p.add_argument("--load-dir", type=float, nargs=3, metavar=("X", "Y", "Z"),
                   help="tip load direction (world) for the thresholds; default the worst")
    p.add_argument("--model", choices=("paper", "beam"), default="paper",
                   help="paper eq. 12 or the full beam-chain model")
    p.add_argument("--plot", metavar="FILE.png", help="anisotropy picture")
    p.set_defaults(func=_wrap(_stiffness, load_chain, "stiffness"))

    p = subparsers.add_parser("workspace", help="enumerate the discrete workspace")
    _common(p)
    p.add_argument("--q-deg", type=float, nargs="+", metavar="Q",
                   help="angles of joints held by multi-joint tendon groups (deg), all n given")
    p.add_argument("--cache", metavar="FILE.npz", help="workspace cache file")
    p.add_argument("--max-configurations", type=int, default=10_000_000,
                   help=f"refuse to enumerate more configurations than this (default 10^7, at most {MAX_ENUMERATED:,})")
    p.add_argument("--model", choices=("paper", "beam"), default="paper",
                   help="stiffness model for the plot colours")
    p.add_argument("--plot", metavar="FILE.png", help="point cloud coloured by stiffness")
    p.set_defaults(func=_wrap(_workspace, load_chain, "workspace"))

    p = subparsers.add_parser("locate", help="every tooth configuration whose tip fits a measured tip")
    _common(p)
    p.add_argument("--tip-mm", type=float, nargs=3, required=True, metavar=("X", "Y", "Z"),
                   help="measured tool tip (mm, base frame)")
    p.add_argument("--tolerance-mm", type=float, default=1.0, help="match radius (mm); default 1")
    p.add_argument("--known-deg", nargs="+", metavar="Q",
                   help="all n joint angles (deg), ? (or nan) for an unknown joint; default all unknown")
    p.add_argument("--max-listed", type=int, default=20, help="configurations listed in the JSON; default 20")
    p.set_defaults(func=_wrap(_locate, load_chain, "locate"))
    return subparsers


def main(argv=None) -> int:  # pragma: no cover - convenience for `python -m plc_ctrl.commands.model_cli`
    """Stand-alone entry without the config loader: ``--config paper5`` etc. build the paper
    arm with that many units (for quick experiments only)."""
    from plc_ctrl.model import ChainGeometry

    def load(path, chain):
        n = int(str(path).removeprefix("paper")) if str(path).startswith("paper") else 5
        return ChainGeometry.paper_arm(n)

    ap = argparse.ArgumentParser(prog="plc-model")
    register(ap.add_subparsers(dest="command", required=True), load)
    args = ap.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
