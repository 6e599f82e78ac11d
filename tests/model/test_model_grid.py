"""The cell grids in front of the k-d tree: never wrong, and they do prune."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from plc_ctrl.model.grid import CellIndex, NearMask, row_norm


def cloud(rng, n=3000):
    return np.vstack([rng.normal(0, 20, (n, 3)), rng.uniform(-5, 5, (n // 3, 3)) * [1, 1, 0.01]])


@pytest.mark.parametrize("reach", [0.3, 1.0, 4.0])
def test_near_mask_never_misses_a_near_point(reach):
    rng = np.random.default_rng(int(reach * 10))
    pts = cloud(rng)
    mask = NearMask(pts, reach, max_bytes=1 << 16)
    queries = np.vstack([pts + rng.normal(0, reach, pts.shape), rng.uniform(-80, 80, (4000, 3)),
                         [[1e9, 0, 0], [-1e9, 5, 5]]])
    d, _ = cKDTree(pts).query(queries)
    near = mask.may_be_near(queries)
    assert np.all(near[d <= reach])  # exact: a point within reach is never ruled out
    assert not near[d > reach + 2 * np.sqrt(3) * mask.cell_mm].any()  # ... and far cells are empty
    assert (~near).sum() > len(queries) // 4  # it prunes


@pytest.mark.slow
def test_cell_index_nearest_is_exact():
    rng = np.random.default_rng(5)
    pts = np.round(cloud(rng), 1)  # many exact ties
    tree = cKDTree(pts)
    index = CellIndex(pts, tree)
    answered = 0
    for t in np.vstack([pts[:300] + rng.normal(0, 0.3, (300, 3)), rng.uniform(-60, 60, (300, 3)), pts[:50]]):
        hit = index.nearest(t, 1e-6)
        d = np.linalg.norm(pts - t, axis=1)
        if hit is None:
            continue
        answered += 1
        i, dist, ties = hit
        assert dist == pytest.approx(d.min(), abs=1e-12) and d[i] == pytest.approx(d.min(), abs=1e-12)
        assert ties == np.count_nonzero(d <= d.min() + 1e-6)
    assert answered > 300


def test_row_norm_matches_numpy_to_the_last_bit():
    rng = np.random.default_rng(0)
    P, T = rng.normal(0, 100, (20000, 3)), rng.normal(0, 100, (20000, 3))
    ours = np.array([row_norm(p, t) for p, t in zip(P.tolist(), T.tolist())])
    assert np.array_equal(ours, np.linalg.norm(P - T, axis=1))
