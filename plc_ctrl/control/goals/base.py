"""The executor protocol: one object runs one goal, as a child state of EXECUTING. It holds the
robot's narrow handle (``control/robot.py``), never the controller."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar

if TYPE_CHECKING:
    from ..robot import Robot


class Executor:
    state: ClassVar[str]  # the child of EXECUTING that runs this goal, e.g. "RECONFIGURE"

    def __init__(self, robot: "Robot", goal: Any):
        self.robot = robot
        self.goal = goal
        self.outcome: str | None = None  # None while it runs; then done / failed / refused / aborted
        self.error: str | None = None
        self.needed: dict[str, set[int]] = {}  # chain → joints whose angle this goal relies on

    @property
    def where(self) -> str:
        return getattr(self.goal, "where", "")

    def start(self, now_s: float) -> None:
        """Begin; may refuse at once (``self.refuse``)."""

    def tick(self, now_s: float) -> None:
        """One control tick; ends the goal with ``self.finish()`` / ``self.fail(…)``."""

    def can_stop(self) -> bool:
        """A stop may end this goal now (no joint is released)."""
        return True

    def on_fault(self, now_s: float) -> None:
        """A fault struck while this goal ran: say what that leaves uncertain."""

    def fields(self) -> dict[str, Any]:
        """Kind-specific facts for the goal's record in the result (``goals``)."""
        return {}

    def movers(self) -> list:
        """The joint moves this goal has in progress (none, for a goal that moves no joint)."""
        return []

    # -- endings ----------------------------------------------------------------------------
    def finish(self) -> None:
        self.outcome = "done"

    def fail(self, error: str) -> None:
        self.outcome, self.error = "failed", error

    def refuse(self, error: str) -> None:
        self.outcome, self.error = "refused", error
