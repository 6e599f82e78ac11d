"""``move_joint: {chain, joint, q_deg}`` (state RECONFIGURE) — one joint to an absolute tooth
angle, the others staying where they are when the goal starts; that joint must be known."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

from plc_ctrl.config import ChainConfig

from ..dryrun import StepPlan
from ..planner import JointMove, PlanError, angle_to_tooth, plan_reconfiguration
from ..states import MOVE_PHASES
from .common import ABSOLUTE, KEEP_LOAD, LoadChange
from .joint_moves import JointMovesExecutor
from .reading import read_chain, read_load, read_tooth
from .reconfigure import moves_time_s
from .registry import GoalKind, register


@dataclass(frozen=True)
class MoveJoint:
    """Move one joint to an angle, the others staying where they are when the goal starts."""

    KIND: ClassVar[str] = "move_joint"
    chain: str
    joint: int  # 1-based
    q_rad: float
    where: str = ""
    load: LoadChange = KEEP_LOAD


def read(s: Any, cfg: Any, where: str) -> MoveJoint:
    chain = read_chain(s, cfg)
    joint = s.integer("joint", lo=1, hi=chain.n_joints)
    tooth = read_tooth(s, "q_deg", s.raw("q_deg"), chain.teeth)
    return MoveJoint(chain.name, joint, tooth * chain.tooth_rad, where, read_load(s, cfg, chain))


def dry_run(dry: Any, goal: MoveJoint) -> StepPlan:
    chain = dry.cfg.chain(goal.chain)
    dry.needs_known(chain, [goal.joint])
    target = list(dry.teeth[chain.name])
    target[goal.joint - 1] = int(round(goal.q_rad / chain.tooth_rad)) % chain.teeth
    return dry.joint_moves(goal.where, MoveJoint.KIND, chain,
                           plan_reconfiguration(chain, list(dry.teeth[chain.name]), target))


class MoveJointExecutor(JointMovesExecutor):
    state = "RECONFIGURE"

    def plan_chain(self, goal: Any, chain: ChainConfig) -> tuple[list[JointMove], dict]:
        est = self.robot.estimate
        self.needed[chain.name] = {goal.joint}
        why = est.why_uncertain(chain.name, [goal.joint])
        if why:
            raise PlanError(f"chain {chain.name!r}: {why}: {ABSOLUTE}")
        target = est.teeth(chain.name)
        target[goal.joint - 1] = angle_to_tooth(goal.q_rad, chain.teeth)
        moves = plan_reconfiguration(chain, est.teeth(chain.name), target)
        return moves, {"target_deg": [round(math.degrees(t * chain.tooth_rad), 6) for t in target]}


register(GoalKind(
    name=MoveJoint.KIND, goal=MoveJoint, read=read, dry_run=dry_run, executor=MoveJointExecutor,
    phases=tuple(MOVE_PHASES), plan_time_s=moves_time_s,
    example=lambda cfg, chain: {"chain": chain.name, "joint": chain.n_joints, "q_deg": 36},
    rank=20, doc="one joint to an absolute tooth angle, the others staying"))
