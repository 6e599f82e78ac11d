"""``wait: {seconds}`` — hold still for a while (a declared load may come and go meanwhile)."""

from __future__ import annotations

from .base import Executor

_EPS = 1e-9


class WaitExecutor(Executor):
    state = "WAIT"

    def start(self, now_s: float) -> None:
        self.start_s = now_s
        self.ctl.event("goal_started", where=self.where, kind="wait", duration_s=self.goal.duration_s)

    def tick(self, now_s: float) -> None:
        if now_s - self.start_s + _EPS >= self.goal.duration_s:
            self.finish()
