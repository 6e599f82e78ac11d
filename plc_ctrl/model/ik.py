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

from .grid import NearMask, row_norm
from .kinematics import ChainGeometry, chain_fk, tooth_angles_rad, wrap_angle_rad
from .workspace import Workspace, build_workspace

__all__ = [
    "IKResult",
    "IKBatchResult",
    "ik_kdtree_batch",
    "solve_ik_batch",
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
    "DEFAULT_REACH_TOLERANCE_MM",
    "RESOLUTION_CONFIGURATIONS",
    "reach_tolerance",
]

COSTS = ("reference", "moves", "stiffness")
AUTO_ENUMERATION_LIMIT = 2_000_000  # N^n above this: meet in the middle
DEFAULT_REACH_TOLERANCE_MM = 5.0  # "reachable" on chains too large for their resolution (reach_tolerance)
RESOLUTION_CONFIGURATIONS = 20_000  # up to this many configurations the resolution is the rule (a few ms)
DEFAULT_TOL_MM = 1e-6
MITM_SEED_ROWS = 64  # rows whose nearest distal tip seeds the upper bound
MITM_SEED_SAMPLE = 4096  # rows sampled for zero-lower-bound seeds
MITM_SEED_MORE = 1024  # candidates queried first to tighten it below the near-mask's reach
MITM_MASK_REACH_MM = 0.25
MITM_MASK_MIN_ROWS = 10_000  # proximal rows for which a near-mask pays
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


@dataclass(frozen=True)
class IKBatchResult:
    """One row per target, in order (the fields of :class:`IKResult` as arrays)."""

    q_rad: np.ndarray  # (K, n)
    position_mm: np.ndarray  # (K, 3)
    error_mm: np.ndarray  # (K,)
    solutions: np.ndarray  # (K,) int64
    method: str

    def __len__(self) -> int:
        return len(self.error_mm)

    def result(self, i: int) -> IKResult:
        return IKResult(q_rad=self.q_rad[i], position_mm=self.position_mm[i], error_mm=float(self.error_mm[i]),
                        method=self.method, solutions=int(self.solutions[i]))

    @classmethod
    def of(cls, results, method: str) -> "IKBatchResult":
        return cls(q_rad=np.array([r.q_rad for r in results]), position_mm=np.array([r.position_mm for r in results]),
                   error_mm=np.array([r.error_mm for r in results]),
                   solutions=np.array([r.solutions for r in results], dtype=np.int64), method=method)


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
    keys = _selection_keys(q, reference_q_rad, cost, teeth, stiffness_fn, direction)
    # np.lexsort: last key is primary
    order = np.lexsort(tuple(reversed(keys)))
    return int(order[0])


def _selection_keys(q, reference_q_rad, cost, teeth, stiffness_fn, direction) -> tuple:
    """Sort keys of candidate rows ``q`` (k, n), primary first; ``reference_q_rad`` is (n,)
    or one row per candidate."""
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
    return keys + tuple(wrapped[:, j] for j in range(q.shape[1]))


# --------------------------------------------------------------------------- k-d tree IK
def ik_kdtree(
    workspace: Workspace, target_mm, reference_q_rad=None, cost: str = "reference", *,
    tol_mm: float = DEFAULT_TOL_MM, teeth: int | None = None, stiffness_fn=None, direction=None,
) -> IKResult:
    """The paper's Algorithm 2 with wrap-aware (and other) tie-breaks.

    Fast path: when the nearest reachable point is the only one within ``tol_mm`` (+ the
    position quantum) and one configuration reaches it, that is the answer whatever the cost:
    no tie-break.  The cell index proves it for most targets near the workspace with one
    cheap ball query; the others ask the tree for their 4 nearest points first.
    """
    if cost not in COSTS:
        raise ValueError(f"unknown cost {cost!r}; expected one of {COSTS}")
    t = np.asarray(target_mm, float).reshape(3)
    hit = workspace.cell_index.nearest(t, tol_mm + workspace.quantum_mm)
    if hit is not None and hit[2] == 1:
        cfg = int(workspace.lone_configuration[hit[0]])
        if cfg >= 0:
            return _single_result(workspace, cfg, hit[1])  # the index's distance is numpy's norm
    return _ik_kdtree_tree(workspace, t, reference_q_rad, cost, tol_mm=tol_mm, teeth=teeth,
                           stiffness_fn=stiffness_fn, direction=direction)


def _single_result(workspace: Workspace, cfg: int, error_mm: float) -> IKResult:
    """The result for a target whose nearest point has one configuration and no rival.

    Built without the frozen dataclass's ``__init__``, which costs ~1.4 us where filling the
    instance dict costs ~0.5 us: the same fields, each set once (the tests hold every field
    of the result to the tree path's)."""
    q = workspace.q_rad_of(cfg)
    r = _new_result(IKResult)
    r.__dict__.update(q_rad=q, position_mm=workspace.positions_mm[cfg], error_mm=error_mm, method="kdtree",
                      solutions=1, candidates_q_rad=q[None])
    return r


_new_result = object.__new__


def _ik_kdtree_tree(workspace: Workspace, t, reference_q_rad, cost, *, tol_mm, teeth, stiffness_fn,
                    direction) -> IKResult:
    """Algorithm 2 through the k-d tree: every configuration within ``tol_mm`` of the best."""
    d, u = workspace.tree.query(t, k=4)
    within = d <= d[0] + tol_mm + workspace.quantum_mm
    if within.sum() == 1 and workspace.lone_configuration[u[0]] >= 0:  # no rival
        cfg = int(workspace.lone_configuration[u[0]])
        return _single_result(workspace, cfg, row_norm(workspace.positions_mm[cfg].tolist(), t.tolist()))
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


def ik_kdtree_batch(
    workspace: Workspace, targets_mm, reference_q_rad=None, cost: str = "reference", *,
    tol_mm: float = DEFAULT_TOL_MM, teeth: int | None = None, stiffness_fn=None, direction=None,
) -> IKBatchResult:
    """:func:`ik_kdtree` for K targets at once, row for row the same answers.

    One vectorised tree query (k=2) finds the targets whose nearest point is the only one
    within ``tol_mm`` (+ quantum).  When one configuration reaches that point, it is the
    answer; when several do, they are tie-broken with no second query.  Only targets with
    more than one point that close take a second query (k=4, as the one-target path).  All
    tie-breaks run as one lexsort.  ``reference_q_rad``: (n,) or one row per target.
    """
    if cost not in COSTS:
        raise ValueError(f"unknown cost {cost!r}; expected one of {COSTS}")
    T = np.asarray(targets_mm, float).reshape(-1, 3)
    K, n = len(T), workspace.n
    refs = None if reference_q_rad is None else np.broadcast_to(np.asarray(reference_q_rad, float), (K, n))
    N = teeth if teeth is not None else max(len(s) for s in workspace.angle_sets)
    out = IKBatchResult(q_rad=np.empty((K, n)), position_mm=np.empty((K, 3)), error_mm=np.empty(K),
                        solutions=np.ones(K, dtype=np.int64), method="kdtree")
    tie = tol_mm + workspace.quantum_mm
    d, u = workspace.tree.query(T, k=2)
    alone = d[:, 1] > d[:, 0] + tie
    nearest = u[:, 0]
    lone = workspace.lone_configuration[nearest]
    fast = alone & (lone >= 0)
    _fill_single(out, workspace, T, np.flatnonzero(fast), lone[fast])
    shared = np.flatnonzero(alone & (lone < 0))  # one point, several configurations
    if len(shared):
        _select_tied(out, workspace, T, shared, nearest[shared], np.ones(len(shared), dtype=np.int64), refs,
                     cost, tol_mm, N, stiffness_fn, direction)
    rest = np.flatnonzero(~alone)
    if not len(rest):
        return out
    d, u = workspace.tree.query(T[rest], k=4)  # as the one-target path
    within = d <= (d[:, 0] + tie)[:, None]
    crowded = within.all(1)  # more than 4 may tie: the one-target path asks for all of them
    for i in rest[crowded]:
        r = _ik_kdtree_tree(workspace, T[i], None if refs is None else refs[i], cost, tol_mm=tol_mm,
                            teeth=teeth, stiffness_fn=stiffness_fn, direction=direction)
        out.q_rad[i], out.position_mm[i], out.error_mm[i], out.solutions[i] = r.q_rad, r.position_mm, r.error_mm, r.solutions
    tied = ~crowded
    if tied.any():
        _select_tied(out, workspace, T, rest[tied], u[tied][within[tied]], within[tied].sum(1), refs,
                     cost, tol_mm, N, stiffness_fn, direction)
    return out


def _fill_single(out, workspace, T, rows, cfg):
    """Rows whose nearest point is alone and has one configuration."""
    out.q_rad[rows] = workspace.q_rad(cfg)
    out.position_mm[rows] = workspace.positions_mm[cfg]
    out.error_mm[rows] = np.linalg.norm(out.position_mm[rows] - T[rows], axis=1)


def _select_tied(out, workspace, T, rows, ids, ids_per_row, refs, cost, tol_mm, teeth, stiffness_fn, direction):
    """The one-target tie-break, vectorised over targets: every configuration at every
    tying point, the exact-distance filter, then one lexsort with the target as the primary
    key (so each target's winner is what :func:`select_configuration` picks for it)."""
    owner = np.repeat(rows, ids_per_row)
    cfg = workspace.configs_of_unique(ids)
    owner = np.repeat(owner, np.diff(workspace.starts)[ids])
    err = np.linalg.norm(workspace.positions_mm[cfg] - T[owner], axis=1)
    first = np.r_[0, np.flatnonzero(owner[1:] != owner[:-1]) + 1]
    best = np.minimum.reduceat(err, first)
    keep = err <= np.repeat(best, np.diff(np.r_[first, len(err)])) + tol_mm
    cfg, err, owner = cfg[keep], err[keep], owner[keep]
    q = workspace.q_rad(cfg)
    first = np.r_[0, np.flatnonzero(owner[1:] != owner[:-1]) + 1]
    sizes = np.diff(np.r_[first, len(owner)])
    if np.all(sizes == 1):
        win = first
    else:
        ref = None if refs is None else refs[owner]
        keys = (owner,) + _selection_keys(q, ref, cost, teeth, stiffness_fn, direction)
        order = np.lexsort(tuple(reversed(keys)))
        win = order[np.r_[True, owner[order][1:] != owner[order][:-1]]]
    target = owner[win]
    out.q_rad[target], out.position_mm[target] = q[win], workspace.positions_mm[cfg[win]]
    out.error_mm[target], out.solutions[target] = err[win], sizes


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
        R, self.prox_p = chain_fk(self.prox_q, L[:split], b[:split])
        # R^T stored row-major so that R^T t for every row is one BLAS product; with
        # Q = R^T p the local target is R^T t - Q, and |t - p|^2 = |t|^2 - 2 p.t + |p|^2
        self._RT = np.ascontiguousarray(np.swapaxes(R, 1, 2))
        self._Q = np.einsum("mji,mj->mi", R, self.prox_p)
        self._pp = np.einsum("ij,ij->i", self.prox_p, self.prox_p)
        self._pp_max = float(self._pp.max())
        self._Pm2 = -2.0 * self.prox_p
        rad = np.linalg.norm(self.distal.unique_positions_mm, axis=1)
        self._r_min, self._r_max = float(rad.min()), float(rad.max())
        # cells with a distal tip within MITM_MASK_REACH_MM: rows elsewhere cannot win once
        # the upper bound is that tight (only worth building for many proximal rows)
        self.mask = (NearMask(self.distal.unique_positions_mm, MITM_MASK_REACH_MM)
                     if len(self.prox_q) >= MITM_MASK_MIN_ROWS else None)

    @property
    def prox_R(self) -> np.ndarray:
        """Proximal frames R_p of every proximal configuration: (M, 3, 3) (a view)."""
        return np.swapaxes(self._RT, 1, 2)

    @property
    def configurations(self) -> int:
        return int(len(self.prox_q)) * self.distal.configurations

    def solve(self, target_mm, reference_q_rad=None, cost: str = "reference", *,
              tol_mm: float = DEFAULT_TOL_MM, teeth: int = 10, stiffness_fn=None,
              direction=None) -> IKResult:
        if cost not in COSTS:
            raise ValueError(f"unknown cost {cost!r}; expected one of {COSTS}")
        t = np.asarray(target_mm, float).reshape(3)
        # Branch and bound: distal tips lie in a shell r_min <= |p_d| <= r_max, so
        # | |local| - |p_d| | is a lower bound per proximal configuration.  Seed an upper
        # bound from rows whose bound is zero, then query only the rows that can still win,
        # with distance_upper_bound so the tree stops early; once the bound is below the
        # near-mask's reach, rows whose cell has no distal tip that close are skipped too.
        # Exact: nothing that could be within tol of the optimum is skipped.
        slack = tol_mm + self.distal.quantum_mm
        shell = _Shell(self, t)
        ub = self._seed_bound(t, shell)
        cand = np.flatnonzero(shell.within(ub + slack))
        local = self._local(cand, t)
        if self.mask is not None and ub + slack > self.mask.reach_mm and len(cand) > MITM_SEED_MORE:
            some = np.linspace(0, len(cand) - 1, MITM_SEED_MORE).astype(np.int64)  # spread out
            d_s, _ = self.distal.tree.query(local[some], distance_upper_bound=ub)
            if np.isfinite(d_s).any():
                ub = float(d_s.min())
                keep = np.flatnonzero(shell.within(ub + slack, cand))
                cand, local = cand[keep], local[keep]
        if self.mask is not None and ub + slack <= self.mask.reach_mm:
            near, cell = self.mask.near_cells(local)
            by_cell = np.flatnonzero(near)[np.argsort(cell[near], kind="stable")]
            cand, local = cand[by_cell], local[by_cell]
        d_c, _ = self.distal.tree.query(local, distance_upper_bound=ub + slack + 1e-9)
        best = float(d_c.min())
        r = best + slack
        keep = np.flatnonzero(d_c <= r)
        keep = keep[np.argsort(cand[keep])]  # back to row order
        sel, local = cand[keep], local[keep]
        hits = self.distal.tree.query_ball_point(local, r)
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

    def _local(self, rows, t):
        """R_p^T (t - p_p) for the given proximal rows: (k, 3)."""
        if 3 * len(rows) > len(self._Q):  # most rows: one BLAS product over all of them
            return ((self._RT.reshape(-1, 3) @ t).reshape(-1, 3) - self._Q)[rows]
        return (self._RT[rows].reshape(-1, 3) @ t).reshape(-1, 3) - self._Q[rows]

    def _seed_bound(self, t, shell) -> float:
        """An upper bound on the best distance: the nearest distal tip of a few rows with a
        zero lower bound, spread over the rows (the most promising rows when none has)."""
        sample = np.arange(0, len(self._Q), max(1, len(self._Q) // MITM_SEED_SAMPLE))
        inside = sample[shell.within(0.0, sample)]
        if len(inside):
            rows = inside[np.linspace(0, len(inside) - 1, min(MITM_SEED_ROWS, len(inside))).astype(np.int64)]
        else:
            rows = shell.most_promising(MITM_SEED_ROWS)
        return float(self.distal.tree.query(self._local(rows, t))[0].min())

    def _tips(self, prox_rows, dist_cfgs):
        pd = self.distal.positions_mm[dist_cfgs]
        R = np.ascontiguousarray(np.swapaxes(self._RT[prox_rows], 1, 2))  # same layout, same bits as before
        return np.einsum("mij,mj->mi", R, pd) + self.prox_p[prox_rows]


class _Shell:
    """Which proximal rows put the target within r of the distal shell r_min <= |p_d| <= r_max.

    ``|R_p^T (t - p_p)|^2 = |t|^2 - 2 p_p.t + |p_p|^2``: one BLAS product for every row, and
    the test is on squared norms, widened by the expansion's rounding.
    """

    def __init__(self, solver: MitmSolver, t):
        tt = float(t @ t)
        self.v = solver._Pm2 @ t  # |local|^2 - |t|^2
        self.v += solver._pp
        self.tt, self.r_min, self.r_max = tt, solver._r_min, solver._r_max
        self.margin2 = 1e-12 * (tt + solver._pp_max) + 1e-12

    def within(self, r, rows=None):
        v = self.v if rows is None else self.v[rows]
        ok = v <= (self.r_max + r) ** 2 + self.margin2 - self.tt
        if self.r_min - r > 0:
            ok &= v >= (self.r_min - r) ** 2 - self.margin2 - self.tt
        return ok

    def most_promising(self, k):
        """The k rows with the smallest lower bound."""
        norm = np.sqrt(np.maximum(self.v + self.tt, 0.0))
        lb = np.maximum(norm - self.r_max, self.r_min - norm)
        return np.argpartition(lb, min(k, len(lb)) - 1)[:k]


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
    method, sets, kw = _ik_setup(geometry, reference_q_rad, method, cost, direction, tol_mm, stiffness_model)
    if method == "kdtree":
        ws = _matching_workspace(geometry, sets, workspace)
        return ik_kdtree(ws, target_mm, reference_q_rad, cost, teeth=geometry.teeth, **kw)
    return ik_mitm(geometry, target_mm, reference_q_rad, cost, angle_sets=sets, **kw)


def solve_ik_batch(
    geometry: ChainGeometry, targets_mm, reference_q_rad=None, *, method: str = "auto",
    cost: str = "reference", direction=None, tol_mm: float = DEFAULT_TOL_MM,
    workspace: Workspace | None = None, stiffness_model: str = "paper",
) -> IKBatchResult:
    """:func:`solve_ik` for K targets (K, 3), one row per target in order; the same answers
    as K calls.  k-d tree: :func:`ik_kdtree_batch`; meet in the middle: one solver built
    once, then one exact query per target."""
    method, sets, kw = _ik_setup(geometry, reference_q_rad, method, cost, direction, tol_mm, stiffness_model)
    T = np.asarray(targets_mm, float).reshape(-1, 3)
    if method == "kdtree":
        ws = _matching_workspace(geometry, sets, workspace)
        return ik_kdtree_batch(ws, T, reference_q_rad, cost, teeth=geometry.teeth, **kw)
    solver = MitmSolver(geometry.length_mm, geometry.beta_rad, sets, geometry.tool_mm)
    return IKBatchResult.of([solver.solve(t, reference_q_rad, cost, teeth=geometry.teeth, **kw) for t in T], "mitm")


def reach_tolerance(geometry: ChainGeometry, reference_q_rad=None,
                    workspace: Workspace | None = None) -> tuple[float, str]:
    """(tolerance in mm, where it comes from): the one rule for when the IK's nearest tip
    counts as reaching a target, whatever the method and whether a workspace is at hand.

    A chain with at most :data:`RESOLUTION_CONFIGURATIONS` tooth configurations over the
    joints IK may move (:func:`joint_angle_sets`) gets its workspace resolution,
    ``"workspace resolution"``: taken from ``workspace`` when it was enumerated over the same
    angle sets (a cache stores the same value), else enumerated here, which costs a few
    milliseconds.  A larger chain gets :data:`DEFAULT_REACH_TOLERANCE_MM`, ``"default"``,
    even when a cache holds its resolution, so that ``--cache`` never changes a verdict.
    """
    sets = joint_angle_sets(geometry, reference_q_rad)
    if math.prod(len(s) for s in sets) > RESOLUTION_CONFIGURATIONS:
        return DEFAULT_REACH_TOLERANCE_MM, "default"
    return float(_matching_workspace(geometry, sets, workspace).resolution_mm()), "workspace resolution"


def _ik_setup(geometry, reference_q_rad, method, cost, direction, tol_mm, stiffness_model):
    """(method resolved, angle sets, solver keywords) shared by solve_ik and solve_ik_batch."""
    sets = joint_angle_sets(geometry, reference_q_rad)
    size = int(np.prod([len(s) for s in sets], dtype=object))
    if method == "auto":
        method = "kdtree" if size <= AUTO_ENUMERATION_LIMIT or len(sets) < 2 else "mitm"
    if method not in ("kdtree", "mitm"):
        raise ValueError(f"unknown IK method {method!r}; expected auto, kdtree or mitm")
    if method == "mitm" and len(sets) < 2:
        raise ValueError("method 'mitm' needs at least two joints")
    stiffness_fn = None
    if cost == "stiffness":
        from .stiffness import firmed_compliance_q

        stiffness_fn = lambda q: firmed_compliance_q(geometry, q, model=stiffness_model)  # noqa: E731
        if direction is None:
            raise ValueError("cost 'stiffness' needs a direction")
    return method, sets, dict(tol_mm=tol_mm, stiffness_fn=stiffness_fn, direction=direction)


def _matching_workspace(geometry, sets, workspace):
    """``workspace`` if it was enumerated over ``sets``, else a freshly built one."""
    if workspace is None or workspace.sizes != tuple(len(s) for s in sets) or not all(
        np.array_equal(a, b) for a, b in zip(workspace.angle_sets, sets)
    ):
        return build_workspace(geometry, angle_sets=sets)
    return workspace
