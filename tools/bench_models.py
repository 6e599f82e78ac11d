#!/usr/bin/env python3
"""Benchmarks of the model layer; prints one JSON object (run by `make bench`).

Workspace build (time, peak traced memory) for n = 5, 6 (N = 10), with the workspace's k-d
tree settings balanced and unbalanced and with scipy's defaults; k-d tree IK one target at a
time (median / p99) and as a batch (per target, near the workspace and in the bounding box);
exact meet-in-the-middle IK for n = 8, 10, 12; locate on the five-unit arm and the pipe robot;
brute force beside them where the N^n tip array fits in memory.  Targets are reported, not
asserted (see "targets").

``--baseline DIR`` loads ``DIR/plc_ctrl/model`` (a checkout of an older commit, e.g.
``git worktree add /tmp/base 2f55dd6``) as a second package and measures the same
workloads with it in the same run, target by target, interleaved with the current code, so
machine load hits both alike; those figures appear as ``baseline_*`` keys, and
``same_answers`` says whether both returned identical results.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import sys
import time
import tracemalloc

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from plc_ctrl.model import ChainGeometry  # noqa: E402
from plc_ctrl.model.ik import (  # noqa: E402
    MitmSolver, brute_force_nearest, ik_kdtree, ik_kdtree_batch, joint_angle_sets,
)
from plc_ctrl.model.locate import locate_configurations  # noqa: E402
from plc_ctrl.model.workspace import TREE_COMPACT_NODES, TREE_LEAFSIZE, build_workspace  # noqa: E402

MiB = 1024.0 * 1024.0
TARGETS = {"build_n5_s": 0.5, "kdtree_query_n5_median_us": 20, "kdtree_batch_n5_per_target_us": 2,
           "exact_n10_query_s": 0.010, "exact_n12_query_s": 0.150, "exact_n10_memory_mib": 1024}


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


def timed(fn):
    t0 = time.perf_counter()
    r = fn()
    return r, time.perf_counter() - t0


def targets_for(points, k, rng):
    """Half near reachable points (N(0, 2 mm) per axis), half uniform in the bounding box."""
    lo, hi = points.min(0), points.max(0)
    near = points[rng.choice(len(points), k // 2)] + rng.normal(0, 2.0, (k // 2, 3))
    return np.vstack([near, rng.uniform(lo, hi, (k - k // 2, 3))])


def percentile_us(samples, q):
    return float(np.percentile(np.asarray(samples) * 1e6, q))


def load_baseline(root):
    """``root/plc_ctrl/model`` imported as the package ``baseline_model`` (its modules only
    import numpy, scipy and each other)."""
    pkg = os.path.join(os.path.abspath(root), "plc_ctrl", "model")
    spec = importlib.util.spec_from_file_location("baseline_model", os.path.join(pkg, "__init__.py"),
                                                  submodule_search_locations=[pkg])
    mod = importlib.util.module_from_spec(spec)
    sys.modules["baseline_model"] = mod
    spec.loader.exec_module(mod)
    import baseline_model.ik  # noqa: F401
    import baseline_model.workspace  # noqa: F401

    return mod


def same(a, b) -> bool:
    return bool(np.array_equal(a.q_rad, b.q_rad) and a.error_mm == b.error_mm and a.solutions == b.solutions)


def bench_workspace_and_kdtree(out, rng, base):
    for n in (5, 6):
        g = ChainGeometry.paper_arm(n)
        ws, t, peak = timed_peak(lambda: build_workspace(g), repeats=3 if n == 5 else 1)
        row = {"configurations": ws.configurations, "unique_positions": ws.unique_positions,
               "build_s": round(t, 4), "peak_mib": round(peak, 1)}
        tg = targets_for(ws.unique_positions_mm, 1000, rng)
        row.update(tree_balance(ws, tg))
        out["workspace"][f"n{n}"] = row
        # k-d tree IK, one target at a time (the first call builds the cell index: not timed)
        ref = np.zeros(n)
        ik_kdtree(ws, tg[0], ref)
        ws_old = base.workspace.build_workspace(base.kinematics.ChainGeometry.paper_arm(n)) if base else None
        lat, lat_old, agree = [], [], True
        for x in tg:
            r, dt = timed(lambda: ik_kdtree(ws, x, ref))
            lat.append(dt)
            if base:
                r_old, dt = timed(lambda: base.ik.ik_kdtree(ws_old, x, ref))
                lat_old.append(dt)
                agree &= same(r, r_old)
        k = len(tg) // 2
        row = {"queries": len(tg), "median_us": round(percentile_us(lat, 50), 1),
               "p99_us": round(percentile_us(lat, 99), 1),
               "near_median_us": round(percentile_us(lat[:k], 50), 1),
               "box_median_us": round(percentile_us(lat[k:], 50), 1)}
        if base:
            row.update(baseline_median_us=round(percentile_us(lat_old, 50), 1),
                       baseline_p99_us=round(percentile_us(lat_old, 99), 1), same_answers=agree)
        out["ik_kdtree"][f"n{n}"] = row
        # the same targets as one batch
        batch, dt = min((timed(lambda: ik_kdtree_batch(ws, tg, ref)) for _ in range(3)), key=lambda r: r[1])
        near, dt_near = min((timed(lambda: ik_kdtree_batch(ws, tg[:k], ref)) for _ in range(3)), key=lambda r: r[1])
        dt_box = min(timed(lambda: ik_kdtree_batch(ws, tg[k:], ref))[1] for _ in range(3))
        equal = all(np.array_equal(batch.q_rad[i], ik_kdtree(ws, x, ref).q_rad) for i, x in enumerate(tg))
        row = {"targets": len(tg), "per_target_us": round(dt / len(tg) * 1e6, 2),
               "near_per_target_us": round(dt_near / k * 1e6, 2),
               "box_per_target_us": round(dt_box / (len(tg) - k) * 1e6, 2), "equal_to_single": bool(equal)}
        if base and hasattr(base.ik, "ik_kdtree_batch"):  # alternating with the current code, best of 3 each
            runs = []
            for _ in range(3):
                runs.append(timed(lambda: base.ik.ik_kdtree_batch(ws_old, tg, ref)))
                dt = min(dt, timed(lambda: ik_kdtree_batch(ws, tg, ref))[1])
            old = runs[0][0]
            row.update(per_target_us=round(dt / len(tg) * 1e6, 2),
                       baseline_per_target_us=round(min(t for _, t in runs) / len(tg) * 1e6, 2),
                       same_answers=all(np.array_equal(getattr(old, f), getattr(batch, f))
                                        for f in ("q_rad", "position_mm", "error_mm", "solutions")))
        out["ik_kdtree_batch"][f"n{n}"] = row
        # brute force over the full tip array
        lat = []
        for x in tg[:50]:
            lat.append(timed(lambda: brute_force_nearest(ws.positions_mm, x))[1])
        out["brute_force"][f"n{n}"] = {"queries": 50, "median_us": round(percentile_us(lat, 50), 1),
                                       "tips_mib": round(ws.positions_mm.nbytes / MiB, 1)}
        del ws, ws_old


def tree_balance(ws, targets):
    """Build time, batch query time (k=2, per target) and single ball query time of the
    workspace's tree settings, balanced and unbalanced, and of scipy's defaults."""
    from scipy.spatial import cKDTree

    row = {"tree_leafsize": TREE_LEAFSIZE, "tree_compact_nodes": TREE_COMPACT_NODES}
    kinds = (("balanced", dict(balanced_tree=True, leafsize=TREE_LEAFSIZE, compact_nodes=TREE_COMPACT_NODES)),
             ("unbalanced", dict(balanced_tree=False, leafsize=TREE_LEAFSIZE, compact_nodes=TREE_COMPACT_NODES)),
             ("scipy_default", {}))
    for name, kw in kinds:
        tree, build = min((timed(lambda: cKDTree(ws.unique_positions_mm, **kw)) for _ in range(3)), key=lambda r: r[1])
        q = min(timed(lambda: tree.query(targets, k=2))[1] for _ in range(3))
        ball = min(timed(lambda: [tree.query_ball_point(x, 1.0, 2.0, 0.0, 1, False) for x in targets[:200]])[1]
                   for _ in range(3))
        row[f"tree_{name}"] = {"build_s": round(build, 4), "query_k2_per_target_us": round(q / len(targets) * 1e6, 2),
                               "single_ball_us": round(ball / 200 * 1e6, 2)}
    return row


def bench_exact(out, rng, base):
    for n in (8, 10, 12):
        g = ChainGeometry.paper_arm(n)
        sets = joint_angle_sets(g)
        solver, t_build, peak_build = timed_peak(lambda: MitmSolver(g.length_mm, g.beta_rad, sets, g.tool_mm))
        old = base.ik.MitmSolver(g.length_mm, g.beta_rad, sets, g.tool_mm) if base else None
        pts = solver.distal.unique_positions_mm
        tg = targets_for(pts * (n / (n - solver.split)), 20, rng)
        lat, lat_old, agree = [], [], True
        for x in tg:
            r, dt = timed(lambda: solver.solve(x, np.zeros(n)))
            lat.append(dt)
            if old is not None:
                r_old, dt = timed(lambda: old.solve(x, np.zeros(n)))
                lat_old.append(dt)
                agree &= same(r, r_old)
        tracemalloc.start()
        solver.solve(tg[0], np.zeros(n))
        _, peak_q = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        row = {
            "configurations": 10**n, "split": solver.split, "build_s": round(t_build, 3),
            "build_peak_mib": round(peak_build, 1), "queries": len(tg),
            "median_s": round(float(np.median(lat)), 4), "max_s": round(float(np.max(lat)), 4),
            "query_peak_mib": round(peak_q / MiB, 1),
            "first_query_incl_build_s": round(t_build + lat[0], 3),
        }
        if old is not None:
            row.update(baseline_median_s=round(float(np.median(lat_old)), 4),
                       baseline_max_s=round(float(np.max(lat_old)), 4), same_answers=agree)
        out["ik_exact"][f"n{n}"] = row
        out["brute_force"][f"n{n}"] = {"tips_mib": round(10**n * 3 * 8 / MiB, 1),
                                       "skipped": "tip array does not fit in 1 GiB"}
        del solver, old


def bench_locate(out, rng):
    arm = ChainGeometry.paper_arm(5)
    truth = rng.integers(0, 10, 5) * math.radians(36)
    known = truth.copy()
    known[[1, 3]] = np.nan
    tip = arm.fk(truth)[1] + 0.1
    lat = [timed(lambda: locate_configurations(arm, tip, 0.5, known))[1] for _ in range(20)]
    r = locate_configurations(arm, tip, 0.5, known)
    out["locate"]["arm5_2_unknown"] = {"candidates": r.candidates, "tolerance_mm": 0.5, "matches": r.count,
                                       "median_ms": round(float(np.median(lat)) * 1e3, 3), "method": r.method}
    pipe = ChainGeometry.paper_arm(16, name="pipe")
    truth = rng.integers(0, 10, 16) * math.radians(36)
    rear = truth.copy()
    rear[:13] = np.nan
    tip = pipe.fk(truth)[1] + np.array([0.2, 0.1, -0.1])
    for name, known, tol in (("pipe_13_unknown_0.5mm", rear, 0.5), ("pipe_13_unknown_1mm", rear, 1.0),
                             ("pipe_16_unknown_1mm", np.full(16, np.nan), 1.0)):
        r, dt, peak = timed_peak(lambda: locate_configurations(pipe, tip, tol, known))
        out["locate"][name] = {"candidates": r.candidates, "tolerance_mm": tol, "matches": r.count,
                               "exact_count": r.exact_count, "complete": r.complete, "s": round(dt, 2),
                               "peak_mib": round(peak, 1), "method": r.method}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", metavar="DIR", help="checkout of an older commit to measure alongside")
    args = ap.parse_args(argv)
    base = load_baseline(args.baseline) if args.baseline else None
    rng = np.random.default_rng(0)
    out = {"teeth": 10, "workspace": {}, "ik_kdtree": {}, "ik_kdtree_batch": {}, "ik_exact": {},
           "brute_force": {}, "locate": {}, "targets": TARGETS}
    if base:
        out["baseline"] = os.path.abspath(args.baseline)
    bench_workspace_and_kdtree(out, rng, base)
    bench_exact(out, rng, base)
    bench_locate(out, rng)
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
