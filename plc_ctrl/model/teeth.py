"""The tooth-flank model: what a meshed ring holds about its joint's axis, and what a screw
driven through the shaft asks of every locked joint.

Hold. A locking ring meshes with ``N`` triangular teeth of height ``h`` at mean radius ``r_t``
(pitch ``p = 2π r_t / N``), its flanks at ``tan φ = h / (p / 2) = h N / (π r_t)`` to the ring's
plane. The tendon presses the ring down with both of its legs, ``2 T``. A torque ``M`` about the
axis pushes the flanks tangentially with ``M / r_t``; the ring climbs (and lifts against the
tendon) once that beats the wedge with friction ``μ``:

    M_hold = 2 T · r_t · (tan φ + μ) / (1 − μ tan φ)

(``μ tan φ ≥ 1`` would be a self-locking wedge: the config refuses it). Pressed off its tooth, the
ring slides back down its flanks (the tendon cams it home) while the torque keeping it up is
below

    M_slide = 2 T · r_t · (tan φ − μ) / (1 + μ tan φ)

(0 when ``tan φ ≤ μ``: it would stay wherever it was put); between the two, friction holds it where
it is. Climbing by ``ℓ`` the ring
lengthens the tendon path by ``ℓ`` (as a ring perched tooth on tooth does), so the tension rises
by ``k ℓ`` and the hold with it; past ``ℓ = h`` the ring crosses the crest and drops onto the next
tooth: the joint has slipped a tooth.

Reaction. The shaft is driven at the chain's base and fixed to the last unit; a screw on the
tool holds the distal body about the screwing joint's axis ``a_f``. Cut the chain at a locked joint
``j``: the distal part feels the shaft's torque ``τ`` along the shaft there (the spine axis, ``a_j``),
the screw's ``−τ_s a_f``, and the rings' moment. So the torque the teeth of joint ``j`` must hold
about its axis is

    M_j = τ − τ_s (a_f · a_j)

— nearly nothing on a straight chain (the tube is not twisted by the shaft inside it), ``τ (1 −
cos 30°) ≈ 0.13 τ`` on the neighbour of the screwing joint for the shipped 30° units, and up to
``2 τ`` on a joint whose axis points back against the screw's (a U-turn). With no screw (or no free
joint) ``τ_s = 0``: every locked joint carries the whole shaft torque — a stall at the torque limit
loads them all.
"""

from __future__ import annotations

import math

import numpy as np


def flank_slope(teeth: int, tooth_radius_mm: float, tooth_height_mm: float) -> float:
    """``tan φ`` of a triangular tooth flank to the ring's plane."""
    return tooth_height_mm * teeth / (math.pi * tooth_radius_mm)


def hold_per_tension_mm(teeth, tooth_radius_mm, tooth_height_mm, friction):
    """``M_hold / T`` (N·mm per N): vectorised over units."""
    teeth = np.asarray(teeth, dtype=float)
    r = np.asarray(tooth_radius_mm, dtype=float)
    slope = np.asarray(tooth_height_mm, dtype=float) * teeth / (math.pi * r)
    mu = np.asarray(friction, dtype=float)
    return 2.0 * r * (slope + mu) / (1.0 - mu * slope)


def slide_per_tension_mm(teeth, tooth_radius_mm, tooth_height_mm, friction):
    """``M_slide / T`` (N·mm per N): below this torque a ring off its tooth slides home."""
    teeth = np.asarray(teeth, dtype=float)
    r = np.asarray(tooth_radius_mm, dtype=float)
    slope = np.asarray(tooth_height_mm, dtype=float) * teeth / (math.pi * r)
    mu = np.asarray(friction, dtype=float)
    return np.maximum(2.0 * r * (slope - mu) / (1.0 + mu * slope), 0.0)


def tooth_hold_torque_nmm(tension_n, teeth, tooth_radius_mm, tooth_height_mm, friction):
    """The torque about its axis a meshed ring holds at tendon tension ``T`` (broadcasts)."""
    return np.asarray(tension_n, dtype=float) * hold_per_tension_mm(teeth, tooth_radius_mm, tooth_height_mm,
                                                                    friction)


def unit_hold_per_tension_mm(units) -> np.ndarray:
    """Per unit config: ``M_hold / T``."""
    return hold_per_tension_mm(*_unit_teeth(units))


def unit_slide_per_tension_mm(units) -> np.ndarray:
    """Per unit config: ``M_slide / T``."""
    return slide_per_tension_mm(*_unit_teeth(units))


def _unit_teeth(units):
    return ([u.teeth for u in units], [u.tooth_radius_mm for u in units], [u.tooth_height_mm for u in units],
            [u.tooth_friction for u in units])


def screw_reaction_nmm(axes, free_joint: int | None, shaft_torque_nmm, screw_torque_nmm):
    """``M_j = τ − τ_s (a_f · a_j)`` per joint: axes (…, n, 3), ``free_joint`` 0-based (None: no
    screw holds, every joint carries ``τ``); the torques broadcast over the leading axes."""
    axes = np.asarray(axes, dtype=float)
    tau = np.asarray(shaft_torque_nmm, dtype=float)[..., None]
    if free_joint is None:
        return np.broadcast_to(tau, axes.shape[:-1]).copy()
    cos = np.einsum("...k,...jk->...j", axes[..., free_joint, :], axes)
    return tau - np.asarray(screw_torque_nmm, dtype=float)[..., None] * cos


def worst_screw_reaction_nmm(torque_nmm: float, friction_nmm: float, cos_axes) -> np.ndarray:
    """The reaction a screw seated at ``torque_nmm`` (the shaft's limit) leaves on each locked
    joint, with the screw holding ``torque − friction`` of it: ``|τ − (τ − f) cos|``. ``cos`` is
    ``a_f · a_j`` (use −1 for a joint whose angle is not known: the worst case, ``2 τ − f``)."""
    cos = np.asarray(cos_axes, dtype=float)
    return np.abs(torque_nmm - max(torque_nmm - friction_nmm, 0.0) * cos)
