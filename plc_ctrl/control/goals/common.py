"""What every goal kind shares: the load a step declares, the multi-chain wrapper, the words
``slack`` and ``auto``, and the rule by which a step's load takes effect (the dry run and the
robot apply the same one).

Angles in radians. ``where`` names the step (``steps[2]``) for messages. ``load`` is the load a
step declares for its chain while it runs and after it: a :class:`DeclaredLoad`, ``None``
(``load: none``: no load from here on), or ``KEEP_LOAD`` (the step says nothing: the load
declared before stays in effect).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Union


class _KeepLoad:
    def __repr__(self) -> str:
        return "KEEP_LOAD"

    def __reduce__(self) -> str:
        return "KEEP_LOAD"  # one sentinel across processes: a goal's load is compared with ``is``


KEEP_LOAD = _KeepLoad()
SLACK = "slack"  # tension_n words besides numbers and preset names
AUTO = "auto"
# why a target refuses an uncertain joint (the dry run says "will be uncertain", the robot "is")
ABSOLUTE = ("an absolute target needs its angle (rotate_joint turns it relatively; set_estimate or locate make it "
            "known)")
CARTESIAN = "a Cartesian target needs every joint's angle"


@dataclass(frozen=True)
class DeclaredLoad:
    """A force (base frame, N) on a chain at the exit of unit ``unit`` (0 = the tool tip), offset
    in that frame: the shape and meaning of a scenario load, without a time profile."""

    chain: str
    force_n: tuple[float, float, float]
    unit: int = 0
    offset_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)


LoadChange = Union[DeclaredLoad, None, _KeepLoad]
Goal = Any  # any kind's dataclass (registry.kinds() lists them), or OnChains


@dataclass(frozen=True)
class OnChains:
    """One step on several chains (``reconfigure`` or ``reach`` with ``chains:``): each chain has
    its own shaft and tendons, so their plans run at the same time."""

    goals: tuple  # one goal of the same kind per chain
    where: str = ""
    load: LoadChange = KEEP_LOAD

    @property
    def KIND(self) -> str:  # noqa: N802 (the kind of its chains' goals)
        return goal_kind(self.goals[0])

    @property
    def chain(self) -> None:
        return None


def apply_load(loads: dict[str, DeclaredLoad], goal: Any) -> None:
    """A step's load change on ``loads`` (chain → load): a load replaces the chain's, ``none``
    clears the step's chain (every chain for a step on no chain), KEEP_LOAD leaves them."""
    load = getattr(goal, "load", KEEP_LOAD)
    if load is KEEP_LOAD:
        return
    if load is not None:
        loads[load.chain] = load
        return
    chain = getattr(goal, "chain", None)
    if chain is None:
        loads.clear()
    else:
        loads.pop(chain, None)


def not_locked(chain: str, joint: int, group: str, *, slack: bool, moving: bool, what: str) -> str | None:
    """Why a joint a step says something about is not locked (a slack or moving group), or None:
    the refusal the dry run and the robot share."""
    if not (slack or moving):
        return None
    return f"chain {chain!r} joint {joint} is not locked (group {group!r} {'is slack' if slack else 'is moving'}): {what}"


def goal_kind(goal: object) -> str:
    """The task-file name of a goal's kind: ``reconfigure``, ``move_joint``, … (its ``KIND``)."""
    return goal.KIND  # type: ignore[attr-defined]


def goal_chain(goal: object) -> str | None:
    return getattr(goal, "chain", None)
