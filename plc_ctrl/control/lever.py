"""The F_th lever model, predictive: does a declared load open a locked joint in a configuration?

A locked joint holds while the load's opening moment about its ring's fulcrum stays below the
tendons' ``2 r T`` (the paper's lever model: ``F_th = 0.6 T`` for its unit). These checks take
configurations in batches (vectorised over them); the planner's move ordering, the stiffness
step's targets, the dry run and the executors all call them, so the dry run and the robot refuse
the same things. A screw's reaction is checked about each ring's axis (``screw_slip``).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from plc_ctrl.config import ChainConfig, RobotConfig, TendonGroupConfig
from plc_ctrl.model.stiffness import load_moments_nmm

from .goals.common import SLACK, DeclaredLoad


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


def per_joint(chain: ChainConfig, by_group: dict[str, float]) -> np.ndarray:
    return np.array([by_group[chain.group_of_joint(j).name] for j in range(1, chain.n_joints + 1)], float)


@functools.lru_cache(maxsize=64)
def chain_geometry(chain: ChainConfig):
    return chain.geometry()


def _margin(chain: ChainConfig, q_rad: np.ndarray, tensions_n: dict[str, float], load: DeclaredLoad,
            safety_factor: float) -> tuple[np.ndarray, np.ndarray, float]:
    """(safety factor × opening moment, per-joint tension) over configurations (..., n)."""
    geometry = chain_geometry(chain)
    moment, _ = load_moments_nmm(geometry, q_rad, geometry.vector_to_chain(load.force_n), load.unit, load.offset_mm)
    return safety_factor * moment, per_joint(chain, tensions_n), geometry.fulcrum_mm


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
    geometry = chain_geometry(chain)
    moment, _ = load_moments_nmm(geometry, np.asarray(q_rad, float), geometry.vector_to_chain(load.force_n), load.unit,
                                 load.offset_mm)
    need = safety_factor * moment / (2.0 * geometry.fulcrum_mm)
    return {g.name: float(max(need[j - 1] for j in g.joints)) for g in groups}




def check_after(cfg: RobotConfig, chain: ChainConfig, q_rad: np.ndarray, tensions: dict[str, float | str],
                load: DeclaredLoad | None) -> str | None:
    """Why the configuration would not hold the declared load with these tensions (None: it
    holds); a slack group holds nothing and is not checked."""
    holding = np.array([tensions[chain.group_of_joint(j).name] != SLACK for j in range(1, chain.n_joints + 1)])
    numeric = {k: (0.0 if v == SLACK else float(v)) for k, v in tensions.items()}
    over = first_overload(chain, np.asarray(q_rad, float)[None, :], numeric, holding, load,
                          cfg.safety.overload_safety_factor)
    return None if over is None else f"chain {chain.name!r}: {over.describe()}"


# ---------------------------------------------------------------------------------------------
# does a screw's reaction slip a locked joint's teeth? (model/teeth.py)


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
    geometry = chain_geometry(chain)
    axes = joint_axes(np.asarray(q_rad, float), geometry.length_mm, geometry.beta_rad)
    pair_known = _pairs_known(np.asarray(known, bool), f)
    cos = np.where(pair_known, axes @ axes[f], -1.0)
    reaction = worst_screw_reaction_nmm(torque_nmm, chain.shaft.friction_nmm, cos)
    per_n = unit_hold_per_tension_mm(chain.units)
    tension = per_joint(chain, tensions_n)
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
