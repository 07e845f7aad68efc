import numpy as np
import shapely

from surgvision.geometry.polygons import orient_ccw, pairwise_iou


def _rects(rng, n):
    c = rng.uniform(0, 200, (n, 2))
    L = rng.uniform(10, 150, n)
    W = rng.uniform(3, 60, n)
    a = rng.uniform(0, np.pi, n)
    d = np.stack([np.cos(a), np.sin(a)], 1)
    nrm = np.stack([-d[:, 1], d[:, 0]], 1)
    h, w = (L / 2)[:, None], (W / 2)[:, None]
    return np.stack([c - h * d - w * nrm, c + h * d - w * nrm, c + h * d + w * nrm, c - h * d + w * nrm], 1)


def test_iou_matches_shapely_on_random_convex_quads(rng):
    # a second implementation: shapely's exact polygon intersection
    P = _rects(rng, 120)
    P += rng.normal(0, 2.0, P.shape)  # perturbed rectangles: general convex quadrilaterals
    P = orient_ccw(P)
    keep = [shapely.Polygon(p).is_valid and shapely.Polygon(p).convex_hull.area - shapely.Polygon(p).area < 1e-9 for p in P]
    P = P[np.array(keep)]
    i, j, v = pairwise_iou(P)
    polys = [shapely.Polygon(p) for p in P]
    got = {(a, b): x for a, b, x in zip(i, j, v)}
    n_checked = 0
    for a in range(len(P)):
        for b in range(a + 1, len(P)):
            inter = polys[a].intersection(polys[b]).area
            ref = inter / (polys[a].area + polys[b].area - inter)
            assert abs(got.get((a, b), 0.0) - ref) < 1e-9
            n_checked += ref > 0
    assert n_checked > 50


def test_orientation_and_cross_sets(rng):
    A = _rects(rng, 30)
    B = _rects(rng, 20)
    i1, j1, v1 = pairwise_iou(orient_ccw(A), orient_ccw(B))
    i2, j2, v2 = pairwise_iou(orient_ccw(A[:, ::-1]), orient_ccw(B[:, ::-1]))  # clockwise input
    np.testing.assert_allclose(sorted(v1), sorted(v2), atol=1e-12)


def test_identical_and_disjoint():
    sq = np.array([[[0, 0], [10, 0], [10, 10], [0, 10]]], float)
    i, j, v = pairwise_iou(sq, sq)
    assert v.tolist() == [1.0]
    i, j, v = pairwise_iou(sq, sq + 20)
    assert len(v) == 0
    # half overlap: intersection 50, union 150
    i, j, v = pairwise_iou(sq, sq + [5, 0])
    np.testing.assert_allclose(v, [50 / 150])
