"""The goal kinds: frozen descriptions of what a task step (or an API request) asks for.

Angles in radians. ``where`` names the step (``steps[2]``) for messages. ``load`` is the load a
step declares for its chain while it runs and after it: a :class:`DeclaredLoad`, ``None``
(``load: none``: no load from here on), or ``KEEP_LOAD`` (the step says nothing: the load
declared before stays in effect).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Union


class _KeepLoad:
    def __repr__(self) -> str:
        return "KEEP_LOAD"

    def __reduce__(self) -> str:
        return "KEEP_LOAD"  # one sentinel across processes: a goal's load is compared with ``is``


KEEP_LOAD = _KeepLoad()


@dataclass(frozen=True)
class DeclaredLoad:
    """A force (base frame, N) on a chain at the exit of unit ``unit`` (0 = the tool tip), offset
    in that frame: the shape and meaning of a scenario load, without a time profile."""

    chain: str
    force_n: tuple[float, float, float]
    unit: int = 0
    offset_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)


LoadChange = Union[DeclaredLoad, None, _KeepLoad]


@dataclass(frozen=True)
class Reconfigure:
    chain: str
    q_rad: tuple[float, ...]
    where: str = ""  # e.g. "steps[0]" in the task file, for messages
    load: LoadChange = KEEP_LOAD


@dataclass(frozen=True)
class MoveJoint:
    """Move one joint to an angle, the others staying where they are when the goal starts."""

    chain: str
    joint: int  # 1-based
    q_rad: float
    where: str = ""
    load: LoadChange = KEEP_LOAD


@dataclass(frozen=True)
class RotateJoint:
    """Turn one joint by a relative angle (a multiple of a tooth). Allowed on an uncertain joint:
    the turn is counted from its guess, and it stays uncertain."""

    chain: str
    joint: int
    delta_rad: float
    where: str = ""
    load: LoadChange = KEEP_LOAD


@dataclass(frozen=True)
class Reach:
    """Bring the tool tip to a point (robot frame, mm) by IK, then by sequential reconfiguration."""

    chain: str
    target_mm: tuple[float, float, float]
    tolerance_mm: float | None = None  # None: the workspace resolution where at hand, else 5 mm
    cost: str = "reference"  # reference | moves | stiffness (along the declared load)
    method: str = "auto"  # auto | kdtree | mitm
    where: str = ""
    load: LoadChange = KEEP_LOAD
    # the dry run's IK: (reach_key of the chain it planned from, ReachPlan); the executor takes it
    # when the chain is there, so the tick never runs the IK
    planned: Any = field(default=None, compare=False, repr=False)


@dataclass(frozen=True)
class Screw:
    """Drive a joint through the shaft, torque-limited, until a screw on it seats
    (``tighten``: a positive joint turn drives it in) or ``max_turns`` pass; then relock it on the
    nearest tooth. ``loosen`` backs it out ``max_turns`` (stuck at the seat torque: failed)."""

    chain: str
    joint: int
    direction: str  # tighten | loosen
    max_turns: float
    seat_torque_nmm: float
    where: str = ""
    load: LoadChange = KEEP_LOAD

    @property
    def sign(self) -> int:
        return 1 if self.direction == "tighten" else -1


@dataclass(frozen=True)
class OnChains:
    """One step on several chains (``reconfigure`` or ``reach`` with ``chains:``): each chain has
    its own shaft and tendons, so their plans run at the same time."""

    goals: tuple  # one Reconfigure or Reach per chain
    where: str = ""
    load: LoadChange = KEEP_LOAD

    @property
    def KIND(self) -> str:  # noqa: N802 (the goal_kind hook)
        return goal_kind(self.goals[0])

    @property
    def chain(self) -> None:
        return None


@dataclass(frozen=True)
class Wait:
    duration_s: float
    where: str = ""
    load: LoadChange = KEEP_LOAD


SLACK = "slack"  # tension_n words besides numbers and preset names
AUTO = "auto"


@dataclass(frozen=True)
class SetStiffness:
    """Program tendon groups' stiffness: a tension (N), ``slack`` (released: the joints free and
    compliant) or ``auto`` (the least tension that holds the declared load, × the safety factor,
    at least the lock tension). ``preset`` names the config preset a number came from."""

    KIND = "stiffness"
    chain: str
    groups: tuple[str, ...]
    tension: float | str
    where: str = ""
    load: LoadChange = KEEP_LOAD
    preset: str | None = None


@dataclass(frozen=True)
class SetEstimate:
    """Someone looked: these joints are at these angles (None: leave that joint as it is)."""

    chain: str
    q_rad: tuple[float | None, ...]
    where: str = ""
    load: LoadChange = KEEP_LOAD


@dataclass(frozen=True)
class Locate:
    """A measured tool tip (base frame, mm): adopt the one tooth configuration that fits it and
    every known joint, or list the candidates."""

    chain: str
    tip_mm: tuple[float, float, float]
    tolerance_mm: float = 1.0
    where: str = ""
    load: LoadChange = KEEP_LOAD
    # the dry run's search: (locate_key of the estimate it searched from, LocateResult)
    located: Any = field(default=None, compare=False, repr=False)


Goal = Union[Reconfigure, MoveJoint, RotateJoint, Reach, Screw, OnChains, Wait, SetStiffness, SetEstimate, Locate]


def goal_kind(goal: object) -> str:
    """The task-file name of a goal's kind: ``reconfigure``, ``move_joint``, …"""
    kind = getattr(goal, "KIND", None)
    return kind if isinstance(kind, str) else _snake(type(goal).__name__)


def goal_chain(goal: object) -> str | None:
    return getattr(goal, "chain", None)


def _snake(name: str) -> str:
    return "".join(f"_{c.lower()}" if c.isupper() and i else c.lower() for i, c in enumerate(name))
