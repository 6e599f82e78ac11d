"""A pipe around a chain, and the base fed into it (scenario ``pipe:``).

The pipe is a polyline centreline in the robot frame and a radius: how far a unit's exit point
may lie from the centreline (the pipe's bore less the unit's own radius). The robot is pushed in
along the pipe's first segment (its entry): at time ``t`` the chain's base has moved ``feed(t)`` mm
along it. Beyond the pipe's two ends there is no wall (it is open).

What the wall does, each plant step (``SimChain._pipe_step``):

- a unit exit point ``e`` mm outside the radius is pushed back towards the centreline with
  ``wall_stiffness × e`` N;
- joints whose rings are not meshed (a slack group) turn where that push takes them: one damped
  Gauss-Newton step per plant step on the energy ``½ k_w Σ e² + ½ k_s (ΣΔ)²`` (the shaft, fixed
  to the last unit, winds as they turn and pushes back), each joint only while the wall's push
  beats the joint's friction, at most ``WALL_RATE_RAD_S``;
- meshed rings feel the wall's moment about their axes too: the tooth-flank model lets them
  climb their flanks (or stay up them: friction) against it;
- on meshed rings the pushes are external loads: the lever model (``loads.joint_loads``) tips or
  lifts them like any other load (``wall_moments_nmm``: the moments of every contact at once).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from plc_ctrl.model.kinematics import chain_frames
from plc_ctrl.model.stiffness import opening_lever_mm

WALL_RATE_RAD_S = 3.0  # the most the wall turns a free joint (the same damping as a slip)
_H_RAD = 1e-5  # finite-difference step of the conform's Jacobian
CONFORM_MARGIN_MM = 0.5  # the wall pushes a slack unit until it is this far inside
FLANK_RATE_RAD_S = 5.0  # how fast a ring slides on its flanks against the wall (sim/plant.py _flank_climb)
CONFORM_DAMPING_NMM_PER_RAD = 1000.0  # Levenberg-Marquardt damping: a joint far from any contact barely moves


@dataclass(frozen=True)
class Pipe:
    chain: str
    centerline_mm: tuple[tuple[float, float, float], ...]
    radius_mm: float
    wall_stiffness_n_per_mm: float = 5.0
    feed: tuple[tuple[float, float], ...] = ((0.0, 0.0),)  # (t_s, mm pushed in), piecewise linear

    def feed_mm(self, now_s: float) -> float:
        ts, mm = zip(*self.feed)
        return float(np.interp(now_s, ts, mm))

    def entry_direction(self) -> np.ndarray:
        c = np.asarray(self.centerline_mm, float)
        d = c[1] - c[0]
        return d / np.linalg.norm(d)


def wall_penetration_mm(pipe: Pipe, points_mm: np.ndarray, margin_mm: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Per point (…, 3, robot frame): how far outside the radius (less ``margin_mm``) it is (≥ 0;
    0 beyond the pipe's ends) and the unit vector from it towards the centreline. Vectorised
    over points and segments."""
    c = np.asarray(pipe.centerline_mm, float)
    a, b = c[:-1], c[1:]
    ab = b - a
    length2 = np.einsum("sk,sk->s", ab, ab)
    rel = points_mm[..., None, :] - a  # (…, S, 3)
    t_raw = np.einsum("...sk,sk->...s", rel, ab) / length2
    t = np.clip(t_raw, 0.0, 1.0)
    nearest = a + t[..., None] * ab
    gap = nearest - points_mm[..., None, :]
    dist = np.linalg.norm(gap, axis=-1)
    best = np.argmin(dist, axis=-1)
    d = np.take_along_axis(dist, best[..., None], -1)[..., 0]
    g = np.take_along_axis(gap, best[..., None, None], -2)[..., 0, :]
    tb = np.take_along_axis(t_raw, best[..., None], -1)[..., 0]
    beyond = ((best == 0) & (tb < 0.0)) | ((best == len(ab) - 1) & (tb > 1.0))
    inward = g / np.maximum(d, 1e-12)[..., None]
    e = np.where(beyond, 0.0, np.maximum(d - (pipe.radius_mm - margin_mm), 0.0))
    return e, inward


def unit_exits_robot_mm(geometry, q_rad, fed_mm: np.ndarray) -> np.ndarray:
    """The exit point of every unit, (…, n, 3) in the robot frame, the base fed in by ``fed_mm``."""
    _, p = chain_frames(q_rad, geometry.length_mm, geometry.beta_rad)
    return geometry.to_robot_mm(p[..., 1:, :]) + fed_mm


def conform_step_rad(pipe: Pipe, geometry, q_rad: np.ndarray, free: np.ndarray, fed_mm: np.ndarray,
                     shaft_k_nmm_per_rad: float, friction_nmm: float, dt_s: float) -> np.ndarray:
    """How far the wall turns each free joint this step (0 for the others).

    A damped Gauss-Newton step on ``½ k_w Σ r² + ½ k_s (ΣΔ)²`` over the free joints (the shaft
    winds as they turn and resists; what its twist drives is the plant's shaft step), with
    ``r`` each unit's distance beyond ``radius − CONFORM_MARGIN_MM`` (the wall pushes a unit until it
    is a little inside); the Jacobian by forward differences, all free joints in one batched
    forward kinematics. A joint the wall pushes with no more than its friction stays. The step is
    scaled down as a whole so no joint turns faster than ``WALL_RATE_RAD_S``."""
    idx = np.flatnonzero(free)
    if not len(idx):
        return np.zeros_like(q_rad)
    m = len(idx)
    dq = np.zeros((m + 1, len(q_rad)))
    dq[np.arange(m), idx] = _H_RAD
    d, _ = wall_penetration_mm(pipe, unit_exits_robot_mm(geometry, q_rad + dq, fed_mm), CONFORM_MARGIN_MM)
    r = d[-1]
    J = (d[:m] - r).T / _H_RAD  # (n units, m joints): mm per rad
    k_w = pipe.wall_stiffness_n_per_mm
    push = -k_w * (J.T @ r)  # the wall's moment about each free joint, N·mm (the shaft's own drive is the plant's)
    moving = np.abs(push) > friction_nmm
    out = np.zeros_like(q_rad)
    if not moving.any():
        return out
    Jm = J[:, moving]
    ones = np.ones(int(moving.sum()))
    A = k_w * Jm.T @ Jm + shaft_k_nmm_per_rad * np.outer(ones, ones) + CONFORM_DAMPING_NMM_PER_RAD * np.eye(len(ones))
    step = np.linalg.solve(A, push[moving])
    fastest = float(np.max(np.abs(step)))
    limit = WALL_RATE_RAD_S * dt_s
    if fastest > limit:
        step *= limit / fastest
    out[idx[moving]] = step
    return out


@dataclass
class WallPush:
    """What the wall does to a chain's joints this step (per joint, N·mm and N·mm/rad), and its
    force on each unit's exit (n, 3) N, robot frame."""

    opening_nmm: np.ndarray  # about each ring's worst fulcrum: the lever model's
    axial_nmm: np.ndarray  # about each joint's axis: the teeth's (tooth-flank model)
    opening_k_nmm_per_rad: np.ndarray  # the wall's stiffness against a ring tipping open
    axial_k_nmm_per_rad: np.ndarray  # … and against a joint turning (up its flanks)
    force_n: np.ndarray

    def touching(self) -> bool:
        return bool(self.force_n.any())


def wall_push(pipe: Pipe, geometry, q_rad: np.ndarray, fed_mm: np.ndarray) -> WallPush:
    """The wall's push on every unit outside the radius, as the joints feel it. One forward
    kinematics, every (contact, joint) pair at once — per contact the moments
    ``model.stiffness.load_moments_nmm`` gives a single load.

    The wall is a displacement, not a weight: a joint tipping open by ``θ`` (or turning) moves the
    contact off the wall by its lever × ``θ``, so the push falls as the joint gives. That is the
    stiffness ``Σ k_w lever²`` added to the joint's own: the wall can open or turn a ring by at
    most what takes its unit off the wall."""
    R, p = chain_frames(q_rad, geometry.length_mm, geometry.beta_rad)
    e, inward = wall_penetration_mm(pipe, geometry.to_robot_mm(p[1:]) + fed_mm)
    force = (pipe.wall_stiffness_n_per_mm * e)[:, None] * inward
    n = len(q_rad)
    touching = np.flatnonzero(e > 0.0)
    if not len(touching):
        z = np.zeros(n)
        return WallPush(z, z, z, z, force)
    f_chain = geometry.vector_to_chain(force[touching])  # (c, 3)
    mag = np.linalg.norm(f_chain, axis=-1)
    point = p[touching + 1]  # (c, 3): unit i's exit is frame i
    lever = np.einsum("nji,cnj->cni", R[:n], point[:, None, :] - p[None, :n])  # joint j sits in frame j
    u_loc = np.einsum("nji,cj->cni", R[:n], f_chain / mag[:, None])
    loaded = np.arange(n)[None, :] < (touching + 1)[:, None]  # joints proximal to the contact
    open_arm = np.where(loaded, np.clip(opening_lever_mm(lever, u_loc, geometry.fulcrum_mm), 0.0, None), 0.0)
    axial_arm = np.where(loaded, np.cross(lever, u_loc)[..., 2], 0.0)
    k_w = pipe.wall_stiffness_n_per_mm
    return WallPush((mag[:, None] * open_arm).sum(axis=0), (mag[:, None] * axial_arm).sum(axis=0),
                    k_w * np.sum(open_arm ** 2, axis=0), k_w * np.sum(axial_arm ** 2, axis=0), force)
