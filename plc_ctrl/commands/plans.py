"""`plc plan`: a task's dry-run plan made readable — every joint move in order, every
configuration the robot passes, each joint's loosening threshold there, the tensions in
effect, a time estimate — as text, JSON, or a picture (``plc_ctrl.commands.pictures``).

Nothing here decides anything: the task is parsed and refused by ``plc_ctrl.control.tasks`` (the dry
run), then the dry run is walked once more, step by step, to read what it holds when each step
is done (teeth, tensions, declared loads). The configurations between moves are the moves
applied one by one, in the dry run's order; a step on several chains moves them together (move
k of every chain at once).

Thresholds: with a load declared on the chain, the magnitude of that load (its direction, at its
point) that would open each joint at the tensions in effect (``2 r T |F| / opening moment``; None
where it cannot open the joint); without one, the worst-direction threshold of a load at the tool
tip (``model.stiffness.joint_loosening_thresholds_n``). A slack group's joints hold 0 N.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from plc_ctrl.config import ChainConfig, ConfigError, RobotConfig, load_config
from plc_ctrl.control.goals import SLACK, DeclaredLoad
from plc_ctrl.control.goals.stiffness import change_duration_s
from plc_ctrl.control.moves import shaft_limits
from plc_ctrl.control.trajectory import Move
from plc_ctrl.model.stiffness import joint_loosening_thresholds_n, load_moments_nmm

__all__ = ["Configuration", "PlannedMove", "StepReport", "PlanReport", "build_plan", "register",
           "check_task", "check_task_text", "register_check_task"]


@dataclass(frozen=True)
class PlannedMove:
    chain: str
    joint: int  # 1-based
    delta_teeth: int
    from_tooth: int
    to_tooth: int
    time_s: float  # release + turn + relock ramps, and the two status samples that verify the lock


@dataclass(frozen=True)
class Configuration:
    """One configuration the plan passes: every chain's teeth, and what led there."""

    after: str
    teeth: dict[str, tuple[int, ...]]
    threshold_n: dict[str, np.ndarray]  # per chain, per joint (inf: the load cannot open it)
    moves: tuple[PlannedMove, ...] = ()  # the moves that led here (one per chain moving)

    @property
    def time_s(self) -> float:
        return max((m.time_s for m in self.moves), default=0.0)

    def as_dict(self, cfg: RobotConfig) -> dict[str, Any]:
        return {"after": self.after,
                "q_deg": {c: [_deg(k, cfg.chain(c)) for k in t] for c, t in self.teeth.items()},
                "threshold_n": {c: [None if not math.isfinite(f) else round(float(f), 3) for f in v]
                                for c, v in self.threshold_n.items()}}


@dataclass(frozen=True)
class StepReport:
    where: str
    kind: str
    plan: dict[str, Any]  # the dry run's StepPlan.as_dict()
    moves: tuple[PlannedMove, ...]
    configurations: tuple[Configuration, ...]  # after each move (or after the step, if it changed the teeth)
    end: Configuration  # where the step leaves the robot, with the thresholds under its loads and tensions
    tension_n: dict[str, float | str]  # every group, in effect once the step is done
    loads: dict[str, DeclaredLoad]  # per chain, declared while the step runs
    time_s: float | None  # None: known only at run time (a screw, a locate)


@dataclass(frozen=True)
class PlanReport:
    path: str
    task: str
    cfg: RobotConfig
    start: Configuration
    steps: tuple[StepReport, ...]

    @property
    def configurations(self) -> list[Configuration]:
        """Every configuration in order, the start first: the frames of the animation."""
        return [self.start] + [c for s in self.steps for c in s.configurations]

    @property
    def time_s(self) -> float:
        return sum(s.time_s or 0.0 for s in self.steps)

    @property
    def joint_moves(self) -> int:
        return sum(len(s.moves) for s in self.steps)

    def as_dict(self) -> dict[str, Any]:
        cfg = self.cfg
        return {
            "task": self.task, "path": self.path, "config": cfg.name, "ok": True,
            "joint_moves": self.joint_moves, "time_s": round(self.time_s, 3),
            "time_note": "estimate: tendon ramps and shaft turns; screws and locates are known only at run time",
            "start": self.start.as_dict(cfg),
            "steps": [_step_dict(s, cfg) for s in self.steps],
            "configurations": [c.as_dict(cfg)["q_deg"] for c in self.configurations],
        }

    def text(self) -> str:
        cfg = self.cfg
        lines = [f"{self.path}: {self.task} on {cfg.name}: {_count(len(self.steps), 'step')}, "
                 f"{_count(self.joint_moves, 'joint move')}, "
                 f"about {self.time_s:.1f} s (screws and locates not counted)",
                 f"  start: {_teeth_text(self.start, cfg)}"]
        for s in self.steps:
            lines += _step_lines(s, cfg)
        return "\n".join(lines)


# --------------------------------------------------------------------------------- building
def build_plan(cfg: RobotConfig, task: Any, start: Any = None) -> PlanReport:
    """The plan of a task that the dry run accepted (``plc_ctrl.control.tasks.load_task``), from the same
    start estimate."""
    from plc_ctrl.control.dryrun import DryRun
    from plc_ctrl.control.goals.registry import kind_of

    dry = DryRun(cfg, start)
    first = Configuration("start", _teeth_now(dry), _thresholds(cfg, _teeth_now(dry), dry.tension, {}))
    steps, before = [], first
    for sp, goal in zip(task.plan, task.goals):
        tension_before = dict(dry.tension)
        kind = kind_of(goal)
        plan = dry.step(goal)  # the same walk the task's check made: it accepts again
        loads = dict(dry.load)
        moves = _planned_moves(cfg, plan, before.teeth, tension_before)
        configs = _configurations(cfg, moves, before, dry, loads)
        end = configs[-1] if configs else _configuration(cfg, "held", before.teeth, dry.tension, loads)
        steps.append(StepReport(plan.where, plan.kind, plan.as_dict(), tuple(moves), tuple(configs), end,
                                dict(dry.tension), loads, _step_time_s(kind, goal, plan, moves)))
        before = end
    return PlanReport(task.path, task.name, cfg, first, tuple(steps))


def _teeth_now(dry: Any) -> dict[str, tuple[int, ...]]:
    return {c: tuple(int(k) for k in t) for c, t in dry.teeth.items()}


def _planned_moves(cfg: RobotConfig, plan: Any, teeth: dict[str, tuple[int, ...]],
                   tension: dict[str, float | str]) -> list[PlannedMove]:
    """The step's moves with their chain, in the dry run's order (each chain's own order)."""
    per_chain = ({c: [tuple(m) for m in p.get("moves", [])] for c, p in plan.chains.items()} if plan.chains
                 else {plan.chain: list(plan.moves)} if plan.moves else {})
    out = []
    for name, moves in per_chain.items():
        chain, now = cfg.chain(name), list(teeth[name])
        for joint, delta in moves:
            to = (now[joint - 1] + delta) % chain.teeth
            out.append(PlannedMove(name, joint, delta, now[joint - 1], to, _move_time_s(cfg, chain, joint, delta, tension)))
            now[joint - 1] = to
    return out


def _configurations(cfg: RobotConfig, moves: list[PlannedMove], before: Configuration, dry: Any,
                    loads: dict[str, DeclaredLoad]) -> list[Configuration]:
    """After move k of every chain (chains move together), then the dry run's teeth if a step
    changed them otherwise (set_estimate)."""
    teeth = {c: list(t) for c, t in before.teeth.items()}
    by_chain: dict[str, list[PlannedMove]] = {}
    for mv in moves:
        by_chain.setdefault(mv.chain, []).append(mv)
    out = []
    for k in range(max((len(v) for v in by_chain.values()), default=0)):
        done = [v[k] for v in by_chain.values() if k < len(v)]
        for mv in done:
            teeth[mv.chain][mv.joint - 1] = mv.to_tooth
        label = "; ".join(f"{mv.chain} joint {mv.joint} {mv.delta_teeth:+d} teeth" for mv in done)
        out.append(_configuration(cfg, label, teeth, dry.tension, loads, tuple(done)))
    final = _teeth_now(dry)
    if {c: tuple(t) for c, t in teeth.items()} != final:
        out.append(_configuration(cfg, "estimate set", final, dry.tension, loads))
    return out


def _configuration(cfg, label, teeth, tension, loads, moves=()) -> Configuration:
    frozen = {c: tuple(int(k) for k in t) for c, t in teeth.items()}
    return Configuration(label, frozen, _thresholds(cfg, frozen, tension, loads), moves)


def _thresholds(cfg: RobotConfig, teeth: dict[str, tuple[int, ...]], tension: dict[str, float | str],
                loads: dict[str, DeclaredLoad]) -> dict[str, np.ndarray]:
    return {c.name: joint_thresholds_n(c, np.array(teeth[c.name]) * c.tooth_rad, tension, loads.get(c.name))
            for c in cfg.chains}


def joint_thresholds_n(chain: ChainConfig, q_rad, tension: dict[str, float | str],
                       load: DeclaredLoad | None) -> np.ndarray:
    """Per joint (..., n): the load magnitude that opens it (see the module docstring)."""
    geometry = chain.geometry()
    by_joint = [tension[chain.group_of_joint(j).name] for j in range(1, chain.n_joints + 1)]
    T = np.array([0.0 if t == SLACK else float(t) for t in by_joint])
    if load is None or not np.any(load.force_n):
        return joint_loosening_thresholds_n(geometry, q_rad, T)
    force = np.asarray(load.force_n, float)
    opening, _ = load_moments_nmm(geometry, q_rad, geometry.vector_to_chain(force), load.unit, load.offset_mm)
    held = 2.0 * geometry.fulcrum_mm * T * float(np.linalg.norm(force))
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(opening > 0, held / np.where(opening > 0, opening, 1.0), np.inf)


def _move_time_s(cfg: RobotConfig, chain: ChainConfig, joint: int, delta_teeth: int,
                 tension: dict[str, float | str]) -> float:
    g = chain.group_of_joint(joint)
    t = tension[g.name]
    release = change_duration_s(g, t, SLACK) if t != SLACK else 0.0
    turn = Move(0.0, delta_teeth * chain.tooth_rad, shaft_limits(chain), 0.0).duration_s
    relock = change_duration_s(g, 0.0, t if t != SLACK else g.locked_tension_n)
    return release + turn + relock + 2.0 / cfg.bus.status_rate_hz


def _step_time_s(kind: Any, goal: Any, plan: Any, moves: list[PlannedMove]) -> float | None:
    """The kind's estimate (``GoalKind.plan_time_s``) from its moves' time per chain (a chain's
    moves one after the other; chains at the same time)."""
    per_chain: dict[str, float] = {}
    for mv in moves:
        per_chain[mv.chain] = per_chain.get(mv.chain, 0.0) + mv.time_s
    return kind.plan_time_s(goal, plan, list(per_chain.values()))


# --------------------------------------------------------------------------------- output
def _count(k: int, what: str) -> str:
    return f"{k} {what}{'' if k == 1 else 's'}"


def _deg(tooth: int, chain: ChainConfig) -> float:
    return round(math.degrees(tooth * chain.tooth_rad) % 360.0, 6)


def _teeth_text(c: Configuration, cfg: RobotConfig) -> str:
    return "; ".join(f"{name} [{' '.join(f'{_deg(k, cfg.chain(name)):g}' for k in t)}] deg"
                     for name, t in c.teeth.items())


def _load_dict(load: DeclaredLoad) -> dict[str, Any]:
    return {"force_n": list(load.force_n), "unit": load.unit, "offset_mm": list(load.offset_mm)}


def _step_dict(s: StepReport, cfg: RobotConfig) -> dict[str, Any]:
    out = dict(s.plan)
    out["moves"] = [{"chain": m.chain, "joint": m.joint, "delta_teeth": m.delta_teeth,
                     "from_deg": _deg(m.from_tooth, cfg.chain(m.chain)), "to_deg": _deg(m.to_tooth, cfg.chain(m.chain)),
                     "time_s": round(m.time_s, 3)} for m in s.moves]
    out["configurations"] = [c.as_dict(cfg) for c in s.configurations]
    out["end"] = s.end.as_dict(cfg)
    out["tension_in_effect_n"] = s.tension_n
    out["loads"] = {c: _load_dict(v) for c, v in s.loads.items()}
    out["time_s"] = None if s.time_s is None else round(s.time_s, 3)
    return out


def _thresholds_text(c: Configuration, loads: dict[str, DeclaredLoad]) -> str:
    parts = []
    for name, v in c.threshold_n.items():
        vals = " ".join("-" if not math.isfinite(f) else f"{f:.1f}" for f in v)
        if name in loads:
            mag = float(np.linalg.norm(loads[name].force_n))
            weakest = float(np.min(v))
            margin = "" if mag == 0 or not math.isfinite(weakest) else f", ×{weakest / mag:.1f} the load at the weakest"
            parts.append(f"{name} [{vals}] N along its {mag:g} N load{margin}")
        else:
            parts.append(f"{name} [{vals}] N")
    return "F_th " + "; ".join(parts)


def _tensions_text(tension: dict[str, float | str], groups: list[str]) -> str:
    shown = [tension[g] for g in groups]
    word = lambda t: t if isinstance(t, str) else f"{t:g} N"  # noqa: E731
    if len(set(shown)) == 1:
        return f"tensions: {word(shown[0])} in every group ({', '.join(groups)})"
    return "tensions: " + ", ".join(f"{g} {word(tension[g])}" for g in groups)


def _step_lines(s: StepReport, cfg: RobotConfig) -> list[str]:
    when = "time at run time" if s.time_s is None else f"about {s.time_s:.2f} s"
    head = f"  {s.where} {s.kind}" + (f" ({s.plan['chain']})" if "chain" in s.plan else "") + f": {when}"
    chains = [s.plan["chain"]] if "chain" in s.plan else list(s.plan.get("chains") or [c.name for c in cfg.chains])
    lines = [head, "    " + _tensions_text(s.tension_n, [g.name for c in chains for g in cfg.chain(c).groups])]
    if "tension_n" in s.plan:
        lines.append("    stiffness: " + ", ".join(f"{g} → {t if isinstance(t, str) else f'{t:g} N'}"
                                              for g, t in s.plan["tension_n"].items()))
    for name, load in s.loads.items():
        f = load.force_n
        lines.append(f"    load on {name}: ({f[0]:g}, {f[1]:g}, {f[2]:g}) N at "
                     f"{'the tool tip' if load.unit == 0 else f'unit {load.unit}'}")
    if "screw" in s.plan:
        sc = s.plan["screw"]
        lines.append(f"    screw joint {sc['joint']} {sc['direction']}: seat {sc['seat_torque_nmm']:g} N·mm, "
                     f"up to {sc['max_turns']:g} turns (drive cap {sc['drive_limit_nmm']:g} N·mm)")
    if "reach" in s.plan:
        lines.append(f"    reach: {json.dumps(s.plan['reach'])}")
    for i, c in enumerate(s.configurations, 1):
        took = f"{c.time_s:.2f} s" if c.moves else "no motion"
        lines.append(f"    {i}. {c.after} ({took}) → {_teeth_text(c, cfg)}")
        lines.append(f"       {_thresholds_text(c, s.loads)}")
    if not s.configurations:
        lines.append(f"    holds at {_teeth_text(s.end, cfg)}")
        lines.append(f"       {_thresholds_text(s.end, s.loads)}")
    if s.plan.get("uncertain_after"):
        lines.append(f"    uncertain after: joints {s.plan['uncertain_after']}")
    return lines


# --------------------------------------------------------------------------------- command
def register(sub: Any) -> None:
    p = sub.add_parser("plan", help="a task's plan: moves, configurations, thresholds, tensions, time; a picture")
    p.add_argument("--config", required=True, metavar="FILE", help="robot config (YAML)")
    p.add_argument("task", help="task file (YAML); refused whole, in one line, if the dry run refuses it")
    p.add_argument("--state-dir", type=Path, help="plan from this plcd state directory's journal")
    p.add_argument("--json", action="store_true", help="print the plan as JSON")
    p.add_argument("--plot", metavar="FILE.gif|FILE.png",
                   help="the backbone of every configuration: animated (.gif) or all in one picture (.png)")
    p.set_defaults(func=_cmd)


def _cmd(args: argparse.Namespace) -> int:
    from plc_ctrl.commands import pictures
    from plc_ctrl.io.journal import JournalError
    from plc_ctrl.shell.session import starting_estimate
    from plc_ctrl.control.tasks import load_task

    try:
        if args.plot:
            pictures.check_picture_path(args.plot, pictures.PLAN_SUFFIXES)
        cfg = load_config(args.config)
        start, _ = starting_estimate(cfg, args.state_dir)
        task = load_task(args.task, cfg, start)
        report = build_plan(cfg, task, start)
        if args.plot:
            pictures.write_plan_picture(report, args.plot)
    except (ConfigError, JournalError, pictures.PictureError) as e:
        print(f"plc plan: {e}", file=sys.stderr)
        return 2
    except pictures.MatplotlibMissing as e:
        print(f"plc plan: {e}", file=sys.stderr)
        return 1
    out = report.as_dict()
    if args.plot:
        out["plot"] = args.plot
    print(json.dumps(out) if args.json else report.text() + (f"\n  picture: {args.plot}" if args.plot else ""))
    return 0


# --------------------------------------------------------------------------------- plc check-task
def register_check_task(sub: Any) -> argparse.ArgumentParser:
    """Add ``check-task --config C TASK [--state-dir DIR] [--json]``; its ``func`` is :func:`check_task`."""
    p = sub.add_parser("check-task", help="validate a task file against a robot config (dry run)")
    p.add_argument("--config", required=True, metavar="FILE", help="robot config (YAML)")
    p.add_argument("task", help="task file (YAML)")
    p.add_argument("--state-dir", type=Path, help="dry-run from this plcd state directory's journal (its doubts too)")
    p.add_argument("--json", action="store_true", help="print the dry run's plan as JSON")
    p.set_defaults(func=check_task)
    return p


def check_task(args: argparse.Namespace) -> int:
    """``plc check-task``: the dry run alone; 0 and its plan, or 2 and one line
    ``plc check-task: FILE: key.path: what is wrong``."""
    from plc_ctrl.io.journal import JournalError
    from plc_ctrl.shell.session import starting_estimate
    from plc_ctrl.control.tasks import load_task

    try:
        cfg = load_config(args.config)
        start, _ = starting_estimate(cfg, args.state_dir)  # from the journal, as plcd --state-dir would
        task = load_task(args.task, cfg, start)
    except (ConfigError, JournalError) as e:
        print(f"plc check-task: {e}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({"task": task.name, "steps": len(task.goals), "joint_moves": task.joint_moves, "ok": True,
                          "plan": [p.as_dict() for p in task.plan]}))
    else:
        print(check_task_text(args.task, cfg, task))
    return 0


def check_task_text(path: str, cfg: RobotConfig, task: Any) -> str:
    """The dry run's plan, a line a step. On a robot of several chains every step that names
    chains says which (``steps[0] move_joint (right): joint 3 +1 teeth``), and a step on several
    chains gives each chain's moves and doubts (``left: joint 1 +1 teeth, …; right: …``)."""
    several = len(cfg.chains) > 1
    lines = [f"{path}: ok: {_count(len(task.goals), 'step')}, {_count(task.joint_moves, 'joint move')}"]
    for p in task.plan:
        per_chain = {c: (tuple(tuple(m) for m in d.get("moves", ())), tuple(d.get("uncertain_after", ())))
                     for c, d in p.chains.items()} if p.chains else {}
        named = list(per_chain) if per_chain else [p.chain] if p.chain is not None else []
        line = f"  {p.where} {p.kind}" + (f" ({', '.join(named)})" if several and named else "")
        if per_chain and any(moves for moves, _ in per_chain.values()):
            line += ": " + "; ".join(f"{c}: {_moves_text(moves)}" for c, (moves, _) in per_chain.items() if moves)
        elif p.moves:
            line += ": " + _moves_text(p.moves)
        if p.tension_n:
            line += ": " + ", ".join(f"{g} → {t if isinstance(t, str) else f'{t:g} N'} ({p.duration_s[g]:.2f} s)"
                                     for g, t in p.tension_n.items())
        doubts = {c: u for c, (_, u) in per_chain.items() if u}
        if doubts:
            line += "; uncertain after: " + ", ".join(f"{c} joints {list(u)}" for c, u in doubts.items())
        elif p.uncertain_after:
            line += f"; uncertain after: joints {list(p.uncertain_after)}"
        lines.append(line)
    return "\n".join(lines)


def _moves_text(moves) -> str:
    return ", ".join(f"joint {j} {d:+d} teeth" for j, d in moves)
