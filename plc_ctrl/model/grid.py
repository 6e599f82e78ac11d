"""Cell grids over point sets: cheap vectorised tests in front of the k-d tree.

A ``cKDTree`` query costs ~0.5 us a point even when nothing is near (descending the tree),
and ~15 us of call overhead for a single point.  Two grids avoid most of that:

* :class:`NearMask` -- a bitset over cubic cells; a cell is set when some point of the set
  lies within ``reach_mm`` of the cell's box.  A query point in an unset cell has no point
  within ``reach_mm``: meet-in-the-middle rows can be skipped before any tree query, exactly.
* :class:`CellIndex` -- the points bucketed by cell.  The closest point of a target's cell
  (or, for an empty cell, a point of the nearest occupied one) bounds the nearest distance,
  and one cheap ball query of the tree within that bound (plus a tie tolerance) then holds
  the nearest point and every tie: exact.
"""
from __future__ import annotations

import math

import numpy as np
from scipy import ndimage

__all__ = ["NearMask", "CellIndex", "row_norm"]

MASK_MAX_BYTES = 32 * 1024 * 1024
MASK_BUILD_CHUNK = 1 << 17
PYTHON_DISTANCES = 24  # fewer candidates than this: plain Python beats numpy's call overhead


def _cells(x, lo, inv_h, dims):
    """Integer cell coordinates of points (clipped to [-1, dims] so far points cannot overflow)."""
    c = np.floor((np.asarray(x, float) - lo) * inv_h)
    return np.clip(c, -1, dims).astype(np.int64)


class NearMask:
    """Which cubic cells have a point of ``points`` within ``reach_mm`` (Euclidean).

    Cell side: twice the reach (a point marks at most 2^3 cells), or larger if the bitset
    would pass ``max_bytes``.  Build O(P), in chunks of points; a query is a dozen numpy
    passes over the query points.
    """

    def __init__(self, points, reach_mm: float, *, max_bytes: int = MASK_MAX_BYTES):
        pts = np.asarray(points, float).reshape(-1, 3)
        self.reach_mm = float(reach_mm)
        r = self.reach_mm + 1e-6  # conservative against rounding of the cell bounds
        lo, hi = pts.min(0) - r, pts.max(0) + r
        extent = np.maximum(hi - lo, 1e-9)
        h = max(2.0 * r, float(np.prod(extent) / (8.0 * max_bytes)) ** (1.0 / 3.0))
        self.cell_mm = h
        self.lo, self.inv_h = lo, 1.0 / h
        self.dims = np.ceil(extent / h).astype(np.int64) + 1
        self.bits = np.zeros(int(np.prod(self.dims)) // 8 + 1, dtype=np.uint8)
        self._bit = np.left_shift(1, np.arange(8)).astype(np.uint8)
        for c0 in range(0, len(pts), MASK_BUILD_CHUNK):
            self._mark(pts[c0 : c0 + MASK_BUILD_CHUNK], r)

    def _mark(self, pts, r):
        lo, h = self.lo, self.cell_mm
        c_lo = _cells(pts - r, lo, self.inv_h, self.dims)
        span = int((_cells(pts + r, lo, self.inv_h, self.dims) - c_lo).max()) + 1
        stride = (int(self.dims[1]) * int(self.dims[2]), int(self.dims[2]), 1)
        # per axis and cell offset: squared gap from the point to that slab of cells and the
        # slab's share of the flat index; a cell is marked when the three gaps add to <= r^2
        gap2, part = [], []
        for a in range(3):
            c = c_lo[:, a][None, :] + np.arange(span)[:, None]  # (span, P)
            edge = lo[a] + c * h
            g = np.maximum(edge - pts[:, a], 0.0) + np.maximum(pts[:, a] - (edge + h), 0.0)
            gap2.append(g * g)
            part.append(c * stride[a])
        for ox, oy, oz in np.ndindex(span, span, span):  # loop over cell offsets, not points
            ok = gap2[0][ox] + gap2[1][oy] + gap2[2][oz] <= r * r
            self._set((part[0][ox] + part[1][oy] + part[2][oz])[ok])

    def _flat(self, c):
        return (c[:, 0] * self.dims[1] + c[:, 1]) * self.dims[2] + c[:, 2]

    def _set(self, flat):
        np.bitwise_or.at(self.bits, flat >> 3, self._bit[flat & 7])

    @property
    def fill(self) -> float:
        """Fraction of cells set (how little the mask prunes)."""
        return float(np.unpackbits(self.bits).sum()) / float(np.prod(self.dims))

    def may_be_near(self, x) -> np.ndarray:
        """Boolean (M,): False only where no point lies within ``reach_mm`` of ``x``."""
        return self.near_cells(x)[0]

    def near_cells(self, x):
        """(``may_be_near(x)``, the flat cell index of every point): sorting the survivors by
        cell makes the tree queries that follow cache-friendly."""
        c = (np.asarray(x, float) - self.lo) * self.inv_h
        inside = np.all((c >= 0.0) & (c < self.dims), axis=1)
        i = np.where(inside[:, None], c, 0.0).astype(np.int64)
        flat = (i[:, 0] * self.dims[1] + i[:, 1]) * self.dims[2] + i[:, 2]
        return inside & (self.bits[flat >> 3] & self._bit[flat & 7] != 0), flat


def _cell_for_one_point_each(span_mm: np.ndarray, n_points: int) -> float:
    """About one point per cell, over the dimensions the points span: a planar or straight
    workspace (a chain whose first unit is straight) would otherwise get cells of its flat
    extent's cube root, and a grid of billions of cells."""
    live = span_mm > 1e-6 * max(float(span_mm.max()), 1e-9)
    if not live.any():
        return 1.0
    return max(float(np.prod(span_mm[live]) / n_points) ** (1.0 / int(live.sum())), 1e-6)


class CellIndex:
    """Points bucketed in cubic cells, for exact single-target nearest queries.

    The tree's ``query`` costs ~20 us of call overhead for one point, its
    ``query_ball_point`` a third of that.  :meth:`nearest` takes the closest point of the
    target's own cell -- for an empty cell, a point of the nearest occupied cell, from a
    distance transform of the grid -- as an upper bound ``U`` on the nearest distance, then
    asks the tree for every point within ``U + tie_mm``: that set holds the nearest point and
    all its ties.
    (A vectorised 3x3x3-block search for many targets only beat the tree's batch query with
    cells so small that the index outgrew the workspace; the batch IK uses the tree.)
    """

    def __init__(self, points, tree, cell_mm: float | None = None):
        pts = np.asarray(points, float).reshape(-1, 3)
        lo, hi = pts.min(0), pts.max(0)
        extent = np.maximum(hi - lo, 1e-9)
        if cell_mm is None:
            cell_mm = _cell_for_one_point_each(hi - lo, len(pts))
        h = float(cell_mm)
        self.cell_mm, self.inv_h = h, 1.0 / h
        self.points, self.tree = pts, tree
        self.lo = lo
        self.dims = np.ceil(extent / h).astype(np.int64) + 1
        c = _cells(pts, self.lo, self.inv_h, self.dims)
        flat = (c[:, 0] * self.dims[1] + c[:, 1]) * self.dims[2] + c[:, 2]
        order = np.argsort(flat, kind="stable")
        self.sorted_points = np.ascontiguousarray(pts[order])
        self.starts = np.searchsorted(flat[order], np.arange(int(np.prod(self.dims)) + 1))
        # for every cell, a point of the nearest occupied cell (an exact distance transform of
        # the occupancy): its distance bounds the nearest distance of targets in empty cells
        occupied = (np.diff(self.starts) > 0).reshape(tuple(int(v) for v in self.dims))
        near = ndimage.distance_transform_edt(~occupied, return_distances=False, return_indices=True)
        near_flat = (near[0] * self.dims[1] + near[1]) * self.dims[2] + near[2]
        self.representative = self.starts[near_flat.reshape(-1)]
        # the grid as plain Python numbers, unpacked at once by every query
        self._frame = tuple(float(v) for v in self.lo) + (self.inv_h,) + tuple(int(v) for v in self.dims)

    def nearest(self, target, tie_mm: float):
        """(point index, distance, points within distance + tie_mm), or None when the target is
        outside the grid (the caller asks the tree).  ``target``: a (3,) float array.  The
        distance is ``np.linalg.norm(points[i] - target)`` to the last bit."""
        x, y, z = target.tolist()
        lx, ly, lz, inv, nx, ny, nz = self._frame
        fx, fy, fz = (x - lx) * inv, (y - ly) * inv, (z - lz) * inv
        if not (0.0 <= fx < nx and 0.0 <= fy < ny and 0.0 <= fz < nz):
            return None
        flat = (int(fx) * ny + int(fy)) * nz + int(fz)
        a, b = self.starts[flat : flat + 2].tolist()
        if a == b:  # an empty cell: a point of the nearest occupied one
            a = int(self.representative[flat])
            b = a + 1
        # the closest point of the cell, in plain Python (a numpy call costs more than a few
        # points), summed as numpy's row norm sums: sqrt((dx^2 + dy^2) + dz^2)
        best = math.inf
        for px, py, pz in self.sorted_points[a:b].tolist():
            dx, dy, dz = px - x, py - y, pz - z
            d2 = dx * dx + dy * dy + dz * dz
            if d2 < best:
                best = d2
        bound = math.sqrt(best)
        ids = self.tree.query_ball_point(target, bound + tie_mm, 2.0, 0.0, 1, False)  # positional: cheaper
        if len(ids) == 1:  # the cell's closest point (within the ball) is the only one: the nearest
            return ids[0], bound, 1
        if len(ids) > PYTHON_DISTANCES:
            d = np.linalg.norm(self.points[ids] - target, axis=1).tolist()
        else:
            d = [_dist(p, x, y, z) for p in self.points[ids].tolist()]
        best = min(d)
        i = d.index(best)
        limit = best + tie_mm
        return ids[i], best, sum(1 for v in d if v <= limit)


def row_norm(p, t) -> float:
    """|p - t| for two 3-vectors, equal to the last bit to ``np.linalg.norm(p - t, axis=1)``."""
    (x, y, z), (a, b, c) = t, p
    return _dist((a, b, c), x, y, z)


def _dist(p, x, y, z) -> float:
    """|p - (x, y, z)| in the order numpy's row norm sums, sqrt((dx^2 + dy^2) + dz^2), so the
    two agree to the last bit."""
    dx, dy, dz = p[0] - x, p[1] - y, p[2] - z
    return math.sqrt(dx * dx + dy * dy + dz * dz)
