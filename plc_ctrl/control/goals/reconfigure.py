"""``reconfigure`` / ``move_joint``: sequential reconfiguration to absolute tooth angles.

The plan comes from the estimate when the goal starts: one joint move per joint that differs,
each the shortest multiple of a tooth. Moves run one after the other (``moves.JointMover``); a
stop between two moves ends the goal there (it is not reached), never inside a move.
"""

from __future__ import annotations

import math

from ..moves import JointMover
from ..planner import JointMove, PlanError, angle_to_tooth, plan_reconfiguration
from .base import Executor
from .kinds import MoveJoint


class ReconfigureExecutor(Executor):
    state = "RECONFIGURE"

    def target_teeth(self) -> list[int]:
        g, est = self.goal, self.ctl.estimate
        chain = self.ctl.cfg.chain(g.chain)
        if isinstance(g, MoveJoint):
            teeth = est.teeth(chain.name)
            teeth[g.joint - 1] = angle_to_tooth(g.q_rad, chain.teeth)
            return teeth
        return [angle_to_tooth(q, chain.teeth) for q in g.q_rad]

    def plan(self) -> list[JointMove]:
        chain = self.ctl.cfg.chain(self.goal.chain)
        return plan_reconfiguration(chain, self.ctl.estimate.teeth(chain.name), self.target_teeth())

    def start(self, now_s: float) -> None:
        g = self.goal
        try:
            self.moves = self.plan()
        except PlanError as e:
            self.refuse(str(e))
            return
        self.mover: JointMover | None = None
        self.ctl.event("goal_started", where=g.where, kind="reconfigure", chain=g.chain,
                       target_deg=[round(math.degrees(t * self.ctl.cfg.chain(g.chain).tooth_rad), 6)
                                   for t in self.target_teeth()],
                       moves=[(m.joint, m.delta_teeth) for m in self.moves])

    def tick(self, now_s: float) -> None:
        if self.mover is not None:
            self.mover.tick(now_s)
            if self.mover.done:
                self.mover = None  # the next move starts next tick: a stop asked for now lands between moves
            return
        if not self.moves:
            self.finish()
            return
        if self.ctl.stop_requested:
            return  # the controller ends the goal here: between moves
        mv = self.moves[0]
        mover = JointMover(self.ctl, mv, self.state)
        blocked = mover.blocked_by()
        if blocked:
            self.ctl.fault(blocked)
            return
        self.moves.pop(0)
        self.mover = mover
        mover.begin(now_s)
        mover.tick(now_s)

    def can_stop(self) -> bool:
        return self.mover is None
