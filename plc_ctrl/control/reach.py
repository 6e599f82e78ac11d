"""Reach: a Cartesian target (robot frame) to a tooth configuration, by the model's IK.

From the configuration the chain is in: the k-d tree over the chain's enumerable workspace, exact
meet-in-the-middle beyond (``auto`` chooses; joints of a multi-joint tendon group stay where
they are, since they cannot move one by one). The answer is the true nearest tooth
configuration, ties broken by the cost. It is refused when the nearest reachable tip is farther
than ``tolerance_mm`` — by default the model's one rule (``model.ik.reach_tolerance``: the
chain's workspace resolution where the joints IK moves have at most 20 000 tooth configurations,
else 5 mm; the same as ``plc ik``'s, whatever the method) — saying how far. The executors and the
dry run call the same function, so they agree.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from plc_ctrl.config import ChainConfig
from plc_ctrl.model.ik import AUTO_ENUMERATION_LIMIT, joint_angle_sets, reach_tolerance, solve_ik
from plc_ctrl.model.workspace import Workspace, build_workspace

from .planner import PlanError

COSTS = ("reference", "moves", "stiffness")
METHODS = ("auto", "kdtree", "mitm")


@dataclass(frozen=True)
class ReachPlan:
    chain: str
    target_mm: tuple[float, float, float]  # robot frame
    q_rad: tuple[float, ...]  # the configuration to go to
    tip_mm: tuple[float, float, float]  # where it puts the tip (robot frame)
    error_mm: float
    tolerance_mm: float
    method: str
    solutions: int  # configurations tied at the nearest tip

    def as_dict(self) -> dict:
        return {"chain": self.chain, "target_mm": list(self.target_mm), "tip_mm": [round(x, 4) for x in self.tip_mm],
                "error_mm": round(self.error_mm, 4), "tolerance_mm": round(self.tolerance_mm, 4),
                "method": self.method, "solutions": self.solutions}


@functools.lru_cache(maxsize=16)
def _workspace(chain: ChainConfig, sets_key: bytes) -> Workspace:
    geometry = chain.geometry()
    sets = _sets_from_key(sets_key, geometry.n)
    return build_workspace(geometry, angle_sets=sets)


def _sets_key(sets) -> bytes:
    return b"|".join(np.ascontiguousarray(s, dtype="<f8").tobytes() for s in sets)


def _sets_from_key(key: bytes, n: int):
    parts = key.split(b"|")
    assert len(parts) == n
    return tuple(np.frombuffer(p, dtype="<f8") for p in parts)


def plan_reach(chain: ChainConfig, q_now_rad, target_mm, *, tolerance_mm: float | None = None,
               cost: str = "reference", method: str = "auto", direction=None) -> ReachPlan:
    """The tooth configuration that brings the tool nearest ``target_mm`` (robot frame), from
    ``q_now_rad``; PlanError (one line) when that is farther than the tolerance. ``direction``
    (robot frame) is the load direction the ``stiffness`` cost weighs."""
    if cost not in COSTS:
        raise PlanError(f"cost must be one of {', '.join(COSTS)}, got {cost!r}")
    if method not in METHODS:
        raise PlanError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    geometry = chain.geometry()
    q_now = np.asarray(q_now_rad, float)
    sets = joint_angle_sets(geometry, q_now)
    enumerable = int(np.prod([len(s) for s in sets], dtype=object)) <= AUTO_ENUMERATION_LIMIT
    if method == "kdtree" and not enumerable:
        raise PlanError(f"chain {chain.name!r}: method kdtree: its {geometry.teeth}^{sum(len(s) > 1 for s in sets)} "
                        f"configurations are too many to enumerate (use mitm or auto)")
    ws = _workspace(chain, _sets_key(sets)) if method != "mitm" and enumerable else None
    if cost == "stiffness" and direction is None:
        raise PlanError("cost stiffness needs a declared load: its direction is the one to be stiff along")
    chain_dir = None if direction is None else geometry.vector_to_chain(direction)
    target = np.asarray(target_mm, float)
    r = solve_ik(geometry, geometry.to_chain_mm(target), q_now, method=method, cost=cost, direction=chain_dir,
                 workspace=ws)
    tol = tolerance_mm if tolerance_mm is not None else reach_tolerance(geometry, q_now, ws)[0]
    tip = geometry.to_robot_mm(r.position_mm)
    if r.error_mm > tol:
        raise PlanError(f"chain {chain.name!r}: the nearest reachable tip, ({tip[0]:.2f}, {tip[1]:.2f}, {tip[2]:.2f}) "
                        f"mm, is {r.error_mm:.2f} mm from the target, more than tolerance_mm {tol:g}")
    return ReachPlan(chain.name, tuple(float(x) for x in target), tuple(float(x) for x in r.q_rad),
                     tuple(float(x) for x in tip), float(r.error_mm), float(tol), r.method, int(r.solutions))


def reach_key(chain: ChainConfig, teeth, direction) -> tuple:
    """What a reach's plan depends on besides the goal: the chain's teeth and the load direction."""
    return (tuple(int(t) % chain.teeth for t in teeth), None if direction is None else tuple(float(x) for x in direction))


def prepared_reach(chain: ChainConfig, goal, teeth, direction, plan_in_tick: bool) -> ReachPlan:
    """The reach's plan: the dry run's, when the chain is where it was planned from; else planned
    now where that is allowed (``plan_in_tick``: lockstep), else PlanError — the IK (a workspace
    to build, a meet-in-the-middle search) would make the tick late."""
    key = reach_key(chain, teeth, direction)
    if goal.planned is not None and goal.planned[0] == key:
        return goal.planned[1]
    if not plan_in_tick:
        planned = "no plan" if goal.planned is None else f"a plan from teeth {list(goal.planned[0][0])}"
        raise PlanError(f"chain {chain.name!r}: the reach has {planned}, and the chain is at teeth {list(key[0])}: "
                        f"its IK is not run in a control tick (it would make the tick late): submit the reach again")
    q_now = np.asarray(teeth, float) * chain.tooth_rad
    return plan_reach(chain, q_now, goal.target_mm, tolerance_mm=goal.tolerance_mm, cost=goal.cost,
                      method=goal.method, direction=direction)
