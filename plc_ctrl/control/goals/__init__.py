"""Goals: what a task step asks for — one module a kind, each registering itself once.

A goal is a frozen description (``Reconfigure``, ``MoveJoint``, ``Wait``, …); its module holds the
dataclass, the task-file reader, the dry-run rule, the executor that runs it as the child state
of EXECUTING, its phases and its plan-time estimate, and registers them (``registry.py``) — the
way Klipper registers a handler per G-code command. The package face is light: the kinds load
when the registry is first asked (``registry.kinds()``), and a kind's dataclass is found by name
here (``from plc_ctrl.control.goals import MoveJoint``).
"""

from __future__ import annotations

from typing import Any

from .common import AUTO, KEEP_LOAD, SLACK, DeclaredLoad, Goal, LoadChange, OnChains, goal_chain, goal_kind

__all__ = ["AUTO", "DeclaredLoad", "Goal", "KEEP_LOAD", "LoadChange", "OnChains", "SLACK", "goal_chain", "goal_kind"]


def __getattr__(name: str) -> Any:
    """A kind's dataclass by its name (``MoveJoint``): the kinds are loaded on first use."""
    from .registry import goal_types

    types = goal_types()
    if name in types:
        return types[name]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
