"""Inverse kinematics over the discrete tooth configurations.

Three solvers, all returning the *true* nearest discrete configuration(s):

* :func:`ik_kdtree` -- the paper's Algorithm 2: nearest reachable point in the workspace
  k-d tree, then, among every configuration reaching it, the one that is best by a cost.
* :class:`MitmSolver` / :func:`ik_mitm` -- exact meet-in-the-middle for chains too long to
  enumerate.  Split the chain into a proximal part (joints 1..k) and a distal part.  Since
  ``|R_p p_d + p_p - t| = |p_d - R_p^T (t - p_p)|``, one k-d tree over the distal tips
  (in the distal base frame) answers, in one vectorised query per proximal configuration,
  the best distal completion; the minimum over proximal configurations is the optimum.
  Cost ``N^k log N^(n-k)`` time and ``N^k + N^(n-k)`` memory instead of ``N^n``.
* :func:`brute_force_nearest` -- reference used in tests and benchmarks.

Tie-break costs (:func:`select_configuration`) choose among all configurations whose tip is
within ``tol_mm`` of the best distance:

* ``"reference"`` -- wrap-aware L2 distance to a reference configuration.  **Deviation from
  the paper:** Algorithm 2 takes the plain L2 norm of the angle difference in degrees, which
  calls 324 deg far (324) from 0 deg although it is one tooth (36 deg) away.  We use
  ``sqrt(sum(wrap(q - q_ref)^2))`` with ``wrap`` to (-pi, pi].
* ``"moves"`` -- number of joints that must move (each is a release/rotate/relock cycle),
  then the reference distance.
* ``"stiffness"`` -- firmed stiffness ``1/(u^T C u)`` along a given direction, highest
  first, then the reference distance.

Ties after the secondary key are broken by the lowest configuration index, so results are
deterministic.

Tendon groups: joints in a multi-joint tendon group cannot be moved one at a time (freeing
the group frees all of them and the shaft is then undetermined), so :func:`solve_ik` solves
only over the individually controllable joints and holds the group joints at their current
angles.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import math

import numpy as np

from .kinematics import ChainGeometry, chain_fk, tooth_angles_rad, wrap_angle_rad
from .workspace import Workspace, build_workspace

__all__ = [
    "IKResult",
    "reference_cost",
    "moves_cost",
    "select_configuration",
    "ik_kdtree",
    "MitmSolver",
    "ik_mitm",
    "brute_force_nearest",
    "solve_ik",
    "joint_angle_sets",
    "AUTO_ENUMERATION_LIMIT",
    "COSTS",
]

COSTS = ("reference", "moves", "stiffness")
AUTO_ENUMERATION_LIMIT = 2_000_000  # N^n above this: meet in the middle
DEFAULT_TOL_MM = 1e-6
TIE_CHUNK = 200_000  # candidates tie-broken at a time (degenerate chains tie by the million)
MAX_TIED_CONFIGURATIONS = 5_000_000


@dataclass(frozen=True)
class IKResult:
    q_rad: np.ndarray  # (n,) chosen configuration
    position_mm: np.ndarray  # (3,) its tip
    error_mm: float  # distance target -> tip
    method: str
    solutions: int  # configurations within tol of the best distance
    candidates_q_rad: np.ndarray = field(repr=False, default=None)  # (k, n); None past MAX_CANDIDATES


# --------------------------------------------------------------------------- costs
def reference_cost(q_rad, reference_q_rad) -> np.ndarray:
    """Wrap-aware L2 distance (rad) of each candidate row to the reference."""
    d = wrap_angle_rad(np.asarray(q_rad, float) - np.asarray(reference_q_rad, float))
    return np.sqrt(np.sum(d * d, axis=-1))


def moves_cost(q_rad, reference_q_rad, teeth: int) -> np.ndarray:
    """Joints that must move: wrap-aware difference of more than half a tooth."""
    d = np.abs(wrap_angle_rad(np.asarray(q_rad, float) - np.asarray(reference_q_rad, float)))
    return np.sum(d > (math.pi / int(teeth)), axis=-1)


def select_configuration(
    q_rad, reference_q_rad=None, cost: str = "reference", *, teeth: int = 10,
    stiffness_fn=None, direction=None,
) -> int:
    """Index of the best candidate row of ``q_rad`` (k, n) under ``cost``.

    ``stiffness_fn(q (k,n)) -> C (k,3,3)`` and a ``direction`` are needed for
    ``cost="stiffness"``.
    """
    q = np.atleast_2d(np.asarray(q_rad, float))
    if len(q) == 1:
        return 0
    ref = np.zeros(q.shape[1]) if reference_q_rad is None else np.asarray(reference_q_rad, float)
    dist = reference_cost(q, ref)
    if cost == "reference":
        keys = (dist,)
    elif cost == "moves":
        keys = (moves_cost(q, ref, teeth), dist)
    elif cost == "stiffness":
        if stiffness_fn is None or direction is None:
            raise ValueError("cost 'stiffness' needs stiffness_fn and direction")
        u = np.asarray(direction, float).reshape(3)
        u = u / np.linalg.norm(u)
        C = stiffness_fn(q)
        k = 1.0 / np.einsum("i,mij,j->m", u, C, u)
        # round so that numerically equal stiffnesses fall through to the distance
        keys = (-np.round(k, 9), dist)
    else:
        raise ValueError(f"unknown cost {cost!r}; expected one of {COSTS}")
    # exact ties go to the lowest configuration (lexicographic in the joint angles, joint 1
    # first), so every method returns the same configuration for the same input
    wrapped = np.round(np.mod(q, 2.0 * math.pi), 9)
    keys = keys + tuple(wrapped[:, j] for j in range(q.shape[1]))
    # np.lexsort: last key is primary
    order = np.lexsort(tuple(reversed(keys)))
    return int(order[0])


# --------------------------------------------------------------------------- k-d tree IK
def ik_kdtree(
    workspace: Workspace, target_mm, reference_q_rad=None, cost: str = "reference", *,
    tol_mm: float = DEFAULT_TOL_MM, teeth: int | None = None, stiffness_fn=None, direction=None,
) -> IKResult:
    """The paper's Algorithm 2 with wrap-aware (and other) tie-breaks."""
    t = np.asarray(target_mm, float).reshape(3)
    d, u = workspace.tree.query(t, k=4)
    within = d <= d[0] + tol_mm + workspace.quantum_mm
    if within.all():  # more than 4 unique points tie: ask for all of them
        ids = np.asarray(workspace.tree.query_ball_point(t, d[0] + tol_mm + workspace.quantum_mm))
    else:
        ids = u[within]
    cfg = workspace.configs_of_unique(ids)
    err = np.linalg.norm(workspace.positions_mm[cfg] - t, axis=1)
    if len(cfg) > 1:  # exact distances: keep only those within tol of the best
        keep = err <= err.min() + tol_mm
        cfg, err = cfg[keep], err[keep]
    q_c = workspace.q_rad(cfg)
    N = teeth if teeth is not None else max(len(s) for s in workspace.angle_sets)
    i = select_configuration(q_c, reference_q_rad, cost, teeth=N, stiffness_fn=stiffness_fn,
                             direction=direction)
    p = workspace.positions_mm[cfg[i]]
    return IKResult(q_rad=q_c[i], position_mm=p, error_mm=float(err[i]),
                    method="kdtree", solutions=int(len(cfg)), candidates_q_rad=q_c)


# --------------------------------------------------------------------------- MITM IK
class MitmSolver:
    """Exact meet-in-the-middle IK for a chain with per-joint angle sets.

    Build once (proximal frames + a workspace over the distal part), then call
    :meth:`solve` per target.
    """

    def __init__(self, length_mm, beta_rad, angle_sets, tool_mm=None, split: int | None = None):
        sets = tuple(np.atleast_1d(np.asarray(s, float)) for s in angle_sets)
        n = len(sets)
        if n < 2:
            raise ValueError("meet-in-the-middle needs at least two joints")
        L = np.broadcast_to(np.asarray(length_mm, float), (n,)).copy()
        b = np.broadcast_to(np.asarray(beta_rad, float), (n,)).copy()
        sizes = np.array([len(s) for s in sets], dtype=float)
        if split is None:  # balance log-sizes: proximal product ~ distal product
            logs = np.cumsum(np.log(sizes))
            split = int(np.argmin(np.abs(logs[:-1] - (logs[-1] - logs[:-1])))) + 1
        if not 1 <= split < n:
            raise ValueError(f"split must be in [1, {n - 1}], got {split}")
        self.n, self.split, self.angle_sets = n, split, sets
        self.length_mm, self.beta_rad = L, b
        self.tool_mm = np.zeros(3) if tool_mm is None else np.asarray(tool_mm, float).reshape(3)
        # distal workspace: tips of joints split..n-1 in the exit frame of unit split-1
        self.distal = build_workspace(L[split:], b[split:], None, self.tool_mm,
                                      angle_sets=sets[split:])
        # proximal frames of every proximal configuration
        grids = np.meshgrid(*sets[:split], indexing="ij")
        self.prox_q = np.stack([g.reshape(-1) for g in grids], axis=-1)  # lexicographic
        self.prox_R, self.prox_p = chain_fk(self.prox_q, L[:split], b[:split])
        rad = np.linalg.norm(self.distal.unique_positions_mm, axis=1)
        self._r_min, self._r_max = float(rad.min()), float(rad.max())

    @property
    def configurations(self) -> int:
        return int(len(self.prox_q)) * self.distal.configurations

    def solve(self, target_mm, reference_q_rad=None, cost: str = "reference", *,
              tol_mm: float = DEFAULT_TOL_MM, teeth: int = 10, stiffness_fn=None,
              direction=None) -> IKResult:
        t = np.asarray(target_mm, float).reshape(3)
        local = np.einsum("mji,mj->mi", self.prox_R, t - self.prox_p)  # R_p^T (t - p_p)
        # Branch and bound: distal tips lie in a shell r_min <= |p_d| <= r_max, so
        # | |local| - |p_d| | is a lower bound per proximal configuration.  Seed an upper
        # bound from the most promising few, then query only those that can still win,
        # with distance_upper_bound so the tree stops early.  Exact: nothing that could
        # be within tol of the optimum is skipped.
        norm = np.linalg.norm(local, axis=1)
        lb = np.maximum(0.0, np.maximum(norm - self._r_max, self._r_min - norm))
        slack = tol_mm + self.distal.quantum_mm
        seed = np.argpartition(lb, min(63, len(lb) - 1))[:64]
        ub = float(self.distal.tree.query(local[seed])[0].min())
        cand = np.flatnonzero(lb <= ub + slack)
        d_c, _ = self.distal.tree.query(local[cand], distance_upper_bound=ub + slack + 1e-9)
        best = float(d_c.min())
        r = best + slack
        sel = cand[d_c <= r]
        hits = self.distal.tree.query_ball_point(local[sel], r)
        # every (proximal row, distal unique point) pair, then every configuration at each point
        sizes = np.fromiter((len(h) for h in hits), dtype=np.int64, count=len(hits))
        uniq = np.concatenate([np.asarray(h, dtype=np.int64) for h in hits]) if len(hits) else np.empty(0, np.int64)
        rows_of_uniq = np.repeat(sel, sizes)
        per_uniq = self.distal.starts[uniq + 1] - self.distal.starts[uniq]
        if per_uniq.sum() > MAX_TIED_CONFIGURATIONS:
            raise ValueError(f"{int(per_uniq.sum())} configurations reach the nearest point: a degenerate chain "
                             f"(straight units?) — tie-breaking stops at {MAX_TIED_CONFIGURATIONS}")
        # tie-break chunk by chunk: exact (a total order), and bounded in memory when a
        # degenerate chain (straight units) puts millions of configurations at one point
        bounds = np.searchsorted(np.cumsum(per_uniq), np.arange(TIE_CHUNK, per_uniq.sum() + TIE_CHUNK, TIE_CHUNK))
        winners_q, winners_tip, winners_err, kept, all_q = [], [], [], 0, []
        lo = 0
        for hi in np.unique(np.minimum(bounds + 1, len(uniq))):  # loop over chunks, not configurations
            if hi <= lo:
                continue
            u, rows, cnt = uniq[lo:hi], rows_of_uniq[lo:hi], per_uniq[lo:hi]
            lo = hi
            dist_cfgs = self.distal.configs_of_unique(u)
            prox_rows = np.repeat(rows, cnt)
            tips = self._tips(prox_rows, dist_cfgs)
            err = np.linalg.norm(tips - t, axis=1)
            keep = err <= best + tol_mm  # exact distances: drop those only within the quantum slack
            if not keep.any():
                continue
            q_c = np.concatenate([self.prox_q[prox_rows[keep]], self.distal.q_rad(dist_cfgs[keep])], axis=1)
            i = select_configuration(q_c, reference_q_rad, cost, teeth=teeth,
                                     stiffness_fn=stiffness_fn, direction=direction)
            winners_q.append(q_c[i])
            winners_tip.append(tips[keep][i])
            winners_err.append(err[keep][i])
            kept += int(keep.sum())
            if kept <= TIE_CHUNK:
                all_q.append(q_c)
        wq = np.stack(winners_q)
        i = select_configuration(wq, reference_q_rad, cost, teeth=teeth,
                                 stiffness_fn=stiffness_fn, direction=direction)
        return IKResult(q_rad=wq[i], position_mm=winners_tip[i], error_mm=float(winners_err[i]), method="mitm",
                        solutions=kept, candidates_q_rad=np.concatenate(all_q) if kept <= TIE_CHUNK else None)

    def _tips(self, prox_rows, dist_cfgs):
        pd = self.distal.positions_mm[dist_cfgs]
        return np.einsum("mij,mj->mi", self.prox_R[prox_rows], pd) + self.prox_p[prox_rows]


def ik_mitm(geometry: ChainGeometry, target_mm, reference_q_rad=None, cost="reference", *,
            angle_sets=None, split=None, **kw) -> IKResult:
    sets = angle_sets if angle_sets is not None else joint_angle_sets(geometry)
    solver = MitmSolver(geometry.length_mm, geometry.beta_rad, sets, geometry.tool_mm, split)
    return solver.solve(target_mm, reference_q_rad, cost, teeth=geometry.teeth, **kw)


# --------------------------------------------------------------------------- reference
def brute_force_nearest(positions_mm, target_mm):
    """(distance, indices of all configurations at that distance +1e-9) by exhaustive search."""
    d = np.linalg.norm(np.asarray(positions_mm) - np.asarray(target_mm, float).reshape(3), axis=1)
    m = d.min()
    return float(m), np.flatnonzero(d <= m + 1e-9)


# --------------------------------------------------------------------------- front door
def joint_angle_sets(geometry: ChainGeometry, current_q_rad=None) -> tuple:
    """Per-joint angle choices: all teeth for individually controllable joints; the current
    angle for joints of a multi-joint tendon group (they cannot move one by one)."""
    teeth = tooth_angles_rad(geometry.teeth)
    free = geometry.individually_controllable
    cur = np.zeros(geometry.n) if current_q_rad is None else np.asarray(current_q_rad, float)
    if not free.all() and current_q_rad is None:
        raise ValueError(
            f"{geometry.name}: joints {list(np.flatnonzero(~free) + 1)} are in multi-joint tendon "
            "groups; IK needs their current angles (reference)"
        )
    return tuple(teeth if free[j] else np.array([cur[j]]) for j in range(geometry.n))


def solve_ik(
    geometry: ChainGeometry, target_mm, reference_q_rad=None, *, method: str = "auto",
    cost: str = "reference", direction=None, tol_mm: float = DEFAULT_TOL_MM,
    workspace: Workspace | None = None, stiffness_model: str = "paper",
) -> IKResult:
    """IK for a chain: ``method`` in {"auto", "kdtree", "mitm"}.

    ``reference_q_rad`` is both the tie-break reference and the current angles of joints
    that cannot move individually.  ``workspace`` may be a prebuilt (cached) workspace with
    matching angle sets.  ``auto`` enumerates up to :data:`AUTO_ENUMERATION_LIMIT`
    configurations and uses meet-in-the-middle beyond.
    """
    sets = joint_angle_sets(geometry, reference_q_rad)
    size = int(np.prod([len(s) for s in sets], dtype=object))
    if method == "auto":
        method = "kdtree" if size <= AUTO_ENUMERATION_LIMIT or len(sets) < 2 else "mitm"
    stiffness_fn = None
    if cost == "stiffness":
        from .stiffness import firmed_compliance_q

        stiffness_fn = lambda q: firmed_compliance_q(geometry, q, model=stiffness_model)  # noqa: E731
        if direction is None:
            raise ValueError("cost 'stiffness' needs a direction")
    kw = dict(tol_mm=tol_mm, stiffness_fn=stiffness_fn, direction=direction)
    if method == "kdtree":
        if workspace is None or workspace.sizes != tuple(len(s) for s in sets) or not all(
            np.array_equal(a, b) for a, b in zip(workspace.angle_sets, sets)
        ):
            workspace = build_workspace(geometry, angle_sets=sets)
        return ik_kdtree(workspace, target_mm, reference_q_rad, cost, teeth=geometry.teeth, **kw)
    if method == "mitm":
        if len(sets) < 2:
            raise ValueError("method 'mitm' needs at least two joints")
        return ik_mitm(geometry, target_mm, reference_q_rad, cost, angle_sets=sets, **kw)
    raise ValueError(f"unknown IK method {method!r}; expected auto, kdtree or mitm")
