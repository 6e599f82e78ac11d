"""Goals that move joints, one joint move after another (``moves.JointMover``):

- ``reconfigure`` / ``move_joint`` (state RECONFIGURE): to absolute tooth angles. The plan comes
  from the estimate when the goal starts — one move per joint that differs, each the shortest
  multiple of a tooth — so every joint it sets must be known.
- ``rotate_joint`` (state TURN): one joint by a relative number of teeth, counted from its
  estimate; allowed on an uncertain joint (it stays uncertain).

Before anything moves the goal is refused when a tendon group that must hold while another joint
turns is programmed soft or slack, or when the declared load would open a locked joint in some
configuration the plan passes (then another order of the moves is tried). A stop between two
moves ends the goal there (it is not reached), never inside a move.
"""

from __future__ import annotations

import math

from ..moves import JointMover
from ..overload import choose_order
from ..planner import JointMove, PlanError, angle_to_tooth, plan_reconfiguration
from .base import Executor
from .kinds import MoveJoint, Reconfigure, RotateJoint


class JointMovesExecutor(Executor):
    """Runs a list of joint moves; subclasses say which (``plan``)."""

    def plan(self) -> list[JointMove]:
        raise NotImplementedError

    def started_fields(self) -> dict:
        return {}

    def start(self, now_s: float) -> None:
        ctl, g = self.ctl, self.goal
        self.chain = ctl.cfg.chain(g.chain)
        self.mover: JointMover | None = None
        try:
            moves = self.plan()
        except PlanError as e:
            self.refuse(str(e))
            return
        why = ctl.why_moves_refused(self.chain, moves) or ctl.why_load_unchecked(self.chain)
        if why:
            self.refuse(why)
            return
        order, over = choose_order(self.chain, ctl.estimate.teeth(self.chain.name), moves, ctl.programmed_tensions(),
                                   ctl.holding_groups(self.chain), ctl.declared_load.get(self.chain.name),
                                   ctl.cfg.safety.overload_safety_factor)
        if over is not None:
            self.refuse(f"chain {self.chain.name!r}: {over.describe()}")
            return
        self.moves = order
        self.moved: list[int] = []
        ctl.event("goal_started", where=g.where, kind=self.kind_name, chain=g.chain, **self.started_fields(),
                  moves=[(m.joint, m.delta_teeth) for m in moves], order=[m.joint for m in order])

    @property
    def kind_name(self) -> str:
        from .kinds import goal_kind

        return goal_kind(self.goal)

    def tick(self, now_s: float) -> None:
        if self.mover is not None:
            self.mover.tick(now_s)
            if self.mover.done:
                self.moved.append(self.mover.move.joint)
                self.mover = None  # the next move starts next tick: a stop asked for now lands between moves
            return
        if not self.moves:
            self.finish()
            return
        if self.ctl.stop_requested:
            return  # the controller ends the goal here: between moves
        mover = JointMover(self.ctl, self.moves[0], self.state)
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

    def on_fault(self, now_s: float) -> None:
        if self.mover is not None:
            self.mover.on_fault(now_s)

    def fields(self) -> dict:
        return {"chain": self.goal.chain, "joints_moved": list(getattr(self, "moved", []))}


class ReconfigureExecutor(JointMovesExecutor):
    state = "RECONFIGURE"

    def target_teeth(self) -> list[int]:
        g, est = self.goal, self.ctl.estimate
        if isinstance(g, MoveJoint):
            teeth = est.teeth(self.chain.name)
            teeth[g.joint - 1] = angle_to_tooth(g.q_rad, self.chain.teeth)
            return teeth
        assert isinstance(g, Reconfigure)
        return [angle_to_tooth(q, self.chain.teeth) for q in g.q_rad]

    def plan(self) -> list[JointMove]:
        g, est = self.goal, self.ctl.estimate
        needed = [g.joint] if isinstance(g, MoveJoint) else range(1, self.chain.n_joints + 1)
        self.needed = {self.chain.name: set(needed)}
        why = est.why_uncertain(self.chain.name, needed)
        if why:
            raise PlanError(f"chain {self.chain.name!r}: {why}: an absolute target needs its angle "
                            f"(rotate_joint turns it relatively; set_estimate or locate make it known)")
        return plan_reconfiguration(self.chain, est.teeth(self.chain.name), self.target_teeth())

    def started_fields(self) -> dict:
        return {"target_deg": [round(math.degrees(t * self.chain.tooth_rad), 6) for t in self.target_teeth()]}


class TurnExecutor(JointMovesExecutor):
    state = "TURN"

    def plan(self) -> list[JointMove]:
        g = self.goal
        assert isinstance(g, RotateJoint)
        chain = self.chain
        group = chain.group_of_joint(g.joint)
        if group.is_multi_joint:
            raise PlanError(f"chain {chain.name!r} joint {g.joint} is in tendon group {group.name!r} with joints "
                            f"{list(group.joints)}: they free together, so it cannot be turned on its own")
        k = g.delta_rad / chain.tooth_rad
        if abs(k - round(k)) * chain.tooth_rad > 1e-6:
            raise PlanError(f"{math.degrees(g.delta_rad):g}° is not a multiple of {360 / chain.teeth:g}° (a tooth)")
        delta = int(round(k))
        if delta == 0:
            return []
        frm = self.ctl.estimate.tooth(chain.name, g.joint)
        if self.ctl.estimate.known(chain.name, g.joint):
            self.needed = {chain.name: {g.joint}}  # (a turn of an uncertain joint relies on nothing)
        # taken as asked, not the short way: a whole turn (screwing) is still a turn
        return [JointMove(chain.name, g.joint, group.name, frm, delta, chain.teeth)]

    def started_fields(self) -> dict:
        return {"joint": self.goal.joint, "delta_deg": round(math.degrees(self.goal.delta_rad), 6),
                "uncertain": not self.ctl.estimate.known(self.chain.name, self.goal.joint)}
