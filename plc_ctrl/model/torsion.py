"""Twisting stiffness of the spine and of the origami skin (paper Section V-C).

Spine (a ring-section tube)::

    delta_sigma = T l0 / (J G),   J = pi (c2^4 - c1^4) / 2
                = 2 l0 T / (pi (c2^4 - c1^4) G)

*Reading:* the paper calls c2, c1 the outer and inner *diameters* but writes the polar
moment of a ring as (1/2) pi (c2^4 - c1^4), which is the formula in *radii*.  We take
radii (the formula is then the standard one); with diameters the twist would be 16x
smaller.

Origami skin (a zig-zag bellow whose diameter D(l) runs linearly between the outer diameter
D and the inner diameter d over half a convolution of height h0/2, h0 = l0/N, wall
thickness t, slope neglected as in the paper)::

    J_b(l) = (1/2) pi [ (D(l)/2)^4 - (D(l)/2 - t)^4 ]
    delta_sigma = sum over the 2N half-convolutions of int T / (J_b(l) G) dl

:func:`skin_twist_rad` integrates numerically along the whole skin (every half
convolution separately, 8-point Gauss-Legendre each) so that the independence of the
number of convolutions N is a *result*: substituting l = (h0/2) s in each piece gives
``l0 * int_0^1 T / (J_b(s) G) ds``, which does not contain N.

Units: torque N mm, lengths mm, moduli MPa, angles rad.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["ring_polar_moment_mm4", "spine_twist_rad", "skin_polar_moment_mm4", "skin_twist_rad",
           "twist_stiffness_nmm_per_rad"]

_GX, _GW = np.polynomial.legendre.leggauss(8)


def ring_polar_moment_mm4(outer_radius_mm, inner_radius_mm):
    c2, c1 = np.asarray(outer_radius_mm, float), np.asarray(inner_radius_mm, float)
    return 0.5 * math.pi * (c2**4 - c1**4)


def spine_twist_rad(torque_nmm, length_mm, outer_diameter_mm, inner_diameter_mm, shear_modulus_mpa):
    """Twist of one spine: ``2 l0 T / (pi (c2^4 - c1^4) G)`` with c the radii."""
    c2 = np.asarray(outer_diameter_mm, float) / 2.0
    c1 = np.asarray(inner_diameter_mm, float) / 2.0
    return (2.0 * np.asarray(length_mm, float) * np.asarray(torque_nmm, float)
            / (math.pi * (c2**4 - c1**4) * np.asarray(shear_modulus_mpa, float)))


def skin_polar_moment_mm4(diameter_mm, thickness_mm):
    """``J_b = (1/2) pi [(D/2)^4 - (D/2 - t)^4]`` for the local diameter D."""
    a = np.asarray(diameter_mm, float) / 2.0
    return 0.5 * math.pi * (a**4 - (a - np.asarray(thickness_mm, float)) ** 4)


def skin_twist_rad(torque_nmm, length_mm, outer_diameter_mm, inner_diameter_mm, thickness_mm,
                   shear_modulus_mpa, convolutions: int = 4):
    """Twist of the origami skin over one segment of length ``length_mm`` (rad).

    Broadcasts over torque, lengths, diameters, thickness and modulus; ``convolutions`` is
    an int N >= 1.  The diameter is a triangle wave along the height with N periods.
    """
    N = int(convolutions)
    if N < 1:
        raise ValueError(f"convolutions must be >= 1, got {convolutions}")
    l0 = np.asarray(length_mm, float)
    D = np.asarray(outer_diameter_mm, float)
    d = np.asarray(inner_diameter_mm, float)
    T = np.asarray(torque_nmm, float)
    G = np.asarray(shear_modulus_mpa, float)
    t = np.asarray(thickness_mm, float)
    shape = np.broadcast_shapes(l0.shape, D.shape, d.shape, T.shape, G.shape, t.shape)
    h_half = l0 / (2.0 * N)
    total = np.zeros(shape)
    for k in range(2 * N):  # each half convolution, integrated on the global height axis
        lo = k * h_half
        nodes = lo[..., None] + 0.5 * h_half[..., None] * (_GX + 1.0)  # absolute height
        phase = (nodes - lo[..., None]) / h_half[..., None]  # 0..1 within the piece
        frac = phase if k % 2 == 0 else 1.0 - phase  # D -> d on even pieces, d -> D on odd
        Dl = D[..., None] + (d - D)[..., None] * frac
        integrand = T[..., None] / (skin_polar_moment_mm4(Dl, t[..., None]) * G[..., None])
        total = total + 0.5 * h_half * np.sum(_GW * integrand, axis=-1)
    return total


def twist_stiffness_nmm_per_rad(twist_rad, torque_nmm):
    return np.asarray(torque_nmm, float) / np.asarray(twist_rad, float)
