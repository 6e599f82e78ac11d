"""One joint move of a sequential reconfiguration: release → rotate → lock → verify.

- RELEASE: every other group of the chain must hold (measured and programmed at or above its lock
  tension, not tipping); the move is journaled ``in_motion`` and, where a journal is kept, the
  tendon is released only once that record is durable; then the tendon ramps to its released
  position until the measured tension is below ``safety.free_tension_n``.
- ROTATE: the shaft turns the joint to its planned tooth (the shortest multiple of a tooth from
  where it was locked) while the joint is dead reckoned from the *measured* shaft.
- Dead reckoning counts the shaft's far end, which turns with the free joint: the measured motor
  angle less the shaft's wind-up, ``τ / k_shaft`` (its measured torque over its torsional
  stiffness), from the moment the tendon begins to let go. A shaft left wound against the locked
  chain (a stall, a relock camming its ring, a screw) unwinds through the joint as its ring lets go,
  the motor still: counting the motor alone would miss that turn, and one of more than half a tooth
  would relock the joint on a neighbouring tooth while claiming the planned one. The turn aims at
  the planned tooth from where the joint is then.
- LOCK: the group is pulled back, in TENSION mode, to the tension it had before the move.
- VERIFY: the actuator holds where the tension was reached and two fresh status samples confirm
  the lock, and the rings meshed (``locking.py``: a ring tooth on tooth is seated first); the
  estimate snaps to its tooth, which must be the planned one; the joint leaves ``in_motion`` and
  the step is committed (journaled).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from plc_ctrl.config import ChainConfig, TendonGroupConfig

from .locking import PENDING
from .planner import JointMove
from .trajectory import AxisLimits, Move

if TYPE_CHECKING:
    from .robot import Robot


def shaft_limits(chain: ChainConfig) -> AxisLimits:
    s = chain.shaft
    return AxisLimits(s.max_speed_rad_s, s.max_accel_rad_s2, s.max_jerk_rad_s3)


@dataclass
class JointMover:
    """Runs one :class:`JointMove`; ``kind`` is the goal's state whose phases it enters
    (RECONFIGURE, REACH, TURN), or None when several chains move at once."""

    robot: "Robot"
    move: JointMove
    kind: str | None
    phase: str = ""
    phase_start_s: float = 0.0
    journal_seq: int = 0
    released: bool = False  # the tendon has started to let go: the joint may turn from here on
    shaft_move: Move | None = None
    shaft_start_rad: float = 0.0
    shaft_target_rad: float = 0.0
    joint_start_rad: float = 0.0
    release_joint_rad: float = 0.0  # the joint's estimate, the shaft's angle and torque as the tendon began to let go
    release_shaft_rad: float = 0.0
    release_torque_nmm: float = 0.0
    torque_reliance_rad: float = 0.0  # how much of the count rested on the torque reading, as last counted
    torque_trusted: bool = True  # False once the reading claimed more unwinding than the shaft can hold
    turned_shaft_rad: float | None = None  # the measured shaft angle when the turn ended
    done: bool = False

    @property
    def chain(self) -> ChainConfig:
        return self.robot.cfg.chain(self.move.chain)

    @property
    def group(self) -> TendonGroupConfig:
        return self.chain.group_of_joint(self.move.joint)

    def stops_on_tipping(self) -> bool:
        """This move itself ends the drive when another group's ring tips (a screw does: the
        tipping is its reaction); otherwise a ring tipping while this joint is free is a fault."""
        return False

    def wound_since_release_rad(self) -> float:
        """How much the shaft's wind-up (measured torque / torsional stiffness) grew since the ring
        began to let go; 0 once the torque reading has been found wrong (the motor alone counts)."""
        if not self.torque_trusted:
            return 0.0
        chain = self.chain
        return (self.robot.shaft_torque(chain) - self.release_torque_nmm) / chain.shaft.torsional_stiffness_nmm_per_rad

    def blocked_by(self) -> str | None:
        """Why this move may not start now (another group of the chain does not hold), or None."""
        chain, group = self.chain, self.group
        for other in chain.groups:
            if other.name == group.name:
                continue
            why = self.robot.why_group_not_holding(chain, other)
            if why:
                return f"chain {chain.name!r}: cannot move joint {self.move.joint}: {why}"
        return None

    def _enter(self, phase: str, now_s: float) -> None:
        self.phase = phase
        self.phase_start_s = now_s
        if self.kind is not None:  # (None: one of several chains moving at once)
            self.robot.enter_phase(self.kind, phase)

    def begin(self, now_s: float) -> None:
        robot, mv = self.robot, self.move
        robot.estimate.in_motion.add((mv.chain, mv.joint))
        self.journal_seq = robot.journal("move_begins")
        self._enter("RELEASE", now_s)

    def tick(self, now_s: float) -> None:
        getattr(self, f"_tick_{self.phase.lower()}")(now_s)

    def on_fault(self, now_s: float) -> None:
        """A fault mid-move: once the tendon has begun to let go, the joint may have turned unseen.
        Its dead-reckoned angle stays as the guess."""
        if not self.released:
            return
        mv = self.move
        reason = f"fault during its move ({self.phase.lower()} phase): its angle is dead-reckoned up to the fault"
        self.robot.doubt(mv.chain, self.group.joints, reason, now_s)

    # -- phases --------------------------------------------------------------------------------
    def _tick_release(self, now_s: float) -> None:
        robot, mv, group, chain = self.robot, self.move, self.group, self.chain
        sfty = robot.cfg.safety
        if not self.released:
            if not robot.journal_durable(self.journal_seq):
                if now_s - self.phase_start_s > sfty.journal_timeout_s:
                    robot.fault(f"chain {chain.name!r} joint {mv.joint}: the journal did not confirm the move within "
                              f"{sfty.journal_timeout_s:g} s ({robot.journal_problem() or 'no answer'}): not releasing")
                return
            self.released = True
            self.phase_start_s = now_s
            self.release_joint_rad = robot.estimate.q_rad[chain.name][mv.joint - 1]
            self.release_shaft_rad = robot.shaft_angle(chain)
            self.release_torque_nmm = robot.shaft_torque(chain)
            robot.release_group(chain, group, now_s)
            robot.event("joint_release", chain=chain.name, joint=mv.joint, group=group.name, state="LOOSENING",
                      delta_teeth=mv.delta_teeth)
        self._count_far_end()  # a wound shaft turns the joint as its ring lets go
        drv = robot.tendons[group.name]
        elapsed = now_s - self.phase_start_s
        if drv.ramp_done(now_s) and robot.tension(group) < sfty.free_tension_n:
            for j in group.joints:
                jm = robot.joints[(chain.name, j)]
                if jm.state == "LOOSENING":  # type: ignore[attr-defined]
                    jm.freed()  # type: ignore[attr-defined]
            self._start_rotation(now_s)
        elif elapsed > drv.ramp_duration_s() + sfty.release_timeout_s:
            robot.fault(f"chain {chain.name!r} joint {mv.joint}: tendon {group.name!r} did not release "
                      f"(tension {robot.tension(group):.1f} N ≥ {sfty.free_tension_n:g} N)")

    def _start_rotation(self, now_s: float) -> None:
        robot, mv, chain = self.robot, self.move, self.chain
        self.shaft_start_rad = robot.shaft_angle(chain)
        self.joint_start_rad = robot.estimate.q_rad[chain.name][mv.joint - 1]
        # to the planned tooth from where the joint is now (the shaft's wind-up may have turned it) —
        # unless the torque reading says it unwound more than the shaft can hold: then the reading
        # is wrong, and turning on it would drive the joint off its plan
        unwound_rad = -self.wound_since_release_rad()
        if abs(unwound_rad) > self._storable_wind_up_rad():
            robot.doubt(chain.name, [mv.joint], f"the shaft's torque reading says it unwound {math.degrees(abs(unwound_rad)):.1f}° "
                      f"as the ring let go, more than the shaft can hold ({math.degrees(self._storable_wind_up_rad()):.1f}°)", now_s)
            unwound_rad = 0.0
            self.torque_trusted = False
            self._count_far_end()
        self.shaft_target_rad = self.shaft_start_rad + mv.delta_rad - unwound_rad
        # the commanded shaft may differ from the measured one by the tracking error: start from
        # the measured angle (after a clear, too), so the command never jumps
        robot.shaft_cmd_rad[chain.name] = self.shaft_start_rad
        self.shaft_move = Move(self.shaft_start_rad, self.shaft_target_rad, shaft_limits(chain), now_s)
        robot.joints[(chain.name, mv.joint)].rotate()  # type: ignore[attr-defined]
        self._enter("ROTATE", now_s)
        robot.event("joint_rotate", chain=chain.name, joint=mv.joint, state="ROTATING",
                  delta_deg=round(math.degrees(mv.delta_rad), 6))

    def _tick_rotate(self, now_s: float) -> None:
        robot, mv, chain = self.robot, self.move, self.chain
        assert self.shaft_move is not None
        robot.shaft_cmd_rad[chain.name] = self.shaft_move.position_at(now_s)
        measured = robot.shaft_angle(chain)
        self._dead_reckon()
        settled = self.shaft_move.done(now_s) and robot.last_shaft_sent.get(chain.name) == self.shaft_target_rad
        if settled and abs(measured - self.shaft_target_rad) <= chain.shaft.position_tolerance_rad:
            group = self.group
            self.turned_shaft_rad = measured
            robot.lock_group(chain, group, now_s)
            self._enter("LOCK", now_s)
            robot.event("joint_lock", chain=chain.name, joint=mv.joint, state="LOCKING")
        elif now_s - self.phase_start_s > self.shaft_move.duration_s + robot.cfg.safety.rotate_timeout_s:
            robot.fault(f"chain {chain.name!r} joint {mv.joint}: shaft did not reach "
                      f"{math.degrees(self.shaft_target_rad):.2f}° (at {math.degrees(measured):.2f}°)")

    def _storable_wind_up_rad(self) -> float:
        """The most the shaft can have been wound: its motor's torque limit (beyond it the motor gives,
        and its angle shows it) and the joint's friction, over its stiffness, and the motor's tolerance."""
        s = self.chain.shaft
        return (s.torque_limit_nmm + s.friction_nmm) / s.torsional_stiffness_nmm_per_rad + s.position_tolerance_rad

    def _count_far_end(self) -> None:
        """From the moment its ring begins to let go until it meshes, the joint turns with the shaft's
        far end: whatever turns it (the motor, the shaft unwinding, a hand, a load) shows in the
        measured shaft angle and torque."""
        robot, mv, chain = self.robot, self.move, self.chain
        wound_rad = self.wound_since_release_rad()
        robot.estimate.q_rad[chain.name][mv.joint - 1] = (self.release_joint_rad + (robot.shaft_angle(chain) - self.release_shaft_rad)
                                                         - wound_rad)
        self.torque_reliance_rad = abs(wound_rad)

    def _dead_reckon(self) -> None:
        self._count_far_end()

    def _check_still_after_turn(self, now_s: float) -> None:
        """The motor holds while the ring relocks: if it moved, something turned the joint then."""
        if self.turned_shaft_rad is None:
            return
        moved = abs(self.robot.shaft_angle(self.chain) - self.turned_shaft_rad)
        if moved > self.chain.shaft.position_tolerance_rad:
            self.robot.doubt(self.move.chain, [self.move.joint],
                           f"turned while its ring relocked (the shaft moved {math.degrees(moved):.1f}° after the "
                           f"turn ended)", now_s)

    def _check_count_on_tooth(self, now_s: float) -> None:
        """The ring has meshed, so the joint sits on a tooth. Its count is doubted when, as last
        counted, it rested on the torque reading for a quarter tooth or more (the shaft unwound or
        wound that much since the ring let go: each N·mm of torque error is 1 / torsional_stiffness
        rad of angle error), or when it is a quarter tooth or more off the tooth the ring meshed on
        (the shaft's readings do not describe the joint).

        With the turn never aimed on more unwinding than the shaft can hold (``_storable_wind_up_rad``),
        a reading error that passes both checks lands the joint off its plan by at most twice that:
        it cams back onto the planned tooth, or (beyond the capture window) onto a neighbour with the
        count a quarter tooth or more off it. Only a shaft that holds 3/8 of a tooth or more (none of
        the shipped robots: 4.3-9.7°) leaves a claim resting on the reading being right."""
        robot, mv, chain = self.robot, self.move, self.chain
        quarter = 0.25 * chain.tooth_rad
        wound_rad = self.torque_reliance_rad  # from the sample the count last used (not this tick's)
        off_rad = robot.estimate.off_tooth_rad(chain.name, mv.joint)
        if wound_rad >= quarter:
            robot.doubt(chain.name, [mv.joint], f"its count rests on the shaft's torque reading for "
                      f"{math.degrees(wound_rad):.1f}° (the shaft's wind-up changed by "
                      f"{wound_rad * chain.shaft.torsional_stiffness_nmm_per_rad:.0f} N·mm since its ring let go)", now_s)
        elif off_rad >= quarter:
            robot.doubt(chain.name, [mv.joint], f"its count was {math.degrees(off_rad):.1f}° off its tooth when its "
                      f"ring meshed (shaft torque {robot.shaft_torque(chain):.0f} N·mm): the shaft's angle or torque "
                      f"reading is off", now_s)

    def _tick_lock(self, now_s: float) -> None:
        self._dead_reckon()
        progress = self.robot.advance_lock(self.chain, self.group, now_s, self.phase_start_s)
        if progress in ("settling", "seating"):
            self._enter("VERIFY", now_s)
        elif progress != "locking":
            self.robot.fault(f"joint {self.move.joint}: {progress}")

    def _tick_verify(self, now_s: float) -> None:
        robot, mv, chain, group = self.robot, self.move, self.chain, self.group
        progress = robot.advance_lock(chain, group, now_s, self.phase_start_s)
        if progress in PENDING:
            return
        if progress != "locked":
            robot.fault(f"joint {mv.joint}: {progress}")
            return
        self._check_still_after_turn(now_s)
        self._check_count_on_tooth(now_s)
        teeth = robot.commit_lock(chain, group, now_s)
        self.done = True
        if teeth[mv.joint] != mv.to_tooth:
            robot.doubt(chain.name, [mv.joint], f"relocked at tooth {teeth[mv.joint]}, planned {mv.to_tooth}", now_s)
            robot.fault(f"chain {chain.name!r} joint {mv.joint}: relocked at tooth {teeth[mv.joint]} "
                      f"({teeth[mv.joint] * 360 / chain.teeth:g}°), expected tooth {mv.to_tooth}")
