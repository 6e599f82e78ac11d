"""Goal kind → executor."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from .estimate_goals import LocateExecutor, SetEstimateExecutor
from .kinds import Locate, MoveJoint, OnChains, Reach, Reconfigure, RotateJoint, Screw, SetEstimate, SetStiffness, Wait
from .reconfigure import ReachExecutor, ReconfigureExecutor, TurnExecutor, _executor_state
from .screw import ScrewExecutor
from .stiffness import StiffnessExecutor
from .wait import WaitExecutor

if TYPE_CHECKING:
    from ..controller import Controller
    from .base import Executor

EXECUTORS: dict[type, type] = {
    Reconfigure: ReconfigureExecutor,
    MoveJoint: ReconfigureExecutor,
    Reach: ReachExecutor,
    RotateJoint: TurnExecutor,
    Screw: ScrewExecutor,
    SetStiffness: StiffnessExecutor,
    Wait: WaitExecutor,
    SetEstimate: SetEstimateExecutor,
    Locate: LocateExecutor,
}


def executor_for(ctl: "Controller", goal: Any) -> "Executor":
    if isinstance(goal, OnChains):
        return _executor_state(goal)(ctl, goal)
    try:
        cls = EXECUTORS[type(goal)]
    except KeyError:
        raise TypeError(f"no executor for goal {goal!r}") from None
    return cls(ctl, goal)
