"""Cell grids over point sets: cheap vectorised tests in front of the k-d tree.

A ``cKDTree`` query costs ~0.5 us a point even when nothing is near (descending the tree),
and ~15 us of call overhead for a single point.  Two grids avoid most of that:

* :class:`NearMask` -- a bitset over cubic cells; a cell is set when some point of the set
  lies within ``reach_mm`` of it (Euclidean distance from the point to the cell's box).  A query point in an unset cell has no point within
  ``reach_mm``: meet-in-the-middle rows can be skipped before any tree query, exactly.
* :class:`CellIndex` -- the points bucketed by cell.  The nearest point to one target is
  searched in the 3x3x3 block of cells around it; that answer is exact when the nearest
  point (plus a tie tolerance) is closer than the block's boundary, and the caller falls
  back to the tree otherwise.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["NearMask", "CellIndex"]

MASK_MAX_BYTES = 32 * 1024 * 1024
MASK_BUILD_CHUNK = 1 << 17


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
        np.bitwise_or.at(self.bits, flat >> 3, np.left_shift(1, flat & 7).astype(np.uint8))

    @property
    def fill(self) -> float:
        """Fraction of cells set (how little the mask prunes)."""
        return float(np.unpackbits(self.bits).sum()) / float(np.prod(self.dims))

    def may_be_near(self, x) -> np.ndarray:
        """Boolean (M,): False only where no point lies within ``reach_mm`` of ``x``."""
        c = _cells(x, self.lo, self.inv_h, self.dims)
        inside = np.all((c >= 0) & (c < self.dims), axis=1)
        flat = np.where(inside, self._flat(c), 0)
        return inside & ((self.bits[flat >> 3] >> (flat & 7).astype(np.uint8)) & 1).astype(bool)


class CellIndex:
    """Points bucketed in cubic cells (z fastest), for exact single-target nearest queries."""

    def __init__(self, points, cell_mm: float | None = None):
        pts = np.asarray(points, float).reshape(-1, 3)
        lo, hi = pts.min(0), pts.max(0)
        extent = np.maximum(hi - lo, 1e-9)
        if cell_mm is None:  # about one point per cell of the bounding box
            cell_mm = max(float(np.prod(extent) / len(pts)) ** (1.0 / 3.0), 1e-6)
        h = float(cell_mm)
        self.cell_mm, self.inv_h = h, 1.0 / h
        self.lo = lo - 2.0 * h  # two empty cells of margin: a 3x3x3 block never leaves the grid
        self.dims = np.ceil(extent / h).astype(np.int64) + 5
        c = _cells(pts, self.lo, self.inv_h, self.dims)
        flat = (c[:, 0] * self.dims[1] + c[:, 1]) * self.dims[2] + c[:, 2]
        self.ids = np.argsort(flat, kind="stable")
        self.points = np.ascontiguousarray(pts[self.ids])
        self.starts = np.searchsorted(flat[self.ids], np.arange(int(np.prod(self.dims)) + 1))
        nz = int(self.dims[2])
        # the 9 z-runs of a 3x3x3 block, as offsets from the flat index of its centre cell
        cols = np.array([(dx * int(self.dims[1]) + dy) * nz for dx in (-1, 0, 1) for dy in (-1, 0, 1)])
        self._run_lo, self._run_hi = cols - 1, cols + 2
        self._lo = [float(v) for v in self.lo]
        self._dims = [int(v) for v in self.dims]

    def nearest(self, target, tie_mm: float):
        """(index into the original points, distance, number within distance + tie_mm), or
        None when the 3x3x3 block cannot prove the answer (the caller asks the tree)."""
        x, y, z = (float(v) for v in target)
        h, inv = self.cell_mm, self.inv_h
        fx, fy, fz = (x - self._lo[0]) * inv, (y - self._lo[1]) * inv, (z - self._lo[2]) * inv
        nx, ny, nz = self._dims
        if not (1.0 <= fx < nx - 1 and 1.0 <= fy < ny - 1 and 1.0 <= fz < nz - 1):
            return None
        ix, iy, iz = int(fx), int(fy), int(fz)
        # distance from the target to the outside of the block
        margin = h * min(fx - ix + 1.0, ix + 2.0 - fx, fy - iy + 1.0, iy + 2.0 - fy, fz - iz + 1.0, iz + 2.0 - fz)
        centre = (ix * ny + iy) * nz + iz
        lo = self.starts[self._run_lo + centre]
        hi = self.starts[self._run_hi + centre]
        n = hi - lo
        total = int(n.sum())
        if total == 0:
            return None
        rows = np.arange(total) + np.repeat(lo - (np.cumsum(n) - n), n)
        d = self.points[rows] - np.array((x, y, z))
        d2 = np.einsum("ij,ij->i", d, d)
        i = int(np.argmin(d2))
        best = math.sqrt(float(d2[i]))
        if best + tie_mm >= margin:
            return None
        ties = int(np.count_nonzero(d2 <= (best + tie_mm) ** 2))
        return int(self.ids[rows[i]]), best, ties
