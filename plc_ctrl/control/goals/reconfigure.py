"""``reconfigure: {chain, q_deg}`` (state RECONFIGURE) — the whole chain to absolute tooth
angles: one move per joint that differs, each the shortest multiple of a tooth, planned from the
estimate when the goal starts, so every joint must be known. ``chains: {name: q_deg, …}`` moves
several chains at the same time."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

from plc_ctrl.config import ChainConfig

from ..dryrun import StepPlan
from ..planner import JointMove, PlanError, angle_to_tooth, plan_reconfiguration
from ..states import MOVE_PHASES
from .common import ABSOLUTE, KEEP_LOAD, LoadChange, OnChains
from .joint_moves import JointMovesExecutor
from .reading import per_chain, read_angles, read_chain, read_load
from .registry import GoalKind, register


@dataclass(frozen=True)
class Reconfigure:
    KIND: ClassVar[str] = "reconfigure"
    chain: str
    q_rad: tuple[float, ...]
    where: str = ""  # e.g. "steps[0]" in the task file, for messages
    load: LoadChange = KEEP_LOAD


def read(s: Any, cfg: Any, where: str) -> Any:
    if s.has("chains"):
        goals = per_chain(s, cfg, lambda cr, c, key, q: Reconfigure(c.name, read_angles(cr, key, c, q), where))
        return OnChains(tuple(goals), where, read_load(s, cfg, None if len(cfg.chains) > 1 else cfg.chains[0]))
    chain = read_chain(s, cfg)
    return Reconfigure(chain.name, read_angles(s, "q_deg", chain, s.raw("q_deg")), where, read_load(s, cfg, chain))


def dry_run(dry: Any, goal: Any) -> StepPlan:
    if isinstance(goal, OnChains):
        return dry.on_chains(Reconfigure.KIND, goal, lambda g: dry_run(dry, g))
    chain = dry.cfg.chain(goal.chain)
    dry.needs_known(chain, range(1, chain.n_joints + 1))
    target = [int(round(q / chain.tooth_rad)) % chain.teeth for q in goal.q_rad]
    return dry.joint_moves(goal.where, Reconfigure.KIND, chain,
                           plan_reconfiguration(chain, list(dry.teeth[chain.name]), target))


class ReconfigureExecutor(JointMovesExecutor):
    state = "RECONFIGURE"

    def plan_chain(self, goal: Any, chain: ChainConfig) -> tuple[list[JointMove], dict]:
        est = self.robot.estimate
        needed = list(range(1, chain.n_joints + 1))
        self.needed[chain.name] = set(needed)
        why = est.why_uncertain(chain.name, needed)
        if why:
            raise PlanError(f"chain {chain.name!r}: {why}: {ABSOLUTE}")
        target = [angle_to_tooth(q, chain.teeth) for q in goal.q_rad]
        moves = plan_reconfiguration(chain, est.teeth(chain.name), target)
        return moves, {"target_deg": [round(math.degrees(t * chain.tooth_rad), 6) for t in target]}


def moves_time_s(goal: Any, plan: Any, move_times: list[float]) -> float:
    """Chains move at the same time; a chain's moves one after the other (``plc plan``)."""
    return max(move_times, default=0.0)


register(GoalKind(
    name=Reconfigure.KIND, goal=Reconfigure, read=read, dry_run=dry_run, executor=ReconfigureExecutor,
    phases=tuple(MOVE_PHASES), plan_time_s=moves_time_s,
    example=lambda cfg, chain: {"chain": chain.name, "q_deg": [0] * chain.n_joints},
    rank=10, doc="the whole chain to absolute tooth angles, one joint after another"))
