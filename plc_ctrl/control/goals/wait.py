"""``wait: {seconds}`` (state WAIT) — hold still for a while (a declared load may come and go
meanwhile). The chain must hold what is declared where it stands: checked when the wait starts,
and by the dry run."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ..dryrun import StepPlan
from ..lever import check_after
from .base import Executor
from .common import KEEP_LOAD, LoadChange
from .reading import read_load
from .registry import GoalKind, register

_EPS = 1e-9


@dataclass(frozen=True)
class Wait:
    KIND: ClassVar[str] = "wait"
    duration_s: float
    where: str = ""
    load: LoadChange = KEEP_LOAD


def read(s: Any, cfg: Any, where: str) -> Wait:
    seconds = s.number("seconds", lo=0, hi=3600)
    chain = cfg.chains[0] if len(cfg.chains) == 1 else None
    return Wait(seconds, where, read_load(s, cfg, chain))


def dry_run(dry: Any, goal: Wait) -> StepPlan:
    for name in sorted(dry.load):  # a load declared for the wait must be held where the chain is
        dry.check_still(name)
    return StepPlan(goal.where, Wait.KIND)


class WaitExecutor(Executor):
    state = "WAIT"

    def start(self, now_s: float) -> None:
        robot = self.robot
        for name in sorted(robot.declared_load):  # the chain must hold what is declared, where it stands
            chain = robot.cfg.chain(name)
            why = robot.why_load_unchecked(chain) or check_after(
                robot.cfg, chain, np.array(robot.estimate.q_rad[name]), robot.programmed_tensions_or_slack(),
                robot.declared_load[name])
            if why:
                self.refuse(why)
                return
        self.start_s = now_s
        robot.event("goal_started", where=self.where, kind="wait", duration_s=self.goal.duration_s)

    def tick(self, now_s: float) -> None:
        if now_s - self.start_s + _EPS >= self.goal.duration_s:
            self.finish()


register(GoalKind(
    name=Wait.KIND, goal=Wait, read=read, dry_run=dry_run, executor=WaitExecutor, phases=(),
    plan_time_s=lambda goal, plan, move_times: goal.duration_s,
    example=lambda cfg, chain: {"seconds": 0.1},
    rank=70, doc="hold still for a while (a declared load may come and go)"))
