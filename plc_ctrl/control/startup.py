"""Start-up (and after a clear): every tendon that is not locked is locked, before IDLE.

Every group below its lock tension is locked again at its programmed tension. Joints that could
have moved meanwhile become uncertain: a group found below its engage tension (free), an estimate
off its teeth (a fault or clear mid-move). Such a joint, when it is the only one free in its chain,
is first turned to the tooth nearest its guess (``aligning_at_start``), so the rings mesh instead
of sitting tooth on tooth. A group with an uncertain joint is locked at least at its
``lock_tension_min_n`` (``lock_firmer_at_start``): a ring off its tooth cams home only against what
the shaft holds.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

from plc_ctrl.config import ChainConfig, TendonGroupConfig

from .locking import PENDING
from .moves import shaft_limits
from .trajectory import Move

if TYPE_CHECKING:
    from .robot import Robot


class Startup:
    def __init__(self, robot: "Robot"):
        self.robot = robot
        self.cfg = robot.cfg
        self._prepare: dict[str, tuple[ChainConfig, TendonGroupConfig]] = {}
        self._align: dict[str, tuple[TendonGroupConfig, Any, float, float]] = {}
        self._phase_start_s = 0.0

    def start(self, now_s: float) -> None:
        """Every group below its lock tension is locked again at its programmed tension. Joints
        that could have moved meanwhile become uncertain: a group found below its engage
        tension (free), an estimate off its teeth (a fault or clear mid-move). Such a joint, when
        it is the only one free in its chain, is first turned to the tooth nearest its guess, so
        the rings mesh instead of sitting tooth on tooth."""
        self._prepare = {}
        self._align: dict[str, tuple[TendonGroupConfig, Any, float, float]] = {}
        for c in self.cfg.chains:
            unlocked = [g for g in c.groups if self.robot.tension(g) < g.lock_tension_min_n]
            for g in c.groups:
                tension = self.robot.tension(g)
                if g not in unlocked:
                    off = [j for j in g.joints if self.robot.estimate.off_tooth_rad(c.name, j) > 1e-6]
                    if off:  # locked, so on some tooth; which one, the estimate cannot say
                        self.robot.doubt(c.name, off, "found locked at start-up with an angle off its teeth: its tooth "
                                   "is a guess", now_s)
                    if off or any(self.robot.joints[(c.name, j)].state != "LOCKED" for j in g.joints):  # type: ignore[attr-defined]
                        self.robot.commit_lock(c, g, now_s)  # (e.g. a fault struck before the release took hold)
                    self.robot.watch.verified.add(g.name)
                    continue
                if tension < g.engage_tension_n:
                    self.robot.doubt(c.name, g.joints, f"found free at start-up (tendon at {tension:.1f} N): it could have "
                               f"moved", now_s)
                for j in g.joints:
                    jm = self.robot.joints[(c.name, j)]
                    if jm.state in ("LOCKED", "LOOSENING", "LOCKING"):  # type: ignore[attr-defined]
                        jm.found_free()  # type: ignore[attr-defined]
                    if self.robot.estimate.off_tooth_rad(c.name, j) > 1e-6:
                        self.robot.doubt(c.name, [j], "locked at start-up from an angle off its teeth (a fault or clear "
                                   "mid-move?): its angle is dead-reckoned", now_s)
                drv = self.robot.tendons[g.name]
                if (not drv.slack and drv.target_tension_n < g.lock_tension_min_n
                        and any(not self.robot.estimate.known(c.name, j) for j in g.joints)):
                    # a ring that may sit off its tooth cams home only against what the shaft holds:
                    # locked soft it can hang on its flanks, chattering at engage, never settling
                    self.robot.event("lock_firmer_at_start", level="warning", chain=c.name, group=g.name,
                               programmed_n=drv.target_tension_n, tension_n=g.lock_tension_min_n)
                    drv.target_tension_n = g.lock_tension_min_n
                self.robot.event("locking_at_start", chain=c.name, group=g.name, tension_n=tension)
                j = g.joints[0]
                others_hold = all(self.robot.why_group_not_holding(c, o) is None for o in c.groups if o.name != g.name)
                if (len(unlocked) == 1 and others_hold and not g.is_multi_joint
                        and tension < self.cfg.safety.free_tension_n and self.robot.estimate.off_tooth_rad(c.name, j) > 1e-6):
                    self._start_align(c, g, now_s)
                else:
                    self.robot.lock_group(c, g, now_s)
                    self._prepare[g.name] = (c, g)
        self._phase_start_s = now_s

    def _start_align(self, c: ChainConfig, g: TendonGroupConfig, now_s: float) -> None:
        j = g.joints[0]
        q = self.robot.estimate.q_rad[c.name][j - 1]
        d = round(q / c.tooth_rad) * c.tooth_rad - q
        start = self.robot.shaft_angle(c)
        self.robot.shaft_cmd_rad[c.name] = start
        jm = self.robot.joints[(c.name, j)]
        if jm.state == "FREE":  # type: ignore[attr-defined]  # (still ROTATING if a fault struck mid-turn)
            jm.rotate()  # type: ignore[attr-defined]
        self._align[c.name] = (g, Move(start, start + d, shaft_limits(c), now_s), start, q)
        self.robot.event("aligning_at_start", chain=c.name, joint=j, delta_deg=round(math.degrees(d), 4))

    def _tick_align(self, now_s: float) -> bool:
        """Advance the start-up alignments; False when one faulted."""
        for name, (g, mv, start, q0) in list(self._align.items()):
            c = self.cfg.chain(name)
            self.robot.shaft_cmd_rad[name] = mv.position_at(now_s)
            measured = self.robot.shaft_angle(c)
            self.robot.estimate.q_rad[name][g.joints[0] - 1] = q0 + (measured - start)
            settled = mv.done(now_s) and self.robot.last_shaft_sent.get(name) == mv.target
            if settled and abs(measured - mv.target) <= c.shaft.position_tolerance_rad:
                del self._align[name]
                self.robot.lock_group(c, g, now_s)
                self._prepare[g.name] = (c, g)
            elif now_s - self._phase_start_s > mv.duration_s + self.cfg.safety.rotate_timeout_s:
                self.robot.fault(f"chain {name!r} joint {g.joints[0]}: shaft did not reach the nearest tooth at start-up "
                           f"(at {math.degrees(measured):.2f}°)")
                return False
        return True

    def done(self, now_s: float) -> bool:
        if not self._tick_align(now_s):
            return False
        for name, (c, g) in list(self._prepare.items()):
            progress = self.robot.advance_lock(c, g, now_s, self._phase_start_s)
            if progress == "locked":
                del self._prepare[name]
                self.robot.commit_lock(c, g, now_s)
            elif progress not in PENDING:
                self.robot.fault(f"did not lock at start-up: {progress}")
                return False
        return not self._prepare and not self._align
