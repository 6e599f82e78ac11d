"""Locate: every tooth configuration whose tool tip lies within a tolerance of a measured tip.

The robot has no joint encoders.  When some joints' angles are uncertain, an operator
measures the tool tip (motion capture) and :func:`locate_configurations` finds every tooth
configuration that agrees with every joint still known and whose tip is within
``tolerance_mm`` of the measurement.  Known joints are held at their tooth; every unknown
joint ranges over all ``geometry.teeth`` teeth, so ``S = N^u`` configurations (u unknown
joints) are candidates.

Methods
-------
``"enumerate"`` (S <= :data:`~.ik.AUTO_ENUMERATION_LIMIT`): every candidate tip at once
(:func:`~.workspace.enumerate_tips`).  O(S) time and memory.

``"mitm"`` (beyond): meet in the middle, like :class:`~.ik.MitmSolver` but a ball search.
The joints are cut into three blocks, ``outer | inner | distal``:

* every distal tip, in the distal base frame, goes into one k-d tree
  (D <= :data:`MAX_DISTAL_CONFIGURATIONS` points; duplicates are kept, so a ball count is a
  configuration count);
* the frames of every inner configuration are precomputed
  (I <= :data:`MAX_INNER_CONFIGURATIONS`);
* outer configurations are visited block by block, best first.

A proximal row (an outer x inner configuration with frame ``R, p``) puts the measured tip
at ``l = R^T (t - p)`` in the distal base frame; its matches are the distal tips within the
tolerance of ``l``.  Two lower bounds skip work without losing anything: the distal tips lie
in a shell ``r_min <= |p_d| <= r_max`` (a row with ``|l|`` farther than ``r`` from the shell
cannot match), and an outer configuration whose local target is farther than every inner +
distal reach cannot either.  A kept row costs one nearest query bounded by
``r = max(tolerance, best error so far)`` (so the nearest tip is known even when nothing
matches) and, if it matches, one counting ball query.

Time O(R log D + D log D) for R proximal rows visited (R <= S / D), memory
O(D + I + CHUNK_ROWS) -- independent of S; nothing of size S is ever built.

Caps
----
* Counting stops once ``max_count`` matches are counted (checked per chunk of rows, so the
  count may pass it): ``exact_count`` is then False and the count means "at least count".
  The best error and the list stay exact.
* At most ``max_rows`` proximal rows are visited.  Beyond that ``complete`` is False: the
  count is a lower bound and the best error an upper bound.

The pipe robot (16 joints) with its 13 rear joints unknown has 10^13 candidates: 10^7 rows
over a 10^6-tip tree, exact within the default caps (seconds, ~100 MiB).  All 16 unknown
(10^16) is cut at ``max_rows``.

Order and matching rule
-----------------------
Matches are sorted by tip error (rounded to 1e-9 mm), then by tooth index, joint 1 first, so
both methods list the same configurations.  A tip matches when its error is
``<= tolerance_mm + 1e-9 mm`` (the float rounding of the forward kinematics).  Angles are
returned in [0, 2 pi) on tooth multiples.
"""
from __future__ import annotations

from dataclasses import dataclass
import math

import numpy as np
from scipy.spatial import cKDTree

from .grid import NearMask
from .kinematics import ChainGeometry, chain_fk, tooth_angles_rad
from .workspace import configuration_q_rad, enumerate_tips

__all__ = [
    "LocateResult",
    "locate_configurations",
    "known_angle_sets",
    "LOCATE_METHODS",
    "DEFAULT_MAX_COUNT",
    "DEFAULT_MAX_ROWS",
]

LOCATE_METHODS = ("auto", "enumerate", "mitm")
MATCH_SLACK_MM = 1e-9
ERROR_DECIMALS = 9  # errors equal to 1e-9 mm tie and fall through to the tooth order
ON_TOOTH_TOL_RAD = 1e-6
MAX_DISTAL_CONFIGURATIONS = 1_000_000  # tree over every distal tip: ~60 MiB
MAX_INNER_CONFIGURATIONS = 100_000
MAX_OUTER_BLOCK = 1 << 16  # outer configurations sorted best first at a time
CHUNK_ROWS = 1 << 17  # proximal rows handled per vectorised step
SEED_ROWS = 64
MASK_SPACING_FRACTION = 0.25  # a near-mask pays when the radius is below this x tip spacing
MASK_ROWS_PER_TIP = 4  # ... and there are this many rows per distal tip to pre-test
MAX_POOL_ROWS = 100_000  # matched rows kept for the list (only ties exceed max_listed)
DEFAULT_MAX_COUNT = 1_000_000
DEFAULT_MAX_ROWS = 20_000_000


@dataclass(frozen=True)
class LocateResult:
    """What :func:`locate_configurations` found.

    count: matching configurations (exact when ``exact_count``; else "at least count").
    exact_count: the whole space was searched and counting did not stop at ``max_count``.
    q_rad: (m, n) matches sorted by tip error, m <= max_listed.
    error_mm: (m,) their tip errors.
    truncated: count > m -- the list was cut.
    best_error_mm / nearest_tip_mm / nearest_q_rad: the nearest candidate tip, within the
        tolerance or not (exact when ``complete``, else the best found).
    method: "enumerate" or "mitm".
    complete: every candidate configuration was examined or ruled out by a bound.
    candidates: configurations agreeing with the known joints (N^unknown).
    unknown_joints: 0-based indices of the joints that were searched.
    """

    count: int
    exact_count: bool
    q_rad: np.ndarray
    error_mm: np.ndarray
    truncated: bool
    best_error_mm: float
    nearest_tip_mm: np.ndarray
    nearest_q_rad: np.ndarray
    method: str
    complete: bool
    candidates: int
    unknown_joints: tuple


# --------------------------------------------------------------------------- inputs
def _float_array(value, what) -> np.ndarray:
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{what}: expected numbers, got {value!r}") from None


def _check_tip(tip_mm) -> np.ndarray:
    t = _float_array(tip_mm, "tip_mm")
    if t.shape != (3,):
        raise ValueError(f"tip_mm: expected 3 values (x, y, z), got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise ValueError(f"tip_mm: values must be finite, got {t.tolist()}")
    return t


def _check_tolerance(tolerance_mm) -> float:
    tol = _float_array(tolerance_mm, "tolerance_mm")
    if tol.shape != () or not math.isfinite(float(tol)) or float(tol) < 0:
        raise ValueError(f"tolerance_mm: must be a finite number >= 0, got {tolerance_mm!r}")
    return float(tol)


def _check_count(value, what, lo) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo:
        raise ValueError(f"{what}: must be an integer >= {lo}, got {value!r}")
    return int(value)


def known_angle_sets(geometry: ChainGeometry, known_q_rad) -> tuple:
    """Per-joint angle choices: the tooth of a known joint, every tooth for a NaN one.

    ``known_q_rad``: (n,) angles, NaN for unknown joints.  A known angle must lie on a tooth
    (within 1e-6 rad, wrap-aware).  Raises ValueError naming the joint otherwise.
    """
    n, N = geometry.n, geometry.teeth
    q = _float_array(known_q_rad, "known_q_rad")
    if q.shape != (n,):
        raise ValueError(f"known_q_rad: expected {n} angles for chain '{geometry.name}' "
                         f"(NaN for an unknown joint), got shape {q.shape}")
    known = ~np.isnan(q)
    if np.any(np.isinf(q)):
        raise ValueError(f"known_q_rad: joint {int(np.flatnonzero(np.isinf(q))[0]) + 1} is infinite")
    step = 2.0 * math.pi / N
    tooth = np.zeros(n, dtype=np.int64)
    tooth[known] = np.rint(q[known] / step).astype(np.int64)
    off = np.abs(q[known] - tooth[known] * step)
    if np.any(off > ON_TOOTH_TOL_RAD):
        j = int(np.flatnonzero(known)[np.argmax(off > ON_TOOTH_TOL_RAD)])
        raise ValueError(f"known_q_rad: joint {j + 1} at {math.degrees(q[j]):g} deg is not on a tooth "
                         f"(a multiple of {360.0 / N:g} deg)")
    teeth = tooth_angles_rad(N)
    return tuple(teeth[[tooth[j] % N]] if known[j] else teeth for j in range(n))


# --------------------------------------------------------------------------- front door
def locate_configurations(
    geometry: ChainGeometry, tip_mm, tolerance_mm, known_q_rad, *, max_listed: int = 20,
    method: str = "auto", max_count: int = DEFAULT_MAX_COUNT, max_rows: int = DEFAULT_MAX_ROWS,
) -> LocateResult:
    """Every tooth configuration agreeing with the known joints whose tip is within
    ``tolerance_mm`` of ``tip_mm`` (see the module docstring for methods, caps and order).

    ``known_q_rad``: (n,) with NaN for unknown joints.  ``method``: "auto" (enumerate up to
    :data:`~.ik.AUTO_ENUMERATION_LIMIT` candidates, meet in the middle beyond), "enumerate"
    or "mitm".  Raises ValueError with one line naming the bad input.
    """
    from .ik import AUTO_ENUMERATION_LIMIT

    t = _check_tip(tip_mm)
    tol = _check_tolerance(tolerance_mm)
    m = _check_count(max_listed, "max_listed", 0)
    max_count = _check_count(max_count, "max_count", 1)
    max_rows = _check_count(max_rows, "max_rows", 1)
    sets = known_angle_sets(geometry, known_q_rad)
    candidates = math.prod(len(s) for s in sets)
    if method not in LOCATE_METHODS:
        raise ValueError(f"unknown locate method {method!r}; expected one of {LOCATE_METHODS}")
    if method == "auto":
        method = "enumerate" if candidates <= AUTO_ENUMERATION_LIMIT or geometry.n < 2 else "mitm"
    if method == "enumerate":
        if candidates > AUTO_ENUMERATION_LIMIT:
            raise ValueError(f"{candidates} candidate configurations are too many to enumerate "
                             f"(> {AUTO_ENUMERATION_LIMIT}); use method 'mitm'")
        found = _enumerate(geometry, sets, t, tol, m)
    else:
        if geometry.n < 2:
            raise ValueError("method 'mitm' needs at least two joints")
        found = _MitmLocator(geometry, sets).search(t, tol, m, max_count=max_count, max_rows=max_rows)
    return _result(geometry, t, tol, m, found, method, candidates,
                   tuple(j for j, s in enumerate(sets) if len(s) > 1))


@dataclass
class _Found:
    count: int
    listed_q: np.ndarray  # (k, n) a superset of the best max_listed matches (ties included)
    nearest_q: np.ndarray  # (n,)
    capped: bool = False  # counting stopped at max_count
    complete: bool = True


def _result(geometry, t, tol, m, found: _Found, method, candidates, unknown) -> LocateResult:
    q, err = _sorted_by_error(geometry, found.listed_q, t)
    q, err = q[:m], err[:m]
    if found.count > 0 and len(q):
        nearest_q, best = q[0], float(err[0])
    else:
        nearest_q = found.nearest_q
        best = float(np.linalg.norm(geometry.fk(nearest_q)[1] - t))
    return LocateResult(
        count=int(found.count), exact_count=bool(found.complete and not found.capped),
        q_rad=q, error_mm=err, truncated=bool(found.count > len(q)),
        best_error_mm=best, nearest_tip_mm=geometry.fk(nearest_q)[1], nearest_q_rad=nearest_q,
        method=method, complete=bool(found.complete), candidates=int(candidates),
        unknown_joints=unknown,
    )


def _sorted_by_error(geometry, q, t):
    """Rows of ``q`` ordered by tip error (1e-9 mm), then tooth index joint 1 first."""
    q = np.asarray(q, float).reshape(-1, geometry.n)
    if not len(q):
        return q, np.empty(0)
    err = np.linalg.norm(geometry.fk(q)[1].reshape(-1, 3) - t, axis=1)
    teeth = np.rint(q / (2.0 * math.pi / geometry.teeth)).astype(np.int64) % geometry.teeth
    keys = tuple(teeth[:, j] for j in range(geometry.n - 1, -1, -1)) + (np.round(err, ERROR_DECIMALS),)
    order = np.lexsort(keys)  # last key is primary
    return q[order], err[order]


def _smallest_with_ties(values, m):
    """Boolean mask of the ``m`` smallest values plus everything tying the m-th (1e-9)."""
    if m <= 0:
        return np.zeros(len(values), dtype=bool)
    if len(values) <= m:
        return np.ones(len(values), dtype=bool)
    kth = np.partition(values, m - 1)[m - 1]
    return values <= kth + 2.0 * 10.0 ** -ERROR_DECIMALS


# --------------------------------------------------------------------------- enumerate
def _enumerate(geometry, sets, t, tol, m) -> _Found:
    tips = enumerate_tips(geometry.length_mm, geometry.beta_rad, sets, geometry.tool_mm)
    err = np.linalg.norm(tips - t, axis=1)
    within = np.flatnonzero(err <= tol + MATCH_SLACK_MM)
    listed = within[_smallest_with_ties(err[within], m)]
    nearest = int(np.argmin(np.round(err, ERROR_DECIMALS)))  # first = lowest tooth order
    return _Found(count=len(within), listed_q=configuration_q_rad(listed, sets),
                  nearest_q=configuration_q_rad([nearest], sets)[0])


# --------------------------------------------------------------------------- meet in the middle
def _split(sizes) -> tuple[int, int]:
    """(first inner joint, first distal joint): the distal block minimises rows + tree size
    within MAX_DISTAL_CONFIGURATIONS; the inner block is the largest below MAX_INNER."""
    n = len(sizes)
    options = [(math.prod(sizes[:k]) + math.prod(sizes[k:]), k) for k in range(1, n)
               if math.prod(sizes[k:]) <= MAX_DISTAL_CONFIGURATIONS]
    k = min(options)[1] if options else n - 1
    j = next(j for j in range(k + 1) if math.prod(sizes[j:k]) <= MAX_INNER_CONFIGURATIONS)
    return j, k


class _MitmLocator:
    def __init__(self, geometry: ChainGeometry, sets, split: tuple[int, int] | None = None):
        sizes = [len(s) for s in sets]
        j, k = _split(sizes) if split is None else split
        if not 0 <= j <= k < len(sets) or k < 1:
            raise ValueError(f"split must satisfy 0 <= inner <= distal < {len(sets)}, distal >= 1")
        L, b = geometry.length_mm, geometry.beta_rad
        self.sets, self.j, self.k = sets, j, k
        self.L, self.b = L, b
        self.distal_tips = enumerate_tips(L[k:], b[k:], sets[k:], geometry.tool_mm)
        self.tree = cKDTree(self.distal_tips)
        rad = np.linalg.norm(self.distal_tips, axis=1)
        self.r_min, self.r_max = float(rad.min()), float(rad.max())
        self.inner_q = configuration_q_rad(np.arange(math.prod(sizes[j:k])), sets[j:k])
        R_i, self.p_i = chain_fk(self.inner_q, L[j:k], b[j:k])
        # local target of row (o, i): R_i^T (t_o - p_i) = RT_i t_o - Q_i, one BLAS product per block
        self.RT_flat = np.ascontiguousarray(np.swapaxes(R_i, 1, 2)).reshape(-1, 3)
        self.Q_i = np.einsum("mji,mj->mi", R_i, self.p_i)
        self.pp_i = np.einsum("ij,ij->i", self.p_i, self.p_i)
        self.rest_reach = float(np.linalg.norm(self.p_i, axis=1).max()) + self.r_max
        self.outer_count = math.prod(sizes[:j])

    @property
    def inner_count(self) -> int:
        return len(self.inner_q)

    def _outer_targets(self, lo, hi, t):
        """Outer configuration indices lo..hi-1: the measured tip in each outer exit frame."""
        q = configuration_q_rad(np.arange(lo, hi), self.sets[: self.j])
        R, p = chain_fk(q, self.L[: self.j], self.b[: self.j])
        return np.einsum("mji,mj->mi", R, t - p)

    def near_mask_pays(self, radius_mm, max_rows) -> bool:
        """Whether pre-testing rows with a :class:`NearMask` of the distal tips pays for it."""
        rows = min(max_rows, self.outer_count * self.inner_count)
        box = np.ptp(self.distal_tips, axis=0).clip(1e-9)
        spacing = float(np.prod(box) / len(self.distal_tips)) ** (1.0 / 3.0)
        return rows >= MASK_ROWS_PER_TIP * len(self.distal_tips) and radius_mm <= MASK_SPACING_FRACTION * spacing

    def search(self, t, tol, m, *, max_count, max_rows) -> _Found:
        s = _Search(self, t, tol, m, max_count)
        s.mask_pays = self.near_mask_pays(s.match_r, max_rows)
        I = self.inner_count
        group = max(1, CHUNK_ROWS // I)
        for lo in range(0, self.outer_count, MAX_OUTER_BLOCK):
            hi = min(self.outer_count, lo + MAX_OUTER_BLOCK)
            s.outer_seen += hi - lo
            if s.outer_seen > max_rows:  # even the outer bound would take too long
                s.complete = False
                return s.found()
            t_o = self._outer_targets(lo, hi, t)
            lb_o = np.maximum(0.0, np.linalg.norm(t_o, axis=1) - self.rest_reach)
            order = np.argsort(lb_o, kind="stable")  # best first
            for g0 in range(0, len(order), group):
                g = order[g0 : g0 + group]
                g = g[lb_o[g] <= s.radius]
                if not len(g):
                    break  # sorted: every later outer configuration is farther still
                if s.rows + len(g) * I > max_rows:  # the budget ends inside this group
                    keep = max((max_rows - s.rows) // I, 1 if s.rows == 0 else 0)
                    if keep:
                        s.visit(lo + g[:keep], t_o[g[:keep]])
                    s.complete = False
                    return s.found()
                s.visit(lo + g, t_o[g])
        return s.found()


class _Search:
    """Running state of one ball search: radius, best, count and the pool of best rows."""

    def __init__(self, loc: _MitmLocator, t, tol, m, max_count):
        self.loc, self.t, self.m, self.max_count = loc, t, m, max_count
        self.match_r = tol + MATCH_SLACK_MM
        self.ub = math.inf  # best distance so far
        self.best = None  # (outer index, inner index, distal index)
        self.count, self.capped, self.complete, self.rows, self.outer_seen = 0, False, True, 0, 0
        self.pool_d = np.empty(0)
        self.pool_oi = np.empty((0, 2), dtype=np.int64)
        self.pool_local = np.empty((0, 3))
        self.mask = None  # NearMask of the distal tips at the match radius, built once a match exists
        self.mask_pays = False

    @property
    def radius(self) -> float:
        return max(self.match_r, self.ub)

    def visit(self, outer_idx, t_o):
        """All inner rows of the given outer configurations (their local targets ``t_o``)."""
        loc = self.loc
        I = loc.inner_count
        self.rows += len(outer_idx) * I
        local = ((t_o @ loc.RT_flat.T).reshape(-1, I, 3) - loc.Q_i).reshape(-1, 3)
        tt = np.einsum("ij,ij->i", t_o, t_o)[:, None]
        norm2 = (tt - 2.0 * (t_o @ loc.p_i.T) + loc.pp_i).reshape(-1)  # |l|^2 = |t_o - p_i|^2
        # rounding of that expansion: a few ulps of its largest terms
        margin2 = 1e-12 * (float(tt.max()) + float(loc.pp_i.max())) + 1e-12
        if self.ub == math.inf:
            self._seed(norm2, local)
        cand = np.flatnonzero(self._inside_shell(norm2, self.radius, margin2))
        if not len(cand):
            return
        local = local[cand]
        if self.mask_pays and self.radius <= self.match_r:  # a match exists: only matches matter now
            if self.mask is None:
                self.mask = NearMask(loc.distal_tips, self.match_r)
            near = self.mask.may_be_near(local)
            cand, local = cand[near], local[near]
        d, i = loc.tree.query(local, distance_upper_bound=self.radius + 1e-9)
        hit = np.isfinite(d)
        if not hit.any():
            return
        r = int(np.argmin(np.where(hit, d, np.inf)))
        if d[r] < self.ub or self.best is None:
            self.ub = float(d[r])
            self.best = (int(outer_idx[cand[r] // I]), int(cand[r] % I), int(i[r]))
        matched = np.flatnonzero(d <= self.match_r)
        if not len(matched):
            return
        if self.count < self.max_count:
            self.count += int(loc.tree.query_ball_point(local[matched], self.match_r, return_length=True).sum())
        else:  # these matches go uncounted: the count is a lower bound from here on
            self.capped = True
        rows = cand[matched]
        self._pool(d[matched], np.stack([outer_idx[rows // I], rows % I], 1), local[matched])

    def _inside_shell(self, norm2, r, margin2):
        """Rows whose local target is within r of the distal shell (lower bound <= r), tested
        on squared norms, widened by their rounding ``margin2``."""
        loc = self.loc
        inner = loc.r_min - r
        ok = norm2 <= (loc.r_max + r) ** 2 + margin2
        if inner > 0:
            ok &= norm2 >= inner * inner - margin2
        return ok

    def _seed(self, norm2, local):
        """An upper bound on the best distance from the rows that look most promising."""
        loc = self.loc
        norm = np.sqrt(np.maximum(norm2, 0.0))
        lb = np.maximum(0.0, np.maximum(norm - loc.r_max, loc.r_min - norm))
        few = np.argpartition(lb, min(SEED_ROWS, len(lb)) - 1)[:SEED_ROWS]
        self.ub = float(loc.tree.query(local[few])[0].min())

    def _pool(self, d, oi, local):
        if self.m == 0:
            return
        d = np.concatenate([self.pool_d, d])
        oi = np.concatenate([self.pool_oi, oi])
        local = np.concatenate([self.pool_local, local])
        keep = _smallest_with_ties(d, self.m)
        if keep.sum() > MAX_POOL_ROWS:  # only ties can get here: keep the lowest rows
            idx = np.flatnonzero(keep)
            keep = np.zeros_like(keep)
            keep[idx[np.lexsort((oi[idx, 1], oi[idx, 0], d[idx]))[:MAX_POOL_ROWS]]] = True
        self.pool_d, self.pool_oi, self.pool_local = d[keep], oi[keep], local[keep]

    def _q(self, outer, inner, distal):
        loc = self.loc
        parts = [configuration_q_rad(np.atleast_1d(outer), loc.sets[: loc.j]),
                 loc.inner_q[np.atleast_1d(inner)],
                 configuration_q_rad(np.atleast_1d(distal), loc.sets[loc.k :])]
        return np.concatenate(parts, axis=1)

    def _listed(self) -> np.ndarray:
        """Every match among the pool rows that can be among the best m (ties included)."""
        loc = self.loc
        if self.m == 0 or not len(self.pool_d):
            return np.empty((0, len(loc.sets)))
        k = min(self.m, len(loc.distal_tips))
        dk, _ = loc.tree.query(self.pool_local, k=k, distance_upper_bound=self.match_r)
        dk = dk[np.isfinite(dk)]
        radius = self.match_r
        if len(dk) >= self.m:  # the m-th best collected bounds the m-th best overall
            radius = min(radius, float(np.partition(dk, self.m - 1)[self.m - 1]) + 2.0 * 10.0 ** -ERROR_DECIMALS)
        hits = loc.tree.query_ball_point(self.pool_local, radius)
        sizes = np.fromiter((len(h) for h in hits), dtype=np.int64, count=len(hits))
        distal = np.concatenate([np.asarray(h, dtype=np.int64) for h in hits])
        rows = np.repeat(np.arange(len(hits)), sizes)
        return self._q(self.pool_oi[rows, 0], self.pool_oi[rows, 1], distal)

    def found(self) -> _Found:
        nearest = self._q(*self.best)[0] if self.best is not None else np.zeros(len(self.loc.sets))
        return _Found(count=self.count, listed_q=self._listed(), nearest_q=nearest,
                      capped=self.capped, complete=self.complete)
