"""External loads on a chain, the lever model per locked joint, and the screw on the last unit.

Overload (paper §V, lever model). For every engaged joint proximal to the load, the load's
opening moment about the worst fulcrum of its ring, ``F·opening``, is compared with the tendons'
``2 r T``. Beyond it the joint tips open by ``theta = (F·opening − 2 r T) / k_rot`` against the
tendon stretch and the shaft/skin (``k_rot`` from the loosening model), and the tendon stretches:
the actuator measures ``T + k_t r theta`` per open joint of its group. Once the ring has lifted
by a tooth height (``2 r theta ≥ tooth_height_mm``) the teeth no longer hold the joint about its
axis: a moment about the axis beyond the joint's friction turns it (slip). When the load drops,
the teeth reseat on the nearest tooth — one or more teeth away if it slipped meanwhile.

Contact (``Sponge``). A compliant sphere in the robot frame pushes every contact point of a
chain it holds — the tool tip and the exit of each unit — out along its normal with
``k · max(0, R − |p − c|)``: a linear spring on penetration, the force growing as the fingers
close on it. It is a load like the others (lever model, slip, reseat), recomputed from the
chain's angles every step, so a ring that gives turns the finger out of the object and the force
drops (the finger conforms).

Screw. A screw attached to a joint resists its rotation with ``run_torque_nmm`` until it has
turned ``seat_after_rad`` in its tightening direction (``tighten``: +1, a right-hand thread driven
by a positive joint turn; −1 a left-hand one), then the torque rises with
``seat_stiffness_nmm_per_rad`` as it seats. Turned the other way it resists with its run torque
only (its thread holds it: a seated screw does not spring back).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from plc_ctrl.model.kinematics import chain_frames
from plc_ctrl.model.stiffness import load_moments_nmm, loosening_rotational_stiffness_nmm_per_rad

SLIP_RATE_RAD_S = 3.0  # how fast a lifted joint spins under a moment about its axis (damped)


@dataclass(frozen=True)
class ExternalLoad:
    """A force (world frame, N) on a chain at the exit of unit ``unit`` (0 = the tool tip),
    scaled by a piecewise-linear time profile ``[(t_s, scale), …]`` (0 outside it)."""

    chain: str
    force_n: tuple[float, float, float]
    profile: tuple[tuple[float, float], ...] = ((0.0, 1.0), (math.inf, 1.0))
    unit: int = 0
    offset_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)  # from that point, in its frame

    def scale(self, now_s: float) -> float:
        ts = [p[0] for p in self.profile]
        if now_s < ts[0] or now_s > ts[-1]:
            return 0.0
        if math.isinf(ts[-1]):
            finite = [(t, s) for t, s in self.profile if math.isfinite(t)]
            if now_s >= finite[-1][0]:
                return float(finite[-1][1])
            ts = [t for t, _ in finite]
            return float(np.interp(now_s, ts, [s for _, s in finite]))
        return float(np.interp(now_s, ts, [p[1] for p in self.profile]))

    def point_forces(self, geometry, q_rad: np.ndarray, now_s: float) -> list[tuple[np.ndarray, int, tuple]]:
        """``[(force in the robot frame, unit, offset_mm)]`` acting now (none outside its profile)."""
        s = self.scale(now_s)
        return [] if s == 0.0 else [(s * np.asarray(self.force_n, float), self.unit, self.offset_mm)]


@dataclass(frozen=True)
class Sponge:
    """A compliant sphere (robot frame) pressing on the contact points of ``chains`` (all when
    empty) while ``start_s <= t < end_s``: ``k · penetration`` along its outward normal. Its
    centre follows ``path`` (``(t_s, x, y, z)`` points, linear between, held before the first
    and after the last): a sponge pushed into the hand."""

    path: tuple[tuple[float, float, float, float], ...]
    radius_mm: float
    stiffness_n_per_mm: float
    chains: tuple[str, ...] = ()
    start_s: float = 0.0
    end_s: float = math.inf

    def holds(self, chain: str) -> bool:
        return not self.chains or chain in self.chains

    def center_mm(self, now_s: float) -> np.ndarray:
        p = np.asarray(self.path, float)
        return np.array([np.interp(now_s, p[:, 0], p[:, i]) for i in (1, 2, 3)])

    def contact_forces_n(self, points_mm: np.ndarray, now_s: float) -> np.ndarray:
        """Force (robot frame, N) on each point (..., 3) at ``now_s``: zero outside the sphere."""
        d = np.asarray(points_mm, float) - self.center_mm(now_s)
        dist = np.linalg.norm(d, axis=-1, keepdims=True)
        normal = np.where(dist > 1e-9, d / np.maximum(dist, 1e-9), np.array([0.0, 0.0, 1.0]))
        depth = np.clip(self.radius_mm - dist, 0.0, None)
        return self.stiffness_n_per_mm * depth * normal

    def point_forces(self, geometry, q_rad: np.ndarray, now_s: float) -> list[tuple[np.ndarray, int, tuple]]:
        if not self.start_s <= now_s < self.end_s:
            return []
        forces = self.contact_forces_n(contact_points_mm(geometry, q_rad), now_s)
        return [(f, unit, (0.0, 0.0, 0.0)) for unit, f in enumerate(forces) if f.any()]


def contact_points_mm(geometry, q_rad) -> np.ndarray:
    """The points of a chain an object can press on, robot frame, (..., n + 1, 3): the tool tip
    (index 0, as a load's ``unit`` 0) and the exit of unit k (index k)."""
    q = np.asarray(q_rad, float)
    Rf, pf = chain_frames(q, geometry.length_mm, geometry.beta_rad)
    tip = pf[..., -1, :] + np.einsum("...ij,j->...i", Rf[..., -1, :, :], geometry.tool_mm)
    return geometry.to_robot_mm(np.concatenate([tip[..., None, :], pf[..., 1:, :]], axis=-2))


@dataclass(frozen=True)
class Screw:
    chain: str
    joint: int  # 1-based
    run_torque_nmm: float = 5.0
    seat_after_rad: float = 2 * math.pi
    seat_stiffness_nmm_per_rad: float = 100.0
    tighten: int = 1  # the joint direction that drives it in


@dataclass
class LoadState:
    """What the loads do to one chain this step."""

    opening_rad: np.ndarray  # per joint, ≥ 0
    tension_rise_n: np.ndarray  # per joint
    axial_moment_nmm: np.ndarray  # per joint, about its axis
    lifted: np.ndarray  # bool per joint: the teeth are clear
    slips: list[tuple[float, int, int]] = field(default_factory=list)  # (t, joint, teeth)
    contact_n: np.ndarray | None = None  # (n + 1, 3): objects' forces on the tip and unit exits, robot frame


def joint_loads(geometry, q_rad: np.ndarray, engaged: np.ndarray, tension_n: np.ndarray,
                loads: list, now_s: float, wall=None) -> LoadState:
    """The lever model for every joint under the active loads and objects (vectorised over
    joints), plus the pipe's ``wall`` (``pipe.WallPush``: its moments per joint, already summed,
    and its stiffness against an opening)."""
    n = geometry.n
    moment_open = np.zeros(n)
    axial = np.zeros(n)
    wall_k = 0.0
    contact = None
    active = False
    if wall is not None and wall.touching():
        moment_open, axial, wall_k = moment_open + wall.opening_nmm, axial + wall.axial_nmm, wall.opening_k_nmm_per_rad
        active = True
    for ld in loads:  # a few loads; the joints are vectorised
        for force_robot, unit, offset in ld.point_forces(geometry, q_rad, now_s):
            active = True
            if isinstance(ld, Sponge):
                contact = np.zeros((n + 1, 3)) if contact is None else contact
                contact[unit] += force_robot
            force = geometry.vector_to_chain(force_robot)  # loads are given in the robot frame
            opening_nmm, axial_nmm = load_moments_nmm(geometry, q_rad, force, unit, offset)
            moment_open += opening_nmm
            axial += axial_nmm
    if not active:
        return LoadState(np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n, bool))
    r = geometry.fulcrum_mm
    k_rot = loosening_rotational_stiffness_nmm_per_rad(geometry, tension_n) + wall_k
    excess = moment_open - 2.0 * r * tension_n
    opening = np.where(engaged & (excess > 0), excess / k_rot, 0.0)
    rise = np.where(tension_n > 0, geometry.tendon_stiffness_n_per_mm * r * opening, 0.0)
    return LoadState(opening, rise, axial, np.zeros(n, bool), contact_n=contact)
