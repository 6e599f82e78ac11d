"""Goals that move joints, one joint move after another per chain (``moves.JointMover``):

- ``reconfigure`` / ``move_joint`` (state RECONFIGURE): to absolute tooth angles. The plan comes
  from the estimate when the goal starts — one move per joint that differs, each the shortest
  multiple of a tooth — so every joint it sets must be known.
- ``reach`` (state REACH): a tool-tip target, by IK from the estimate (``control/reach.py``),
  then as a reconfigure; every joint of the chain must be known.
- ``rotate_joint`` (state TURN): one joint by a relative number of teeth, counted from its
  estimate; allowed on an uncertain joint (it stays uncertain).
- a ``reconfigure`` or ``reach`` on several chains (``OnChains``): each chain has its own shaft
  and tendons, so their plans run at the same time, one lane per chain (the robot state stays
  at the goal's state: the phases are per chain, in the joint states and the events).

Before anything moves the goal is refused when a tendon group that must hold while another joint
turns is programmed soft or slack, or when the declared load would open a locked joint in some
configuration a plan passes (then another order of the moves is tried). A stop between two
moves ends the goal there (it is not reached), never inside a move.
"""

from __future__ import annotations

import abc
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from plc_ctrl.config import ChainConfig

from ..moves import JointMover
from ..overload import choose_order
from ..planner import JointMove, PlanError, angle_to_tooth, plan_reconfiguration
from ..reach import ReachPlan, prepared_reach
from .base import Executor
from .kinds import MoveJoint, OnChains, Reach, Reconfigure, RotateJoint, goal_kind


@dataclass
class Lane:
    """One chain's share of the goal: its moves in order, the one running, those done."""

    chain: ChainConfig
    moves: list[JointMove]
    mover: JointMover | None = None
    moved: list[int] = field(default_factory=list)
    reach: ReachPlan | None = None


class JointMovesExecutor(Executor, abc.ABC):
    """Runs lanes of joint moves; subclasses say what each chain's moves are (``plan_chain``)."""

    def sub_goals(self) -> list[Any]:
        return list(self.goal.goals) if isinstance(self.goal, OnChains) else [self.goal]

    @abc.abstractmethod
    def plan_chain(self, goal: Any, chain: ChainConfig) -> tuple[list[JointMove], dict]:
        """(moves, facts for goal_started) for one chain's sub-goal; PlanError when refused."""

    def start(self, now_s: float) -> None:
        ctl = self.ctl
        self.lanes: list[Lane] = []
        started: dict[str, Any] = {}
        for goal in self.sub_goals():
            chain = ctl.cfg.chain(goal.chain)
            try:
                moves, facts = self.plan_chain(goal, chain)
            except PlanError as e:
                self.refuse(str(e))
                return
            why = ctl.why_moves_refused(chain, moves) or ctl.why_load_unchecked(chain)
            if why:
                self.refuse(why)
                return
            order, over = choose_order(chain, ctl.estimate.teeth(chain.name), moves, ctl.programmed_tensions(),
                                       ctl.holding_groups(chain), ctl.declared_load.get(chain.name),
                                       ctl.cfg.safety.overload_safety_factor)
            if over is not None:
                self.refuse(f"chain {chain.name!r}: {over.describe()}")
                return
            lane = Lane(chain, order, reach=facts.pop("_reach", None))
            self.lanes.append(lane)
            started[chain.name] = dict(facts, moves=[(m.joint, m.delta_teeth) for m in moves],
                                       order=[m.joint for m in order])
        fields = started[self.lanes[0].chain.name] if len(self.lanes) == 1 else {"chains": started}
        chain_field = {"chain": self.lanes[0].chain.name} if len(self.lanes) == 1 else {}
        ctl.event("goal_started", where=self.goal.where, kind=goal_kind(self.goal), **chain_field, **fields)

    @property
    def phase_state(self) -> str | None:
        """The state whose phases the movers enter: none when several chains move at once."""
        return self.state if len(self.lanes) == 1 else None

    def tick(self, now_s: float) -> None:
        for lane in self.lanes:
            self._tick_lane(lane, now_s)
            if self.outcome is not None or self.ctl.top_state == "FAULT":
                return
        if all(not lane.moves and lane.mover is None for lane in self.lanes):
            self.finish()

    def _tick_lane(self, lane: Lane, now_s: float) -> None:
        if lane.mover is not None:
            lane.mover.tick(now_s)
            if lane.mover.done:
                lane.moved.append(lane.mover.move.joint)
                lane.mover = None  # the next move starts next tick: a stop asked for now lands between moves
            return
        if not lane.moves or self.ctl.stop_requested:
            return  # (a stop: the controller ends the goal once every lane is between moves)
        mover = JointMover(self.ctl, lane.moves[0], self.phase_state)
        blocked = mover.blocked_by()
        if blocked:
            self.ctl.fault(blocked)
            return
        lane.moves.pop(0)
        lane.mover = mover
        mover.begin(now_s)
        mover.tick(now_s)

    def movers(self) -> list[JointMover]:
        return [lane.mover for lane in getattr(self, "lanes", []) if lane.mover is not None]

    def can_stop(self) -> bool:
        return not self.movers()

    def on_fault(self, now_s: float) -> None:
        for mover in self.movers():
            mover.on_fault(now_s)

    def fields(self) -> dict:
        lanes = getattr(self, "lanes", [])
        per_chain = {}
        for lane in lanes:
            facts: dict[str, Any] = {"joints_moved": list(lane.moved)}
            if lane.reach is not None:
                facts.update(self._reach_result(lane))
            per_chain[lane.chain.name] = facts
        if len(lanes) == 1:
            return {"chain": lanes[0].chain.name, **per_chain[lanes[0].chain.name]}
        if lanes:
            return {"chains": per_chain}
        goals = self.sub_goals()
        return {"chain": goals[0].chain} if len(goals) == 1 else {}

    def _reach_result(self, lane: Lane) -> dict:
        """Target, the tip the estimate reached (FK), its error."""
        assert lane.reach is not None
        geometry = self.ctl.geometry(lane.chain)
        _, tip = geometry.robot_fk(np.asarray(self.ctl.estimate.q_rad[lane.chain.name]))
        target = np.asarray(lane.reach.target_mm)
        return {"target_mm": list(lane.reach.target_mm), "reached_tip_mm": [round(float(x), 4) for x in tip],
                "error_mm": round(float(np.linalg.norm(tip - target)), 4)}


class ReconfigureExecutor(JointMovesExecutor):
    state = "RECONFIGURE"

    def plan_chain(self, goal: Any, chain: ChainConfig) -> tuple[list[JointMove], dict]:
        est = self.ctl.estimate
        if isinstance(goal, MoveJoint):
            needed = [goal.joint]
            target = est.teeth(chain.name)
            target[goal.joint - 1] = angle_to_tooth(goal.q_rad, chain.teeth)
        else:
            assert isinstance(goal, Reconfigure)
            needed = list(range(1, chain.n_joints + 1))
            target = [angle_to_tooth(q, chain.teeth) for q in goal.q_rad]
        self.needed[chain.name] = set(needed)
        why = est.why_uncertain(chain.name, needed)
        if why:
            raise PlanError(f"chain {chain.name!r}: {why}: an absolute target needs its angle "
                            f"(rotate_joint turns it relatively; set_estimate or locate make it known)")
        moves = plan_reconfiguration(chain, est.teeth(chain.name), target)
        return moves, {"target_deg": [round(math.degrees(t * chain.tooth_rad), 6) for t in target]}


class ReachExecutor(ReconfigureExecutor):
    state = "REACH"

    def plan_chain(self, goal: Any, chain: ChainConfig) -> tuple[list[JointMove], dict]:
        assert isinstance(goal, Reach)
        ctl, est = self.ctl, self.ctl.estimate
        self.needed[chain.name] = set(range(1, chain.n_joints + 1))
        why = est.why_uncertain(chain.name, range(1, chain.n_joints + 1))
        if why:
            raise PlanError(f"chain {chain.name!r}: {why}: a Cartesian target needs every joint's angle")
        load = ctl.declared_load.get(chain.name)
        plan = prepared_reach(chain, goal, est.teeth(chain.name), None if load is None else load.force_n,
                              ctl.plan_in_tick)
        target = [angle_to_tooth(q, chain.teeth) for q in plan.q_rad]
        moves = plan_reconfiguration(chain, est.teeth(chain.name), target)
        return moves, {"target_deg": [round(math.degrees(t * chain.tooth_rad), 6) for t in target],
                       "reach": plan.as_dict(), "_reach": plan}


class TurnExecutor(JointMovesExecutor):
    state = "TURN"

    def plan_chain(self, goal: Any, chain: ChainConfig) -> tuple[list[JointMove], dict]:
        assert isinstance(goal, RotateJoint)
        group = chain.group_of_joint(goal.joint)
        if group.is_multi_joint:
            raise PlanError(f"chain {chain.name!r} joint {goal.joint} is in tendon group {group.name!r} with joints "
                            f"{list(group.joints)}: they free together, so it cannot be turned on its own")
        k = goal.delta_rad / chain.tooth_rad
        if abs(k - round(k)) * chain.tooth_rad > 1e-6:
            raise PlanError(f"{math.degrees(goal.delta_rad):g}° is not a multiple of {360 / chain.teeth:g}° (a tooth)")
        facts = {"joint": goal.joint, "delta_deg": round(math.degrees(goal.delta_rad), 6),
                 "uncertain": not self.ctl.estimate.known(chain.name, goal.joint)}
        delta = int(round(k))
        if delta == 0:
            return [], facts
        frm = self.ctl.estimate.tooth(chain.name, goal.joint)
        if self.ctl.estimate.known(chain.name, goal.joint):
            self.needed[chain.name] = {goal.joint}  # (a turn of an uncertain joint relies on nothing)
        # taken as asked, not the short way: a whole turn (screwing) is still a turn
        return [JointMove(chain.name, goal.joint, group.name, frm, delta, chain.teeth)], facts


def _executor_state(goal: Any) -> type:
    inner = goal.goals[0] if isinstance(goal, OnChains) else goal
    return ReachExecutor if isinstance(inner, Reach) else ReconfigureExecutor
