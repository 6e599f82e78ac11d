"""Goal kind → executor."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from .estimate_goals import LocateExecutor, SetEstimateExecutor
from .kinds import Locate, MoveJoint, Reconfigure, RotateJoint, SetEstimate, SetStiffness, Wait
from .reconfigure import ReconfigureExecutor, TurnExecutor
from .stiffness import StiffnessExecutor
from .wait import WaitExecutor

if TYPE_CHECKING:
    from ..controller import Controller
    from .base import Executor

EXECUTORS: dict[type, type] = {
    Reconfigure: ReconfigureExecutor,
    MoveJoint: ReconfigureExecutor,
    RotateJoint: TurnExecutor,
    SetStiffness: StiffnessExecutor,
    Wait: WaitExecutor,
    SetEstimate: SetEstimateExecutor,
    Locate: LocateExecutor,
}


def executor_for(ctl: "Controller", goal: Any) -> "Executor":
    try:
        cls = EXECUTORS[type(goal)]
    except KeyError:
        raise TypeError(f"no executor for goal {goal!r}") from None
    return cls(ctl, goal)
