"""``reach: {chain, target_mm, tolerance_mm, cost, method}`` (state REACH) — bring the tool tip
to a point (robot frame, mm) by IK (``control/reach.py``), then as a reconfigure; every joint of
the chain must be known. The dry run's IK comes with the goal (``Reach.planned``): the executor
takes it when the chain is where it was planned from, and in real time never runs the IK in a
tick. ``chains: {name: target_mm, …}`` reaches with several chains at the same time."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

from plc_ctrl.config import ChainConfig
from plc_ctrl.reader import Reader

from ..dryrun import StepPlan
from ..planner import JointMove, PlanError, angle_to_tooth, plan_reconfiguration
from ..reach import COSTS, METHODS, plan_reach, prepared_reach, reach_key
from ..states import MOVE_PHASES
from .common import CARTESIAN, KEEP_LOAD, LoadChange, OnChains
from .joint_moves import JointMovesExecutor
from .reading import MAX_LENGTH_MM, per_chain, read_chain, read_load
from .reconfigure import moves_time_s
from .registry import GoalKind, register


@dataclass(frozen=True)
class Reach:
    """Bring the tool tip to a point (robot frame, mm) by IK, then by sequential reconfiguration."""

    KIND: ClassVar[str] = "reach"
    chain: str
    target_mm: tuple[float, float, float]
    tolerance_mm: float | None = None  # None: the workspace resolution where at hand, else 5 mm
    cost: str = "reference"  # reference | moves | stiffness (along the declared load)
    method: str = "auto"  # auto | kdtree | mitm
    where: str = ""
    load: LoadChange = KEEP_LOAD
    # the dry run's IK: (reach_key of the chain it planned from, ReachPlan); the executor takes it
    # when the chain is there, so the tick never runs the IK
    planned: Any = field(default=None, compare=False, repr=False)


def read(s: Any, cfg: Any, where: str) -> Any:
    tol = s.number("tolerance_mm", lo=0, lo_open=True, hi=1000) if s.has("tolerance_mm") else None
    s.used.add("tolerance_mm")
    cost = s.choice("cost", COSTS, "reference", what="cost")
    method = s.choice("method", METHODS, "auto", what="IK method")

    def target(r: Reader, key: str, value) -> tuple[float, float, float]:
        probe = Reader(r.file, r.path, {key: value})
        return probe.vec3(key, bound=MAX_LENGTH_MM)

    if s.has("chains"):
        goals = per_chain(s, cfg, lambda cr, c, key, v: Reach(c.name, target(cr, key, v), tol, cost, method, where))
        return OnChains(tuple(goals), where, read_load(s, cfg, None if len(cfg.chains) > 1 else cfg.chains[0]))
    chain = read_chain(s, cfg)
    return Reach(chain.name, s.vec3("target_mm", bound=MAX_LENGTH_MM), tol, cost, method, where,
                 read_load(s, cfg, chain))


def dry_run(dry: Any, goal: Any) -> StepPlan:
    if isinstance(goal, OnChains):
        return dry.on_chains(Reach.KIND, goal, lambda g: dry_run(dry, g))
    chain = dry.cfg.chain(goal.chain)
    dry.needs_known(chain, range(1, chain.n_joints + 1), CARTESIAN)
    teeth = list(dry.teeth[chain.name])
    load = dry.load.get(chain.name)
    direction = None if load is None else load.force_n
    plan = plan_reach(chain, dry.q_rad(chain.name), goal.target_mm, tolerance_mm=goal.tolerance_mm,
                      cost=goal.cost, method=goal.method, direction=direction)
    dry.computed(goal, planned=(reach_key(chain, teeth, direction), plan))
    target = [int(round(q / chain.tooth_rad)) % chain.teeth for q in plan.q_rad]
    return dry.joint_moves(goal.where, Reach.KIND, chain, plan_reconfiguration(chain, teeth, target),
                           reach=plan.as_dict())


class ReachExecutor(JointMovesExecutor):
    state = "REACH"

    def plan_chain(self, goal: Any, chain: ChainConfig) -> tuple[list[JointMove], dict]:
        robot, est = self.robot, self.robot.estimate
        self.needed[chain.name] = set(range(1, chain.n_joints + 1))
        why = est.why_uncertain(chain.name, range(1, chain.n_joints + 1))
        if why:
            raise PlanError(f"chain {chain.name!r}: {why}: {CARTESIAN}")
        load = robot.declared_load.get(chain.name)
        plan = prepared_reach(chain, goal, est.teeth(chain.name), None if load is None else load.force_n,
                              robot.plan_in_tick)
        target = [angle_to_tooth(q, chain.teeth) for q in plan.q_rad]
        moves = plan_reconfiguration(chain, est.teeth(chain.name), target)
        return moves, {"target_deg": [round(math.degrees(t * chain.tooth_rad), 6) for t in target],
                       "reach": plan.as_dict(), "_reach": plan}


def _example(cfg: Any, chain: ChainConfig) -> dict:
    import numpy as np

    _, tip = chain.geometry().robot_fk(np.asarray(chain.initial_q_rad, float))
    return {"chain": chain.name, "target_mm": [round(float(x), 3) for x in tip]}


register(GoalKind(
    name=Reach.KIND, goal=Reach, read=read, dry_run=dry_run, executor=ReachExecutor,
    phases=tuple(MOVE_PHASES), plan_time_s=moves_time_s, example=_example,
    rank=30, doc="the tool tip to a point, by IK, then one joint after another"))
