#!/usr/bin/env python3
"""Benchmarks of the model layer; prints one JSON object (run by `make bench`).

Workspace build (time, peak traced memory) for n = 5, 6 (N = 10); k-d tree IK query
median / p99; exact meet-in-the-middle IK for n = 8, 10; brute force beside them where the
N^n tip array fits in memory.  Targets are reported, not asserted:
n = 5 build < 0.5 s; n = 5 IK query < 100 us median; exact IK n = 10 < 1 s per query in
< 1 GiB.
"""
from __future__ import annotations

import json
import os
import sys
import time
import tracemalloc

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from plc_ctrl.model import ChainGeometry  # noqa: E402
from plc_ctrl.model.ik import MitmSolver, brute_force_nearest, ik_kdtree, joint_angle_sets  # noqa: E402
from plc_ctrl.model.workspace import build_workspace  # noqa: E402

MiB = 1024.0 * 1024.0


def timed_peak(fn, repeats=1):
    """(result, median seconds, peak traced MiB of one run)."""
    times = []
    result = None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    tracemalloc.start()
    fn()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return result, float(np.median(times)), peak / MiB


def targets_for(points, k, rng):
    lo, hi = points.min(0), points.max(0)
    near = points[rng.choice(len(points), k // 2)] + rng.normal(0, 2.0, (k // 2, 3))
    return np.vstack([near, rng.uniform(lo, hi, (k - k // 2, 3))])


def percentile_us(samples, q):
    return float(np.percentile(np.asarray(samples) * 1e6, q))


def main():
    rng = np.random.default_rng(0)
    out = {"teeth": 10, "workspace": {}, "ik_kdtree": {}, "ik_exact": {}, "brute_force": {},
           "targets": {"build_n5_s": 0.5, "kdtree_query_n5_median_us": 100,
                       "exact_n10_query_s": 1.0, "exact_n10_memory_mib": 1024}}
    for n in (5, 6):
        g = ChainGeometry.paper_arm(n)
        ws, t, peak = timed_peak(lambda: build_workspace(g), repeats=3 if n == 5 else 1)
        out["workspace"][f"n{n}"] = {"configurations": ws.configurations,
                                     "unique_positions": ws.unique_positions,
                                     "build_s": round(t, 4), "peak_mib": round(peak, 1)}
        # k-d tree IK, one target at a time
        tg = targets_for(ws.unique_positions_mm, 1000, rng)
        ref = np.zeros(n)
        lat = []
        for x in tg:
            t0 = time.perf_counter()
            ik_kdtree(ws, x, ref)
            lat.append(time.perf_counter() - t0)
        out["ik_kdtree"][f"n{n}"] = {"queries": len(tg), "median_us": round(percentile_us(lat, 50), 1),
                                     "p99_us": round(percentile_us(lat, 99), 1)}
        # brute force over the full tip array
        lat = []
        for x in tg[:50]:
            t0 = time.perf_counter()
            brute_force_nearest(ws.positions_mm, x)
            lat.append(time.perf_counter() - t0)
        out["brute_force"][f"n{n}"] = {"queries": 50, "median_us": round(percentile_us(lat, 50), 1),
                                       "tips_mib": round(ws.positions_mm.nbytes / MiB, 1)}
        del ws
    for n in (8, 10):
        g = ChainGeometry.paper_arm(n)
        sets = joint_angle_sets(g)
        solver, t_build, peak_build = timed_peak(
            lambda: MitmSolver(g.length_mm, g.beta_rad, sets, g.tool_mm))
        pts = solver.distal.unique_positions_mm
        tg = targets_for(pts * (n / (n - solver.split)), 20, rng)
        lat = []
        for x in tg:
            t0 = time.perf_counter()
            solver.solve(x, np.zeros(n))
            lat.append(time.perf_counter() - t0)
        tracemalloc.start()
        solver.solve(tg[0], np.zeros(n))
        _, peak_q = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        out["ik_exact"][f"n{n}"] = {
            "configurations": 10**n, "split": solver.split, "build_s": round(t_build, 3),
            "build_peak_mib": round(peak_build, 1), "queries": len(tg),
            "median_s": round(float(np.median(lat)), 4), "max_s": round(float(np.max(lat)), 4),
            "query_peak_mib": round(peak_q / MiB, 1),
            "first_query_incl_build_s": round(t_build + lat[0], 3),
        }
        out["brute_force"][f"n{n}"] = {"tips_mib": round(10**n * 3 * 8 / MiB, 1),
                                       "skipped": "tip array does not fit in 1 GiB"}
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
