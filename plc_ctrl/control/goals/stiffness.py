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

import numpy as np

from plc_ctrl.config import ChainConfig, RobotConfig, TendonGroupConfig
from plc_ctrl.model.teeth import unit_hold_per_tension_mm

from ..locking import PENDING
from ..overload import first_overload, required_tensions_n
from ..tendons import TendonDriver
from .base import Executor
from .kinds import AUTO, SLACK, DeclaredLoad, SetStiffness


class StiffnessError(ValueError):
    pass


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


def check_after(cfg: RobotConfig, chain: ChainConfig, q_rad: np.ndarray, tensions: dict[str, float | str],
                load: DeclaredLoad | None) -> str | None:
    """Why the configuration would not hold the declared load with the tensions after the change
    (None: it holds); a slack group holds nothing and is not checked."""
    holding = np.array([tensions[chain.group_of_joint(j).name] != SLACK for j in range(1, chain.n_joints + 1)])
    numeric = {k: (0.0 if v == SLACK else float(v)) for k, v in tensions.items()}
    over = first_overload(chain, np.asarray(q_rad, float)[None, :], numeric, holding, load,
                          cfg.safety.overload_safety_factor)
    return None if over is None else f"chain {chain.name!r}: {over.describe()}"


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
        ctl, g = self.ctl, self.goal
        chain = ctl.cfg.chain(g.chain)
        self.chain = chain
        q = np.array(ctl.estimate.q_rad[chain.name])
        load = ctl.declared_load.get(chain.name)
        why = ctl.why_load_unchecked(chain)
        if why:  # auto, and the check of the change, both need the configuration
            self.refuse(why)
            return
        try:
            self.targets = resolve_targets(ctl.cfg, g, q, load)
        except StiffnessError as e:
            self.refuse(f"chain {chain.name!r}: {e}")
            return
        before = ctl.programmed_tensions_or_slack()
        after = dict(before)
        after.update(self.targets)
        why = check_after(ctl.cfg, chain, q, after, load)
        if why:
            self.refuse(why)
            return
        why = shaft_torque_problem(chain, self.targets, before, ctl.shaft_torque(chain),
                                   ctl.cfg.safety.overload_safety_factor)
        if why:
            self.refuse(f"chain {chain.name!r}: {why}")
            return
        self.pending: dict[str, str] = {}  # group → "release" / "lock" / "retension"
        self.since_s = now_s
        self.journal_seq = 0
        durations = {}
        for name, target in self.targets.items():
            drv = ctl.tendons[name]
            durations[name] = round(change_duration_s(drv.group, SLACK if drv.slack else drv.target_tension_n,
                                                      target), 3)
        slack_now = [n for n, t in self.targets.items() if t == SLACK and not ctl.tendons[n].slack]
        if slack_now:  # on disk as uncertain before any tendon lets go
            for n in slack_now:
                grp = ctl.cfg.group(n)
                ctl.doubt(chain.name, grp.joints, f"group {n!r} made slack (compliant)", now_s)
            self.journal_seq = ctl.journal("slack")
        self.started = False
        ctl.event("goal_started", where=g.where, kind="stiffness", chain=chain.name, preset=g.preset,
                  tension_n={n: t for n, t in self.targets.items()}, duration_s=durations)

    def _begin(self, now_s: float) -> None:
        ctl = self.ctl
        for name, target in self.targets.items():
            drv = ctl.tendons[name]
            grp = drv.group
            if target == SLACK:
                if not drv.slack:
                    ctl.release_group(self.chain, grp, now_s)
                    drv.slack = True
                    self.pending[name] = "release"
                continue
            was_slack = drv.slack or any(ctl.joints[(self.chain.name, j)].state != "LOCKED" for j in grp.joints)
            drv.target_tension_n = float(target)
            ctl.lock_group(self.chain, grp, now_s)
            self.pending[name] = "lock" if was_slack else "retension"
        self.started = True
        self.since_s = now_s

    def tick(self, now_s: float) -> None:
        ctl = self.ctl
        if not self.started:
            if not ctl.journal_durable(self.journal_seq):
                if now_s - self.since_s > ctl.cfg.safety.journal_timeout_s:
                    ctl.fault(f"chain {self.chain.name!r}: the journal did not confirm the slack group(s) within "
                              f"{ctl.cfg.safety.journal_timeout_s:g} s: not releasing")
                return
            self._begin(now_s)
        sfty = ctl.cfg.safety
        for name, how in list(self.pending.items()):
            grp = ctl.cfg.group(name)
            drv = ctl.tendons[name]
            if how == "release":
                if drv.ramp_done(now_s) and ctl.tension(grp) < sfty.free_tension_n:
                    for j in grp.joints:
                        jm = ctl.joints[(self.chain.name, j)]
                        if jm.state == "LOOSENING":  # type: ignore[attr-defined]
                            jm.freed()  # type: ignore[attr-defined]
                    del self.pending[name]
                elif now_s - self.since_s > drv.ramp_duration_s() + sfty.release_timeout_s:
                    ctl.fault(f"chain {self.chain.name!r}: tendon {name!r} did not go slack "
                              f"(tension {ctl.tension(grp):.1f} N ≥ {sfty.free_tension_n:g} N)")
                    return
                continue
            progress = ctl.advance_lock(self.chain, grp, now_s, self.since_s)
            if progress == "locked":
                del self.pending[name]
                if how == "lock":
                    ctl.commit_lock(self.chain, grp, now_s)
                else:
                    ctl.event("stiffness_set", chain=self.chain.name, group=name, tension_n=round(ctl.tension(grp), 2))
            elif progress not in PENDING:
                ctl.fault(progress)
                return
        if not self.pending:
            ctl.journal("stiffness")
            self.finish()

    def can_stop(self) -> bool:
        return not self.started  # once a tendon moves, the change is seen through

    def on_fault(self, now_s: float) -> None:
        """A fault mid-change: a group being relocked from slack was free until then (it is
        uncertain already); one being re-tensioned may have dropped below its engage tension
        under a load (the tendon watch says so if it did)."""
        for name, how in getattr(self, "pending", {}).items():
            if how == "lock":
                self.ctl.doubt(self.chain.name, self.ctl.cfg.group(name).joints,
                               f"fault while group {name!r} was relocking", now_s)

    def fields(self) -> dict:
        return {"chain": self.goal.chain, "tension_n": dict(getattr(self, "targets", {}))}

