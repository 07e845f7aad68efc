import numpy as np
import pytest

from surgvision.errors import InputError
from surgvision.pose.dp import compose


def exhaustive(ee, pooled, anchors, bias):
    H = max(e.shape[0] for e in ee)
    W = max(e.shape[1] for e in ee)
    best = np.full((H, W), -np.inf)
    arg = {}
    for y in range(H):
        for x in range(W):
            for i, E in enumerate(ee):
                if y >= E.shape[0] or x >= E.shape[1]:
                    continue
                for a, (dy, dx) in enumerate(anchors[i]):
                    for j in range(pooled.shape[0]):
                        if not np.isfinite(bias[i, j]):
                            continue
                        yy, xx = y + dy, x + dx
                        if not (0 <= yy < pooled.shape[1] and 0 <= xx < pooled.shape[2]):
                            continue
                        v = E[y, x] + pooled[j, yy, xx] + bias[i, j]
                        if v > best[y, x]:
                            best[y, x] = v
                            arg[(y, x)] = (i, a, j)
    return best, arg


def test_equals_exhaustive_search(rng):
    ee = [rng.normal(size=(9, 12)), rng.normal(size=(7, 10)), rng.normal(size=(9, 12))]
    pooled = rng.normal(size=(4, 11, 13))
    pooled[pooled < -1.2] = -np.inf  # cells where no shaft of that type ends
    anchors = [np.array([[0, 0], [2, -1]]), np.array([[-3, 4]]), np.array([[1, 1], [0, 3], [-2, 0]])]
    bias = rng.normal(size=(3, 4))
    bias[0, 1] = bias[1, 0] = bias[1, 3] = bias[2, 2] = -np.inf  # each type links to a few shafts
    res = compose(ee, pooled, anchors, bias)
    best, arg = exhaustive(ee, pooled, anchors, bias)
    np.testing.assert_allclose(res.score, best)
    for (y, x), (i, a, j) in arg.items():
        assert (res.component[y, x], res.anchor[y, x], res.shaft[y, x]) == (i, a, j)
    assert (res.component[~np.isfinite(best)] == -1).all()


def test_unlinked_pairs_never_win():
    ee = [np.zeros((3, 3))]
    pooled = np.stack([np.full((5, 5), 10.0), np.zeros((5, 5))])
    res = compose(ee, pooled, [np.array([[1, 1]])], np.array([[-np.inf, 0.5]]))
    assert (res.shaft == 1).all() and np.allclose(res.score, 0.5)


def test_shape_mismatch():
    with pytest.raises(InputError, match="anchor"):
        compose([np.zeros((2, 2))], np.zeros((1, 3, 3)), [], np.zeros((1, 1)))
