"""The chain plant: which joints are engaged, and where the shaft turns them.

- A joint is engaged (its rings meshed) while its group's tendon tension is at or above the
  group's engage threshold; engaging snaps it to the nearest tooth (the ring cams onto it), unless
  the ring is beyond its capture window of a tooth: then it perches, tooth tip on tooth tip.
- The tendon is a linear spring from its group's effective slack position: ``slack_position_mm``
  shortened by the tooth height of each of its perched joints (see ``SimChain.effective_slack_mm``).
- A meshed ring holds a torque about its axis up to the tooth-flank model's ``M_hold`` at its
  tension (``plc_ctrl/model/teeth.py``); the shaft's torque and a screw's reaction load every
  locked joint (``M_j = τ − τ_s a_f·a_j``). Beyond the hold the ring climbs its flanks, the tendon
  stretching by the lift (the tension rises, and the hold with it); past the crest it drops onto the
  next tooth: the joint has slipped (``slip_events``).
- The shaft turns a free joint only when it is its chain's only free joint (the whole distal
  section turns as one body). With no joint free the shaft stalls. With two or more free the
  motion is undetermined: the sim turns the most proximal free joint, deterministically, and
  records that it had to choose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from firmware_protocol import Mode
from plc_ctrl.config import ChainConfig
from plc_ctrl.model.kinematics import joint_axes
from plc_ctrl.model.teeth import screw_reaction_nmm, unit_hold_per_tension_mm, unit_slide_per_tension_mm

from .loads import SLIP_RATE_RAD_S, LoadState, Screw, joint_loads
from .nodes import ShaftNode, TendonNode
from .pipe import FLANK_RATE_RAD_S, Pipe, WallPush, conform_step_rad, wall_push

STALL_SHORT_RAD = 1e-6  # a motor held at its torque limit this far short of its step is stalled


@dataclass(frozen=True)
class PlantStep:
    """What one physics step did to a chain, for the invariant checks."""

    chain: str
    motor_delta_rad: float  # how far the shaft motor turned this step
    joint_delta_rad: float  # how far the driven joint turned this step
    free_joints: tuple[int, ...]  # 1-based, after the step's tendon update
    driven_joint: int | None
    ambiguous: bool


class SimChain:
    """One chain: tendons → engagement → the shaft's twist and the free joint's friction.

    The flexible shaft is a torsional spring (``torsional_stiffness_nmm_per_rad``) between the
    motor and the last unit. With one joint free, that joint turns once the twist torque beats
    its Coulomb friction (``friction_nmm``): it lags the motor by friction/stiffness. With none
    free the motor only winds the shaft up, to the node's torque limit: a stall.
    """

    def __init__(self, cfg: ChainConfig, tendons: dict[str, TendonNode], shaft: ShaftNode,
                 q_rad: np.ndarray | None = None):
        self.cfg = cfg
        self.tendons = tendons  # by group name
        self.shaft = shaft
        self.tooth_rad = cfg.tooth_rad
        self.q_rad = np.array(cfg.initial_q_rad if q_rad is None else q_rad, dtype=float)
        self._group_of_joint = np.empty(cfg.n_joints, dtype=int)
        for gi, g in enumerate(cfg.groups):
            for j in g.joints:
                self._group_of_joint[j - 1] = gi
        self.twist_rad = 0.0  # motor angle minus the shaft's far end (which turns with every joint)
        self.snapped = np.zeros(len(cfg.groups), dtype=bool)  # fault injection: tendon broken
        self.jammed = np.zeros(cfg.n_joints, dtype=bool)  # fault injection: joint will not turn
        self.tooth_wear = np.ones(cfg.n_joints)  # fault injection: fraction of the flank model's hold left
        self.pipe: Pipe | None = None  # a pipe around the chain (scenario), its base fed in
        self.wall_force_n = np.zeros((cfg.n_joints, 3))  # the wall's push on each unit's exit, robot frame
        self.wall_turned_rad = np.zeros(cfg.n_joints)  # how far the wall has turned each free joint
        self._wall_key: tuple | None = None
        self._wall: WallPush | None = None
        self.ambiguous_events: list[tuple[float, tuple[int, ...], int]] = []
        self.geometry = cfg.geometry()
        self.loads: list = []  # ExternalLoad, and objects (Sponge) pressing on it: anything with point_forces
        self.screws: dict[int, Screw] = {}  # by 1-based joint
        self.screw_turned_rad: dict[int, float] = {}
        n = cfg.n_joints
        self.load_state = LoadState(np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n, bool))
        self.slip_events: list[tuple[float, int, int]] = []  # (t, joint, teeth slipped)
        self._lift_tooth = np.zeros(n, dtype=int)
        self._tooth_height_mm = np.array([u.tooth_height_mm for u in cfg.units])
        self._capture_rad = np.array([u.capture_window_rad for u in cfg.units])
        self._hold_per_n = unit_hold_per_tension_mm(cfg.units)  # N·mm a meshed ring holds per N of tension
        self._slide_per_n = unit_slide_per_tension_mm(cfg.units)  # … below which one off its tooth slides home
        self._flank_active = False  # a ring sits up its flanks (off its tooth): re-solve every step
        self.flank_lift_mm = np.zeros(cfg.n_joints)
        self.perched = np.zeros(n, dtype=bool)
        self.perch_events: list[tuple[float, int, float]] = []  # (t, joint, misalignment rad)
        self.hand_turns: list[tuple[float, int, float]] = []  # (t, joint, rad) turns that took
        groups = cfg.groups
        self._slack_mm = np.array([g.slack_position_mm for g in groups], dtype=float)
        self._slack_mm.flags.writeable = False  # effective_slack_mm hands it out as it is
        self._stiffness_n_per_mm = np.array([g.stiffness_n_per_mm for g in groups], dtype=float)
        self._engage_n = np.array([g.engage_tension_n for g in groups], dtype=float)
        self._rise_n = np.zeros(len(groups))  # load-induced tension rise per group, this step
        self._group_nodes = [tendons[g.name] for g in groups]
        self._tensions_key: tuple | None = None  # what group_tensions_n was last computed from
        self._tensions_n = np.zeros(len(groups))
        self._no_rise_n = np.zeros(len(groups))
        self._no_rise_n.flags.writeable = False
        self.update_tensions()
        self.engaged = self._engaged_now()
        self.q_rad[self.engaged] = np.round(self.q_rad[self.engaged] / self.tooth_rad) * self.tooth_rad
        self._settled: tuple | None = None  # see _quiet_step

    def effective_slack_mm(self) -> np.ndarray:
        """Per group: the actuator position at which its tendon becomes taut.

        A perched ring holds its two rings apart by the tooth height, and we assume the tendon
        path through that joint lengthens 1:1 with that gap, so each perched joint of a group
        shortens its slack position by that joint's tooth height."""
        if not self.perched.any():
            return self._slack_mm
        shortening = np.bincount(self._group_of_joint, weights=self._tooth_height_mm * self.perched,
                                 minlength=len(self._slack_mm))
        return self._slack_mm - shortening

    def group_tensions_n(self) -> np.ndarray:
        """Per group: the tension the actuator sets (loads not included). Read-only: a step asks
        for it several times, and it is computed again only when what it depends on changed."""
        key = (tuple(node.position_mm for node in self._group_nodes), self.perched.tobytes(), self.snapped.tobytes())
        if key != self._tensions_key:
            x = np.array(key[0])
            t = np.where(self.snapped, 0.0, np.maximum(0.0, self._stiffness_n_per_mm * (x - self.effective_slack_mm())))
            t.flags.writeable = False
            self._tensions_key, self._tensions_n = key, t
        return self._tensions_n

    def update_tensions(self) -> None:
        """Set every node's tension from its actuator and this step's load-induced rise."""
        for g, t in zip(self.cfg.groups, self.group_tensions_n() + self._rise_n):
            self.tendons[g.name].tension_n = float(t)

    def _engaged_now(self) -> np.ndarray:
        """Rings meshed: the group's (actuator-set) tension is at engage, and the load has not
        lifted the ring clear of its teeth."""
        engaged_group = self.group_tensions_n() >= self._engage_n
        return engaged_group[self._group_of_joint] & ~self.load_state.lifted

    def _apply_loads(self, now_s: float, dt_s: float, wall=None) -> None:
        """The lever model under the external loads (and the wall's, ``wall``): openings, tension
        rise, lift, slip."""
        per_joint_t = self.group_tensions_n()[self._group_of_joint]
        meshed = per_joint_t >= self._engage_n[self._group_of_joint]
        was_lifted = self.load_state.lifted
        ls = joint_loads(self.geometry, self.q_rad, meshed, per_joint_t, self.loads, now_s, wall)
        ls.lifted = 2.0 * self.geometry.fulcrum_mm * ls.opening_rad >= self._tooth_height_mm
        started = ls.lifted & ~was_lifted
        self._lift_tooth[started] = np.round(self.q_rad[started] / self.tooth_rad).astype(int)
        spin = ls.lifted & (np.abs(ls.axial_moment_nmm) > self.cfg.shaft.friction_nmm)
        turn = np.sign(ls.axial_moment_nmm[spin]) * SLIP_RATE_RAD_S * dt_s
        self.q_rad[spin] += turn
        self.twist_rad -= float(np.sum(turn))  # the shaft is fixed to the last unit
        self.load_state = ls
        self._rise_n = np.bincount(self._group_of_joint, weights=ls.tension_rise_n, minlength=len(self._slack_mm))

    def _record_reseats(self, now_s: float, newly: np.ndarray, was_lifted: np.ndarray) -> None:
        for j in np.flatnonzero(newly & was_lifted):
            teeth = int(round(self.q_rad[j] / self.tooth_rad)) - int(self._lift_tooth[j])
            if teeth:
                self.slip_events.append((now_s, int(j) + 1, teeth))

    def step(self, now_s: float, dt_s: float) -> PlantStep:
        """One physics step. The nodes move on the tensions of the previous step (what their
        load cells last read); the tensions are then set once, after this step's loads and
        perching, so that the state a step ends with is consistent."""
        quiet = self._quiet_step(dt_s)
        if quiet is not None:
            return quiet
        for node in self.tendons.values():
            node.move(dt_s)
        was_lifted = self.load_state.lifted
        self._rise_n = self._no_rise_n
        wall = self._pipe_step(now_s, dt_s) if self.pipe is not None else None
        if self.loads or wall is not None or was_lifted.any():
            self._apply_loads(now_s, dt_s, wall)
        engaged = self._engaged_now()
        newly = engaged & ~self.engaged
        if newly.any():  # a ring pressed down within the capture window of a tooth meshes;
            # beyond it, it sits tooth tip on tooth tip (perched): pressed, but not meshed
            off = self.q_rad - np.round(self.q_rad / self.tooth_rad) * self.tooth_rad
            perched = newly & (np.abs(off) > self._capture_rad)
            if perched.any():
                for j in np.flatnonzero(perched & ~self.perched):
                    self.perch_events.append((now_s, int(j) + 1, float(off[j])))
            self.perched = perched
            engaged = engaged & ~perched
            newly = newly & ~perched
        elif self.perched.any():
            self.perched = np.zeros_like(engaged)
        if newly.any():  # the ring cams onto the nearest tooth, turning the shaft's end with it
            snapped = np.round(self.q_rad[newly] / self.tooth_rad) * self.tooth_rad
            self.twist_rad -= float(np.sum(snapped - self.q_rad[newly]))
            self.q_rad[newly] = snapped
            self._record_reseats(now_s, newly, was_lifted)
        self.engaged = engaged
        self._flank_climb(now_s, dt_s)
        self.update_tensions()
        for node in self.tendons.values():
            node.check_limits()
        free = np.flatnonzero(~engaged)
        free_joints = tuple(int(j) + 1 for j in free)

        sc = self.cfg.shaft
        k = sc.torsional_stiffness_nmm_per_rad
        want = self.shaft.wanted_step_rad(dt_s)
        # the motor cannot twist the shaft past its torque limit: it stops short (a stall)
        max_twist = self.shaft.active_torque_limit_nmm / k
        twist_try = max(-max_twist, min(max_twist, self.twist_rad + want))
        motor_delta = twist_try - self.twist_rad
        driven = None
        joint_delta = 0.0
        ambiguous = False
        if len(free) and not self.jammed[free[0]]:
            driven = int(free[0]) + 1
            ambiguous = len(free) > 1
            joint_delta = self._joint_turn_rad(driven, k * twist_try, k)
            if joint_delta != 0.0:
                self.q_rad[free[0]] += joint_delta
                twist_try -= joint_delta
                if driven in self.screws:
                    self.screw_turned_rad[driven] = self.screw_turned_rad.get(driven, 0.0) + joint_delta
                if ambiguous and motor_delta != 0.0:  # the motor drove it (a load's twist is not a choice)
                    self.ambiguous_events.append((now_s, free_joints, driven))
        self.twist_rad = twist_try
        self.shaft.angle_rad += motor_delta
        self.shaft.velocity_rad_s = motor_delta / dt_s if dt_s > 0 else 0.0
        self.shaft.torque_nmm = k * self.twist_rad
        at_limit = abs(self.shaft.torque_nmm) >= self.shaft.active_torque_limit_nmm - 1e-9
        # short of where it was asked to go (not a float's worth of give to a ring settling on its flank)
        self.shaft.update_stall(at_limit and abs(motor_delta - want) > STALL_SHORT_RAD, dt_s)
        self._note_if_settled(free_joints)
        return PlantStep(self.cfg.name, motor_delta, joint_delta, free_joints, driven, ambiguous)

    def screw_torque(self) -> tuple[int | None, float]:
        """(0-based joint, torque) of the chain's screw: what it resists the shaft with about its
        joint's axis, signed along +q — the shaft's push in the tightening direction, up to its run
        torque plus what its seat gives (a seated screw holds no more than it was tightened to)."""
        for j, screw in self.screws.items():
            progress = screw.tighten * self.screw_turned_rad.get(j, 0.0)
            seat = screw.seat_stiffness_nmm_per_rad * max(0.0, progress - screw.seat_after_rad)
            push = screw.tighten * self.cfg.shaft.torsional_stiffness_nmm_per_rad * self.twist_rad
            held = min(screw.run_torque_nmm + seat, push) if push > 0 else -min(screw.run_torque_nmm, -push)
            return j - 1, screw.tighten * held
        return None, 0.0

    def _flank_climb(self, now_s: float, dt_s: float) -> None:
        """The tooth-flank model on every meshed ring under the shaft's torque, the screw's and
        a pipe wall's (its moment about each axis, and its stiffness as the ring turns off it).

        Quasi-static: a ring off its tooth by ``δ`` has relaxed the shaft by ``δ`` (its distal part,
        with the shaft's end, turned) and lifted by ``h |δ| / (p/2)``, raising its tendon's tension
        by ``k`` × lift. Balance ``M0 − k_s δ = c (T0 + k h |δ| / (p/2))`` gives the ``δ`` it climbs
        to, and the same with the sliding coefficient the ``δ`` it slides back to (between, friction
        holds it where it is); when that is past the crest the ring is carried over it at the slip rate and drops onto the next
        tooth. Several rings climbing share the shaft's relief (each takes ``n k_s``).
        In a pipe a ring moves towards its balance at ``FLANK_RATE_RAD_S``, so the many rings
        against one wall settle together instead of each relieving it all."""
        k_s = self.cfg.shaft.torsional_stiffness_nmm_per_rad
        tau = k_s * self.twist_rad
        f, tau_screw = self.screw_torque()
        meshed = self.engaged
        if not meshed.any():
            self._flank_active = False
            return
        t0 = self.group_tensions_n()[self._group_of_joint]
        c = self._hold_per_n * self.tooth_wear
        hold0 = c * t0
        wall = self._wall_now(now_s) if self.pipe is not None else None
        wall_nmm, wall_k = (wall.axial_nmm, wall.axial_k_nmm_per_rad) if wall is not None and wall.touching() else (0.0, 0.0)
        most_wall = float(np.max(np.abs(wall_nmm))) if wall is not None else 0.0
        if not self._flank_active and abs(tau) + abs(tau_screw) + most_wall <= float(hold0[meshed].min()):
            return  # the common case: nothing could climb
        g = self.geometry
        drive = screw_reaction_nmm(joint_axes(self.q_rad, g.length_mm, g.beta_rad), f, tau, tau_screw) + wall_nmm
        # turning up the flank unwinds the shaft (for every ring at once: the rings climbing share
        # its relief, or thirteen of them each relieving it all would overshoot) and eases the wall
        climbing = max(1, int(np.count_nonzero(meshed & (np.abs(drive) > hold0))))
        relief = k_s * climbing + wall_k
        half = 0.5 * self.tooth_rad
        centre = np.round(self.q_rad / self.tooth_rad) * self.tooth_rad
        offset = np.where(meshed, self.q_rad - centre, 0.0)
        drive0 = drive + relief * offset  # what the ring would carry back on its tooth
        k_t = self._stiffness_n_per_mm[self._group_of_joint]
        # where the drive balances the flanks climbing (the hold) and sliding home (friction the
        # other way); between the two the ring stays where it is
        up = np.maximum(np.abs(drive0) - hold0, 0.0) / (relief + c * k_t * self._tooth_height_mm / half)
        c_down = self._slide_per_n * self.tooth_wear
        down = np.maximum(np.abs(drive0) - c_down * t0, 0.0) / (relief + c_down * k_t * self._tooth_height_mm / half)
        side = np.sign(drive0)
        along = np.where(side * offset > 0, np.abs(offset), 0.0)  # how far up the flank the drive pushes towards
        # the band only against a wall: elsewhere the shaft alone loads the rings, and a ring the
        # shaft has let go of is taken to slide home (elastic; the tests of faults mid-move rely on it)
        eq = side * (np.clip(along, up, np.maximum(up, down)) if wall is not None else up)
        if wall is not None:  # many rings against one stiff wall: each moves towards its balance at a rate
            eq = offset + np.clip(eq - offset, -FLANK_RATE_RAD_S * dt_s, FLANK_RATE_RAD_S * dt_s)
        over = meshed & (np.abs(eq) >= half)
        new = np.where(meshed, eq, 0.0)
        if over.any():  # carried over the crest at the slip rate, from where it is — but no further
            # than the torque beating its hold now unwinds (a slip eases what drives it: it never
            # winds the shaft the other way)
            excess_now = np.maximum(np.abs(drive) - hold0, 0.0) / relief
            step = np.sign(drive0) * np.minimum(SLIP_RATE_RAD_S * dt_s, excess_now)
            new = np.where(over, offset + step, new)
        moved = new - offset
        before = np.round(self.q_rad / self.tooth_rad).astype(int)
        self.q_rad = np.where(meshed, centre + new, self.q_rad)
        self.twist_rad -= float(np.sum(moved))
        after = np.round(self.q_rad / self.tooth_rad).astype(int)
        for j in np.flatnonzero(meshed & (after != before)):
            self.slip_events.append((now_s, int(j) + 1, int(after[j] - before[j])))
        off_now = np.where(meshed, self.q_rad - after * self.tooth_rad, 0.0)
        lift = self._tooth_height_mm * np.minimum(np.abs(off_now) / half, 1.0)
        self.flank_lift_mm = lift
        self._flank_active = bool(np.any(np.abs(off_now) > 1e-12))
        self._rise_n = self._rise_n + np.bincount(self._group_of_joint, weights=k_t * lift,
                                                  minlength=len(self._slack_mm))

    # -- quiet steps -------------------------------------------------------------------------
    # Most steps of a locked, idle chain change nothing. Such a step is recognised before any
    # array is touched and does only what step() would: zero the velocities, re-check the limits.

    def _tension_inputs(self) -> tuple:
        """What the tensions and engagement depend on, apart from the (settled) loads and perches."""
        return (tuple(n.position_mm for n in self.tendons.values()), self.snapped.tobytes(),
                self.tooth_wear.tobytes())

    def _note_if_settled(self, free_joints: tuple[int, ...]) -> None:
        """After a full step: remember its tension inputs if it ended with every ring meshed, none
        perched or lifted, and no load rise — a state a quiet step leaves as it is."""
        self._settled = None
        if (not free_joints and not self.loads and not self.perched.any() and not self.load_state.lifted.any()
                and not self._rise_n.any() and not self._flank_active and self.pipe is None):
            self._settled = self._tension_inputs()

    def _quiet_step(self, dt_s: float) -> PlantStep | None:
        """step() when nothing moves: the chain as a settled full step left it (see
        _note_if_settled), no loads since, no tendon in TENSION mode or off its target, the shaft
        at its target and within its torque limit. Else None (take the full step)."""
        if self._settled is None or self.loads:
            return None
        for n in self.tendons.values():
            if not (n.stuck or dt_s <= 0 or (n.mode != Mode.TENSION and n.position_mm == n.target_mm)):
                return None
        shaft = self.shaft
        k = self.cfg.shaft.torsional_stiffness_nmm_per_rad
        want = shaft.wanted_step_rad(dt_s)
        max_twist = shaft.active_torque_limit_nmm / k
        twist = max(-max_twist, min(max_twist, self.twist_rad + want))
        motor_delta = twist - self.twist_rad
        if want != 0.0 or motor_delta != 0.0 or self._tension_inputs() != self._settled:
            return None
        for node in self.tendons.values():
            node.move(dt_s)  # a zero step: it only zeroes the velocity
            node.check_limits()
        self.twist_rad = twist
        shaft.angle_rad += motor_delta
        shaft.velocity_rad_s = motor_delta / dt_s if dt_s > 0 else 0.0
        shaft.torque_nmm = k * twist
        shaft.update_stall(False, dt_s)  # not short of a target: there is none
        return PlantStep(self.cfg.name, motor_delta, 0.0, (), None, False)

    def turn_by_hand(self, joint: int, delta_rad: float, now_s: float) -> bool:
        """Someone turns a joint: it gives only if its ring is not meshed. The shaft, fixed to the
        last unit, winds by the turn; past the motor's torque limit the motor is back-driven."""
        if self.engaged[joint - 1]:
            return False
        self.q_rad[joint - 1] += delta_rad
        self._wind_shaft(delta_rad)
        self.hand_turns.append((now_s, joint, delta_rad))
        return True

    def _wind_shaft(self, joints_turned_rad: float) -> None:
        """Joints turned from outside wind the shaft (fixed to the last unit) by their sum; past
        the motor's torque limit the motor is back-driven."""
        self.twist_rad -= joints_turned_rad
        k = self.cfg.shaft.torsional_stiffness_nmm_per_rad
        limit = self.shaft.torque_limit_nmm / k
        excess = self.twist_rad - max(-limit, min(limit, self.twist_rad))
        self.twist_rad -= excess
        self.shaft.angle_rad -= excess

    def _pipe_step(self, now_s: float, dt_s: float) -> WallPush | None:
        """The pipe's wall (sim/pipe.py): it turns the free joints where it pushes them, and
        pushes on the meshed ones. Returns its push for the lever model, or None while nothing
        touches the wall."""
        wall = self._wall_now(now_s)
        if not wall.touching():
            return None
        free = ~self.engaged & ~self.perched & ~self.jammed
        if free.any() and dt_s > 0:
            pipe = self.pipe
            assert pipe is not None
            turn = conform_step_rad(pipe, self.geometry, self.q_rad, free, self._fed_mm(now_s),
                                    self.cfg.shaft.torsional_stiffness_nmm_per_rad, self.cfg.shaft.friction_nmm, dt_s)
            if turn.any():
                self.q_rad = self.q_rad + turn
                self.wall_turned_rad = self.wall_turned_rad + np.abs(turn)
                self._wind_shaft(float(np.sum(turn)))
                wall = self._wall_now(now_s)
        return wall

    def _fed_mm(self, now_s: float) -> np.ndarray:
        assert self.pipe is not None
        return self.pipe.feed_mm(now_s) * self.pipe.entry_direction()

    def _wall_now(self, now_s: float) -> WallPush:
        """The wall's push on the chain as it is now (kept until the joints or the feed move)."""
        assert self.pipe is not None
        key = (now_s, self.q_rad.tobytes())
        if self._wall_key != key:
            self._wall = wall_push(self.pipe, self.geometry, self.q_rad, self._fed_mm(now_s))
            self._wall_key = key
            self.wall_force_n = self._wall.force_n
        return self._wall

    def _joint_turn_rad(self, joint: int, torque_nmm: float, k_nmm_per_rad: float) -> float:
        """How far the free joint turns under the shaft's torque: until the twist left in the
        shaft balances its friction (and its screw, solved implicitly as the screw seats)."""
        friction = self.cfg.shaft.friction_nmm
        screw = self.screws.get(joint)
        sign = math.copysign(1.0, torque_nmm)
        if screw is None:
            excess = abs(torque_nmm) - friction
            return sign * excess / k_nmm_per_rad if excess > 0 else 0.0
        # progress along the thread; driven the other way only the run torque resists
        turned = screw.tighten * self.screw_turned_rad.get(joint, 0.0)
        r0 = friction + screw.run_torque_nmm
        if sign * screw.tighten < 0:
            excess = abs(torque_nmm) - r0
            return sign * excess / k_nmm_per_rad if excess > 0 else 0.0
        excess = abs(torque_nmm) - r0 - screw.seat_stiffness_nmm_per_rad * max(0.0, turned - screw.seat_after_rad)
        if excess <= 0:
            return 0.0
        free_run = excess / k_nmm_per_rad
        if turned + free_run <= screw.seat_after_rad:
            return sign * free_run
        # part or all of the turn is against the seating screw: k (x - d) = r0 + ks (turned + d - seat)
        to_seat = max(0.0, screw.seat_after_rad - turned)
        already = screw.seat_stiffness_nmm_per_rad * max(0.0, turned - screw.seat_after_rad)
        seated = ((abs(torque_nmm) - k_nmm_per_rad * to_seat - r0 - already)
                  / (k_nmm_per_rad + screw.seat_stiffness_nmm_per_rad))
        return sign * (to_seat + max(0.0, seated))

    def q_deg(self) -> list[float]:
        """True joint angles in [0, 360), rounded to µdeg so a tooth reads as a clean number."""
        return [round(float(math.degrees(q)) % 360.0, 6) % 360.0 for q in self.q_rad]
