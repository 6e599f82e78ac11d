"""The F_th lever model in the controller: the tendons' watch (detective) and the checks of
declared loads (predictive).

Detective. At a held actuator position a tendon whose rings are all meshed and unloaded pulls
``k (pos − slack)``; a measured tension above that means rings are lifted — a load tipping one
open (the loosening model: the tendon stretches) or a ring relocked tooth on tooth (it holds its
rings a tooth height apart). The excess, ``rise = T − k (pos − slack)``, gives each of the
group's joints' ring lift, ``2 rise / k_t`` (for a group of several joints the most any one of
them can have lifted), and the external opening moment, ``2 r T + k_rot theta``. Two status
samples in a row are needed for anything (one sample is a spike):

- ``ring_tipping`` (rise beyond ``safety.tipping_deadband_n``): the group does not count as
  locked for another joint's move until it relaxes; if a joint of its chain is free meanwhile,
  that is a fault (two joints free, the shaft could turn the wrong one);
- ``teeth_may_have_skipped`` (lift ≥ the tooth height: the teeth let go, the joint can have
  turned): those joints become uncertain, moving or idle;
- a locked group below its engage tension has lost its tendon (snapped?); one above its maximum
  is a fault.

The deadband must exceed what an error in ``slack_position_mm`` × ``stiffness_n_per_mm`` makes.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from firmware_protocol import Mode
from plc_ctrl.config import ChainConfig, TendonGroupConfig
from plc_ctrl.model.stiffness import load_moments_nmm, loosening_rotational_stiffness_nmm_per_rad, ring_lift_mm

from .goals.kinds import DeclaredLoad
from .planner import JointMove

if TYPE_CHECKING:
    from .controller import Controller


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
    skip: int = 0  # consecutive samples with a lift of a tooth height or more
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
    tracking_tolerance_mm: float


class TendonWatch:
    def __init__(self, ctl: "Controller"):
        self.ctl = ctl
        self._w = {g.name: _Watch() for g in ctl.cfg.groups}
        cfg = ctl.cfg
        lag_s = 1.0 / cfg.bus.status_rate_hz + 2.0 * cfg.period_s
        self._k: dict[str, _Consts] = {}
        for c in cfg.chains:
            geometry = _geometry(c)
            for g in c.groups:
                # how far a position-controlled actuator may be from its command: the configured
                # tolerance plus how far the command moves while a status sample travels
                self._k[g.name] = _Consts(c, geometry.tendon_stiffness_n_per_mm,
                                          min(c.units[j - 1].tooth_height_mm for j in g.joints),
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
        drv = self.ctl.tendons[g.name]
        if drv.mode == Mode.POSITION and drv.position_mm is not None and not self.ctl.holding:
            w.off_track = w.off_track + 1 if abs(position_mm - drv.position_mm) > k.tracking_tolerance_mm else 0
        else:
            w.off_track = 0
        w.rise_n = tension_rise_n(g, tension_n, position_mm) - w.tare_n
        w.rising = w.rising + 1 if w.rise_n > self._band_n else 0
        w.falling = w.falling + 1 if w.rise_n < -self._band_n else 0
        w.settled = w.settled + 1 if w.rise_n <= self._band_n / 2 else 0
        lift = 2.0 * w.rise_n / k.leg_stiffness_n_per_mm  # model.stiffness.ring_lift_mm, on a float
        w.skip = w.skip + 1 if lift >= k.tooth_height_mm else 0

    def tracking_tolerance_mm(self, g: TendonGroupConfig) -> float:
        return self._k[g.name].tracking_tolerance_mm

    def lift_mm(self, g: TendonGroupConfig) -> float:
        return float(ring_lift_mm(_geometry(self._k[g.name].chain), self._w[g.name].rise_n))

    def tooth_height_mm(self, g: TendonGroupConfig) -> float:
        return self._k[g.name].tooth_height_mm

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
        ctl = self.ctl
        drv = ctl.tendons[g.name]
        return (g.name in self.verified and not drv.slack and drv.ramp_kind != "release"
                and all(ctl.joints[(c.name, j)].state == "LOCKED" for j in g.joints))  # type: ignore[attr-defined]

    def estimate(self, c: ChainConfig, g: TendonGroupConfig) -> dict:
        """What the rise says: ring lift (mm) and opening moment (N·mm) of the group's joints."""
        w = self._w[g.name]
        geometry = _geometry(c)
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
        ctl = self.ctl
        for c, g, w in self._groups:
            news = ((w.rising >= 2 and not w.tipping) or (w.skip >= 2 and not w.skipped)
                    or (w.tipping and w.settled >= 2) or w.low >= 2 or w.falling >= 2)
            if not news or not self._held(c, g):  # the common case: a few comparisons
                continue
            if w.low >= 2:  # below engage: its rings are not pressed together, its joints can turn
                ctl.doubt(c.name, g.joints, f"tendon {g.name!r} fell below its engage tension "
                          f"({w.tension_n:.1f} N < {g.engage_tension_n:g} N): its rings let go", now_s)
            elif w.falling >= 2:  # the sensors disagree: a lifted ring would not show
                ctl.doubt(c.name, g.joints, f"tendon {g.name!r} tension and position disagree "
                          f"({-w.rise_n:.1f} N less than its position explains): a lifted ring cannot be told", now_s)
            if w.rising >= 2 and not w.tipping:
                w.tipping = True
                ctl.stats["overloads"] += 1
                ctl.event("ring_tipping", level="warning", chain=c.name, group=g.name, joints=list(g.joints),
                          tension_n=round(w.tension_n, 2), **self.estimate(c, g))
            if w.skip >= 2 and not w.skipped:
                w.skipped = True
                est = self.estimate(c, g)
                reason = (f"teeth may have skipped: ring lift up to {est['lift_mm']:g} mm ≥ tooth height "
                          f"{est['tooth_height_mm']:g} mm (opening moment ~{est['moment_nmm']:g} N·mm)")
                ctl.event("teeth_may_have_skipped", level="warning", chain=c.name, group=g.name,
                          joints=list(g.joints), **est)
                ctl.doubt(c.name, g.joints, reason, now_s)
            if w.tipping and w.settled >= 2:
                w.tipping = w.skipped = False
                ctl.event("ring_tipping_cleared", chain=c.name, group=g.name, tension_n=round(w.tension_n, 2))

    def check(self, now_s: float) -> bool:
        """The faults (while the robot runs): False when one latched."""
        ctl = self.ctl
        for c, g, w in self._groups:
            if not (w.high >= 2 or w.off_track >= 2 or w.low >= 2 or w.tipping or w.falling >= 2):
                continue  # the common case: a few comparisons
            if w.high >= 2:
                ctl.fault(f"chain {c.name!r} group {g.name!r}: tension {w.tension_n:.1f} N above "
                          f"max_tension_n {g.max_tension_n:g} N")
                return False
            if w.off_track >= 2:
                drv = ctl.tendons[g.name]
                ctl.doubt(c.name, g.joints, f"tendon {g.name!r} actuator did not follow its command", now_s)
                ctl.fault(f"chain {c.name!r} tendon {g.name!r}: actuator at {w.position_mm:.2f} mm, commanded "
                          f"{drv.position_mm:.2f} mm (beyond {self.tracking_tolerance_mm(g):.2f} mm): "
                          f"a stuck actuator?")
                return False
            if not self._held(c, g):
                continue
            if w.low >= 2:
                ctl.fault(f"chain {c.name!r} group {g.name!r}: lost tension while locked "
                          f"({w.tension_n:.1f} N < engage {g.engage_tension_n:g} N): tendon snapped? "
                          f"joints {list(g.joints)} may be free")
                return False
            if w.falling >= 2:
                ctl.fault(f"chain {c.name!r} tendon {g.name!r}: it reads {w.tension_n:.1f} N, {-w.rise_n:.1f} N less "
                          f"than its position ({w.position_mm:.2f} mm) explains: a load cell or position sensor is "
                          f"off (calibration?), and a ring lifted by a load could not be seen")
                return False
            mover = ctl.mover_on(c.name)
            if w.tipping and mover is not None and not mover.stops_on_tipping():
                ctl.fault(f"chain {c.name!r} group {g.name!r}: ring tipping while joint {mover.move.joint} is "
                          f"free (tension {w.tension_n:.1f} N, {w.rise_n:.1f} N more than its position explains)")
                return False
        return True


# ---------------------------------------------------------------------------------------------
# predictive: does a declared load open a locked joint in the configurations a plan passes?


@dataclass(frozen=True)
class Overload:
    """The first joint a declared load would open, and what it would take to hold it."""

    joint: int  # 1-based
    group: str
    q_deg: tuple[float, ...]  # the configuration it happens in
    moment_nmm: float  # the load's opening moment about the joint's ring
    threshold_nmm: float  # what the tendons hold at the tension in effect: 2 r T
    tension_n: float  # the tension in effect
    needed_n: float  # the tension that holds it with the safety factor
    max_tension_n: float

    def describe(self) -> str:
        fix = (f"{self.needed_n:.1f} N would hold it" if self.needed_n <= self.max_tension_n
               else f"even max_tension_n {self.max_tension_n:g} N would not (it needs {self.needed_n:.1f} N)")
        q = "[" + ", ".join(f"{x:g}" for x in self.q_deg) + "]"
        return (f"the declared load would open joint {self.joint} (group {self.group!r}) at q_deg {q}: "
                f"moment {self.moment_nmm:.0f} N·mm against {self.threshold_nmm:.0f} N·mm held at "
                f"{self.tension_n:g} N; {fix}")


def _per_joint(chain: ChainConfig, by_group: dict[str, float]) -> np.ndarray:
    return np.array([by_group[chain.group_of_joint(j).name] for j in range(1, chain.n_joints + 1)], float)


@functools.lru_cache(maxsize=64)
def _geometry(chain: ChainConfig):
    return chain.geometry()


def _margin(chain: ChainConfig, q_rad: np.ndarray, tensions_n: dict[str, float], load: DeclaredLoad,
            safety_factor: float) -> tuple[np.ndarray, np.ndarray, float]:
    """(safety factor × opening moment, per-joint tension) over configurations (..., n)."""
    geometry = _geometry(chain)
    moment, _ = load_moments_nmm(geometry, q_rad, geometry.vector_to_chain(load.force_n), load.unit, load.offset_mm)
    return safety_factor * moment, _per_joint(chain, tensions_n), geometry.fulcrum_mm


def holds(chain: ChainConfig, q_rad, tensions_n: dict[str, float], holding: np.ndarray, load: DeclaredLoad | None,
          safety_factor: float) -> np.ndarray:
    """Per configuration (...), whether every joint that is locked there (``holding``, (..., n) or
    (n,)) keeps the load's opening moment × the safety factor below its tendons' ``2 r T``."""
    q = np.asarray(q_rad, float)
    if load is None:
        return np.ones(q.shape[:-1], bool)
    m, T, r = _margin(chain, q, tensions_n, load, safety_factor)
    return ~(np.broadcast_to(holding, q.shape) & (m > 2.0 * r * T)).any(axis=-1)


def first_overload(chain: ChainConfig, q_rad: np.ndarray, tensions_n: dict[str, float],
                   holding: np.ndarray, load: DeclaredLoad | None, safety_factor: float) -> Overload | None:
    """Check configurations ``q_rad`` (M, n) with per-group tensions; ``holding`` (M, n) or (n,)
    says which joints are locked there (a released or slack group holds nothing and is not
    checked). None when every locked joint holds ``safety_factor`` × the load's opening moment;
    else the first joint (in configuration order) that would open."""
    if load is None:
        return None
    q = np.atleast_2d(np.asarray(q_rad, float))
    m, T, r = _margin(chain, q, tensions_n, load, safety_factor)
    bad = np.broadcast_to(holding, q.shape) & (m > 2.0 * r * T)
    if not bad.any():
        return None
    k, j = np.argwhere(bad)[0]
    g = chain.group_of_joint(int(j) + 1)
    return Overload(int(j) + 1, g.name, tuple(round(float(np.degrees(x)) % 360.0, 6) for x in q[k]),
                    float(m[k, j] / safety_factor), float(2.0 * r * T[j]), float(T[j]), float(m[k, j] / (2.0 * r)),
                    g.max_tension_n)


def required_tensions_n(chain: ChainConfig, q_rad, groups: list[TendonGroupConfig], load: DeclaredLoad | None,
                        safety_factor: float) -> dict[str, float]:
    """Per group, the least tension that holds the load (× the safety factor) in configuration
    ``q_rad``: the largest any of its joints needs (0 where the load opens none)."""
    if load is None:
        return {g.name: 0.0 for g in groups}
    geometry = _geometry(chain)
    moment, _ = load_moments_nmm(geometry, np.asarray(q_rad, float), geometry.vector_to_chain(load.force_n), load.unit,
                                 load.offset_mm)
    need = safety_factor * moment / (2.0 * geometry.fulcrum_mm)
    return {g.name: float(max(need[j - 1] for j in g.joints)) for g in groups}


EXACT_ORDER_MOVES = 12  # up to this many moves every order is weighed (a DP over subsets); greedy beyond


def _teeth_rad(chain: ChainConfig, teeth: np.ndarray) -> np.ndarray:
    return (np.asarray(teeth) % chain.teeth) * chain.tooth_rad


def _rotation_path_teeth(mv: JointMove) -> np.ndarray:
    """The teeth a rotating joint passes, its start and end included (signed, unwrapped)."""
    step = 1 if mv.delta_teeth > 0 else -1
    return mv.from_tooth + step * np.arange(abs(mv.delta_teeth) + 1)


class _Steps:
    """Which steps of a reconfiguration hold the load, over subsets of moves done (bit i: move i)."""

    def __init__(self, chain, from_teeth, moves, tensions_n, holding_groups, load, safety_factor):
        self.chain, self.moves = chain, moves
        self.args = (tensions_n, load, safety_factor)
        self.base = np.array(from_teeth)
        self.holds_all = np.array([chain.group_of_joint(j).name in holding_groups
                                   for j in range(1, chain.n_joints + 1)])

    def teeth(self, masks: np.ndarray) -> np.ndarray:
        t = np.repeat(self.base[None, :], len(masks), axis=0)
        for i, mv in enumerate(self.moves):  # a loop over moves, vectorised over subsets
            t[:, mv.joint - 1] = np.where(masks >> i & 1, mv.to_tooth, mv.from_tooth)
        return t

    def config_ok(self, masks: np.ndarray) -> np.ndarray:
        return holds(self.chain, _teeth_rad(self.chain, self.teeth(masks)), self.args[0], self.holds_all,
                     *self.args[1:])

    def step_ok(self, masks: np.ndarray, i: int) -> np.ndarray:
        """From subset ``masks`` (without i), move i holds all the way round and where it ends."""
        mv = self.moves[i]
        path = _rotation_path_teeth(mv)
        q = np.repeat(self.teeth(masks)[:, None, :], len(path), axis=1)
        q[:, :, mv.joint - 1] = path[None, :]
        holding = self.holds_all.copy()
        for j in self.chain.group_of_joint(mv.joint).joints:
            holding[j - 1] = False
        turning = holds(self.chain, _teeth_rad(self.chain, q), self.args[0], holding, *self.args[1:]).all(axis=1)
        return turning & self.config_ok(masks | 1 << i)

    def overload_of(self, masks_done: list[int], i: int) -> Overload | None:
        """The overload of the step from subset ``masks_done[-1]`` with move i (for the message)."""
        mask = masks_done[-1]
        mv = self.moves[i]
        path = _rotation_path_teeth(mv)
        q = np.repeat(self.teeth(np.array([mask]))[0][None, :], len(path), axis=0)
        q[:, mv.joint - 1] = path
        holding = self.holds_all.copy()
        for j in self.chain.group_of_joint(mv.joint).joints:
            holding[j - 1] = False
        tensions_n, load, sf = self.args
        return (first_overload(self.chain, _teeth_rad(self.chain, q), tensions_n, holding, load, sf)
                or first_overload(self.chain, _teeth_rad(self.chain, self.teeth(np.array([mask | 1 << i]))),
                                  tensions_n, self.holds_all, load, sf))


def choose_order(chain: ChainConfig, from_teeth: list[int], moves: list[JointMove], tensions_n: dict[str, float],
                 holding_groups: set[str], load: DeclaredLoad | None,
                 safety_factor: float) -> tuple[list[JointMove], Overload | None]:
    """An order of ``moves`` whose every configuration holds the declared load: each tooth
    configuration between moves (every group in ``holding_groups`` locked) and each tooth the
    rotating joint passes (its own group released). The given order when it works; otherwise
    the first, in the given order's preference, of those that do — over every order (a DP over
    the ``2^m`` subsets of moves done) for up to ``EXACT_ORDER_MOVES`` moves, greedily beyond.
    Returns ``(order, None)``, or ``(moves, the first overload of the given order)``."""
    if load is None or not moves:
        return list(moves), None
    m = len(moves)
    st = _Steps(chain, from_teeth, moves, tensions_n, holding_groups, load, safety_factor)
    zero = np.array([0])
    if not st.config_ok(zero)[0]:
        return list(moves), first_overload(chain, _teeth_rad(chain, st.base)[None, :], tensions_n, st.holds_all,
                                           load, safety_factor)
    given_fail, mask = None, 0
    for i in range(m):
        if not st.step_ok(np.array([mask]), i)[0]:
            given_fail = st.overload_of([mask], i)
            break
        mask |= 1 << i
    if given_fail is None:
        return list(moves), None
    if m > EXACT_ORDER_MOVES:
        return _greedy_order(st, given_fail)
    full = (1 << m) - 1
    masks = np.arange(full + 1)
    ok = np.zeros((full + 1, m), bool)
    for i in range(m):  # one vectorised check per move over every subset without it
        without = masks[(masks >> i & 1) == 0]
        ok[without, i] = st.step_ok(without, i)
    completable = np.zeros(full + 1, bool)
    completable[full] = True
    popcount = np.array([bin(x).count("1") for x in masks])
    for level in range(m - 1, -1, -1):  # by number of moves done, last first
        lm = masks[popcount == level]
        nxt = lm[:, None] | (1 << np.arange(m))[None, :]
        completable[lm] = (ok[lm] & completable[nxt]).any(axis=1)
    if not completable[0]:
        return list(moves), given_fail
    order, mask = [], 0
    while mask != full:
        i = next(k for k in range(m) if ok[mask, k] and completable[mask | 1 << k])
        order.append(moves[i])
        mask |= 1 << i
    return order, None


def _greedy_order(st: _Steps, given_fail: Overload) -> tuple[list[JointMove], Overload | None]:
    left, mask, order = list(range(len(st.moves))), 0, []
    while left:
        i = next((k for k in left if st.step_ok(np.array([mask]), k)[0]), None)
        if i is None:
            return list(st.moves), given_fail
        order.append(st.moves[i])
        mask |= 1 << i
        left.remove(i)
    return order, None


# ---------------------------------------------------------------------------------------------
# predictive: does a screw's reaction slip a locked joint's teeth? (model/teeth.py)


def _pairs_known(known: np.ndarray, f: int) -> np.ndarray:
    """Per joint j: is ``a_f · a_j`` known — every joint strictly between j and f (0-based) known
    (a joint's own angle turns nothing about its own axis)."""
    n = len(known)
    out = np.ones(n, bool)
    for j in range(n):
        lo, hi = (j + 1, f) if j < f else (f + 1, j)
        out[j] = bool(known[lo:hi].all())
    return out


def screw_slip(chain: ChainConfig, q_rad, known: np.ndarray, tensions_n: dict[str, float], joint: int,
               torque_nmm: float, safety_factor: float) -> str | None:
    """Why driving ``joint`` (1-based) to ``torque_nmm`` would slip a locked joint's teeth (the
    reaction × the safety factor above its tooth hold at its programmed tension), or None. A joint
    whose reaction depends on an uncertain angle is checked for the worst case (its axis against
    the screw's: ``2 τ − friction``)."""
    from plc_ctrl.model.kinematics import joint_axes
    from plc_ctrl.model.teeth import unit_hold_per_tension_mm, worst_screw_reaction_nmm

    f = joint - 1
    geometry = _geometry(chain)
    axes = joint_axes(np.asarray(q_rad, float), geometry.length_mm, geometry.beta_rad)
    pair_known = _pairs_known(np.asarray(known, bool), f)
    cos = np.where(pair_known, axes @ axes[f], -1.0)
    reaction = worst_screw_reaction_nmm(torque_nmm, chain.shaft.friction_nmm, cos)
    per_n = unit_hold_per_tension_mm(chain.units)
    tension = _per_joint(chain, tensions_n)
    hold = per_n * tension
    bad = safety_factor * reaction > hold
    bad[f] = False  # the screwing joint is free while it drives (and relocks with the screw at rest)
    if not bad.any():
        return None
    j = int(np.argmax(np.where(bad, safety_factor * reaction - hold, -np.inf)))
    g = chain.group_of_joint(j + 1)
    need = safety_factor * reaction[j] / per_n[j]
    fix = (f"{need:.1f} N would hold it" if need <= g.max_tension_n
           else f"even max_tension_n {g.max_tension_n:g} N would not (it needs {need:.1f} N): a lower seat torque")
    how = "" if pair_known[j] else " (an uncertain joint lies between: the worst case, its axis against the screw's)"
    return (f"the screw's reaction at {torque_nmm:g} N·mm would slip joint {j + 1} (group {g.name!r}): "
            f"{reaction[j]:.0f} N·mm about its axis{how} × safety {safety_factor:g} against the "
            f"{hold[j]:.0f} N·mm its teeth hold at {tension[j]:g} N; {fix}")
