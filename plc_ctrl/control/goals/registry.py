"""The one registry of goal kinds: what a task step may be, and everything that follows from it.

A kind is one module of this package, which registers a :class:`GoalKind` when it is imported
(``kinds()`` imports every module of the package the first time it is asked): its task-file name, its goal dataclass, the
reader of its step body, its dry-run rule, its executor (whose ``state`` is the child of
EXECUTING that runs it, with ``phases``), its plan-time estimate, and an example step body. The
task reader (``control/tasks.py``), the dry run, the executors the controller starts, the robot's
state machine, ``plc plan``'s time estimates and the fuzzer's coverage all read this registry —
adding a kind is one new module. A kind that lacks a part, or names a state another kind gave
other phases, is refused when it registers, naming the kind and the part.
"""

from __future__ import annotations

import importlib
import pkgutil
from dataclasses import dataclass, fields
from typing import Any, Callable

from .common import OnChains


class GoalKindError(TypeError):
    pass


@dataclass(frozen=True)
class GoalKind:
    name: str  # the task-file step name: "move_joint"
    goal: type  # its frozen dataclass (with KIND = name)
    read: Callable[..., Any]  # (step Reader, RobotConfig, where) → goal
    dry_run: Callable[..., Any]  # (DryRun, goal) → StepPlan; PlanError with one line when refused
    executor: type  # goals.base.Executor subclass; its ``state`` names the child of EXECUTING
    phases: tuple[str, ...]  # that state's children (a joint move's RELEASE, ROTATE, …), or ()
    plan_time_s: Callable[..., Any]  # (goal, StepPlan, [moves' time s]) → seconds, or None: known only at run time
    example: Callable[..., dict]  # (RobotConfig, ChainConfig) → a valid step body (docs, tests, fuzzer)
    rank: int  # its place in the task format's listing (and its state's among EXECUTING's children)
    doc: str = ""  # one line for `plc check-task` and the docs


KINDS: dict[str, GoalKind] = {}
_BY_TYPE: dict[type, GoalKind] = {}
_loaded = False


def kinds() -> dict[str, GoalKind]:
    """Every goal kind, in the task format's order (their ranks)."""
    global _loaded
    if not _loaded:
        _loaded = True
        package = __name__.rsplit(".", 1)[0]
        for m in sorted(pkgutil.iter_modules(importlib.import_module(package).__path__), key=lambda m: m.name):
            if not m.name.startswith("_"):
                importlib.import_module(f"{package}.{m.name}")
        _order()
    return KINDS


def _order() -> None:
    ordered = sorted(KINDS.values(), key=lambda k: (k.rank, k.name))
    KINDS.clear()
    KINDS.update((k.name, k) for k in ordered)


def register(kind: GoalKind) -> GoalKind:
    for f in fields(kind):
        if f.name != "doc" and getattr(kind, f.name) is None:
            raise GoalKindError(f"goal kind {kind.name!r}: no {f.name} (every kind has a reader, a dry-run rule, an "
                                f"executor, its phases, a plan-time estimate and an example)")
    if getattr(kind.goal, "KIND", None) != kind.name:
        raise GoalKindError(f"goal kind {kind.name!r}: its dataclass {kind.goal.__name__} must say KIND = {kind.name!r}")
    state = getattr(kind.executor, "state", None)
    if not isinstance(state, str) or not state.isalpha() or not state.isupper():
        raise GoalKindError(f"goal kind {kind.name!r}: executor {kind.executor.__name__} has no state (one upper-case word)")
    for other in KINDS.values():
        if other.executor.state == state and other.phases != kind.phases:
            raise GoalKindError(f"goal kind {kind.name!r}: state {state} has phases {list(other.phases)} for "
                                f"{other.name!r}, not {list(kind.phases)}")
    if kind.name in KINDS and KINDS[kind.name] != kind:
        raise GoalKindError(f"goal kind {kind.name!r} is registered twice")
    KINDS[kind.name] = kind
    _BY_TYPE[kind.goal] = kind
    if _loaded:  # a kind registered from outside the package, after the package's own
        _order()
    return kind


def kind_of(goal: Any) -> GoalKind:
    """The kind of a goal (a step on several chains: its chains' kind)."""
    inner = goal.goals[0] if isinstance(goal, OnChains) else goal
    kinds()
    try:
        return _BY_TYPE[type(inner)]
    except KeyError:
        raise GoalKindError(f"no goal kind for {type(inner).__name__}") from None


def executor_for(robot: Any, goal: Any) -> Any:
    return kind_of(goal).executor(robot, goal)


def goal_states() -> dict[str, list[str]]:
    """EXECUTING's children for the robot's machine: state → its phases (kinds may share one)."""
    out: dict[str, list[str]] = {}
    for k in kinds().values():
        out.setdefault(k.executor.state, list(k.phases))
    return out


def goal_types() -> dict[str, type]:
    """Name → dataclass of every goal type a recording may hold."""
    return {k.goal.__name__: k.goal for k in kinds().values()}
