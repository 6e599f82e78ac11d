"""``set_estimate: {chain, q_deg}`` (state ESTIMATE) — someone looked: those joints are at those
angles (``null`` leaves a joint as it is). The joints must be locked: a slack joint would not
stay where it was seen."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from ..dryrun import StepPlan
from ..planner import PlanError
from .base import Executor
from .common import KEEP_LOAD, LoadChange
from .reading import read_chain, read_load, read_tooth
from .registry import GoalKind, register

SEEN = "lock it before saying where it is"


@dataclass(frozen=True)
class SetEstimate:
    """Someone looked: these joints are at these angles (None: leave that joint as it is)."""

    KIND: ClassVar[str] = "set_estimate"
    chain: str
    q_rad: tuple[float | None, ...]
    where: str = ""
    load: LoadChange = KEEP_LOAD


def read(s: Any, cfg: Any, where: str) -> SetEstimate:
    chain = read_chain(s, cfg)
    q = s.sequence("q_deg")
    if len(q) != chain.n_joints:
        s.fail(f"chain {chain.name!r} has {chain.n_joints} joints, got {len(q)} angles (null leaves one as it is)",
               "q_deg")
    out: list[float | None] = []
    for k, v in enumerate(q):
        out.append(None if v is None else read_tooth(s, f"q_deg[{k}]", v, chain.teeth) * chain.tooth_rad)
    if all(v is None for v in out):
        s.fail("names no joint (every angle is null)", "q_deg")
    return SetEstimate(chain.name, tuple(out), where, read_load(s, cfg, chain))


def dry_run(dry: Any, goal: SetEstimate) -> StepPlan:
    chain = dry.cfg.chain(goal.chain)
    for j, q in enumerate(goal.q_rad, start=1):
        why = dry.not_locked_problem(chain, j, SEEN) if q is not None else None
        if why:
            raise PlanError(why)
    for j, q in enumerate(goal.q_rad, start=1):
        if q is not None:
            dry.teeth[goal.chain][j - 1] = int(round(q / chain.tooth_rad))
            dry.doubt[goal.chain].pop(j, None)
    return StepPlan(goal.where, SetEstimate.KIND, goal.chain, uncertain_after=tuple(sorted(dry.doubt[goal.chain])))


class SetEstimateExecutor(Executor):
    state = "ESTIMATE"

    def start(self, now_s: float) -> None:
        robot, g = self.robot, self.goal
        chain = robot.cfg.chain(g.chain)
        joints = [j for j, q in enumerate(g.q_rad, start=1) if q is not None]
        why = robot.why_not_locked(chain, joints, SEEN)
        if why:
            self.refuse(why)
            return
        robot.event("goal_started", where=g.where, kind="set_estimate", chain=chain.name, joints=joints)
        robot.adopt(chain.name, {j: g.q_rad[j - 1] for j in joints}, "set_estimate", now_s)
        self.needed = {chain.name: set(joints)}
        self.joints = joints
        self.finish()

    def fields(self) -> dict:
        return {"chain": self.goal.chain, "joints_known": list(getattr(self, "joints", []))}


register(GoalKind(
    name=SetEstimate.KIND, goal=SetEstimate, read=read, dry_run=dry_run, executor=SetEstimateExecutor, phases=(),
    plan_time_s=lambda goal, plan, move_times: 0.0,
    example=lambda cfg, chain: {"chain": chain.name, "q_deg": [0] + [None] * (chain.n_joints - 1)},
    rank=80, doc="someone looked: these joints are at these angles (null leaves one)"))
