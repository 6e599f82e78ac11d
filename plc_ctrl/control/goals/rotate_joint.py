"""``rotate_joint: {chain, joint, delta_deg}`` (state TURN) — one joint by a relative number of
teeth, counted from its estimate (taken as asked, not the short way: a whole turn is still a
turn). Allowed on an uncertain joint: it stays uncertain, and the turn relies on nothing."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

from plc_ctrl.config import ChainConfig

from ..dryrun import StepPlan
from ..planner import JointMove, PlanError
from ..states import MOVE_PHASES
from .common import KEEP_LOAD, LoadChange
from .joint_moves import JointMovesExecutor
from .reading import MAX_TURN_DEG, read_chain, read_load
from .reconfigure import moves_time_s
from .registry import GoalKind, register


@dataclass(frozen=True)
class RotateJoint:
    """Turn one joint by a relative angle (a multiple of a tooth). Allowed on an uncertain joint:
    the turn is counted from its guess, and it stays uncertain."""

    KIND: ClassVar[str] = "rotate_joint"
    chain: str
    joint: int
    delta_rad: float
    where: str = ""
    load: LoadChange = KEEP_LOAD


def read(s: Any, cfg: Any, where: str) -> RotateJoint:
    chain = read_chain(s, cfg)
    joint = s.integer("joint", lo=1, hi=chain.n_joints)
    delta = s.number("delta_deg", lo=-MAX_TURN_DEG, hi=MAX_TURN_DEG)
    k = delta / (360.0 / chain.teeth)
    if abs(k - round(k)) > 1e-9:
        s.fail(f"must be a multiple of {360 / chain.teeth:g}° (a tooth), got {delta:g}", "delta_deg")
    return RotateJoint(chain.name, joint, round(k) * chain.tooth_rad, where, read_load(s, cfg, chain))


def turn(chain: ChainConfig, goal: RotateJoint, from_tooth: int) -> list[JointMove]:
    """The move a turn is (none for zero teeth); PlanError for a joint that cannot turn alone.
    The rule the dry run and the robot share."""
    group = chain.group_of_joint(goal.joint)
    if group.is_multi_joint:
        raise PlanError(f"chain {chain.name!r} joint {goal.joint} is in tendon group {group.name!r} with joints "
                        f"{list(group.joints)}: they free together, so it cannot be turned on its own")
    k = goal.delta_rad / chain.tooth_rad
    if abs(k - round(k)) * chain.tooth_rad > 1e-6:
        raise PlanError(f"{math.degrees(goal.delta_rad):g}° is not a multiple of {360 / chain.teeth:g}° (a tooth)")
    delta = int(round(k))
    return [JointMove(chain.name, goal.joint, group.name, from_tooth, delta, chain.teeth)] if delta else []


def dry_run(dry: Any, goal: RotateJoint) -> StepPlan:
    chain = dry.cfg.chain(goal.chain)
    return dry.joint_moves(goal.where, RotateJoint.KIND, chain, turn(chain, goal, dry.teeth[chain.name][goal.joint - 1]))


class TurnExecutor(JointMovesExecutor):
    state = "TURN"

    def plan_chain(self, goal: Any, chain: ChainConfig) -> tuple[list[JointMove], dict]:
        est = self.robot.estimate
        moves = turn(chain, goal, est.tooth(chain.name, goal.joint))
        facts = {"joint": goal.joint, "delta_deg": round(math.degrees(goal.delta_rad), 6),
                 "uncertain": not est.known(chain.name, goal.joint)}
        if moves and est.known(chain.name, goal.joint):
            self.needed[chain.name] = {goal.joint}  # (a turn of an uncertain joint relies on nothing)
        return moves, facts


register(GoalKind(
    name=RotateJoint.KIND, goal=RotateJoint, read=read, dry_run=dry_run, executor=TurnExecutor,
    phases=tuple(MOVE_PHASES), plan_time_s=moves_time_s,
    example=lambda cfg, chain: {"chain": chain.name, "joint": chain.n_joints, "delta_deg": 36},
    rank=40, doc="one joint by a relative number of teeth (allowed when uncertain)"))
