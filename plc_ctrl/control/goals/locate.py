"""``locate: {chain, tip_mm, tolerance_mm}`` (state LOCATE) — a measured tool tip. Every tooth
configuration whose tip is within the tolerance and which agrees with every known joint: one →
adopted, its joints known; several → listed in an event, the joints stay uncertain. The search
(``model/locate.py``) is the dry run's, attached to the goal; in real time it is never run in a
tick (``prepared_locate``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from ..dryrun import StepPlan
from ..planner import PlanError
from .base import Executor
from .common import KEEP_LOAD, LoadChange
from .reading import MAX_LENGTH_MM, read_chain, read_load
from .registry import GoalKind, register

NO_TOOTH = "a compliant joint is on no tooth to find"


@dataclass(frozen=True)
class Locate:
    """A measured tool tip (base frame, mm): adopt the one tooth configuration that fits it and
    every known joint, or list the candidates."""

    KIND: ClassVar[str] = "locate"
    chain: str
    tip_mm: tuple[float, float, float]
    tolerance_mm: float = 1.0
    where: str = ""
    load: LoadChange = KEEP_LOAD
    # the dry run's search: (locate_key of the estimate it searched from, LocateResult)
    located: Any = field(default=None, compare=False, repr=False)


def read(s: Any, cfg: Any, where: str) -> Locate:
    chain = read_chain(s, cfg)
    tip = s.vec3("tip_mm", bound=MAX_LENGTH_MM)
    tol = s.number("tolerance_mm", 1.0, lo=0, lo_open=True, hi=100)
    return Locate(chain.name, tip, tol, where, read_load(s, cfg, chain))


def dry_run(dry: Any, goal: Locate) -> StepPlan:
    chain = dry.cfg.chain(goal.chain)
    for j in sorted(dry.doubt[goal.chain]):
        why = dry.not_locked_problem(chain, j, NO_TOOTH)
        if why:
            raise PlanError(why)
    if goal.chain not in dry.located:  # (after a locate, what is known is known only at run time)
        known = np.array([np.nan if j in dry.doubt[goal.chain] else q
                          for j, q in enumerate(dry.q_rad(goal.chain), start=1)])
        dry.computed(goal, located=(locate_key(chain, known), search_locate(chain, goal, known)))
    dry.located.add(goal.chain)
    return StepPlan(goal.where, Locate.KIND, goal.chain)


def locate_key(chain, known_rad) -> tuple:
    """What a locate's search depends on besides the goal: which joints are known, at which tooth."""
    return tuple(None if math.isnan(q) else int(round(q / chain.tooth_rad)) % chain.teeth for q in known_rad)


def search_locate(chain, goal: Locate, known_rad: np.ndarray):
    """Every tooth configuration within the goal's tolerance of its tip that agrees with the known
    joints (``known_rad``: NaN where unknown): ``model.locate``'s search, in the chain's frame."""
    from plc_ctrl.model.locate import locate_configurations

    geometry = chain.geometry()  # the tip is measured in the robot frame
    return locate_configurations(geometry, geometry.to_chain_mm(np.asarray(goal.tip_mm, float)), goal.tolerance_mm,
                                 known_rad)


def prepared_locate(chain, goal: Locate, known_rad: np.ndarray, plan_in_tick: bool):
    """The dry run's search when the estimate is the one it searched from; else searched now where
    that is allowed (lockstep), else PlanError: the search is not run in a control tick."""
    key = locate_key(chain, known_rad)
    if goal.located is not None and goal.located[0] == key:
        return goal.located[1]
    if not plan_in_tick:
        raise PlanError(f"chain {chain.name!r}: the known joints are not those the dry run searched from "
                        f"(teeth {['?' if k is None else k for k in key]}): the search is not run in a control tick "
                        f"(it would make the tick late): submit the locate again")
    return search_locate(chain, goal, known_rad)


class LocateExecutor(Executor):
    state = "LOCATE"

    def start(self, now_s: float) -> None:
        robot, g = self.robot, self.goal
        chain = robot.cfg.chain(g.chain)
        est = robot.estimate
        known = np.array([q if est.known(chain.name, j) else np.nan
                          for j, q in enumerate(est.q_rad[chain.name], start=1)], float)
        self.unknown = [j for j in range(1, chain.n_joints + 1) if not est.known(chain.name, j)]
        why = robot.why_not_locked(chain, self.unknown, NO_TOOTH)
        if why:
            self.refuse(why)
            return
        try:
            res = prepared_locate(chain, g, known, robot.plan_in_tick)
        except PlanError as e:
            self.refuse(str(e))
            return
        self.matches = int(res.count)
        listed = [[round(math.degrees(x) % 360.0, 6) for x in q] for q in res.q_rad]
        robot.event("locate", where=g.where, chain=chain.name, tip_mm=list(g.tip_mm), tolerance_mm=g.tolerance_mm,
                  unknown=self.unknown, matches=self.matches, exact_count=bool(res.exact_count),
                  configurations=listed, best_error_mm=round(float(res.best_error_mm), 4))
        if self.matches == 1 and res.exact_count:
            q = res.q_rad[0]
            robot.adopt(chain.name, {j: float(q[j - 1]) for j in self.unknown}, "locate", now_s)
            self.needed = {chain.name: set(self.unknown)}
            self.finish()
        elif self.matches == 0:
            self.fail(f"chain {chain.name!r}: no tooth configuration that agrees with the known joints puts the tip "
                      f"within {g.tolerance_mm:g} mm of {list(g.tip_mm)} (nearest {float(res.best_error_mm):.2f} mm)")
        else:
            more = "" if res.exact_count else "at least "
            self.fail(f"chain {chain.name!r}: {more}{self.matches} tooth configurations fit the tip within "
                      f"{g.tolerance_mm:g} mm: joints {self.unknown} stay uncertain (a smaller tolerance, or "
                      f"set_estimate on some of them, may tell them apart)")

    def fields(self) -> dict:
        return {"chain": self.goal.chain, "matches": getattr(self, "matches", None),
                "unknown": list(getattr(self, "unknown", []))}


register(GoalKind(
    name=Locate.KIND, goal=Locate, read=read, dry_run=dry_run, executor=LocateExecutor, phases=(),
    plan_time_s=lambda goal, plan, move_times: None,  # (what it finds is known only at run time)
    example=lambda cfg, chain: {"chain": chain.name, "tip_mm": [0.0, 0.0, 0.0], "tolerance_mm": 1.0},
    rank=90, doc="a measured tool tip: the one tooth configuration that fits it becomes known"))
