"""``set_estimate: {chain, q_deg, override}`` (state ESTIMATE) — someone looked: those joints are
at those angles (``null`` leaves a joint as it is). The joints must be locked: a slack joint would
not stay where it was seen. A joint already known at another angle is refused unless the step
says ``override: true``: the count that made it known disagrees with the look, and which is wrong
is for the operator to say; overridden, a warning event names the joint and both angles. The
dry run and the robot refuse by the same rule (``disagreements``, ``refusal``)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, ClassVar

from plc_ctrl.config import ChainConfig
from plc_ctrl.reader import describe

from ..dryrun import StepPlan
from ..planner import PlanError
from .base import Executor
from .common import KEEP_LOAD, LoadChange
from .reading import read_chain, read_load, read_tooth
from .registry import GoalKind, register

SEEN = "lock it before saying where it is"
OVERRIDE = "say override: true (plc set-estimate --override) to replace it"


@dataclass(frozen=True)
class SetEstimate:
    """Someone looked: these joints are at these angles (None: leave that joint as it is)."""

    KIND: ClassVar[str] = "set_estimate"
    chain: str
    q_rad: tuple[float | None, ...]
    where: str = ""
    load: LoadChange = KEEP_LOAD
    override: bool = False  # a known joint may be given another angle


@dataclass(frozen=True)
class Disagreement:
    """A known joint the step puts on another tooth."""

    joint: int
    known_tooth: int
    said_tooth: int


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
    return SetEstimate(chain.name, tuple(out), where, read_load(s, cfg, chain), read_override(s))


def read_override(s: Any) -> bool:
    v = s.raw("override", False)
    if not isinstance(v, bool):
        s.fail(f"must be true or false, got {describe(v)}", "override")
    return v


def disagreements(chain: ChainConfig, goal: SetEstimate,
                  known_tooth: Callable[[int], int | None]) -> list[Disagreement]:
    """Every joint the step names that is known (``known_tooth(j)``: its tooth, None when
    uncertain) on another tooth than the step says."""
    found = []
    for j, q in enumerate(goal.q_rad, start=1):
        known = known_tooth(j) if q is not None else None
        said = int(round(q / chain.tooth_rad)) % chain.teeth if q is not None else None
        if known is not None and said != known % chain.teeth:
            found.append(Disagreement(j, known % chain.teeth, said))
    return found


def refusal(chain: ChainConfig, goal: SetEstimate, found: list[Disagreement]) -> str | None:
    """Why the step may not run (the first known joint it contradicts, unless it overrides), or None."""
    if goal.override or not found:
        return None
    d = found[0]
    return (f"chain {chain.name!r} joint {d.joint} is known at {_tooth_deg(chain, d.known_tooth):g}°, "
            f"not {_tooth_deg(chain, d.said_tooth):g}°: {OVERRIDE}")


def _tooth_deg(chain: ChainConfig, tooth: int) -> float:
    return tooth * 360.0 / chain.teeth


def dry_run(dry: Any, goal: SetEstimate) -> StepPlan:
    chain = dry.cfg.chain(goal.chain)
    for j, q in enumerate(goal.q_rad, start=1):
        why = dry.not_locked_problem(chain, j, SEEN) if q is not None else None
        if why:
            raise PlanError(why)
    # (after a locate, joints it may make known count as uncertain here: the robot says at run time)
    doubt, teeth = dry.doubt[goal.chain], dry.teeth[goal.chain]
    why = refusal(chain, goal, disagreements(chain, goal, lambda j: None if j in doubt else teeth[j - 1]))
    if why:
        raise PlanError(why)
    for j, q in enumerate(goal.q_rad, start=1):
        if q is not None:
            teeth[j - 1] = int(round(q / chain.tooth_rad))
            doubt.pop(j, None)
    return StepPlan(goal.where, SetEstimate.KIND, goal.chain, uncertain_after=tuple(sorted(doubt)))


class SetEstimateExecutor(Executor):
    state = "ESTIMATE"

    def start(self, now_s: float) -> None:
        robot, g = self.robot, self.goal
        chain = robot.cfg.chain(g.chain)
        joints = [j for j, q in enumerate(g.q_rad, start=1) if q is not None]
        est = robot.estimate
        found = disagreements(chain, g, lambda j: est.tooth(chain.name, j) if est.known(chain.name, j) else None)
        why = robot.why_not_locked(chain, joints, SEEN) or refusal(chain, g, found)
        if why:
            self.refuse(why)
            return
        robot.event("goal_started", where=g.where, kind="set_estimate", chain=chain.name, joints=joints)
        for d in found:
            robot.event("estimate_overridden", level="warning", where=g.where, chain=chain.name, joint=d.joint,
                        known_deg=_tooth_deg(chain, d.known_tooth), set_deg=_tooth_deg(chain, d.said_tooth))
        robot.adopt(chain.name, {j: g.q_rad[j - 1] for j in joints}, "set_estimate", now_s)
        self.needed = {chain.name: set(joints)}
        self.joints = joints
        self.finish()

    def fields(self) -> dict:
        return {"chain": self.goal.chain, "joints_known": list(getattr(self, "joints", []))}


def _example(cfg: Any, chain: ChainConfig) -> dict:
    """Joint 1 seen where the config starts it (a look that agrees with the estimate)."""
    first = int(round(chain.initial_q_rad[0] / chain.tooth_rad)) % chain.teeth
    return {"chain": chain.name, "q_deg": [_tooth_deg(chain, first)] + [None] * (chain.n_joints - 1)}


register(GoalKind(
    name=SetEstimate.KIND, goal=SetEstimate, read=read, dry_run=dry_run, executor=SetEstimateExecutor, phases=(),
    plan_time_s=lambda goal, plan, move_times: 0.0,
    example=_example,
    rank=80, doc="someone looked: these joints are at these angles (null leaves one; override: true replaces a "
                 "known one)"))
