"""Stiffness models of a PLC chain (paper Section V and Appendix B).

Firmed stiffness
    All joints locked, the chain is one elastic body.  :func:`firmed_compliance` is the
    paper's eq. 12 (``eq:displace_predict``)::

        C = sum_i [ L v_i v_i^T / (E A) + L^3 / (3 E I) (I - v_i v_i^T) ]

    with ``v_i`` the axis at the base of unit i.  It is a *compliance* (``delta = C F``;
    the paper calls it K_n).  Eq. 12 keeps, per unit, only the unit's own cantilever
    term: the moment that a tip force exerts on a proximal unit through the lever arm of
    the distal units is dropped.  :func:`beam_chain_compliance` (``model="beam"``) is the
    complete Castigliano result for the same beam model (bending about both axes normal to
    the centre curve with moment ``(p_tip - x) x F``, axial force along the tangent,
    torsion carried by the skin and the teeth), integrated along the curved centre line by
    Gauss-Legendre quadrature.  It equals eq. 12 for a single straight unit loaded at its
    end and is (much) softer for long chains, consistent with the paper's observation that
    eq. 12 over-predicts the measured multi-unit stiffness.

    *Which second moment.*  The paper writes ``I`` and calls it the "polar moment of
    inertia".  With Table I (spine 8/2 mm, E = 100-130 MPa) and the push point 20 mm above
    the fulcrum, the polar moment ``J = pi (D^4 - d^4)/32 = 400.6 mm^4`` gives
    ``3 E J / h^3 = 15.0-19.5 N/mm`` -- the measured ~15 N/mm at E = 100 MPa -- while the
    textbook bending moment ``I = J/2`` gives 7.5-9.8 N/mm.  The default
    (``ChainGeometry.second_moment = "polar"``) therefore follows the paper; it is best
    read as an effective bending rigidity that also lumps in the shaft, rings and skin.

Loosening threshold (lever model, vector form)
    A locked joint opens when the load's moment about a fulcrum on the ring edge beats the
    tendons'.  In the joint frame (origin: ring centre, z: joint axis pointing distally),
    for a force ``F = F u`` at ``l`` and two tendons of tension T on a symmetric pair of
    holes, the opening moment about the tangent line through the fulcrum at azimuth phi is
    ``F [(l x u) . a(phi) + r u_z]`` against ``2 r T`` (``a(phi) = z x (cos phi, sin phi, 0)``,
    ``r`` the fulcrum radius).  The worst fulcrum gives the threshold::

        F_th = 2 r T / ( |(l x u)_xy| + r u_z )

    and the worst direction ``u`` gives ``F_th = 2 r T / sqrt(l_z^2 + (rho + r)^2)``
    (``rho`` the radial offset of the load point).  For the paper's unit (r = 6 mm, load
    20 mm above, horizontal force) ``F_th = 2 * 6 * T / 20 = 0.6 T``.  The paper's
    fulcrum-specific torques ``tau_ext = (p_ext - p_fu) x F`` and ``tau_res = -2 p_fu x T``
    are in :func:`lever_torques_nmm`.  *Reading:* the paper's 6 mm is the tendon-hole
    radius; the lever arm of the tension is the fulcrum's distance from the axis, so the
    fulcrum radius defaults to the tendon radius (``ChainGeometry.fulcrum_radius_mm``).
    The moment about the joint axis is carried by the teeth and ignored.

Loosening stiffness
    Beyond the threshold the distal unit tips about the fulcrum by ``theta``; the tendon
    legs (axial stiffness ``k_t`` each, held by position-controlled actuators) stretch by
    their distance from the fulcrum line times ``theta``.  With tendon holes at ``+-r_t``
    at angle ``psi`` to the load plane and the fulcrum at ``r``, the added rotational
    stiffness is ``2 k_t (r^2 + r_t^2 cos^2 psi)`` (independent of T, as the paper
    predicts), plus a slack-joint stiffness from shaft and skin.  A horizontal push at
    height ``h`` then sees ``F = k_f d`` up to ``F_th`` and a slope
    ``1 / (1/k_f + h^2 / k_rot)`` beyond (:func:`force_deflection_n`).  At ``T = 0`` the
    tendons are slack: only the shaft/skin stiffness remains.

Normalised stiffness (Appendix B)
    ``K_nb = K_b L^3 / R^4`` (:func:`normalized_stiffness`); the comparison table ships as
    ``plc_ctrl/model/data/stiffness_comparison.csv`` (parse with
    :func:`parse_comparison_csv`).
"""
from __future__ import annotations

import csv
import io
import math

import numpy as np

from .kinematics import ChainGeometry, arc_coefficients, chain_frames, rot_z

__all__ = [
    "firmed_compliance",
    "beam_chain_compliance",
    "firmed_compliance_q",
    "directional_stiffness_n_per_mm",
    "stiffness_xyz_n_per_mm",
    "sphere_directions",
    "anisotropy_sphere",
    "single_unit_firmed_stiffness_n_per_mm",
    "lever_torques_nmm",
    "opening_lever_mm",
    "worst_opening_lever_mm",
    "loosening_threshold_n",
    "joint_levers_mm",
    "joint_loosening_thresholds_n",
    "required_tension_n",
    "required_joint_tensions_n",
    "required_group_tensions_n",
    "load_moments_nmm",
    "ring_lift_mm",
    "loosening_rotational_stiffness_nmm_per_rad",
    "force_deflection_n",
    "deflection_mm",
    "normalized_stiffness",
    "parse_comparison_csv",
]


# =========================================================================== firmed
def firmed_compliance(axes, length_mm, youngs_modulus_mpa, second_moment_mm4, area_mm2):
    """Paper eq. 12: compliance (mm/N) from unit base axes ``axes`` (..., n, 3)."""
    v = np.asarray(axes, float)
    n = v.shape[-2]
    L = np.broadcast_to(np.asarray(length_mm, float), (n,))
    E, I, A = float(youngs_modulus_mpa), float(second_moment_mm4), float(area_mm2)
    vv = v[..., :, None] * v[..., None, :]  # (..., n, 3, 3)
    a = (L / (E * A))[:, None, None]
    b = (L**3 / (3.0 * E * I))[:, None, None]
    return np.sum(a * vv + b * (np.eye(3) - vv), axis=-3)


_GAUSS_X, _GAUSS_W = np.polynomial.legendre.leggauss(6)


def beam_chain_compliance(geometry: ChainGeometry, q_rad, *, tool: bool = True):
    """Complete Castigliano tip compliance (mm/N) of the locked chain: (M,3,3) or (3,3).

    Bending (flexibility ``1/(E I)`` about the two axes normal to the centre curve) under
    the moment ``(p_tip - x(s)) x F`` and axial compliance ``1/(E A)`` along the tangent,
    integrated over every unit's circular centre line with 6-point Gauss-Legendre.
    Torsion is taken as rigid (skin + teeth); shear is neglected.  The tool is rigid.
    """
    q = np.asarray(q_rad, float)
    single = q.ndim == 1
    q2 = np.atleast_2d(q)
    Rf, pf = chain_frames(q2, geometry.length_mm, geometry.beta_rad)
    tip = pf[:, -1] + (Rf[:, -1] @ geometry.tool_mm if tool else 0.0)
    E, I, A = geometry.youngs_modulus_mpa, geometry.bending_moment_mm4, geometry.area_mm2
    M = q2.shape[0]
    C = np.zeros((M, 3, 3))
    eye = np.eye(3)
    for i in range(geometry.n):
        L, b = geometry.length_mm[i], geometry.beta_rad[i]
        s = 0.5 * L * (_GAUSS_X + 1.0)  # (G,)
        w = 0.5 * L * _GAUSS_W
        bs = b * s / L
        radial, axial = arc_coefficients(s, bs)
        c_loc = np.stack([radial, np.zeros_like(s), axial], -1)  # (G,3)
        t_loc = np.stack([np.sin(bs), np.zeros_like(s), np.cos(bs)], -1)
        Rb = Rf[:, i] @ rot_z(q2[:, i])  # (M,3,3)
        x = pf[:, i, None, :] + np.einsum("mij,gj->mgi", Rb, c_loc)  # (M,G,3)
        t = np.einsum("mij,gj->mgi", Rb, t_loc)
        r = tip[:, None, :] - x
        txr = np.cross(t, r)
        rr = np.einsum("mgi,mgi->mg", r, r)
        dens = (
            rr[..., None, None] * eye
            - r[..., :, None] * r[..., None, :]
            - txr[..., :, None] * txr[..., None, :]
        ) / (E * I) + t[..., :, None] * t[..., None, :] / (E * A)
        C += np.einsum("g,mgij->mij", w, dens)
    return C[0] if single else C


def firmed_compliance_q(geometry: ChainGeometry, q_rad, model: str = "paper"):
    """Firmed tip compliance (mm/N) for configurations ``q_rad`` (M, n) or (n,).

    ``model="paper"``: eq. 12; ``model="beam"``: :func:`beam_chain_compliance`.
    """
    if model == "beam":
        return beam_chain_compliance(geometry, q_rad)
    if model != "paper":
        raise ValueError(f"unknown stiffness model {model!r}; expected 'paper' or 'beam'")
    Rf, _ = chain_frames(q_rad, geometry.length_mm, geometry.beta_rad)
    axes = Rf[..., :-1, :, 2]
    return firmed_compliance(axes, geometry.length_mm, geometry.youngs_modulus_mpa,
                             geometry.bending_moment_mm4, geometry.area_mm2)


def directional_stiffness_n_per_mm(C, direction):
    """``k(u) = 1 / (u^T C u)`` for unit direction(s) ``u`` (..., 3), broadcasting with C."""
    u = np.asarray(direction, float)
    u = u / np.linalg.norm(u, axis=-1, keepdims=True)
    return 1.0 / np.einsum("...i,...ij,...j->...", u, np.asarray(C, float), u)


def stiffness_xyz_n_per_mm(C):
    """Directional stiffness along world x, y, z: (..., 3) (fig:omnistiffness D)."""
    C = np.asarray(C, float)
    return 1.0 / np.diagonal(C, axis1=-2, axis2=-1)


def sphere_directions(n_polar: int = 18, n_azimuth: int = 36) -> np.ndarray:
    """Unit directions on a polar x azimuth grid (spherical sampling): (n_polar*n_azimuth, 3)."""
    th = (np.arange(n_polar) + 0.5) * math.pi / n_polar
    ph = np.arange(n_azimuth) * 2.0 * math.pi / n_azimuth
    T, P = np.meshgrid(th, ph, indexing="ij")
    return np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3)


def anisotropy_sphere(C, directions=None, force_n: float = 50.0):
    """fig:omnistiffness C: tip displacement under ``force_n`` along each direction.

    Returns ``(directions (D,3), displacement_mm (...,D,3), secant_stiffness (...,D),
    directional_stiffness (...,D))`` where the secant stiffness is ``|F| / |delta|`` (the
    paper's colour, which it writes as |delta|/|F|) and the directional stiffness is
    ``1/(u^T C u)``.
    """
    u = sphere_directions() if directions is None else np.asarray(directions, float)
    u = u / np.linalg.norm(u, axis=-1, keepdims=True)
    C = np.asarray(C, float)
    disp = np.einsum("...ij,dj->...di", C, force_n * u)
    secant = force_n / np.linalg.norm(disp, axis=-1)
    directional = 1.0 / np.einsum("di,...ij,dj->...d", u, C, u)
    return u, disp, secant, directional


def single_unit_firmed_stiffness_n_per_mm(geometry: ChainGeometry, height_mm: float | None = None,
                                          direction=(1.0, 0.0, 0.0), youngs_modulus_mpa=None):
    """The paper's single-unit push: eq. 12 for one spine of length ``height_mm`` (the load
    height above the fulcrum, default ``geometry.fulcrum_height_mm``) along the ring axis z,
    pushed along ``direction``.  Horizontal push: ``3 E I / h^3``."""
    h = geometry.fulcrum_height_mm if height_mm is None else float(height_mm)
    E = geometry.youngs_modulus_mpa if youngs_modulus_mpa is None else youngs_modulus_mpa
    E = np.asarray(E, float)
    C = firmed_compliance(np.array([[0.0, 0.0, 1.0]]), [h], 1.0, geometry.bending_moment_mm4,
                          geometry.area_mm2)
    return E * directional_stiffness_n_per_mm(C, direction)


# =========================================================================== threshold
def lever_torques_nmm(p_ext_mm, p_fu_mm, force_n, tension_n):
    """The paper's lever torques: ``tau_ext = (p_ext - p_fu) x F`` and
    ``tau_res = -2 p_fu x T`` (T the tension vector on the distal ring, e.g. (0,0,-T))."""
    p_ext, p_fu = np.asarray(p_ext_mm, float), np.asarray(p_fu_mm, float)
    F, T = np.asarray(force_n, float), np.asarray(tension_n, float)
    return np.cross(p_ext - p_fu, F), -2.0 * np.cross(p_fu, T)


def opening_lever_mm(lever_mm, direction, fulcrum_radius_mm):
    """Opening moment per newton at the worst fulcrum: ``|(l x u)_xy| + r u_z`` (mm).

    ``lever_mm`` is the load point and ``direction`` the force direction, both in the joint
    frame (ring centre, z distal); broadcasts.  Non-positive: the load cannot open the joint.
    """
    l = np.asarray(lever_mm, float)
    u = np.asarray(direction, float)
    u = u / np.linalg.norm(u, axis=-1, keepdims=True)
    m = np.cross(l, u)
    return np.hypot(m[..., 0], m[..., 1]) + float(fulcrum_radius_mm) * u[..., 2]


def worst_opening_lever_mm(lever_mm, fulcrum_radius_mm):
    """Max over force directions of :func:`opening_lever_mm`: ``sqrt(l_z^2 + (rho + r)^2)``."""
    l = np.asarray(lever_mm, float)
    rho = np.hypot(l[..., 0], l[..., 1])
    return np.hypot(l[..., 2], rho + float(fulcrum_radius_mm))


def _threshold_from_lever(opening_mm, tension_n, r):
    opening = np.asarray(opening_mm, float)
    T = np.asarray(tension_n, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        f = np.where(opening > 0, 2.0 * r * T / np.where(opening > 0, opening, 1.0), np.inf)
    return f


def loosening_threshold_n(tension_n, load_point_mm=(0.0, 0.0, 20.0), direction=(1.0, 0.0, 0.0),
                          fulcrum_radius_mm: float = 6.0):
    """Force magnitude (N) at which a locked joint opens (lever model, vector form).

    ``load_point_mm`` and ``direction`` in the joint frame; ``direction=None`` means the
    worst direction.  Defaults are the paper's single unit: ``F_th = 0.6 T``.
    """
    r = float(fulcrum_radius_mm)
    if direction is None:
        opening = worst_opening_lever_mm(load_point_mm, r)
    else:
        opening = opening_lever_mm(load_point_mm, direction, r)
    return _threshold_from_lever(opening, tension_n, r)


def joint_levers_mm(geometry: ChainGeometry, q_rad, direction=None, load_point_mm=None):
    """Load point (and force direction) in every joint frame.

    The load sits at the tool tip unless ``load_point_mm`` (world frame) is given.  Returns
    ``(lever (..., n, 3), direction_local (..., n, 3) or None)``.  Joint j's frame is the exit
    frame of unit j-1 (the base for j = 1): origin at the ring centre, z its axis.
    """
    Rf, pf = chain_frames(q_rad, geometry.length_mm, geometry.beta_rad)
    if load_point_mm is None:
        load = pf[..., -1, :] + np.einsum("...ij,j->...i", Rf[..., -1, :, :], geometry.tool_mm)
    else:
        load = np.broadcast_to(np.asarray(load_point_mm, float), pf[..., -1, :].shape)
    Rj, oj = Rf[..., :-1, :, :], pf[..., :-1, :]
    lever = np.einsum("...nji,...nj->...ni", Rj, load[..., None, :] - oj)
    if direction is None:
        return lever, None
    u = np.asarray(direction, float)
    u = u / np.linalg.norm(u, axis=-1, keepdims=True)
    u_loc = np.einsum("...nji,...j->...ni", Rj, np.broadcast_to(u, load.shape))
    return lever, u_loc


def _per_joint_tension(geometry: ChainGeometry, tension_n):
    T = np.asarray(tension_n, float)
    return np.broadcast_to(T, T.shape[:-1] + (geometry.n,)) if T.ndim else np.full(geometry.n, float(T))


def joint_loosening_thresholds_n(geometry: ChainGeometry, q_rad, tension_n, direction=None,
                                 load_point_mm=None):
    """Per-joint loosening threshold (N) for a load at the tip: (..., n).

    ``tension_n``: scalar or per joint (n,) (a joint's tension is its group's tendon tension).
    ``direction`` (world) of the load; None: the worst direction for each joint.
    """
    r = geometry.fulcrum_mm
    lever, u = joint_levers_mm(geometry, q_rad, direction, load_point_mm)
    opening = worst_opening_lever_mm(lever, r) if u is None else opening_lever_mm(lever, u, r)
    return _threshold_from_lever(opening, _per_joint_tension(geometry, tension_n), r)


def required_tension_n(force_n, load_point_mm=(0.0, 0.0, 20.0), direction=(1.0, 0.0, 0.0),
                       fulcrum_radius_mm: float = 6.0, safety_factor: float = 1.5):
    """Tendon tension (N) that keeps a joint firm under ``force_n`` with a safety factor:
    ``T = SF * F * opening / (2 r)`` (0 if the load cannot open the joint)."""
    r = float(fulcrum_radius_mm)
    if direction is None:
        opening = worst_opening_lever_mm(load_point_mm, r)
    else:
        opening = opening_lever_mm(load_point_mm, direction, r)
    return float(safety_factor) * np.asarray(force_n, float) * np.clip(opening, 0.0, None) / (2.0 * r)


def required_joint_tensions_n(geometry: ChainGeometry, q_rad, force_n, direction=None,
                              safety_factor: float = 1.5, load_point_mm=None):
    """Per-joint tension (N) for a payload ``force_n`` at the tip: (..., n).

    ``force_n`` may be a magnitude (with ``direction``, None = worst case) or a world force
    vector (3,) when ``direction`` is None and ``force_n`` has shape (3,).
    """
    F = np.asarray(force_n, float)
    if F.shape[-1:] == (3,) and direction is None:
        direction, F = F, np.linalg.norm(F, axis=-1)
    r = geometry.fulcrum_mm
    lever, u = joint_levers_mm(geometry, q_rad, direction, load_point_mm)
    opening = worst_opening_lever_mm(lever, r) if u is None else opening_lever_mm(lever, u, r)
    return float(safety_factor) * np.asarray(F)[..., None] * np.clip(opening, 0.0, None) / (2.0 * r)


def required_group_tensions_n(geometry: ChainGeometry, q_rad, force_n, direction=None,
                              safety_factor: float = 1.5):
    """Per tendon group (in ``geometry.joint_groups`` order): the max over its joints."""
    t = required_joint_tensions_n(geometry, q_rad, force_n, direction, safety_factor)
    return np.stack([t[..., list(g)].max(axis=-1) for g in geometry.joint_groups], axis=-1)


def load_moments_nmm(geometry: ChainGeometry, q_rad, force_n, unit: int = 0, offset_mm=(0.0, 0.0, 0.0)):
    """The moments one load puts on every joint: ``(opening, axial)``, each (..., n) N·mm.

    The force (base frame, N) acts at the exit of unit ``unit`` (0: the tool tip) plus
    ``offset_mm`` in that unit's exit frame. ``opening`` is the load's moment about the worst
    fulcrum of each joint's ring, ``|F| max(0, |(l x u)_xy| + r u_z)`` (the lever model, vector
    form: it opens the joint when it beats ``2 r T``); ``axial`` the moment about the joint's
    axis (carried by the teeth while meshed). Joints distal to the load point carry none of it.
    Vectorised over configurations ``q_rad`` (..., n).
    """
    q = np.asarray(q_rad, float)
    n = geometry.n
    lead = q.shape[:-1]
    Rf, pf = chain_frames(q.reshape(-1, n), geometry.length_mm, geometry.beta_rad)  # any leading axes
    k = n if int(unit) == 0 else int(unit)
    if not 1 <= k <= n:
        raise ValueError(f"{geometry.name}: load unit must be 0 (the tool tip) or 1..{n}, got {unit}")
    offset = np.asarray(offset_mm, float) + (geometry.tool_mm if int(unit) == 0 else 0.0)
    point = pf[..., k, :] + np.einsum("...ij,j->...i", Rf[..., k, :, :], offset)
    f = np.asarray(force_n, float).reshape(3)
    mag = float(np.linalg.norm(f))
    shape = lead + (n,)
    if mag == 0.0:
        return np.zeros(shape), np.zeros(shape)
    Rj, oj = Rf[..., :n, :, :], pf[..., :n, :]  # joint j (0-based) sits in frame j: exit of unit j-1
    lever = np.einsum("...nji,...nj->...ni", Rj, point[..., None, :] - oj)
    u_loc = np.einsum("...nji,j->...ni", Rj, f / mag)
    loaded = np.arange(n) < k
    opening = np.where(loaded, mag * np.clip(opening_lever_mm(lever, u_loc, geometry.fulcrum_mm), 0.0, None), 0.0)
    axial = np.where(loaded, np.cross(lever, u_loc * mag)[..., 2], 0.0)
    return opening.reshape(shape), axial.reshape(shape)


def ring_lift_mm(geometry: ChainGeometry, tension_rise_n):
    """How far an opened ring's far edge has lifted, from its tendon's tension rise (mm).

    The loosening model: a joint tipped open by ``theta`` stretches its tendon legs, which the
    position-held actuator reads as a rise ``k_t r theta`` (``k_t`` one leg's stiffness, ``r``
    the fulcrum radius); the ring's edge opposite the fulcrum lifts ``2 r theta``. So the lift is
    ``2 rise / k_t``, whatever the tension. For a group serving several joints the rise is the sum
    over its opened joints: the value is then the most any one of them can have lifted.
    """
    rise = np.clip(np.asarray(tension_rise_n, float), 0.0, None)
    return 2.0 * rise / geometry.tendon_stiffness_n_per_mm


# =========================================================================== loosening
def loosening_rotational_stiffness_nmm_per_rad(geometry: ChainGeometry, tension_n,
                                               tendon_angle_rad: float = 0.0):
    """Rotational stiffness (N mm/rad) of an opened joint about its fulcrum.

    ``2 k_t (r^2 + r_t^2 cos^2 psi)`` from the tendon pair (only when ``T > 0``: a slack tendon
    adds nothing) plus ``geometry.loose_joint_stiffness_nmm_per_rad`` from shaft and skin.
    """
    r, rt = geometry.fulcrum_mm, geometry.tendon_radius_mm
    kt = geometry.tendon_stiffness_n_per_mm
    tendon = 2.0 * kt * (r**2 + (rt * math.cos(tendon_angle_rad)) ** 2)
    T = np.asarray(tension_n, float)
    return np.where(T > 0, tendon, 0.0) + geometry.loose_joint_stiffness_nmm_per_rad


def _push_params(geometry, tension_n, height_mm, tendon_angle_rad):
    h = geometry.fulcrum_height_mm if height_mm is None else float(height_mm)
    k_f = float(single_unit_firmed_stiffness_n_per_mm(geometry, h))
    k_rot = loosening_rotational_stiffness_nmm_per_rad(geometry, tension_n, tendon_angle_rad)
    k_l = 1.0 / (1.0 / k_f + h * h / k_rot)  # firmed spine in series with the open joint
    f_th = loosening_threshold_n(tension_n, (0.0, 0.0, h), (1.0, 0.0, 0.0), geometry.fulcrum_mm)
    return k_f, k_l, np.asarray(f_th, float)


def force_deflection_n(deflection_mm, tension_n, geometry: ChainGeometry, height_mm=None,
                       tendon_angle_rad: float = 0.0):
    """Push force (N) vs horizontal deflection (mm) of one unit (fig. unlock_stiff B shape).

    Firmed slope ``k_f`` up to ``F_th``, loosening slope ``1/(1/k_f + h^2/k_rot)`` beyond.
    Loading branch only (the measured hysteresis is not modelled).
    """
    k_f, k_l, f_th = _push_params(geometry, tension_n, height_mm, tendon_angle_rad)
    d = np.asarray(deflection_mm, float)
    d_th = f_th / k_f
    return np.where(d <= d_th, k_f * d, f_th + k_l * (d - d_th))


def deflection_mm(force_n, tension_n, geometry: ChainGeometry, height_mm=None,
                  tendon_angle_rad: float = 0.0):
    """Inverse of :func:`force_deflection_n`: deflection (mm) under a push ``force_n``."""
    k_f, k_l, f_th = _push_params(geometry, tension_n, height_mm, tendon_angle_rad)
    F = np.asarray(force_n, float)
    return F / k_f + np.clip(F - f_th, 0.0, None) * (1.0 / k_l - 1.0 / k_f)


# =========================================================================== normalised
def normalized_stiffness(stiffness_n_per_mm, length_mm, radius_mm):
    """Appendix B: ``K_nb = K_b L^3 / R^4`` (N/mm^2)."""
    return np.asarray(stiffness_n_per_mm, float) * np.asarray(length_mm, float) ** 3 / np.asarray(
        radius_mm, float) ** 4


def parse_comparison_csv(text: str) -> dict:
    """Parse ``data/stiffness_comparison.csv`` (Appendix B table) into column arrays.

    Columns: reference, max_n_per_mm, max_normalized, min_n_per_mm, min_normalized, ratio,
    off_plot (1 = marked * in the paper), ours (1 = this design), note.  NA -> nan.
    """
    rows = list(csv.DictReader(io.StringIO(text), skipinitialspace=True))

    def num(s):
        s = (s or "").strip()
        return float("nan") if s.upper() in ("", "NA") else float(s)

    out = {"reference": np.array([r["reference"] for r in rows]),
           "note": np.array([r.get("note", "") or "" for r in rows])}
    for c in ("max_n_per_mm", "max_normalized", "min_n_per_mm", "min_normalized", "ratio"):
        out[c] = np.array([num(r[c]) for r in rows])
    for c in ("off_plot", "ours"):
        out[c] = np.array([bool(int(r[c])) for r in rows])
    return out
