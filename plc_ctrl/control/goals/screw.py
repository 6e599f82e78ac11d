"""``screw`` (state SCREW): drive a joint through the shaft until the screw on it seats.

Phases RELEASE → DRIVE → LOCK → VERIFY, a joint move's (``moves.JointMover``) but for the turn:

- DRIVE: the shaft runs towards ``max_turns`` in TORQUE_LIMITED mode, its torque capped just
  above the seat torque (``drive_limit_nmm``: ``1.05 × seat + 2 N·mm`` rounded down to the frame's
  whole N·mm, never above the shaft's configured ``torque_limit_nmm``; the node's own limit parameter is not touched, and the cap ends
  with the drive). Tighten: seated once the measured torque has held at the seat torque for
  ``SEATED_FOR_S`` (success, not a stall); failed when ``max_turns`` pass without. Loosen: done
  after ``max_turns``; stuck (failed) when the torque holds at the seat torque. The joint is dead
  reckoned from the measured shaft angle less the shaft's wind-up, ``Δτ / k_shaft``.
- If another group's ring tips meanwhile (the screw's reaction climbing its teeth, seen by the
  tendon watch), the drive stops at once and the goal fails; those joints are the watch's to doubt.
- The drive ends with the shaft eased down to its friction torque, so the relocked chain is not
  left wound up; then the ring relocks on the nearest tooth (a ring perched tooth on tooth is
  seated backing off the screw), and the estimate follows.

Refused before anything moves when a group that must hold is soft or slack, or when the screw's
reaction at the drive's cap would slip a locked joint (``overload.screw_slip``, with the worst
case wherever an uncertain joint lies between).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from plc_ctrl.config import ChainConfig

from ..dryrun import StepPlan
from ..lever import screw_slip
from ..locking import SEAT_SPEED_FRACTION
from ..moves import JointMover, shaft_limits
from ..planner import JointMove, PlanError, moves_hold_problem
from ..states import SCREW_PHASES
from ..trajectory import AxisLimits, Move
from .base import Executor
from .common import KEEP_LOAD, LoadChange, goal_kind
from .reading import read_chain, read_load
from .registry import GoalKind, register

MAX_SCREW_TURNS = 50.0
SEATED_FOR_S = 0.2  # the torque must hold at the seat this long: a bump in the thread is not a seat
RELAX_TIMEOUT_S = 1.0
ALIGN_STEP_RAD = 0.002  # per tick, once the align move is done
MAX_LEAD_RAD = 0.4  # a shaft node refuses a streamed setpoint that jumps 0.5 rad


@dataclass(frozen=True)
class Screw:
    """Drive a joint through the shaft, torque-limited, until a screw on it seats
    (``tighten``: a positive joint turn drives it in) or ``max_turns`` pass; then relock it on the
    nearest tooth. ``loosen`` backs it out ``max_turns`` (stuck at the seat torque: failed)."""

    KIND: ClassVar[str] = "screw"
    chain: str
    joint: int
    direction: str  # tighten | loosen
    max_turns: float
    seat_torque_nmm: float
    where: str = ""
    load: LoadChange = KEEP_LOAD

    @property
    def sign(self) -> int:
        return 1 if self.direction == "tighten" else -1


def read(s: Any, cfg: Any, where: str) -> Screw:
    chain = read_chain(s, cfg)
    joint = s.integer("joint", lo=1, hi=chain.n_joints)
    direction = s.choice("direction", ("tighten", "loosen"), what="direction")
    turns = s.number("max_turns", lo=0, lo_open=True, hi=MAX_SCREW_TURNS)
    seat = s.number("seat_torque_nmm", lo=0, lo_open=True, hi=100_000)
    shaft = chain.shaft
    if seat > shaft.torque_limit_nmm:
        s.fail(f"{seat:g} N·mm is above the shaft torque_limit_nmm of chain {chain.name!r} ({shaft.torque_limit_nmm:g}): "
               f"the drive never exceeds its configured limit", "seat_torque_nmm")
    if seat <= 2.0 * shaft.friction_nmm:
        s.fail(f"{seat:g} N·mm is within twice the shaft's friction ({shaft.friction_nmm:g} N·mm): a joint turning "
               f"stiffly would read as seated", "seat_torque_nmm")
    return Screw(chain.name, joint, direction, turns, seat, where, read_load(s, cfg, chain))


def dry_run(dry: Any, goal: Screw) -> StepPlan:
    """The screw's checks: the hold rule for its joint, and its reaction at the drive's cap on
    every locked joint. Where it relocks is known only at run time: the dry run keeps the
    joint's tooth (so later absolute steps on that joint are planned from there)."""
    chain = dry.cfg.chain(goal.chain)
    group = chain.group_of_joint(goal.joint)
    probe = JointMove(chain.name, goal.joint, group.name, dry.teeth[chain.name][goal.joint - 1], 1, chain.teeth)
    why = moves_hold_problem(chain, [probe], dry.tension)
    if why:
        raise PlanError(why)
    known = np.array([j not in dry.doubt[chain.name] or chain.name in dry.located
                      for j in range(1, chain.n_joints + 1)])
    why = screw_problem(chain, goal, dry.q_rad(chain.name), known, dry.numeric_tensions(),
                        dry.cfg.safety.overload_safety_factor)
    if why:
        raise PlanError(why)
    dry.load_needs_known(chain.name)
    limit = drive_limit_nmm(chain, goal.seat_torque_nmm)
    return StepPlan(goal.where, Screw.KIND, chain.name, uncertain_after=tuple(sorted(dry.doubt[chain.name])),
                    screw={"joint": goal.joint, "direction": goal.direction, "max_turns": goal.max_turns,
                           "seat_torque_nmm": goal.seat_torque_nmm, "drive_limit_nmm": round(limit, 3),
                           "tooth_after": "known at run time"})


def drive_limit_nmm(chain: ChainConfig, seat_torque_nmm: float) -> float:
    """The drive's torque cap: just above the seat torque, never above the configured limit; in
    whole N·mm, the ShaftSetpoint's resolution (rounded down: the cap is a promise)."""
    return float(math.floor(min(1.05 * seat_torque_nmm + 2.0, chain.shaft.torque_limit_nmm)))


def relax_torque_nmm(chain: ChainConfig) -> float:
    """What the shaft is eased down to before the relock: its friction (the joint stays put)."""
    return max(1.0, chain.shaft.friction_nmm)


def screw_problem(chain: ChainConfig, goal: Screw, q_rad, known, tensions_n: dict[str, float],
                  safety_factor: float) -> str | None:
    """Why this screw may not be driven from this state (the shared check of executor and dry run)."""
    group = chain.group_of_joint(goal.joint)
    if group.is_multi_joint:
        return (f"chain {chain.name!r} joint {goal.joint} is in tendon group {group.name!r} with joints "
                f"{list(group.joints)}: they free together, so it cannot be driven on its own")
    why = screw_slip(chain, q_rad, known, tensions_n, goal.joint, drive_limit_nmm(chain, goal.seat_torque_nmm),
                     safety_factor)
    return f"chain {chain.name!r}: {why}" if why else None


class ScrewMover(JointMover):
    """One screw drive: a joint move whose turn is a torque-limited drive."""

    goal: Screw
    limit_nmm: float = 0.0
    torque_start_nmm: float = 0.0
    seated_since_s: float | None = None
    seated: bool = False
    stuck: bool = False
    slipped: str | None = None  # which group's ring tipped
    torque_reached_nmm: float = 0.0
    relaxing_since_s: float | None = None
    align_move: Move | None = None
    relock_rad: float = 0.0
    result_error: str | None = None
    turns_driven: float | None = None  # fixed when the drive stops (the relock may wrap the angle)

    def stops_on_tipping(self) -> bool:
        return self.phase == "DRIVE"

    def _k(self) -> float:
        return self.chain.shaft.torsional_stiffness_nmm_per_rad

    def _joint_now(self) -> float:
        robot, chain = self.robot, self.chain
        wound = (robot.shaft_torque(chain) - self.torque_start_nmm) / self._k()
        return self.joint_start_rad + (robot.shaft_angle(chain) - self.shaft_start_rad) - wound

    def turns(self) -> float:
        if self.turns_driven is not None:
            return self.turns_driven
        return self.goal.sign * (self.robot.estimate.q_rad[self.chain.name][self.move.joint - 1]
                                 - self.joint_start_rad) / (2.0 * math.pi)

    def _start_rotation(self, now_s: float) -> None:
        robot, chain, goal = self.robot, self.chain, self.goal
        self.shaft_start_rad = robot.shaft_angle(chain)
        self.torque_start_nmm = robot.shaft_torque(chain)
        self.joint_start_rad = robot.estimate.q_rad[chain.name][goal.joint - 1]
        target = self.shaft_start_rad + goal.sign * goal.max_turns * 2.0 * math.pi
        robot.shaft_cmd_rad[chain.name] = self.shaft_start_rad
        self.shaft_move = Move(self.shaft_start_rad, target, shaft_limits(chain), now_s)
        self.shaft_target_rad = target
        self.limit_nmm = drive_limit_nmm(chain, goal.seat_torque_nmm)
        robot.shaft_torque_limit_nmm[chain.name] = self.limit_nmm
        robot.joints[(chain.name, goal.joint)].rotate()  # type: ignore[attr-defined]
        self._enter("DRIVE", now_s)
        robot.event("screw_drive", chain=chain.name, joint=goal.joint, state="ROTATING", direction=goal.direction,
                  max_turns=goal.max_turns, seat_torque_nmm=goal.seat_torque_nmm, drive_limit_nmm=self.limit_nmm)

    def _tick_drive(self, now_s: float) -> None:
        robot, chain, goal = self.robot, self.chain, self.goal
        assert self.shaft_move is not None
        robot.estimate.q_rad[chain.name][goal.joint - 1] = self._joint_now()
        torque = goal.sign * robot.shaft_torque(chain)
        self.torque_reached_nmm = max(self.torque_reached_nmm, torque)
        if self.relaxing_since_s is not None:
            self._tick_relax(now_s)
            return
        tipping = [g.name for g in chain.groups if g.name != self.group.name and robot.watch.overloaded(g)]
        if tipping:
            self.slipped = tipping[0]
            self.result_error = (f"chain {chain.name!r}: the screw's reaction lifted the teeth of group "
                                 f"{tipping[0]!r} at {abs(robot.shaft_torque(chain)):.0f} N·mm: drive stopped")
            robot.event("screw_reaction_slip", level="warning", chain=chain.name, joint=goal.joint,
                      group=tipping[0], torque_nmm=round(robot.shaft_torque(chain), 1))
            self._begin_relax(now_s)
            return
        at_seat = torque >= goal.seat_torque_nmm
        self.seated_since_s = (self.seated_since_s if self.seated_since_s is not None else now_s) if at_seat else None
        if self.seated_since_s is not None and now_s - self.seated_since_s >= SEATED_FOR_S:
            if goal.direction == "tighten":
                self.seated = True
                robot.event("screw_seated", chain=chain.name, joint=goal.joint, torque_nmm=round(torque, 1),
                          turns=round(self.turns(), 3))
            else:
                self.stuck = True
                self.result_error = (f"chain {chain.name!r} joint {goal.joint}: the screw is stuck: the torque held at "
                                     f"{torque:.0f} N·mm after {self.turns():.2f} of {goal.max_turns:g} turns")
            self._begin_relax(now_s)
            return
        measured = robot.shaft_angle(chain)
        # the command leads the motor by no more than the wind-up the cap allows (and a margin):
        # held back by the screw, the motor stays close to it, and stopping is no jump
        lead = min(MAX_LEAD_RAD, self.limit_nmm / self._k() + 0.1)
        cmd = min(max(self.shaft_move.position_at(now_s), measured - lead), measured + lead)
        robot.shaft_cmd_rad[chain.name] = cmd
        settled = self.shaft_move.done(now_s) and cmd == self.shaft_target_rad
        if settled and abs(measured - self.shaft_target_rad) <= chain.shaft.position_tolerance_rad:
            if goal.direction == "tighten":
                self.result_error = (f"chain {chain.name!r} joint {goal.joint}: not seated after {goal.max_turns:g} "
                                     f"turns (torque reached {self.torque_reached_nmm:.0f} N·mm of "
                                     f"{goal.seat_torque_nmm:g})")
            self._begin_relax(now_s)
        elif (now_s - self.phase_start_s > self.shaft_move.duration_s + robot.cfg.safety.rotate_timeout_s
              and self.seated_since_s is None and abs(robot.shaft_torque(chain)) < 0.9 * self.limit_nmm):
            robot.fault(f"chain {chain.name!r} joint {goal.joint}: the screw drive did not end: shaft at "
                      f"{math.degrees(measured):.1f}°, torque {robot.shaft_torque(chain):.0f} N·mm")

    def _begin_relax(self, now_s: float) -> None:
        """Stop where the shaft is and ease its torque down (the screw's thread holds it)."""
        robot, chain = self.robot, self.chain
        self.turns_driven = self.turns()
        robot.shaft_cmd_rad[chain.name] = robot.shaft_angle(chain)
        robot.shaft_torque_limit_nmm[chain.name] = relax_torque_nmm(chain)
        self.relaxing_since_s = now_s

    def _tick_relax(self, now_s: float) -> None:
        robot, chain = self.robot, self.chain
        if self.align_move is not None:
            self._tick_align(now_s)
            return
        eased = abs(robot.shaft_torque(chain)) <= 1.1 * relax_torque_nmm(chain) + 2.0
        if not eased and now_s - (self.relaxing_since_s or now_s) < RELAX_TIMEOUT_S:
            return
        self._begin_align(now_s)

    def relock_tooth_rad(self) -> float:
        """The nearest tooth — but a seated screw, or one whose reaction lifted other teeth, relocks
        at or behind where the drive stopped: turning it on would load the screw (and them) again."""
        tooth = self.chain.tooth_rad
        q = self.robot.estimate.q_rad[self.chain.name][self.move.joint - 1]
        if self.seated or self.slipped:  # (counted from the tooth it was locked at)
            progress = self.goal.sign * (q - self.release_joint_rad) / tooth
            return self.release_joint_rad + self.goal.sign * math.floor(progress + 1e-6) * tooth
        return round(q / tooth) * tooth

    def _begin_align(self, now_s: float) -> None:
        """Turn the joint onto its relock tooth with the shaft (the ring then cams onto it with the
        shaft relaxed, instead of winding it up by as much as half a tooth)."""
        robot, chain = self.robot, self.chain
        q = robot.estimate.q_rad[chain.name][self.move.joint - 1]
        self.relock_rad = self.relock_tooth_rad()
        start = robot.shaft_angle(chain)
        s = chain.shaft
        limits = AxisLimits(SEAT_SPEED_FRACTION * s.max_speed_rad_s, s.max_accel_rad_s2, s.max_jerk_rad_s3)
        robot.shaft_torque_limit_nmm[chain.name] = self.limit_nmm
        robot.shaft_cmd_rad[chain.name] = start
        self.align_move = Move(start, start + (self.relock_rad - q), limits, now_s)
        robot.event("screw_align", chain=chain.name, joint=self.move.joint,
                  to_deg=round(math.degrees(self.relock_rad) % 360.0, 6), turn_deg=round(math.degrees(self.relock_rad - q), 3))

    def _tick_align(self, now_s: float) -> None:
        robot, chain = self.robot, self.chain
        assert self.align_move is not None
        q = robot.estimate.q_rad[chain.name][self.move.joint - 1]
        there = abs(q - self.relock_rad) <= chain.shaft.position_tolerance_rad
        if not self.align_move.done(now_s):
            robot.shaft_cmd_rad[chain.name] = self.align_move.position_at(now_s)
        elif not there:  # the joint lags the motor by its friction's wind-up: close the rest on the estimate
            step = max(-ALIGN_STEP_RAD, min(ALIGN_STEP_RAD, self.relock_rad - q))
            robot.shaft_cmd_rad[chain.name] = robot.shaft_cmd_rad[chain.name] + step
        late = now_s - self.align_move.start_s > self.align_move.duration_s + RELAX_TIMEOUT_S
        if (self.align_move.done(now_s) and there) or late:  # (late: the ring cams the rest, the estimate follows)
            self._end_drive(now_s)

    def _end_drive(self, now_s: float) -> None:
        robot, chain, goal = self.robot, self.chain, self.goal
        robot.shaft_torque_limit_nmm.pop(chain.name, None)
        delta = int(round((self.relock_rad - self.release_joint_rad) / chain.tooth_rad))
        self.move = dataclasses.replace(self.move, delta_teeth=delta)  # the relock's tooth
        self.turned_shaft_rad = robot.shaft_angle(chain)
        robot.shaft_cmd_rad[chain.name] = self.turned_shaft_rad
        if goal.sign < 0 or self.seated or self.slipped:  # a perched ring is seated backing off the screw
            robot.locking.seat_direction[self.group.name] = -goal.sign
        robot.lock_group(chain, self.group, now_s)
        self._enter("LOCK", now_s)
        robot.event("joint_lock", chain=chain.name, joint=goal.joint, state="LOCKING")

    def _check_still_after_turn(self, now_s: float) -> None:
        """Nothing to doubt: the joint is dead reckoned through the shaft's wind-up, so a ring
        camming it onto its tooth (or anything else turning it) is seen in the estimate."""

    def _dead_reckon(self) -> None:
        self.robot.estimate.q_rad[self.chain.name][self.move.joint - 1] = self._joint_now()

    def on_fault(self, now_s: float) -> None:
        self.robot.shaft_torque_limit_nmm.pop(self.chain.name, None)
        self.robot.locking.seat_direction.pop(self.group.name, None)
        super().on_fault(now_s)


class ScrewExecutor(Executor):
    state = "SCREW"

    def start(self, now_s: float) -> None:
        robot, goal = self.robot, self.goal
        chain = robot.cfg.chain(goal.chain)
        self.chain = chain
        group = chain.group_of_joint(goal.joint)
        est = robot.estimate
        move = JointMove(chain.name, goal.joint, group.name, est.tooth(chain.name, goal.joint), 0, chain.teeth)
        known = np.array([est.known(chain.name, j) for j in range(1, chain.n_joints + 1)])
        why = (robot.why_moves_refused(chain, [dataclasses.replace(move, delta_teeth=1)])
               or screw_problem(chain, goal, est.q_rad[chain.name], known, robot.programmed_tensions(),
                                robot.cfg.safety.overload_safety_factor))
        if why:
            self.refuse(why)
            return
        if est.known(chain.name, goal.joint):
            self.needed[chain.name] = {goal.joint}
        self.mover: ScrewMover | None = ScrewMover(robot, move, self.state)
        self.mover.goal = goal
        self.mover.joint_start_rad = est.q_rad[chain.name][goal.joint - 1]
        self.done_mover: ScrewMover | None = None
        robot.event("goal_started", where=goal.where, kind=goal_kind(goal), chain=chain.name, joint=goal.joint,
                  direction=goal.direction, max_turns=goal.max_turns, seat_torque_nmm=goal.seat_torque_nmm,
                  drive_limit_nmm=drive_limit_nmm(chain, goal.seat_torque_nmm))
        self._started = False

    def tick(self, now_s: float) -> None:
        mover = self.mover
        assert mover is not None
        if not self._started:
            blocked = mover.blocked_by()
            if blocked:
                self.robot.fault(blocked)
                return
            self._started = True
            mover.begin(now_s)
        mover.tick(now_s)
        if mover.done:
            self.robot.locking.seat_direction.pop(mover.group.name, None)
            self.done_mover, self.mover = mover, None
            if mover.result_error:
                self.fail(mover.result_error)
            else:
                self.finish()

    def movers(self) -> list[JointMover]:
        m = getattr(self, "mover", None)
        return [m] if m is not None and self._started else []

    def can_stop(self) -> bool:
        return not self.movers()

    def on_fault(self, now_s: float) -> None:
        for m in self.movers():
            m.on_fault(now_s)

    def fields(self) -> dict[str, Any]:
        goal = self.goal
        m = getattr(self, "done_mover", None) or getattr(self, "mover", None)
        out: dict[str, Any] = {"chain": goal.chain, "joint": goal.joint, "direction": goal.direction}
        if m is not None and getattr(self, "_started", False):
            out.update(turns=round(m.turns(), 3), torque_reached_nmm=round(m.torque_reached_nmm, 1),
                       seated=m.seated, drive_limit_nmm=m.limit_nmm)
            if m.slipped:
                out["slipped_group"] = m.slipped
        return out


def _example(cfg: Any, chain: ChainConfig) -> dict:
    seat = min(chain.shaft.torque_limit_nmm, max(4.0 * chain.shaft.friction_nmm, 10.0))
    return {"chain": chain.name, "joint": chain.n_joints, "direction": "tighten", "max_turns": 1,
            "seat_torque_nmm": seat}


register(GoalKind(
    name=Screw.KIND, goal=Screw, read=read, dry_run=dry_run, executor=ScrewExecutor, phases=tuple(SCREW_PHASES),
    plan_time_s=lambda goal, plan, move_times: None,  # (a screw seats when it seats)
    example=_example, rank=50, doc="drive a joint through the shaft, torque-limited, until its screw seats"))
