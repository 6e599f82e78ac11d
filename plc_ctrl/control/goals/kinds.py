"""The goal kinds: frozen descriptions of what a task step (or an API request) asks for.

Angles in radians. ``where`` names the step (``steps[2]``) for messages. ``load`` is the load a
step declares for its chain while it runs and after it: a :class:`DeclaredLoad`, ``None``
(``load: none``: no load from here on), or ``KEEP_LOAD`` (the step says nothing: the load
declared before stays in effect).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Union


class _KeepLoad:
    def __repr__(self) -> str:
        return "KEEP_LOAD"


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
class Wait:
    duration_s: float
    where: str = ""
    load: LoadChange = KEEP_LOAD


Goal = Union[Reconfigure, MoveJoint, Wait]


def goal_kind(goal: object) -> str:
    """The task-file name of a goal's kind: ``reconfigure``, ``move_joint``, …"""
    return getattr(type(goal), "KIND", None) or _snake(type(goal).__name__)


def goal_chain(goal: object) -> str | None:
    return getattr(goal, "chain", None)


def _snake(name: str) -> str:
    return "".join(f"_{c.lower()}" if c.isupper() and i else c.lower() for i, c in enumerate(name))
