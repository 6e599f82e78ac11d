"""The tendons' watch: the F_th lever model, detective, in every state.

 At a held actuator position a tendon whose rings are all meshed and unloaded pulls
``k (pos − slack)``; a measured tension above that means rings are lifted — a load tipping one
open (the loosening model: the tendon stretches) or a ring relocked tooth on tooth (it holds its
rings a tooth height apart). The excess, ``rise = T − k (pos − slack)``, gives each of the
group's joints' ring lift, ``2 rise / k_t`` (for a group of several joints the most any one of
them can have lifted), and the external opening moment, ``2 r T + k_rot theta``. Two status
samples in a row are needed for anything (one sample is a spike):

- ``ring_tipping`` (rise beyond ``safety.tipping_deadband_n``): the group does not count as
  locked for another joint's move until it relaxes; if a joint of its chain is free meanwhile,
  that is a fault (two joints free, the shaft could turn the wrong one);
- ``teeth_may_have_skipped`` (lift within its estimate's error of the tooth height, or beyond:
  the teeth may have let go, the joint can have turned): those joints become uncertain, moving
  or idle. The error is the load cell's tolerance (``tendons.tension_tolerance_n``) through
  ``2 / k_t``, plus ``LIFT_MODEL_ERROR`` of the tooth height;
- a locked group below its engage tension has lost its tendon (snapped?); one above its maximum
  is a fault.

The deadband must exceed what an error in ``slack_position_mm`` × ``stiffness_n_per_mm`` makes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from firmware_protocol import Mode
from plc_ctrl.config import ChainConfig, TendonGroupConfig
from plc_ctrl.model.stiffness import loosening_rotational_stiffness_nmm_per_rad, ring_lift_mm

from .lever import chain_geometry
from .tendons import TendonDriver, tension_tolerance_n

if TYPE_CHECKING:
    from .robot import Robot


# The lift model's own error at the tooth height, as a fraction of it: k_t is assumed (the paper
# gives no value), the fulcrum is a point on the ring's edge, the two legs equal, friction along
# the tendon's path keeps part of a distal rise from the load cell, and a climbing lift is read up
# to a status sample late. 5 % is a stated choice, not a measurement: a ring read at 95 % of its
# tooth height once turned 1.4° off its tooth unseen (an adversarial run).
LIFT_MODEL_ERROR = 0.05


def tension_rise_n(g: TendonGroupConfig, tension_n: float, position_mm: float) -> float:
    """How much more the tendon pulls than its meshed, unloaded rings explain at this position."""
    return tension_n - g.stiffness_n_per_mm * max(0.0, position_mm - g.slack_position_mm)


@dataclass
class _Watch:
    low: int = 0  # consecutive samples below the engage threshold
    high: int = 0  # consecutive samples above the maximum
    rising: int = 0  # consecutive samples with the rise beyond the deadband
    falling: int = 0  # consecutive samples with the tension that far below what the position explains
    settled: int = 0  # consecutive samples back within half the deadband
    skip: int = 0  # consecutive samples with a lift within its error of a tooth height, or more
    beyond: bool = False  # the last sample's lift is the tooth height or more
    tipping: bool = False
    skipped: bool = False  # teeth_may_have_skipped said for this episode
    rise_n: float = 0.0
    tare_n: float = 0.0  # the rise its rings locked with (up their flanks a little): zero for the watch
    tension_n: float = 0.0
    position_mm: float = 0.0
    off_track: int = 0  # consecutive samples with the actuator off its commanded position


@dataclass(frozen=True)
class _Consts:
    """Per group, what the per-sample arithmetic needs (a status frame must stay cheap)."""

    chain: ChainConfig
    leg_stiffness_n_per_mm: float  # one tendon leg: lift = 2 rise / k_t
    tooth_height_mm: float
    skip_lift_mm: float  # the tooth height less the lift model's own error (the load cell's comes on top)
    tracking_tolerance_mm: float


def _may_have_skipped(w: _Watch) -> bool:
    """Two samples within the estimate's error of the tooth height, or one at it or past it: a
    run may end, or the ring reseat a tooth away, before a second sample comes (a spike then costs
    a joint its certainty, never its truth)."""
    return w.skip >= 2 or (w.skip >= 1 and w.beyond)


def _skip_from_mm(k: _Consts, driver: TendonDriver) -> float:
    """The lift from which the teeth may have let go: the tooth height less the estimate's error
    (the model's, and the load cell's tolerance through lift = 2 rise / k_t)."""
    return k.skip_lift_mm - 2.0 * tension_tolerance_n(driver) / k.leg_stiffness_n_per_mm


class TendonWatch:
    def __init__(self, robot: "Robot"):
        self.robot = robot
        self._w = {g.name: _Watch() for g in robot.cfg.groups}
        cfg = robot.cfg
        lag_s = 1.0 / cfg.bus.status_rate_hz + 2.0 * cfg.period_s
        self._k: dict[str, _Consts] = {}
        for c in cfg.chains:
            geometry = chain_geometry(c)
            for g in c.groups:
                tooth_mm = min(c.units[j - 1].tooth_height_mm for j in g.joints)
                # how far a position-controlled actuator may be from its command: the configured
                # tolerance plus how far the command moves while a status sample travels
                self._k[g.name] = _Consts(c, geometry.tendon_stiffness_n_per_mm, tooth_mm,
                                          tooth_mm * (1.0 - LIFT_MODEL_ERROR),
                                          cfg.safety.tendon_tracking_tolerance_mm + g.max_speed_mm_s * lag_s)
        self._band_n = cfg.safety.tipping_deadband_n
        self.verified: set[str] = set()  # groups this controller has seen locked (committed, or found so)
        self._groups = [(c, g, self._w[g.name]) for c in cfg.chains for g in c.groups]

    def on_sample(self, g: TendonGroupConfig, tension_n: float, position_mm: float) -> None:
        w, k = self._w[g.name], self._k[g.name]
        w.low = w.low + 1 if tension_n < g.engage_tension_n else 0
        w.high = w.high + 1 if tension_n > g.max_tension_n else 0
        w.tension_n = tension_n
        w.position_mm = position_mm
        drv = self.robot.tendons[g.name]
        if drv.mode == Mode.POSITION and drv.position_mm is not None and not self.robot.holding:
            w.off_track = w.off_track + 1 if abs(position_mm - drv.position_mm) > k.tracking_tolerance_mm else 0
        else:
            w.off_track = 0
        w.rise_n = tension_rise_n(g, tension_n, position_mm) - w.tare_n
        w.rising = w.rising + 1 if w.rise_n > self._band_n else 0
        w.falling = w.falling + 1 if w.rise_n < -self._band_n else 0
        w.settled = w.settled + 1 if w.rise_n <= self._band_n / 2 else 0
        lift = 2.0 * w.rise_n / k.leg_stiffness_n_per_mm  # model.stiffness.ring_lift_mm, on a float
        skip_from = _skip_from_mm(k, drv)
        w.skip = w.skip + 1 if lift >= skip_from else 0
        w.beyond = lift >= k.tooth_height_mm

    def tracking_tolerance_mm(self, g: TendonGroupConfig) -> float:
        return self._k[g.name].tracking_tolerance_mm

    def lift_mm(self, g: TendonGroupConfig) -> float:
        return float(ring_lift_mm(chain_geometry(self._k[g.name].chain), self._w[g.name].rise_n))

    def tooth_height_mm(self, g: TendonGroupConfig) -> float:
        return self._k[g.name].tooth_height_mm

    def lift_error_mm(self, g: TendonGroupConfig) -> float:
        """How far the lift estimate may be off at the tooth height: the load cell's tolerance
        through 2 / k_t, and the model's own error."""
        k = self._k[g.name]
        return k.tooth_height_mm - _skip_from_mm(k, self.robot.tendons[g.name])

    def restart(self, g: TendonGroupConfig) -> None:
        """The group was released or re-locked: a tipping episode ends with it (and its tare)."""
        w = self._w[g.name]
        w.rising = w.settled = w.skip = 0
        w.tipping = w.skipped = False
        w.tare_n = 0.0

    def tare(self, g: TendonGroupConfig) -> float:
        """The group has just been verified locked with its rings a little up their flanks (less
        than half a tooth height: a pipe's wall holding a unit, say): what it reads now is its
        zero, so the watch sees what changes from here. Returns the tare (N)."""
        w = self._w[g.name]
        w.tare_n = max(0.0, w.tare_n + w.rise_n)
        w.rise_n = 0.0
        w.rising = w.skip = 0
        return w.tare_n

    def overloaded(self, g: TendonGroupConfig) -> bool:
        return self._w[g.name].tipping

    def _held(self, c: ChainConfig, g: TendonGroupConfig) -> bool:
        """Its rings are meant to be meshed (locked, not being released): then the tension its
        position does not explain is a lifted ring, whatever the mode (a TENSION-mode node backs
        off under a load, and the excess shows all the same)."""
        robot = self.robot
        drv = robot.tendons[g.name]
        return (g.name in self.verified and not drv.slack and drv.ramp_kind != "release"
                and all(robot.joints[(c.name, j)].state == "LOCKED" for j in g.joints))  # type: ignore[attr-defined]

    def estimate(self, c: ChainConfig, g: TendonGroupConfig) -> dict:
        """What the rise says: ring lift (mm) and opening moment (N·mm) of the group's joints."""
        w = self._w[g.name]
        geometry = chain_geometry(c)
        rise = max(w.rise_n, 0.0)
        theta = rise / (geometry.tendon_stiffness_n_per_mm * geometry.fulcrum_mm)
        held = w.tension_n - rise
        k_rot = float(loosening_rotational_stiffness_nmm_per_rad(geometry, held))
        return {"rise_n": round(rise, 2), "lift_mm": round(self.lift_mm(g), 3),
                "moment_nmm": round(2.0 * geometry.fulcrum_mm * held + k_rot * theta, 1),
                "tooth_height_mm": self.tooth_height_mm(g)}

    def observe(self, now_s: float) -> None:
        """What the tendons say, in every state (a fault holds the robot, the load goes on):
        rings tipping, teeth that may have skipped, rings no longer pressed (those joints become
        uncertain)."""
        robot = self.robot
        for c, g, w in self._groups:
            news = ((w.rising >= 2 and not w.tipping) or (_may_have_skipped(w) and not w.skipped)
                    or (w.tipping and w.settled >= 2) or w.low >= 2 or w.falling >= 2)
            if not news or not self._held(c, g):  # the common case: a few comparisons
                continue
            if w.low >= 2:  # below engage: its rings are not pressed together, its joints can turn
                robot.doubt(c.name, g.joints, f"tendon {g.name!r} fell below its engage tension "
                          f"({w.tension_n:.1f} N < {g.engage_tension_n:g} N): its rings let go", now_s)
            elif w.falling >= 2:  # the sensors disagree: a lifted ring would not show
                robot.doubt(c.name, g.joints, f"tendon {g.name!r} tension and position disagree "
                          f"({-w.rise_n:.1f} N less than its position explains): a lifted ring cannot be told", now_s)
            if w.rising >= 2 and not w.tipping:
                w.tipping = True
                robot.stats["overloads"] += 1
                robot.event("ring_tipping", level="warning", chain=c.name, group=g.name, joints=list(g.joints),
                          tension_n=round(w.tension_n, 2), **self.estimate(c, g))
            if _may_have_skipped(w) and not w.skipped:
                w.skipped = True
                est = dict(self.estimate(c, g), lift_error_mm=round(self.lift_error_mm(g), 3))
                reason = (f"teeth may have skipped: {_lift_against_tooth(est)} "
                          f"(opening moment ~{est['moment_nmm']:g} N·mm)")
                robot.event("teeth_may_have_skipped", level="warning", chain=c.name, group=g.name,
                          joints=list(g.joints), **est)
                robot.doubt(c.name, g.joints, reason, now_s)
            if w.tipping and w.settled >= 2:
                w.tipping = w.skipped = False
                robot.event("ring_tipping_cleared", chain=c.name, group=g.name, tension_n=round(w.tension_n, 2))

    def check(self, now_s: float) -> bool:
        """The faults (while the robot runs): False when one latched."""
        robot = self.robot
        for c, g, w in self._groups:
            if not (w.high >= 2 or w.off_track >= 2 or w.low >= 2 or w.tipping or w.falling >= 2):
                continue  # the common case: a few comparisons
            if w.high >= 2:
                robot.fault(f"chain {c.name!r} group {g.name!r}: tension {w.tension_n:.1f} N above "
                          f"max_tension_n {g.max_tension_n:g} N")
                return False
            if w.off_track >= 2:
                drv = robot.tendons[g.name]
                robot.doubt(c.name, g.joints, f"tendon {g.name!r} actuator did not follow its command", now_s)
                robot.fault(f"chain {c.name!r} tendon {g.name!r}: actuator at {w.position_mm:.2f} mm, commanded "
                          f"{drv.position_mm:.2f} mm (beyond {self.tracking_tolerance_mm(g):.2f} mm): "
                          f"a stuck actuator?")
                return False
            if not self._held(c, g):
                continue
            if w.low >= 2:
                robot.fault(f"chain {c.name!r} group {g.name!r}: lost tension while locked "
                          f"({w.tension_n:.1f} N < engage {g.engage_tension_n:g} N): tendon snapped? "
                          f"joints {list(g.joints)} may be free")
                return False
            if w.falling >= 2:
                robot.fault(f"chain {c.name!r} tendon {g.name!r}: it reads {w.tension_n:.1f} N, {-w.rise_n:.1f} N less "
                          f"than its position ({w.position_mm:.2f} mm) explains: a load cell or position sensor is "
                          f"off (calibration?), and a ring lifted by a load could not be seen")
                return False
            mover = robot.mover_on(c.name)
            if w.tipping and mover is not None and not mover.stops_on_tipping():
                robot.fault(f"chain {c.name!r} group {g.name!r}: ring tipping while joint {mover.move.joint} is "
                          f"free (tension {w.tension_n:.1f} N, {w.rise_n:.1f} N more than its position explains)")
                return False
        return True


def _lift_against_tooth(est: dict) -> str:
    """The lift said against the tooth height: beyond it, or within the estimate's error of it."""
    lift, tooth = est["lift_mm"], est["tooth_height_mm"]
    if lift >= tooth:
        return f"ring lift up to {lift:g} mm ≥ tooth height {tooth:g} mm"
    return (f"ring lift up to {lift:g} mm, within its estimate's error ({est['lift_error_mm']:g} mm) "
            f"of the tooth height {tooth:g} mm")
