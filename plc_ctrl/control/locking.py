"""How a lock completes: ramp → hold → verify the rings meshed → (seat a ring tooth on tooth).

Every lock — a joint move's relock, a start-up lock, a stiffness change — goes through
:class:`Locking`, one tick at a time (``advance``):

- ``locking``: the TENSION-mode ramp to the programmed tension runs;
- ``settling``: reached; the actuator holds where it stands, two fresh status samples must agree;
- then the mesh is verified from the tendon's position at that tension: meshed rings put the
  actuator at ``slack + T/k``. About a tooth height short per ring: a ring sits tooth on tooth
  (its joints become uncertain). Shorter than all its rings could explain: the position and the
  tension disagree (a stuck actuator, a lying load cell) — a fault;
- ``seating``: a ring tooth on tooth is pressed, not meshed, so it turns with the shaft: when it
  is the one joint of its group and every other group of its chain holds, the shaft turns it
  slowly, the tension held, until the ring drops into a gap (the actuator pulls in by a tooth
  height) — within a few degrees, since the capture window is most of half a tooth;
- ``locked``; or a one-line reason to fault.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from firmware_protocol import Mode
from plc_ctrl.config import ChainConfig, TendonGroupConfig

from . import safety
from .tendons import tension_tolerance_n
from .trajectory import AxisLimits, Move

if TYPE_CHECKING:
    from .robot import Robot

PENDING = ("locking", "settling", "seating")
SEAT_TURN_TEETH = 0.55  # how far a seat may turn: past the next gap whichever side the ring sits
SEAT_SPEED_FRACTION = 0.25  # of the shaft's speed: the ring must drop in, not skip across


@dataclass
class _Seat:
    joint: int
    move: Move
    shaft_start_rad: float
    joint_start_rad: float
    dropped: int = 0  # consecutive samples with the ring meshed


class Locking:
    def __init__(self, robot: "Robot"):
        self.robot = robot
        self._seats: dict[str, _Seat] = {}
        self.seat_direction: dict[str, int] = {}  # group → which way a seat turns (default +1)

    def advance(self, chain: ChainConfig, g: TendonGroupConfig, now_s: float, since_s: float) -> str:
        """One tick of a lock begun with ``lock_group`` at ``since_s``."""
        robot = self.robot
        drv, mon = robot.tendons[g.name], robot.nodes[g.node_id]
        t = robot.tension(g)
        if g.name in self._seats:
            return self._advance_seat(chain, g, now_s)
        if drv.ramp_kind == "lock":
            if drv.ramp_done(now_s) and drv.lock_reached(t):
                pos = robot.tendon_position(g)
                drv.hold(pos if pos is not None else drv.expected_position_mm(t))
                drv.settle_from = mon.samples
                return "settling"
            if now_s - since_s > drv.ramp_duration_s() + robot.cfg.safety.lock_timeout_s:
                return (f"chain {chain.name!r}: tendon {g.name!r} did not reach {drv.target_tension_n:g} N "
                        f"(tension {t:.1f} N)")
            return "locking"
        if mon.samples - drv.settle_from < 2:
            return "settling"
        floor = min(g.lock_tension_min_n, drv.target_tension_n - 3.0 * tension_tolerance_n(drv))
        if t < floor:
            return (f"chain {chain.name!r}: tendon {g.name!r} did not hold its lock (tension {t:.1f} N, "
                    f"{drv.target_tension_n:g} N programmed)")
        return self._verify(chain, g, now_s)

    def short_mm(self, g: TendonGroupConfig) -> float | None:
        """How far the actuator sits short of where meshed rings put it at the measured tension."""
        pos = self.robot.tendon_position(g)
        return None if pos is None else self.robot.tendons[g.name].expected_position_mm(self.robot.tension(g)) - pos

    def _verify(self, chain: ChainConfig, g: TendonGroupConfig, now_s: float) -> str:
        robot = self.robot
        short = self.short_mm(g)
        if short is None:
            return "locked"
        t = robot.tension(g)
        h = robot.watch.tooth_height_mm(g)
        limit_mm = len(g.joints) * h + robot.cfg.safety.tendon_tracking_tolerance_mm
        if short > limit_mm:
            robot.doubt(chain.name, g.joints, f"tendon {g.name!r} position and tension disagree", now_s)
            return (f"chain {chain.name!r} tendon {g.name!r}: it reads {t:.1f} N, which meshed rings give at "
                    f"{robot.tendons[g.name].expected_position_mm(t):.2f} mm, {short:.2f} mm further than the "
                    f"actuator is: more than its rings' tooth height explains ({limit_mm:.2f} mm): a stuck "
                    f"actuator or a lying load cell?")
        # rings a little up their flanks (a pipe's wall holding their units): locked. A group of
        # several joints short by less than one tooth height cannot have a ring perched tooth on tooth
        accept_mm = h if g.is_multi_joint else 0.5 * h
        if short <= accept_mm:
            if short > 0.0:
                tare = robot.watch.tare(g)
                if tare > 0.0:
                    robot.event("relock_on_flanks", chain=chain.name, group=g.name, short_mm=round(short, 3),
                              tare_n=round(tare, 2))
            return "locked"
        robot.doubt(chain.name, g.joints, f"relocked tooth on tooth: tendon {g.name!r} {short:.2f} mm short of its "
                  f"meshed position at {t:.1f} N", now_s)
        robot.event("relock_tooth_on_tooth", level="warning", chain=chain.name, group=g.name, joints=list(g.joints),
                  short_mm=round(short, 3), tension_n=round(t, 2))
        why = self._why_not_seatable(chain, g)
        if why:
            robot.event("seat_not_possible", level="warning", chain=chain.name, group=g.name, why=why)
            return "locked"  # pressed but not meshed: the watch sees it lifted, and it holds no move
        self._start_seat(chain, g, now_s)
        return "seating"

    def _why_not_seatable(self, chain: ChainConfig, g: TendonGroupConfig) -> str | None:
        if g.is_multi_joint:
            return f"group {g.name!r} serves joints {list(g.joints)}: they cannot be turned one at a time"
        for other in chain.groups:
            if other.name != g.name:
                why = self.robot.why_group_not_holding(chain, other)
                if why:
                    return why
        return None

    def _start_seat(self, chain: ChainConfig, g: TendonGroupConfig, now_s: float) -> None:
        robot = self.robot
        j = g.joints[0]
        drv = robot.tendons[g.name]
        drv.mode, drv.tension_n = Mode.TENSION, drv.target_tension_n  # keep it pressed while it turns
        drv.position_mm = safety.max_tendon_position_mm(g)
        jm = robot.joints[(chain.name, j)]
        if jm.state == "LOCKING":  # type: ignore[attr-defined]
            jm.seat()  # type: ignore[attr-defined]
        s = chain.shaft
        limits = AxisLimits(SEAT_SPEED_FRACTION * s.max_speed_rad_s, s.max_accel_rad_s2, s.max_jerk_rad_s3)
        start = robot.shaft_angle(chain)
        robot.shaft_cmd_rad[chain.name] = start
        direction = self.seat_direction.get(g.name, 1)  # a screw's ring is seated backing off the screw
        move = Move(start, start + direction * SEAT_TURN_TEETH * chain.tooth_rad, limits, now_s)
        self._seats[g.name] = _Seat(j, move, start, robot.estimate.q_rad[chain.name][j - 1])
        robot.event("seating", chain=chain.name, joint=j, group=g.name, state="ROTATING")

    def _advance_seat(self, chain: ChainConfig, g: TendonGroupConfig, now_s: float) -> str:
        robot = self.robot
        seat = self._seats[g.name]
        measured = robot.shaft_angle(chain)
        robot.estimate.q_rad[chain.name][seat.joint - 1] = seat.joint_start_rad + (measured - seat.shaft_start_rad)
        short = self.short_mm(g)
        seat.dropped = seat.dropped + 1 if short is not None and short <= 0.5 * robot.watch.tooth_height_mm(g) else 0
        if seat.dropped >= 2:  # the ring is in a gap: stop, and lock again (the tendon is a tooth longer)
            del self._seats[g.name]
            robot.shaft_cmd_rad[chain.name] = measured
            robot.joints[(chain.name, seat.joint)].lock()  # type: ignore[attr-defined]
            robot.tendons[g.name].start_lock(now_s, robot.tension(g))
            robot.event("seated", chain=chain.name, joint=seat.joint,
                      turned_deg=round(math.degrees(measured - seat.shaft_start_rad), 3))
            return "locking"
        robot.shaft_cmd_rad[chain.name] = seat.move.position_at(now_s)
        if seat.move.done(now_s) and now_s - seat.move.start_s > seat.move.duration_s + 0.5:
            del self._seats[g.name]
            return (f"chain {chain.name!r} joint {seat.joint}: its ring did not seat within "
                    f"{SEAT_TURN_TEETH:g} of a tooth ({math.degrees(measured - seat.shaft_start_rad):.1f}° turned)")
        return "seating"

    def seating(self, chain: str) -> bool:
        """A ring of this chain is being seated (the shaft turns it against its pressed teeth)."""
        return any(self.robot.cfg.chain_of_group(g).name == chain for g in self._seats)

    def drop(self) -> None:
        """A fault: any seat in progress ends where it is (its joint is uncertain already)."""
        self._seats.clear()
