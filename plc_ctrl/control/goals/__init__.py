"""Goals: what a task step asks for, and one small executor per goal kind.

A goal is a frozen description (``Reconfigure``, ``MoveJoint``, ``Wait``, …, in
:mod:`.kinds`); its executor (``executor_for``) runs it as the child state of EXECUTING named
by the executor's ``state`` — the way Klipper registers a handler per G-code command.
"""

from .base import Executor
from .kinds import KEEP_LOAD, DeclaredLoad, Goal, MoveJoint, Reconfigure, Wait, goal_chain, goal_kind
from .registry import executor_for

__all__ = ["Executor", "DeclaredLoad", "Goal", "KEEP_LOAD", "MoveJoint", "Reconfigure", "Wait", "executor_for",
           "goal_chain", "goal_kind"]
