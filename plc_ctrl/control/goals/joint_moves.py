"""What the goals that move joints share: lanes of joint moves, one joint move after another per
chain (``moves.JointMover``).

A kind's executor says what each chain's moves are (``plan_chain``); this runs them. Before
anything moves the goal is refused when a tendon group that must hold while another joint turns
is programmed soft or slack, or when the declared load would open a locked joint in some
configuration a plan passes (then another order of the moves is tried). A goal on several chains
(``OnChains``) runs a lane per chain at the same time (each chain has its own shaft and tendons;
the robot state stays at the goal's state: the phases are per chain, in the joint states and the
events). A stop between two moves ends the goal there (it is not reached), never inside a move.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from plc_ctrl.config import ChainConfig

from ..moves import JointMover
from ..planner import JointMove, PlanError, choose_order
from ..reach import ReachPlan
from .base import Executor
from .common import OnChains, goal_kind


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
        robot = self.robot
        self.lanes: list[Lane] = []
        started: dict[str, Any] = {}
        for goal in self.sub_goals():
            chain = robot.cfg.chain(goal.chain)
            try:
                moves, facts = self.plan_chain(goal, chain)
            except PlanError as e:
                self.refuse(str(e))
                return
            why = robot.why_moves_refused(chain, moves) or robot.why_load_unchecked(chain)
            if why:
                self.refuse(why)
                return
            order, over = choose_order(chain, robot.estimate.teeth(chain.name), moves, robot.programmed_tensions(),
                                       robot.holding_groups(chain), robot.declared_load.get(chain.name),
                                       robot.cfg.safety.overload_safety_factor)
            if over is not None:
                self.refuse(f"chain {chain.name!r}: {over.describe()}")
                return
            lane = Lane(chain, order, reach=facts.pop("_reach", None))
            self.lanes.append(lane)
            started[chain.name] = dict(facts, moves=[(m.joint, m.delta_teeth) for m in moves],
                                       order=[m.joint for m in order])
        fields = started[self.lanes[0].chain.name] if len(self.lanes) == 1 else {"chains": started}
        chain_field = {"chain": self.lanes[0].chain.name} if len(self.lanes) == 1 else {}
        robot.event("goal_started", where=self.goal.where, kind=goal_kind(self.goal), **chain_field, **fields)

    @property
    def phase_state(self) -> str | None:
        """The state whose phases the movers enter: none when several chains move at once."""
        return self.state if len(self.lanes) == 1 else None

    def tick(self, now_s: float) -> None:
        for lane in self.lanes:
            self._tick_lane(lane, now_s)
            if self.outcome is not None or self.robot.top_state == "FAULT":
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
        if not lane.moves or self.robot.stop_requested:
            return  # (a stop: the controller ends the goal once every lane is between moves)
        mover = JointMover(self.robot, lane.moves[0], self.phase_state)
        blocked = mover.blocked_by()
        if blocked:
            self.robot.fault(blocked)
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
        geometry = self.robot.geometry(lane.chain)
        _, tip = geometry.robot_fk(np.asarray(self.robot.estimate.q_rad[lane.chain.name]))
        target = np.asarray(lane.reach.target_mm)
        return {"target_mm": list(lane.reach.target_mm), "reached_tip_mm": [round(float(x), 4) for x in tip],
                "error_mm": round(float(np.linalg.norm(tip - target)), 4)}
