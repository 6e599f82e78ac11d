"""The paper's bench experiment, simulated: one locked unit pushed sideways 0 → 8 mm and back.

Quasi-static, displacement-controlled, on the lever model:

- The spine bends with the firmed stiffness ``k_f`` (a cantilever of height ``h``).
- The joint stays closed while the push's moment about the ring's fulcrum ``F h`` is below the
  tendons' ``2 r T`` (so separation at ``F = 2 r T / h``: 0.6 T for r = 6, h = 20 mm). Open, it
  tips by ``theta`` against the tendon stretch and the shaft/skin: ``2 r T + k_rot theta``.
- The teeth's flanks rub while the joint tips (Coulomb moment ``joint_friction_nmm``), opening and
  closing alike: that is the hysteresis on the way back.

The measured figures are read off the simulated curve the way an experimenter would (line fits
over the firmed and the loosened part, the force at which the joint first opens), not copied
from the formulas, so a test of them tests the simulation. A figure the curve does not show is
NaN, and ``null_reasons`` says why: a joint that never opens within the push (a high tension
or a short push) has no separation force and no loosened slope; one that opens at once has no
firmed slope.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from plc_ctrl.model import ChainGeometry
from plc_ctrl.model.stiffness import loosening_rotational_stiffness_nmm_per_rad, single_unit_firmed_stiffness_n_per_mm

PAPER_TENSIONS_N = (0.0, 30.0, 40.0, 50.0)
DEFAULT_JOINT_FRICTION_NMM = 10.0  # assumed: 0.5 N of hysteresis at the 20 mm push point


@dataclass(frozen=True)
class BenchPush:
    tension_n: float
    height_mm: float
    deflection_mm: np.ndarray  # the probe's path, out and back
    force_n: np.ndarray
    opening_rad: np.ndarray
    outbound: np.ndarray  # bool: True on the way out
    firmed_stiffness_n_per_mm: float
    separation_force_n: float
    loosening_stiffness_n_per_mm: float
    max_deflection_mm: float = 8.0

    def null_reasons(self) -> dict[str, str]:
        """Why a figure is NaN, by its key in ``as_json``."""
        out = {}
        push = f"{self.max_deflection_mm:g} mm push"
        if np.isnan(self.separation_force_n):
            out["separation_force_n"] = (f"the joint did not open within the {push} at {self.tension_n:g} N "
                                         f"(the force reached {float(self.force_n.max()):.2f} N)")
        if np.isnan(self.loosening_stiffness_n_per_mm):
            out["loosening_stiffness_n_per_mm"] = (
                f"the joint did not open within the {push}" if np.isnan(self.separation_force_n)
                else f"too little of the {push} left after the joint opened to fit a slope")
        if np.isnan(self.firmed_stiffness_n_per_mm):
            out["firmed_stiffness_n_per_mm"] = "the joint opened at once: no firmed part to fit a slope to"
        return out

    def as_json(self, curve_points: int | None = None) -> dict:
        idx = np.arange(len(self.force_n))
        if curve_points and len(idx) > curve_points:
            idx = np.unique(np.linspace(0, len(idx) - 1, curve_points).round().astype(int))
        return {
            "tension_n": self.tension_n,
            "height_mm": self.height_mm,
            "firmed_stiffness_n_per_mm": round(self.firmed_stiffness_n_per_mm, 4),
            "separation_force_n": round(self.separation_force_n, 4),
            "loosening_stiffness_n_per_mm": round(self.loosening_stiffness_n_per_mm, 4),
            "curve": [{"deflection_mm": round(float(self.deflection_mm[i]), 4),
                       "force_n": round(float(self.force_n[i]), 4),
                       "direction": "out" if self.outbound[i] else "back"} for i in idx],
        }


def simulate_bench_push(geometry: ChainGeometry, tension_n: float, *, height_mm: float | None = None,
                        max_deflection_mm: float = 8.0, step_mm: float = 0.01,
                        joint_friction_nmm: float = DEFAULT_JOINT_FRICTION_NMM) -> BenchPush:
    if tension_n < 0:
        raise ValueError(f"tension_n must be >= 0, got {tension_n}")
    if max_deflection_mm <= 0 or step_mm <= 0:
        raise ValueError("max_deflection_mm and step_mm must be > 0")
    h = float(geometry.fulcrum_height_mm if height_mm is None else height_mm)
    r = geometry.fulcrum_mm
    k_f = float(single_unit_firmed_stiffness_n_per_mm(geometry, h))
    k_rot = float(loosening_rotational_stiffness_nmm_per_rad(geometry, tension_n))
    m_tendon = 2.0 * r * tension_n
    n = int(round(max_deflection_mm / step_mm))
    out = np.linspace(0.0, max_deflection_mm, n + 1)
    path = np.concatenate([out, out[-2::-1]])
    outbound = np.concatenate([np.ones(n + 1, bool), np.zeros(n, bool)])

    # theta where F h balances the resisting moment ± friction, with F = k_f (d - h theta)
    denom = k_rot + k_f * h * h
    theta_open = (k_f * h * path - m_tendon - joint_friction_nmm) / denom
    theta_close = (k_f * h * path - m_tendon + joint_friction_nmm) / denom
    theta = np.empty_like(path)
    t = 0.0
    for i in range(len(path)):  # path-dependent (friction): one pass along the probe's path
        t = min(max(t, theta_open[i]), theta_close[i])
        t = max(t, 0.0)
        theta[i] = t
    force = np.clip(k_f * (path - h * theta), 0.0, None)

    opened = np.flatnonzero(theta[: n + 1] > 0.0)
    if len(opened):
        i_sep = int(opened[0])
        separation = float(force[i_sep - 1]) if i_sep > 0 else 0.0
    else:  # never opened: the largest force says only that separation lies above it
        i_sep, separation = n + 1, float("nan")
    firm = np.arange(1, max(2, i_sep))
    firmed = _slope(path[firm], force[firm]) if len(firm) >= 2 else float("nan")
    d_sep = path[min(i_sep, n)]
    loose = np.flatnonzero((path[: n + 1] >= d_sep + 0.5) & (theta[: n + 1] > 0))
    loosening = _slope(path[loose], force[loose]) if len(loose) >= 2 else float("nan")
    return BenchPush(float(tension_n), h, path, force, theta, outbound, firmed, separation, loosening,
                     float(max_deflection_mm))


def _slope(x: np.ndarray, y: np.ndarray) -> float:
    return float(np.polyfit(x, y, 1)[0])
