"""Discrete workspace of a chain (the paper's Algorithm 1, vectorised) and its metrics.

All ``N^n`` tooth configurations are enumerated at once by the distal-to-proximal
recursion ``tip(q_k..q_n) = p_k(q_k) + R_k(q_k) tip(q_{k+1}..q_n)``: each step only
transforms 3-vectors, so no rotation matrices are ever multiplied per configuration.
The base joint uses the symmetry ``tip(q_1, ...) = RotZ(q_1) tip(0, ...)``: the last
step rotates one point set by N planar rotations.

Configurations are indexed lexicographically (joint 1 most significant), so a
configuration index is decoded into tooth indices by mixed-radix digits and never stored.

Positions that coincide (duplicates are common) are grouped by a position *key*: the
position rounded to ``quantum_mm`` (default 1e-5 mm, far above the ~1e-12 mm float noise of
the FK and far below any physical resolution).  The map key -> configurations is a CSR
structure (``order`` sorted by key, ``starts`` offsets).  A ``cKDTree`` is built over the
unique positions.

The only I/O in the model layer lives here: :func:`save_workspace` / :func:`load_workspace`
/ :func:`load_or_build_workspace`, which take an explicit path.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
import errno
import os
import tempfile
import zipfile

import numpy as np
from scipy.spatial import cKDTree

from .grid import CellIndex
from .kinematics import ChainGeometry, arc_coefficients, tooth_angles_rad, unit_transform

__all__ = [
    "enumerate_tips",
    "configuration_digits",
    "configuration_q_rad",
    "Workspace",
    "build_workspace",
    "reach_resolution_mm",
    "omnivariance_mm2",
    "local_omnivariance_mm2",
    "save_workspace",
    "load_workspace",
    "load_or_build_workspace",
    "CACHE_FORMAT_VERSION",
]

CACHE_FORMAT_VERSION = 1
DEFAULT_QUANTUM_MM = 1e-5
# The workspace's k-d tree, as measured by tools/bench_models.py (docs/models.md §6): node
# boxes left at their sliding-midpoint split instead of shrunk to the points (compact_nodes
# False) cut the batch query for targets off the workspace by ~35 % at n = 5 and 6; 32 points
# a leaf (scipy: 16) is the best of 16-128 over both; unbalanced builds faster and queries at
# least as fast (n = 6: faster).  None of them changes a result: the queries are exact and
# every tie-break is a total order.
TREE_LEAFSIZE = 32
TREE_COMPACT_NODES = False


def workspace_tree(unique_positions_mm) -> cKDTree:
    """The k-d tree over a workspace's unique tips."""
    return cKDTree(unique_positions_mm, leafsize=TREE_LEAFSIZE, balanced_tree=False,
                   compact_nodes=TREE_COMPACT_NODES)


def enumerate_tips(length_mm, beta_rad, angle_sets, tool_mm=None) -> np.ndarray:
    """Tip positions (mm) of every combination of ``angle_sets`` (one 1-D array per joint).

    Returns shape ``(prod(len(s)), 3)`` in lexicographic order (joint 0 most significant).
    ``tool_mm`` is the tool point in the end frame (None: the end-frame origin).
    """
    n = len(angle_sets)
    L = np.broadcast_to(np.asarray(length_mm, float), (n,))
    b = np.broadcast_to(np.asarray(beta_rad, float), (n,))
    pts = np.zeros((1, 3)) if tool_mm is None else np.asarray(tool_mm, float).reshape(1, 3).copy()
    for k in range(n - 1, 0, -1):  # distal to proximal, loop over joints only
        a = np.asarray(angle_sets[k], float).reshape(-1)
        Rk, pk = unit_transform(a, L[k], b[k])  # (a,3,3), (a,3)
        pts = (np.matmul(pts[None, :, :], np.swapaxes(Rk, 1, 2)) + pk[:, None, :]).reshape(-1, 3)
    # base joint: tip = RotZ(q1) (p1(0) + RotY(beta1) pts)
    radial, axial = arc_coefficients(L[0], b[0])
    cb, sb = np.cos(b[0]), np.sin(b[0])
    wx = cb * pts[:, 0] + sb * pts[:, 2] + radial
    wy = pts[:, 1]
    wz = -sb * pts[:, 0] + cb * pts[:, 2] + axial
    a0 = np.asarray(angle_sets[0], float).reshape(-1)
    c, s = np.cos(a0)[:, None], np.sin(a0)[:, None]
    out = np.empty((a0.size, pts.shape[0], 3))
    out[..., 0] = c * wx - s * wy
    out[..., 1] = s * wx + c * wy
    out[..., 2] = wz
    return out.reshape(-1, 3)


def configuration_digits(config_index, sizes) -> np.ndarray:
    """Mixed-radix digits (per-joint index into its angle set) of lexicographic configuration
    indices (joint 0 most significant): (k, n) int64."""
    idx = np.asarray(config_index, dtype=np.int64).reshape(-1).copy()
    out = np.empty((idx.size, len(sizes)), dtype=np.int64)
    for j in range(len(sizes) - 1, -1, -1):  # loop over joints only
        out[:, j] = idx % int(sizes[j])
        idx //= int(sizes[j])
    return out


def configuration_q_rad(config_index, angle_sets) -> np.ndarray:
    """Joint angles (rad) of lexicographic configuration indices over ``angle_sets``: (k, n)."""
    d = configuration_digits(config_index, [len(s) for s in angle_sets])
    q = np.empty(d.shape)
    for j, s in enumerate(angle_sets):
        q[:, j] = np.asarray(s, float)[d[:, j]]
    return q


def _group_positions(positions: np.ndarray, quantum_mm: float):
    """Group equal position keys. Returns order, starts, inverse, unique positions."""
    keys = np.rint(positions / quantum_mm).astype(np.int64)
    order = np.lexsort((keys[:, 2], keys[:, 1], keys[:, 0]))
    ks = keys[order]
    new = np.empty(len(order), dtype=bool)
    new[0] = True
    np.any(ks[1:] != ks[:-1], axis=1, out=new[1:])
    starts = np.flatnonzero(np.append(new, True))  # U+1 offsets (last = M)
    ids_sorted = np.cumsum(new) - 1
    inverse = np.empty(len(order), dtype=np.int64)
    inverse[order] = ids_sorted
    unique = positions[order[starts[:-1]]]
    return order.astype(np.int64), starts.astype(np.int64), inverse, unique


@dataclass(frozen=True, eq=False)
class Workspace:
    """Enumerated discrete workspace of a chain.

    ``angle_sets[j]`` are the angles joint j may take (all teeth for a free joint, a single
    value for a joint held fixed).  ``positions_mm[i]`` is the tip of configuration i;
    ``unique_positions_mm[u]`` the u-th distinct tip; configurations reaching u are
    ``order[starts[u]:starts[u+1]]``.
    """

    length_mm: np.ndarray
    beta_rad: np.ndarray
    tool_mm: np.ndarray
    angle_sets: tuple
    quantum_mm: float
    positions_mm: np.ndarray
    unique_positions_mm: np.ndarray
    order: np.ndarray
    starts: np.ndarray
    inverse: np.ndarray
    tree: cKDTree
    key: str = ""
    known_resolution_mm: float | None = None  # from a cache file; else computed on demand

    @property
    def n(self) -> int:
        return len(self.angle_sets)

    @property
    def sizes(self) -> tuple:
        return tuple(len(s) for s in self.angle_sets)

    @property
    def configurations(self) -> int:
        return int(self.positions_mm.shape[0])

    @property
    def unique_positions(self) -> int:
        return int(self.unique_positions_mm.shape[0])

    def digits(self, config_index) -> np.ndarray:
        """Per-joint index into ``angle_sets`` for configuration indices: (k, n) int64."""
        return configuration_digits(config_index, self.sizes)

    def q_rad(self, config_index) -> np.ndarray:
        """Joint angles (rad) of configuration indices: (k, n)."""
        return configuration_q_rad(config_index, self.angle_sets)

    def q_rad_of(self, config_index: int) -> np.ndarray:
        """Joint angles (rad) of one configuration, decoded in plain Python (the single-target
        IK fast path); the same values as ``q_rad([config_index])[0]``."""
        idx, q = int(config_index), []
        for angles in self._angle_lists_distal_first:
            idx, d = divmod(idx, len(angles))
            q.append(angles[d])
        return np.array(q[::-1])

    @cached_property
    def _angle_lists_distal_first(self) -> tuple:
        return tuple(np.asarray(s, float).tolist() for s in reversed(self.angle_sets))

    @cached_property
    def lone_configuration(self) -> np.ndarray:
        """Per unique tip: the one configuration reaching it, or -1 where several share it
        (the IK fast paths need no tie-break for the former): (U,) int64."""
        return np.where(np.diff(self.starts) == 1, self.order[self.starts[:-1]], -1)

    @cached_property
    def cell_index(self) -> CellIndex:
        """The unique tips bucketed in cells, for single-target nearest queries (built on
        first use)."""
        return CellIndex(self.unique_positions_mm, self.tree)

    def all_q_rad(self) -> np.ndarray:
        return self.q_rad(np.arange(self.configurations))

    def position_key(self, position_mm) -> tuple:
        k = np.rint(np.asarray(position_mm, float).reshape(3) / self.quantum_mm).astype(np.int64)
        return tuple(int(v) for v in k)

    def configs_of_unique(self, unique_ids) -> np.ndarray:
        """All configuration indices reaching the given unique position ids."""
        u = np.atleast_1d(np.asarray(unique_ids, dtype=np.int64))
        if u.size == 1:
            return self.order[self.starts[u[0]] : self.starts[u[0] + 1]]
        lo, hi = self.starts[u], self.starts[u + 1]
        counts = hi - lo
        offs = np.repeat(lo - np.cumsum(np.r_[0, counts[:-1]]), counts)
        return self.order[np.arange(counts.sum()) + offs]

    def configurations_at(self, position_mm, tol_mm: float | None = None) -> np.ndarray:
        """Configuration indices whose tip is within ``tol_mm`` (default: one quantum)."""
        tol = 2.0 * self.quantum_mm if tol_mm is None else float(tol_mm)
        ids = self.tree.query_ball_point(np.asarray(position_mm, float).reshape(3), tol)
        if not ids:
            return np.empty(0, dtype=np.int64)
        return np.sort(self.configs_of_unique(np.asarray(ids)))

    def resolution_mm(self) -> float:
        """The paper's accuracy metric max_i min_j d(p_i, p_j) over the reachable set."""
        return self._resolution_mm

    @cached_property
    def _resolution_mm(self) -> float:
        if self.known_resolution_mm is not None:
            return float(self.known_resolution_mm)
        return reach_resolution_mm(self.unique_positions_mm, self.tree)

    def omnivariance_mm2(self) -> float:
        return omnivariance_mm2(self.unique_positions_mm)


def _workspace_key(length_mm, beta_rad, tool_mm, angle_sets, quantum_mm) -> str:
    import hashlib

    h = hashlib.sha256()
    h.update(f"plc-ws-v{CACHE_FORMAT_VERSION};q={quantum_mm!r};n={len(angle_sets)}".encode())
    for arr in (length_mm, beta_rad, tool_mm):
        h.update(np.ascontiguousarray(arr, dtype="<f8").tobytes())
    for s in angle_sets:
        h.update(b"|")
        h.update(np.ascontiguousarray(s, dtype="<f8").tobytes())
    return h.hexdigest()[:32]


def _normalise_inputs(geometry_or_length, beta_rad, teeth, tool_mm, angle_sets):
    if isinstance(geometry_or_length, ChainGeometry):
        g = geometry_or_length
        L, b, N, tool = g.length_mm, g.beta_rad, g.teeth, g.tool_mm
    else:
        L = np.atleast_1d(np.asarray(geometry_or_length, float))
        b, N, tool = beta_rad, teeth, tool_mm
        if angle_sets is not None:
            L = np.broadcast_to(L, (len(angle_sets),))
        b = np.broadcast_to(np.asarray(b, float), L.shape)
    tool = np.zeros(3) if tool is None else np.asarray(tool, float).reshape(3)
    n = len(L)
    if angle_sets is None:
        if N is None:
            raise ValueError("teeth is required when angle_sets is not given")
        angle_sets = tuple(tooth_angles_rad(N) for _ in range(n))
    else:
        angle_sets = tuple(np.atleast_1d(np.asarray(s, float)) for s in angle_sets)
        if len(angle_sets) != n:
            raise ValueError(f"angle_sets: expected {n} sets, got {len(angle_sets)}")
    return np.asarray(L, float), np.asarray(b, float), tool, angle_sets


def build_workspace(
    geometry_or_length,
    beta_rad=None,
    teeth: int | None = None,
    tool_mm=None,
    *,
    angle_sets=None,
    quantum_mm: float = DEFAULT_QUANTUM_MM,
    max_configurations: int = 50_000_000,
) -> Workspace:
    """Enumerate a workspace from a :class:`ChainGeometry` (or lengths, bends, teeth, tool).

    ``angle_sets`` overrides the per-joint angle choices (e.g. a single angle for joints of
    a multi-joint tendon group that cannot move individually).
    """
    L, b, tool, sets = _normalise_inputs(geometry_or_length, beta_rad, teeth, tool_mm, angle_sets)
    M = int(np.prod([len(s) for s in sets], dtype=object))
    if M > max_configurations:
        raise ValueError(
            f"workspace has {M} configurations (> {max_configurations}); use the exact "
            "meet-in-the-middle IK (method 'mitm') instead of enumerating"
        )
    pos = enumerate_tips(L, b, sets, tool)
    order, starts, inverse, unique = _group_positions(pos, quantum_mm)
    tree = workspace_tree(unique)
    return Workspace(
        length_mm=L, beta_rad=b, tool_mm=tool, angle_sets=sets, quantum_mm=float(quantum_mm),
        positions_mm=pos, unique_positions_mm=unique, order=order, starts=starts,
        inverse=inverse, tree=tree, key=_workspace_key(L, b, tool, sets, quantum_mm),
    )


# --------------------------------------------------------------------------- metrics
def reach_resolution_mm(points_mm, tree: cKDTree | None = None) -> float:
    """The paper's point-reach accuracy ``max_i min_{j != i} d(p_i, p_j)``.

    This is the largest nearest-neighbour gap of the reachable set (not the covering
    radius of the workspace volume).
    """
    pts = np.asarray(points_mm, float)
    if len(pts) < 2:
        return 0.0
    tree = cKDTree(pts) if tree is None else tree
    d, _ = tree.query(pts, k=2)
    return float(d[:, 1].max())


def omnivariance_mm2(points_mm) -> float:
    """Omnivariance (lambda1 lambda2 lambda3)^(1/3) of the point cloud covariance (Appendix A).

    Covariance normalised by 1/N as in the paper; result in mm^2.
    """
    p = np.asarray(points_mm, float)
    c = p - p.mean(axis=0)
    cov = c.T @ c / len(p)
    lam = np.clip(np.linalg.eigvalsh(cov), 0.0, None)
    return float(np.cbrt(np.prod(lam)))


def local_omnivariance_mm2(points_mm, k: int = 16, tree: cKDTree | None = None) -> np.ndarray:
    """Omnivariance of every point's k-nearest-neighbour patch (mm^2), for density maps."""
    p = np.asarray(points_mm, float)
    k = int(min(k, len(p)))
    tree = cKDTree(p) if tree is None else tree
    _, idx = tree.query(p, k=k)
    nb = p[idx]  # (P, k, 3)
    c = nb - nb.mean(axis=1, keepdims=True)
    cov = np.einsum("pki,pkj->pij", c, c) / k
    lam = np.clip(np.linalg.eigvalsh(cov), 0.0, None)
    return np.cbrt(np.prod(lam, axis=-1))


# --------------------------------------------------------------------------- cache
def save_workspace(workspace: Workspace, path) -> None:
    """Write the workspace and its resolution to ``path`` (npz, no pickle), atomically."""
    path = os.fspath(path)
    d = os.path.dirname(os.path.abspath(path))
    if os.path.exists(d) and not os.path.isdir(d):  # else makedirs says only "File exists"
        raise NotADirectoryError(errno.ENOTDIR, f"{d} is not a directory", d)
    os.makedirs(d, exist_ok=True)
    arrays = dict(
        version=np.array(CACHE_FORMAT_VERSION), key=np.array(workspace.key),
        length_mm=workspace.length_mm, beta_rad=workspace.beta_rad, tool_mm=workspace.tool_mm,
        quantum_mm=np.array(workspace.quantum_mm), n_sets=np.array(len(workspace.angle_sets)),
        positions_mm=workspace.positions_mm, unique_positions_mm=workspace.unique_positions_mm,
        order=workspace.order, starts=workspace.starts, inverse=workspace.inverse,
        resolution_mm=np.array(workspace.resolution_mm()),
    )
    for j, s in enumerate(workspace.angle_sets):
        arrays[f"angles_{j}"] = np.asarray(s, float)
    fd, tmp = tempfile.mkstemp(dir=d, prefix=".ws-", suffix=".npz")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def load_workspace(path, expected_key: str | None = None) -> Workspace | None:
    """Read a cached workspace; None if missing, unreadable or for another geometry."""
    try:
        with np.load(os.fspath(path), allow_pickle=False) as z:
            if int(z["version"]) != CACHE_FORMAT_VERSION:
                return None
            key = str(z["key"])
            if expected_key is not None and key != expected_key:
                return None
            sets = tuple(z[f"angles_{j}"] for j in range(int(z["n_sets"])))
            unique = z["unique_positions_mm"]
            return Workspace(
                length_mm=z["length_mm"], beta_rad=z["beta_rad"], tool_mm=z["tool_mm"],
                angle_sets=sets, quantum_mm=float(z["quantum_mm"]),
                positions_mm=z["positions_mm"], unique_positions_mm=unique,
                order=z["order"], starts=z["starts"], inverse=z["inverse"],
                tree=workspace_tree(unique), key=key,
                known_resolution_mm=float(z["resolution_mm"]) if "resolution_mm" in z.files else None,
            )
    except (OSError, KeyError, ValueError, EOFError, zipfile.BadZipFile):
        return None  # unreadable, truncated or stale: the caller rebuilds it


def load_or_build_workspace(
    geometry_or_length, path, beta_rad=None, teeth=None, tool_mm=None, *, angle_sets=None,
    quantum_mm: float = DEFAULT_QUANTUM_MM,
) -> tuple[Workspace, bool]:
    """Load the cache at ``path`` if it matches the geometry, else build and save it.

    Returns ``(workspace, loaded_from_cache)``.
    """
    L, b, tool, sets = _normalise_inputs(geometry_or_length, beta_rad, teeth, tool_mm, angle_sets)
    key = _workspace_key(L, b, tool, sets, quantum_mm)
    ws = load_workspace(path, expected_key=key)
    if ws is not None:
        return ws, True
    ws = build_workspace(L, b, None, tool, angle_sets=sets, quantum_mm=quantum_mm)
    save_workspace(ws, path)
    return ws, False
