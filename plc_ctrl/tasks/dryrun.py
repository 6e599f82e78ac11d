"""The dry run: a task walked through before anything moves, with the checks the executors make.

Per chain it keeps what the controller will know when each step starts — the expected teeth,
which joints will be uncertain and why, each group's programmed tension (or slack), the declared
load — and applies every step with the same pure functions the goal executors call: the
sequential plan, the hold rule (invariant 9), the lever-model check of every configuration a
plan passes (and the order that passes it), the stiffness targets. Anything the robot would
refuse, the dry run refuses, naming the step.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from plc_ctrl.config import RobotConfig
from plc_ctrl.control.estimate import Estimate
from plc_ctrl.control.goals.kinds import (
    KEEP_LOAD,
    SLACK,
    DeclaredLoad,
    Locate,
    MoveJoint,
    OnChains,
    Reach,
    Reconfigure,
    RotateJoint,
    Screw,
    SetEstimate,
    SetStiffness,
    Wait,
)
from plc_ctrl.control.goals.screw import drive_limit_nmm, screw_problem
from plc_ctrl.control.goals.stiffness import StiffnessError, change_duration_s, check_after, resolve_targets
from plc_ctrl.control.overload import choose_order
from plc_ctrl.control.planner import JointMove, PlanError, moves_hold_problem, plan_reconfiguration
from plc_ctrl.control.goals.estimate_goals import locate_key, search_locate
from plc_ctrl.control.reach import plan_reach, reach_key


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

    def prepared(self, goal: Any) -> Any:
        """The goal with what the dry run computed for it attached (a reach's IK, a locate's
        search), so the robot need not compute it in a tick."""
        if isinstance(goal, OnChains):
            return replace(goal, goals=tuple(self.prepared(g) for g in goal.goals))
        extra = self._computed.pop(id(goal), None)
        return goal if extra is None else replace(goal, **extra)

    # -- the state each step sees ------------------------------------------------------------
    def _q_rad(self, chain: str) -> np.ndarray:
        return np.array(self.teeth[chain]) * self.cfg.chain(chain).tooth_rad

    def _why_uncertain(self, chain: str, joints) -> str | None:
        if chain in self.located:
            return None  # the locate step before may resolve them; the robot refuses at run time if not
        for j in sorted(joints):
            if j in self.doubt[chain]:
                return f"joint {j} will be uncertain ({self.doubt[chain][j]})"
        return None

    def _apply_load(self, goal: Any) -> None:
        load = getattr(goal, "load", KEEP_LOAD)
        if load is KEEP_LOAD:
            return
        chain = getattr(goal, "chain", None)
        if load is not None:
            self.load[load.chain] = load
        elif chain is None:
            self.load.clear()
        else:
            self.load.pop(chain, None)

    # -- one step -------------------------------------------------------------------------------
    def step(self, kind: str, goal: Any) -> StepPlan:
        """Apply one step; PlanError with one line (without the step's path) when refused."""
        self._apply_load(goal)
        if isinstance(goal, OnChains):
            plans = [self._moves(kind, g) for g in goal.goals]
            return StepPlan(goal.where, kind, None, tuple(m for p in plans for m in p.moves),
                            chains={p.chain: p.as_dict() for p in plans})
        if isinstance(goal, (Reconfigure, MoveJoint, RotateJoint, Reach)):
            return self._moves(kind, goal)
        if isinstance(goal, SetStiffness):
            return self._stiffness(kind, goal)
        if isinstance(goal, Screw):
            return self._screw(kind, goal)
        if isinstance(goal, SetEstimate):
            chain = self.cfg.chain(goal.chain)
            for j, q in enumerate(goal.q_rad, start=1):
                g = chain.group_of_joint(j)
                if q is not None and self.tension[g.name] == SLACK:
                    raise PlanError(f"chain {chain.name!r} joint {j} is not locked (group {g.name!r} is slack): lock "
                                    f"it before saying where it is")
            for j, q in enumerate(goal.q_rad, start=1):
                if q is not None:
                    self.teeth[goal.chain][j - 1] = int(round(q / self.cfg.chain(goal.chain).tooth_rad))
                    self.doubt[goal.chain].pop(j, None)
            return StepPlan(goal.where, kind, goal.chain, uncertain_after=tuple(sorted(self.doubt[goal.chain])))
        if isinstance(goal, Locate):
            chain = self.cfg.chain(goal.chain)
            for j in sorted(self.doubt[goal.chain]):
                g = chain.group_of_joint(j)
                if self.tension[g.name] == SLACK:
                    raise PlanError(f"chain {chain.name!r} joint {j} is not locked (group {g.name!r} is slack): a "
                                    f"compliant joint is on no tooth to find")
            if goal.chain not in self.located:  # (after a locate, what is known is known only at run time)
                known = np.array([np.nan if j in self.doubt[goal.chain] else q
                                  for j, q in enumerate(self._q_rad(goal.chain), start=1)])
                self._computed[id(goal)] = {"located": (locate_key(chain, known), search_locate(chain, goal, known))}
            self.located.add(goal.chain)
            return StepPlan(goal.where, kind, goal.chain)
        assert isinstance(goal, Wait)
        for name in sorted(self.load):  # a load declared for the wait must be held where the chain is
            self._check_still(name)
        return StepPlan(goal.where, kind)

    def _load_needs_known(self, chain_name: str) -> None:
        """A declared load is checked in the configuration: every joint of the chain must be known."""
        if chain_name in self.load:
            why = self._why_uncertain(chain_name, range(1, self.cfg.chain(chain_name).n_joints + 1))
            if why:
                raise PlanError(f"chain {chain_name!r}: the declared load cannot be checked: {why}")

    def _check_still(self, chain_name: str) -> None:
        self._load_needs_known(chain_name)
        chain = self.cfg.chain(chain_name)
        why = check_after(self.cfg, chain, self._q_rad(chain_name), dict(self.tension), self.load.get(chain_name))
        if why:
            raise PlanError(why)

    def _moves(self, kind: str, goal: Any) -> StepPlan:
        chain = self.cfg.chain(goal.chain)
        teeth = list(self.teeth[chain.name])
        if isinstance(goal, RotateJoint):
            group = chain.group_of_joint(goal.joint)
            if group.is_multi_joint:
                raise PlanError(f"chain {chain.name!r} joint {goal.joint} is in tendon group {group.name!r} with joints "
                                f"{list(group.joints)}: they free together, so it cannot be turned on its own")
            delta = int(round(goal.delta_rad / chain.tooth_rad))
            moves = [JointMove(chain.name, goal.joint, group.name, teeth[goal.joint - 1], delta, chain.teeth)] if delta else []
        else:
            needed = [goal.joint] if isinstance(goal, MoveJoint) else range(1, chain.n_joints + 1)
            why = self._why_uncertain(chain.name, needed)
            if why:
                what = "a Cartesian target needs every joint's angle" if isinstance(goal, Reach) else (
                    "an absolute target needs its angle (rotate_joint turns it relatively; set_estimate or "
                    "locate make it known)")
                raise PlanError(f"chain {chain.name!r}: {why}: {what}")
            target = list(teeth)
            if isinstance(goal, MoveJoint):
                target[goal.joint - 1] = int(round(goal.q_rad / chain.tooth_rad)) % chain.teeth
            elif isinstance(goal, Reach):
                load = self.load.get(chain.name)
                direction = None if load is None else load.force_n
                reach = plan_reach(chain, self._q_rad(chain.name), goal.target_mm, tolerance_mm=goal.tolerance_mm,
                                   cost=goal.cost, method=goal.method, direction=direction)
                self._computed[id(goal)] = {"planned": (reach_key(chain, teeth, direction), reach)}
                target = [int(round(q / chain.tooth_rad)) % chain.teeth for q in reach.q_rad]
            else:
                target = [int(round(q / chain.tooth_rad)) % chain.teeth for q in goal.q_rad]
            moves = plan_reconfiguration(chain, teeth, target)
        why = moves_hold_problem(chain, moves, self.tension)
        if why:
            raise PlanError(why)
        self._load_needs_known(chain.name)
        holding = {g.name for g in chain.groups if self.tension[g.name] != SLACK}
        numeric = {k: (0.0 if v == SLACK else float(v)) for k, v in self.tension.items()}
        order, over = choose_order(chain, teeth, moves, numeric, holding, self.load.get(chain.name),
                                   self.cfg.safety.overload_safety_factor)
        if over is not None:
            raise PlanError(f"chain {chain.name!r}: {over.describe()}")
        for mv in order:
            self.teeth[chain.name][mv.joint - 1] = mv.to_tooth
        if not moves:
            self._check_still(chain.name)
        return StepPlan(goal.where, kind, chain.name, tuple((m.joint, m.delta_teeth) for m in order),
                        uncertain_after=tuple(sorted(self.doubt[chain.name])),
                        reach=reach.as_dict() if isinstance(goal, Reach) else {})

    def _screw(self, kind: str, goal: Screw) -> StepPlan:
        """The screw's checks: the hold rule for its joint, and its reaction at the drive's cap on
        every locked joint. Where it relocks is known only at run time: the dry run keeps the
        joint's tooth (so later absolute steps on that joint are planned from there)."""
        chain = self.cfg.chain(goal.chain)
        group = chain.group_of_joint(goal.joint)
        probe = JointMove(chain.name, goal.joint, group.name, self.teeth[chain.name][goal.joint - 1], 1, chain.teeth)
        why = moves_hold_problem(chain, [probe], self.tension)
        if why:
            raise PlanError(why)
        known = np.array([j not in self.doubt[chain.name] or chain.name in self.located
                          for j in range(1, chain.n_joints + 1)])
        numeric = {k: (0.0 if v == SLACK else float(v)) for k, v in self.tension.items()}
        why = screw_problem(chain, goal, self._q_rad(chain.name), known, numeric, self.cfg.safety.overload_safety_factor)
        if why:
            raise PlanError(why)
        self._load_needs_known(chain.name)
        limit = drive_limit_nmm(chain, goal.seat_torque_nmm)
        return StepPlan(goal.where, kind, chain.name, uncertain_after=tuple(sorted(self.doubt[chain.name])),
                        screw={"joint": goal.joint, "direction": goal.direction, "max_turns": goal.max_turns,
                               "seat_torque_nmm": goal.seat_torque_nmm, "drive_limit_nmm": round(limit, 3),
                               "tooth_after": "known at run time"})

    def _stiffness(self, kind: str, goal: SetStiffness) -> StepPlan:
        chain = self.cfg.chain(goal.chain)
        self._load_needs_known(chain.name)
        try:
            targets = resolve_targets(self.cfg, goal, self._q_rad(chain.name), self.load.get(chain.name))
        except StiffnessError as e:
            raise PlanError(f"chain {chain.name!r}: {e}") from None
        after = dict(self.tension)
        after.update(targets)
        why = check_after(self.cfg, chain, self._q_rad(chain.name), after, self.load.get(chain.name))
        if why:
            raise PlanError(why)
        durations = {n: round(change_duration_s(self.cfg.group(n), self.tension[n], t), 3) for n, t in targets.items()}
        for n, t in targets.items():
            if t == SLACK:
                for j in self.cfg.group(n).joints:
                    self.doubt[chain.name].setdefault(j, f"group {n!r} made slack (compliant)")
            self.tension[n] = t
        return StepPlan(goal.where, kind, chain.name, tension_n=dict(targets), duration_s=durations,
                        uncertain_after=tuple(sorted(self.doubt[chain.name])))

