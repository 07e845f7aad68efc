"""``surgvision bench table``: multi-view voting speed against a plain all-pairs shapely baseline.

Cases: fusing a 15-view capture with 25 polygons per view (target 5 ms), adding the 15th view to a
14-view map including the new final map (target 1 ms), the same fuse with soft voting against the
paper's voting in the same run (target: adds at most 1 ms), and fusing 5 to 60 views (growth). Polygons
are drawn like real ones: 25 instruments, each seen in every view with a few mm of position noise,
a few degrees of angle noise, 10 % truncated, 10 % misclassified and one false detection per view.
"""

from __future__ import annotations

import resource
import time

import numpy as np
import shapely
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from surgvision.mapping.locmap import ViewMap
from surgvision.mapping.soft_voting import SoftVoting
from surgvision.mapping.voting import MultiViewMap, assign_classes

# soft voting may add at most this to the 15-view fuse (issue 18)
SOFT_ADDED_TARGET_S = 0.001


def synthetic_views(n_views: int, per_view: int = 25, n_classes: int = 25, seed: int = 0) -> list[ViewMap]:
    """Per-view maps of ``per_view`` instruments (rectangles 100-180 x 5-70 mm) on a table."""
    rng = np.random.default_rng(seed)
    n_inst = per_view - 1
    gx, gy = np.meshgrid(np.arange(6), np.arange(4))
    centres = np.stack([gx.ravel() * 110.0, gy.ravel() * 190.0], 1)[:n_inst] + rng.uniform(-10, 10, (n_inst, 2))
    L = rng.uniform(100, 180, n_inst)
    W = rng.uniform(5, 70, n_inst)
    ang = rng.uniform(np.pi / 2 - 0.4, np.pi / 2 + 0.4, n_inst)
    cls = rng.permutation(n_classes)[:n_inst]
    views = []
    for v in range(n_views):
        corners, k = [], []
        for i in range(n_inst):
            c = centres[i] + rng.normal(0, 2.0, 2)
            a = ang[i] + rng.normal(0, 0.03)
            length = L[i] * (rng.uniform(0.4, 0.8) if rng.uniform() < 0.1 else rng.normal(1.0, 0.02))
            corners.append(_rect(c, length, W[i] * rng.normal(1.0, 0.05), a))
            k.append(cls[i] if rng.uniform() > 0.1 else rng.integers(n_classes))
        corners.append(_rect(rng.uniform([0, 0], [550, 570]), rng.uniform(40, 120), rng.uniform(8, 30), rng.uniform(0, np.pi)))
        k.append(rng.integers(n_classes))
        sc = rng.uniform(0.5, 1.0, per_view)
        # a class distribution per polygon as a detector gives it: the score on the label, the rest spread
        dist = rng.dirichlet(np.ones(n_classes), per_view) * (1.0 - sc)[:, None]
        dist[np.arange(per_view), k] += sc
        footprint = np.array([[-200.0, -200.0], [800.0, -200.0], [800.0, 800.0], [-200.0, 800.0]])
        views.append(ViewMap(v + 1, np.array(corners), np.array(k), sc, class_scores=dist, footprint=footprint))
    return views


def _rect(c, length, width, a):
    d = np.array([np.cos(a), np.sin(a)])
    n = np.array([-d[1], d[0]])
    h, w = length / 2, width / 2
    return np.array([c - h * d - w * n, c + h * d - w * n, c + h * d + w * n, c - h * d + w * n])


def _fuse_shapely_allpairs(views, n_classes: int, match_iou: float = 0.3, assign_first: bool = True):
    """The plain reference: shapely IoU of all N^2 pairs, connected components, Eq. 2, steps 1-4.

    Returns ``(candidates, finals, assignment)``: member index arrays, the final polygon of each and
    the class per candidate (-1 none), candidates ordered by their smallest member.
    """
    corners = np.concatenate([v.corners for v in views])
    cls = np.concatenate([v.class_ids for v in views])
    scores = np.concatenate([v.scores for v in views])
    polys = shapely.polygons(corners)
    a, b = polys[:, None], polys[None, :]
    inter = shapely.area(shapely.intersection(a, b))
    area = shapely.area(polys)
    iou = inter / (area[:, None] + area[None, :] - inter)
    np.fill_diagonal(iou, 0.0)
    N = len(corners)
    i, j = np.nonzero(iou > match_iou)
    n_comp, comp = connected_components(coo_matrix((np.ones(len(i)), (i, j)), shape=(N, N)), directed=False)
    # relabel components by smallest member so that the order matches MultiViewMap
    first = np.full(n_comp, N)
    np.minimum.at(first, comp, np.arange(N))
    relabel = np.argsort(np.argsort(first))
    comp = relabel[comp]
    cands, finals = [], []
    for c in range(n_comp):
        mem = np.flatnonzero(comp == c)
        s = iou[np.ix_(mem, mem)].sum(axis=1)
        order = np.lexsort((mem, -scores[mem], -s))
        cands.append(mem)
        finals.append(int(mem[order[0]]))
    V = np.zeros((n_comp, n_classes), np.int64)
    S = np.zeros((n_comp, n_classes))
    np.add.at(V, (comp, cls), 1)
    np.add.at(S, (comp, cls), scores)
    assignment, _ = assign_classes(V, S, assign_first)
    return cands, finals, assignment


def _fuse(views, n_classes, soft=None):
    m = MultiViewMap(n_classes, soft=soft)
    for v in views:
        m.add_view(v)
    return m.result()


def _median(fn, repeats: int, setup=None) -> float:
    times = []
    for _ in range(repeats):
        arg = setup() if setup else None
        t0 = time.perf_counter()
        fn(arg) if setup else fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def _paired_medians(fn_a, fn_b, repeats: int) -> tuple[float, float]:
    """Medians of two functions timed alternately, so that a busy machine slows both alike."""
    ta, tb = [], []
    for _ in range(repeats):
        for fn, ts in ((fn_a, ta), (fn_b, tb)):
            t0 = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t0)
    return float(np.median(ta)), float(np.median(tb))


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_table_bench(repeats: int = 30, quick: bool = False) -> dict:
    """Run all cases; returns ``{"cases": [...]}`` as DESIGN.md specifies."""
    n_classes = 25
    base_repeats = 3 if quick else 5
    repeats = 3 if quick else repeats
    views15 = synthetic_views(15)
    _fuse(views15[:2], n_classes)  # compile the numba kernels outside the timings
    cases = []

    t_ours = _median(lambda: _fuse(views15, n_classes), repeats)
    t_base = _median(lambda: _fuse_shapely_allpairs(views15, n_classes), base_repeats)
    cases.append(_case("fuse_15_views_25_polygons", t_ours, "shapely_all_pairs", t_base, 0.005, 375))

    soft = SoftVoting()
    _fuse(views15[:2], n_classes, soft)
    t_paper, t_soft = _paired_medians(lambda: _fuse(views15, n_classes), lambda: _fuse(views15, n_classes, soft),
                                      max(repeats, 30))  # a difference of two noisy figures: more repeats
    c = _case("fuse_15_views_soft_voting", t_soft, "paper_voting", t_paper, None, 375)
    c.update(added_s=t_soft - t_paper, target_added_s=SOFT_ADDED_TARGET_S)
    cases.append(c)

    def setup():
        m = MultiViewMap(n_classes)
        for v in views15[:14]:
            m.add_view(v)
        return m

    def add(m):
        m.add_view(views15[14])
        m.result()

    t_add = _median(add, repeats, setup)
    t_add_base = _median(lambda: _fuse_shapely_allpairs(views15, n_classes), base_repeats)
    cases.append(_case("add_15th_view_with_result", t_add, "shapely_all_pairs_refuse", t_add_base, 0.001, 25))

    for n in ([5, 15, 30] if quick else [5, 10, 15, 30, 45, 60]):
        vs = synthetic_views(n, seed=n)
        t = _median(lambda: _fuse(vs, n_classes), max(3, repeats // 3))
        tb = _median(lambda: _fuse_shapely_allpairs(vs, n_classes), 1 if n > 15 else base_repeats)
        cases.append(_case(f"fuse_{n}_views_25_polygons", t, "shapely_all_pairs", tb, None, 25 * n))
    return {"cases": cases}


def _case(name, t, base, tb, target, n_poly) -> dict:
    return {"case": name, "median_s": t, "baseline": base, "baseline_median_s": tb, "target_s": target,
            "paper_s": None, "peak_rss_mb": round(_rss_mb(), 1), "n_polygons": n_poly,
            "speedup": tb / t if t > 0 else None}


def format_case(c: dict) -> str:
    """One line of ``surgvision bench table``."""
    base = f"  baseline {c['baseline']} {1e3 * c['baseline_median_s']:.2f} ms, x{c['speedup']:.1f}" if c["baseline"] else ""
    tgt = f"  target {1e3 * c['target_s']:.1f} ms" if c["target_s"] else ""
    if c.get("target_added_s") is not None:
        tgt = f"  adds {1e3 * c['added_s']:.3f} ms (target {1e3 * c['target_added_s']:.1f} ms)"
    return f"{c['case']:<34} {1e3 * c['median_s']:8.3f} ms{tgt}{base}"
