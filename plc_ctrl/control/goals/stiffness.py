"""``stiffness: {chain, tension_n, groups | joints}`` — program tendon groups' stiffness.

``tension_n`` is a number (N), a preset of the robot config (``stiffness_presets_n``), ``slack``
(the tendon released: its joints free and compliant, so uncertain from then on) or ``auto`` (per
group the least tension that holds the declared load in the configuration the chain is in, ×
``safety.overload_safety_factor``, at least the lock tension). A locked group changes tension
in TENSION mode along a jerk-limited ramp (its rings stay meshed); a slack group is locked again
at the new tension (its joints stay uncertain: they may have moved while compliant).

A locked ring also carries the shaft's torque (a shaft left wound up against its locked joints):
a group is not softened below the tension whose teeth hold what the shaft measures, × the safety
factor, or its ring would climb its flanks and be carried over onto another tooth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from plc_ctrl.config import ChainConfig, RobotConfig, TendonGroupConfig
from plc_ctrl.model.teeth import unit_hold_per_tension_mm

from plc_ctrl.config import RESERVED_TENSIONS

from ..dryrun import StepPlan
from ..lever import check_after, required_tensions_n
from ..locking import PENDING
from ..planner import PlanError
from ..tendons import TendonDriver
from .base import Executor
from .common import AUTO, KEEP_LOAD, SLACK, DeclaredLoad, LoadChange
from .reading import read_chain, read_load
from .registry import GoalKind, register


@dataclass(frozen=True)
class SetStiffness:
    """Program tendon groups' stiffness: a tension (N), ``slack`` (released: the joints free and
    compliant) or ``auto`` (the least tension that holds the declared load, × the safety factor,
    at least the lock tension). ``preset`` names the config preset a number came from."""

    KIND: ClassVar[str] = "stiffness"
    chain: str
    groups: tuple[str, ...]
    tension: float | str
    where: str = ""
    load: LoadChange = KEEP_LOAD
    preset: str | None = None


class StiffnessError(ValueError):
    pass


def read(s: Any, cfg: RobotConfig, where: str) -> SetStiffness:
    chain = read_chain(s, cfg)
    if s.has("groups") and s.has("joints"):
        s.fail("give groups or joints, not both")
    if s.has("groups"):
        names = s.sequence("groups")
        known = [g.name for g in chain.groups]
        for i, n in enumerate(names):
            if n not in known:
                s.fail(f"chain {chain.name!r} has no tendon group {n!r} (groups: {', '.join(known)})", f"groups[{i}]")
        groups = tuple(dict.fromkeys(names))
    elif s.has("joints"):
        joints = s.sequence("joints")
        picked = []
        for i, j in enumerate(joints):
            if isinstance(j, bool) or not isinstance(j, int) or not 1 <= j <= chain.n_joints:
                s.fail(f"must be a joint number in 1..{chain.n_joints}, got {j!r}", f"joints[{i}]")
            picked.append(chain.group_of_joint(j).name)  # a joint of a multi-joint group: its whole group
        groups = tuple(dict.fromkeys(picked))
    else:
        groups = tuple(g.name for g in chain.groups)
    if not groups:
        s.fail("must name at least one group or joint")
    raw = s.raw("tension_n")
    presets = dict(cfg.stiffness_presets_n)
    preset = None
    if isinstance(raw, str):
        if raw in presets:
            preset, tension = raw, presets[raw]
        elif raw in RESERVED_TENSIONS:
            tension = SLACK if raw == "slack" else AUTO
        else:
            words = ", ".join(list(presets) + list(RESERVED_TENSIONS))
            s.fail(f"must be a tension in N or one of {words}, got {raw!r}", "tension_n")
    else:
        tension = s.number("tension_n", lo=0, lo_open=True, hi=1000)
    return SetStiffness(chain.name, groups, tension, where, read_load(s, cfg, chain), preset)


def dry_run(dry: Any, goal: SetStiffness) -> StepPlan:
    chain = dry.cfg.chain(goal.chain)
    dry.load_needs_known(chain.name)
    try:
        targets = resolve_targets(dry.cfg, goal, dry.q_rad(chain.name), dry.load.get(chain.name))
    except StiffnessError as e:
        raise PlanError(f"chain {chain.name!r}: {e}") from None
    after = dict(dry.tension)
    after.update(targets)
    why = check_after(dry.cfg, chain, dry.q_rad(chain.name), after, dry.load.get(chain.name))
    if why:
        raise PlanError(why)
    durations = {n: round(change_duration_s(dry.cfg.group(n), dry.tension[n], t), 3) for n, t in targets.items()}
    for n, t in targets.items():
        if t == SLACK:
            for j in dry.cfg.group(n).joints:
                dry.doubt[chain.name].setdefault(j, f"group {n!r} made slack (compliant)")
        dry.tension[n] = t
    return StepPlan(goal.where, SetStiffness.KIND, chain.name, tension_n=dict(targets), duration_s=durations,
                    uncertain_after=tuple(sorted(dry.doubt[chain.name])))


def resolve_targets(cfg: RobotConfig, goal: SetStiffness, q_rad: np.ndarray,
                    load: DeclaredLoad | None) -> dict[str, float | str]:
    """Group → its new tension (N) or ``slack``; StiffnessError with one line when it cannot be."""
    chain = cfg.chain(goal.chain)
    groups = [_group(chain, n) for n in goal.groups]
    sf = cfg.safety.overload_safety_factor
    if goal.tension == SLACK:
        return {g.name: SLACK for g in groups}
    if goal.tension == AUTO:
        if load is None:
            raise StiffnessError("tension_n auto needs a declared load (load: {force_n, unit, offset_mm}) on "
                                 f"chain {chain.name!r}")
        need = required_tensions_n(chain, q_rad, groups, load, sf)
        out: dict[str, float | str] = {}
        for g in groups:
            if need[g.name] > g.max_tension_n:
                raise StiffnessError(f"tension_n auto: group {g.name!r} would need {need[g.name]:.1f} N to hold the "
                                     f"declared load (× {sf:g}), above its max_tension_n {g.max_tension_n:g} N")
            out[g.name] = math.ceil(max(need[g.name], g.lock_tension_min_n) * 100.0) / 100.0  # up: it must hold
        return out
    t = float(goal.tension)
    what = f"preset {goal.preset!r} ({t:g} N)" if goal.preset else f"{t:g} N"
    for g in groups:
        if t < g.engage_tension_n:
            raise StiffnessError(f"tension_n {what} is below group {g.name!r}'s engage_tension_n "
                                 f"{g.engage_tension_n:g} N (its rings would not mesh): use slack to release it")
        if t > g.max_tension_n:
            raise StiffnessError(f"tension_n {what} is above group {g.name!r}'s max_tension_n {g.max_tension_n:g} N")
    return {g.name: t for g in groups}


def _group(chain: ChainConfig, name: str) -> TendonGroupConfig:
    for g in chain.groups:
        if g.name == name:
            return g
    raise StiffnessError(f"chain {chain.name!r} has no tendon group {name!r}")


def change_duration_s(g: TendonGroupConfig, from_n: float | str, to: float | str) -> float:
    """How long a group's stiffness change ramps (the node settles within ~0.1–0.2 s more)."""
    drv = TendonDriver(g, target_tension_n=0.0)
    start = 0.0 if from_n == SLACK else float(from_n)
    if to == SLACK:
        drv.position_mm = drv.expected_position_mm(start)
        drv.start_release(0.0, None)
        return drv.ramp_duration_s()
    return drv.tension_ramp(start, float(to), 0.0).duration_s


def shaft_torque_problem(chain: ChainConfig, targets: dict[str, float | str], before: dict[str, float | str],
                         torque_nmm: float, safety_factor: float) -> str | None:
    """Why softening a locked group to its target would let the shaft's torque turn one of its rings
    (the torque × the safety factor above what its teeth hold at the target), or None. A group
    made slack, or not softened, is not checked (slack lets go anyway; more tension only helps)."""
    per_n = unit_hold_per_tension_mm(chain.units)
    for name, target in targets.items():
        was = before.get(name)
        if target == SLACK or was == SLACK or was is None or float(target) >= float(was):
            continue
        g = _group(chain, name)
        j = min(g.joints, key=lambda k: per_n[k - 1])  # the weakest ring of the group
        hold = per_n[j - 1] * float(target)
        if safety_factor * abs(torque_nmm) <= hold:
            continue
        need = safety_factor * abs(torque_nmm) / per_n[j - 1]
        return (f"group {name!r} at {float(target):g} N would hold {hold:.0f} N·mm on joint {j}; the shaft is "
                f"wound to {abs(torque_nmm):.0f} N·mm (× safety {safety_factor:g}): its ring would climb its "
                f"flanks and could slip a tooth; {min(need, g.max_tension_n):.1f} N would hold it")
    return None


class StiffnessExecutor(Executor):
    state = "STIFFNESS"

    def start(self, now_s: float) -> None:
        robot, g = self.robot, self.goal
        chain = robot.cfg.chain(g.chain)
        self.chain = chain
        q = np.array(robot.estimate.q_rad[chain.name])
        load = robot.declared_load.get(chain.name)
        why = robot.why_load_unchecked(chain)
        if why:  # auto, and the check of the change, both need the configuration
            self.refuse(why)
            return
        try:
            self.targets = resolve_targets(robot.cfg, g, q, load)
        except StiffnessError as e:
            self.refuse(f"chain {chain.name!r}: {e}")
            return
        before = robot.programmed_tensions_or_slack()
        after = dict(before)
        after.update(self.targets)
        why = check_after(robot.cfg, chain, q, after, load)
        if why:
            self.refuse(why)
            return
        why = shaft_torque_problem(chain, self.targets, before, robot.shaft_torque(chain),
                                   robot.cfg.safety.overload_safety_factor)
        if why:
            self.refuse(f"chain {chain.name!r}: {why}")
            return
        self.pending: dict[str, str] = {}  # group → "release" / "lock" / "retension"
        self.since_s = now_s
        self.journal_seq = 0
        durations = {}
        for name, target in self.targets.items():
            drv = robot.tendons[name]
            durations[name] = round(change_duration_s(drv.group, SLACK if drv.slack else drv.target_tension_n,
                                                      target), 3)
        slack_now = [n for n, t in self.targets.items() if t == SLACK and not robot.tendons[n].slack]
        if slack_now:  # on disk as uncertain before any tendon lets go
            for n in slack_now:
                grp = robot.cfg.group(n)
                robot.doubt(chain.name, grp.joints, f"group {n!r} made slack (compliant)", now_s)
            self.journal_seq = robot.journal("slack")
        self.started = False
        robot.event("goal_started", where=g.where, kind="stiffness", chain=chain.name, preset=g.preset,
                  tension_n={n: t for n, t in self.targets.items()}, duration_s=durations)

    def _begin(self, now_s: float) -> None:
        robot = self.robot
        for name, target in self.targets.items():
            drv = robot.tendons[name]
            grp = drv.group
            if target == SLACK:
                if not drv.slack:
                    robot.release_group(self.chain, grp, now_s)
                    drv.slack = True
                    self.pending[name] = "release"
                continue
            was_slack = drv.slack or any(robot.joints[(self.chain.name, j)].state != "LOCKED" for j in grp.joints)
            drv.target_tension_n = float(target)
            robot.lock_group(self.chain, grp, now_s)
            self.pending[name] = "lock" if was_slack else "retension"
        self.started = True
        self.since_s = now_s

    def tick(self, now_s: float) -> None:
        robot = self.robot
        if not self.started:
            if not robot.journal_durable(self.journal_seq):
                if now_s - self.since_s > robot.cfg.safety.journal_timeout_s:
                    robot.fault(f"chain {self.chain.name!r}: the journal did not confirm the slack group(s) within "
                              f"{robot.cfg.safety.journal_timeout_s:g} s: not releasing")
                return
            self._begin(now_s)
        sfty = robot.cfg.safety
        for name, how in list(self.pending.items()):
            grp = robot.cfg.group(name)
            drv = robot.tendons[name]
            if how == "release":
                if drv.ramp_done(now_s) and robot.tension(grp) < sfty.free_tension_n:
                    for j in grp.joints:
                        jm = robot.joints[(self.chain.name, j)]
                        if jm.state == "LOOSENING":  # type: ignore[attr-defined]
                            jm.freed()  # type: ignore[attr-defined]
                    del self.pending[name]
                elif now_s - self.since_s > drv.ramp_duration_s() + sfty.release_timeout_s:
                    robot.fault(f"chain {self.chain.name!r}: tendon {name!r} did not go slack "
                              f"(tension {robot.tension(grp):.1f} N ≥ {sfty.free_tension_n:g} N)")
                    return
                continue
            progress = robot.advance_lock(self.chain, grp, now_s, self.since_s)
            if progress == "locked":
                del self.pending[name]
                if how == "lock":
                    robot.commit_lock(self.chain, grp, now_s)
                else:
                    robot.event("stiffness_set", chain=self.chain.name, group=name, tension_n=round(robot.tension(grp), 2))
            elif progress not in PENDING:
                robot.fault(progress)
                return
        if not self.pending:
            robot.journal("stiffness")
            self.finish()

    def can_stop(self) -> bool:
        return not self.started  # once a tendon moves, the change is seen through

    def on_fault(self, now_s: float) -> None:
        """A fault mid-change: a group being relocked from slack was free until then (it is
        uncertain already); one being re-tensioned may have dropped below its engage tension
        under a load (the tendon watch says so if it did)."""
        for name, how in getattr(self, "pending", {}).items():
            if how == "lock":
                self.robot.doubt(self.chain.name, self.robot.cfg.group(name).joints,
                               f"fault while group {name!r} was relocking", now_s)

    def fields(self) -> dict:
        return {"chain": self.goal.chain, "tension_n": dict(getattr(self, "targets", {}))}


register(GoalKind(
    name=SetStiffness.KIND, goal=SetStiffness, read=read, dry_run=dry_run, executor=StiffnessExecutor, phases=(),
    plan_time_s=lambda goal, plan, move_times: max(plan.duration_s.values(), default=0.0),
    example=lambda cfg, chain: {"chain": chain.name, "tension_n": max(g.lock_tension_min_n for g in chain.groups)},
    rank=60, doc="program tendon groups' stiffness: N, a preset, slack or auto"))
