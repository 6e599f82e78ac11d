"""Goals: what a task step asks for, and one small executor per goal kind.

A goal is a frozen description (``Reconfigure``, ``MoveJoint``, ``Wait``, …, in
:mod:`.kinds`); its executor (:func:`.registry.executor_for`) runs it as the child state of
EXECUTING named by the executor's ``state`` — the way Klipper registers a handler per G-code
command. Only the kinds are imported here: the executors use the control layer's parts, which
use the kinds.
"""

from .kinds import KEEP_LOAD, DeclaredLoad, Goal, MoveJoint, Reconfigure, Wait, goal_chain, goal_kind

__all__ = ["DeclaredLoad", "Goal", "KEEP_LOAD", "MoveJoint", "Reconfigure", "Wait", "goal_chain", "goal_kind"]
