"""The dry run: a task walked through before anything moves, with the checks the executors make.

Per chain it keeps what the controller will know when each step starts — the expected teeth,
which joints will be uncertain and why, each group's programmed tension (or slack), the declared
load — and each kind's rule (its module's ``dry_run``) applies its step with the same pure
functions its executor calls: the sequential plan, the hold rule (invariant 9), the lever-model
check of every configuration a plan passes (and the order that passes it), the stiffness
targets. Anything the robot would refuse, the dry run refuses, naming the step. What a rule
computes that the robot would otherwise compute in a tick (a reach's IK, a locate's search) it
attaches to the goal (``prepared``).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from plc_ctrl.config import ChainConfig, RobotConfig

from .estimate import Estimate
from .goals.common import ABSOLUTE, SLACK, DeclaredLoad, OnChains, apply_load, not_locked
from .goals.registry import kind_of
from .lever import check_after
from .planner import JointMove, PlanError, choose_order, moves_hold_problem


@dataclass(frozen=True)
class StepPlan:
    """What the dry run found a step will do."""

    where: str
    kind: str
    chain: str | None = None
    moves: tuple[tuple[int, int], ...] = ()  # (joint, signed teeth), in the order they will run
    tension_n: dict[str, Any] = field(default_factory=dict)  # stiffness: group → N or "slack"
    duration_s: dict[str, float] = field(default_factory=dict)  # stiffness: group → ramp time
    uncertain_after: tuple[int, ...] = ()  # joints uncertain once the step is done
    reach: dict[str, Any] = field(default_factory=dict)  # reach: target, the tip it will reach, error
    chains: dict[str, Any] = field(default_factory=dict)  # a step on several chains: each one's plan
    screw: dict[str, Any] = field(default_factory=dict)  # screw: the drive's cap

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"where": self.where, "kind": self.kind}
        if self.chain is not None:
            out["chain"] = self.chain
        if self.moves:
            out["moves"] = [list(m) for m in self.moves]
        if self.tension_n:
            out["tension_n"] = self.tension_n
            out["duration_s"] = self.duration_s
        if self.uncertain_after:
            out["uncertain_after"] = list(self.uncertain_after)
        if self.reach:
            out["reach"] = self.reach
        if self.chains:
            out["chains"] = self.chains
        if self.screw:
            out["screw"] = self.screw
        return out


class DryRun:
    def __init__(self, cfg: RobotConfig, start: Estimate | None = None):
        self.cfg = cfg
        est = start if start is not None else Estimate(cfg)
        self.teeth = {c.name: est.teeth(c.name) for c in cfg.chains}
        self.doubt: dict[str, dict[int, str]] = {
            c.name: {j: est.doubts[(c.name, j)].reason for j in est.uncertain_joints(c.name)} for c in cfg.chains}
        self.located: set[str] = set()  # chains a locate step may have made known (known only at run time)
        self.tension: dict[str, float | str] = {g.name: g.locked_tension_n for g in cfg.groups}
        self.load: dict[str, DeclaredLoad] = {}
        self._computed: dict[int, dict[str, Any]] = {}  # id(goal) → what the dry run computed for it

    def step(self, goal: Any) -> StepPlan:
        """Apply one step by its kind's rule (its module's ``dry_run``); PlanError with one line
        (without the step's path) when refused."""
        apply_load(self.load, goal)
        return kind_of(goal).dry_run(self, goal)

    def computed(self, goal: Any, **fields: Any) -> None:
        """Attach what the dry run computed to the goal (a reach's plan, a locate's result)."""
        self._computed[id(goal)] = fields

    def prepared(self, goal: Any) -> Any:
        """The goal with what the dry run computed for it attached, so the robot need not
        compute it in a tick."""
        if isinstance(goal, OnChains):
            return replace(goal, goals=tuple(self.prepared(g) for g in goal.goals))
        extra = self._computed.pop(id(goal), None)
        return goal if extra is None else replace(goal, **extra)

    # -- the state each step sees ------------------------------------------------------------
    def q_rad(self, chain: str) -> np.ndarray:
        return np.array(self.teeth[chain]) * self.cfg.chain(chain).tooth_rad

    def why_uncertain(self, chain: str, joints) -> str | None:
        if chain in self.located:
            return None  # the locate step before may resolve them; the robot refuses at run time if not
        for j in sorted(joints):
            if j in self.doubt[chain]:
                return f"joint {j} will be uncertain ({self.doubt[chain][j]})"
        return None

    def needs_known(self, chain: ChainConfig, joints, what: str = ABSOLUTE) -> None:
        why = self.why_uncertain(chain.name, joints)
        if why:
            raise PlanError(f"chain {chain.name!r}: {why}: {what}")

    def numeric_tensions(self) -> dict[str, float]:
        return {k: (0.0 if v == SLACK else float(v)) for k, v in self.tension.items()}

    def load_needs_known(self, chain_name: str) -> None:
        """A declared load is checked in the configuration: every joint of the chain must be known."""
        if chain_name in self.load:
            why = self.why_uncertain(chain_name, range(1, self.cfg.chain(chain_name).n_joints + 1))
            if why:
                raise PlanError(f"chain {chain_name!r}: the declared load cannot be checked: {why}")

    def check_still(self, chain_name: str) -> None:
        self.load_needs_known(chain_name)
        chain = self.cfg.chain(chain_name)
        why = check_after(self.cfg, chain, self.q_rad(chain_name), dict(self.tension), self.load.get(chain_name))
        if why:
            raise PlanError(why)

    def joint_moves(self, where: str, kind: str, chain: ChainConfig, moves: list[JointMove],
                    reach: dict[str, Any] | None = None) -> StepPlan:
        """A plan of joint moves, checked as the robot checks it when the goal starts: every other
        group holds, the declared load holds in every configuration on the way (in some order)."""
        teeth = list(self.teeth[chain.name])
        why = moves_hold_problem(chain, moves, self.tension)
        if why:
            raise PlanError(why)
        self.load_needs_known(chain.name)
        holding = {g.name for g in chain.groups if self.tension[g.name] != SLACK}
        order, over = choose_order(chain, teeth, moves, self.numeric_tensions(), holding, self.load.get(chain.name),
                                   self.cfg.safety.overload_safety_factor)
        if over is not None:
            raise PlanError(f"chain {chain.name!r}: {over.describe()}")
        for mv in order:
            self.teeth[chain.name][mv.joint - 1] = mv.to_tooth
        if not moves:
            self.check_still(chain.name)
        return StepPlan(where, kind, chain.name, tuple((m.joint, m.delta_teeth) for m in order),
                        uncertain_after=tuple(sorted(self.doubt[chain.name])), reach=reach or {})

    def on_chains(self, kind: str, goal: OnChains, one) -> StepPlan:
        """A step on several chains: ``one(sub_goal)`` → each chain's plan, gathered."""
        plans = [one(g) for g in goal.goals]
        return StepPlan(goal.where, kind, None, tuple(m for p in plans for m in p.moves),
                        chains={p.chain: p.as_dict() for p in plans})

    def not_locked_problem(self, chain: ChainConfig, joint: int, what: str) -> str | None:
        g = chain.group_of_joint(joint)
        return not_locked(chain.name, joint, g.name, slack=self.tension[g.name] == SLACK, moving=False, what=what)
