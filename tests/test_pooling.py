import numpy as np
import pytest

from surgvision.errors import InputError
from surgvision.pose.pooling import RULES, border_stripe, pair_angles, pool_shafts, raster_line, segment_types


def pooled_by_definition(s, rule, N, n_star):
    """Sec. 5.4.2 / Algorithm 1 written out directly, recomputed from scratch for every prefix."""
    q = len(s)
    if rule == "partNbest":
        M = N // n_star
        parts = [np.sort(s[(m * q) // M:((m + 1) * q) // M])[::-1][:n_star] for m in range(M)]
        return sum(p.sum() for p in parts) / N
    if rule == "Nbest":
        return np.sort(s)[::-1][:N].sum() / N
    if rule == "mean":
        return s.mean()
    if rule == "Nmedian":
        a = (q - N) // 2
        return np.sort(s)[a:a + N].sum() / N
    raise ValueError(rule)


def brute_force(tables, stripe, angles, rule, N, n_star):
    n_s, H, W = tables.shape
    Y = np.full(tables.shape, -np.inf)
    X = np.full(tables.shape + (2,), -1)
    types = segment_types(stripe, angles)
    p = 0
    for a in range(len(stripe)):
        for b in range(len(stripe)):
            if a == b:
                continue
            j = types[p]
            p += 1
            cells = raster_line(*stripe[a], *stripe[b])
            s = tables[j][cells[:, 0], cells[:, 1]]
            for q in range(N, len(cells) + 1):
                v = pooled_by_definition(s[:q], rule, N, n_star)
                y, x = cells[q - 1]
                if v > Y[j, y, x]:
                    Y[j, y, x] = v
                    X[j, y, x] = stripe[a]
    return Y, X


ANGLES = np.linspace(-np.pi, np.pi, 5, endpoint=False)


@pytest.mark.parametrize("rule", ["partNbest", "Nbest", "mean", "Nmedian"])
@pytest.mark.parametrize("N, n_star", [(6, 3), (4, 1), (6, 6), (6, 2), (8, 4)])
def test_equals_brute_force(rng, rule, N, n_star):
    T = rng.normal(size=(5, 9, 11))
    st = border_stripe((9, 11))
    Y, X = pool_shafts(T, st, ANGLES, N, n_star, rule)
    Yr, Xr = brute_force(T, st, ANGLES, rule, N, n_star)
    np.testing.assert_allclose(Y, Yr, atol=1e-12)
    assert (X == Xr).all()


def test_segments_beyond_max_angle_are_not_pooled(rng):
    T = rng.normal(size=(5, 9, 11))
    st = border_stripe((9, 11))
    max_angle = np.radians(25)
    Y, X = pool_shafts(T, st, ANGLES, 6, 3, "partNbest", max_angle=max_angle)
    # reference: the segment's own angle, computed here, decides its type or its absence
    Yr = np.full(T.shape, -np.inf)
    for a in range(len(st)):
        for b in range(len(st)):
            if a == b:
                continue
            ang = np.arctan2(st[a][0] - st[b][0], st[a][1] - st[b][1])
            d = np.abs(np.angle(np.exp(1j * (ang - ANGLES))))
            if d.min() > max_angle:
                continue
            j = int(np.argmin(d))
            cells = raster_line(*st[a], *st[b])
            s = T[j][cells[:, 0], cells[:, 1]]
            for q in range(6, len(cells) + 1):
                y, x = cells[q - 1]
                Yr[j, y, x] = max(Yr[j, y, x], pooled_by_definition(s[:q], "partNbest", 6, 3))
    np.testing.assert_allclose(Y, Yr, atol=1e-12)
    full, _ = pool_shafts(T, st, ANGLES, 6, 3, "partNbest")
    assert np.isfinite(full).sum() > np.isfinite(Y).sum()


def test_a_restricted_search_pools_the_kept_segments_as_the_full_search(rng):
    # a tracker's window search: some shaft types and orientations only; every segment it keeps is
    # pooled exactly as in the full search, so the restricted tables are the full tables of a
    # reference that skips the other segments, computed here from each segment's own angle
    T = rng.normal(size=(5, 9, 11))
    st = border_stripe((9, 11))
    allowed = np.array([True, False, True, True, False])
    centre, half = np.radians(-60.0), np.radians(50.0)
    Y, X = pool_shafts(T, st, ANGLES, 6, 3, "partNbest", allowed=allowed, direction=(centre, half))
    Yr = np.full(T.shape, -np.inf)
    types = segment_types(st, ANGLES)
    p = 0
    for a in range(len(st)):
        for b in range(len(st)):
            if a == b:
                continue
            j = types[p]
            p += 1
            ang = np.arctan2(st[a][0] - st[b][0], st[a][1] - st[b][1])
            if not allowed[j] or abs(np.angle(np.exp(1j * (ang - centre)))) > half:
                continue
            cells = raster_line(*st[a], *st[b])
            s = T[j][cells[:, 0], cells[:, 1]]
            for q in range(6, len(cells) + 1):
                y, x = cells[q - 1]
                Yr[j, y, x] = max(Yr[j, y, x], pooled_by_definition(s[:q], "partNbest", 6, 3))
    np.testing.assert_allclose(Y, Yr, atol=1e-12)
    assert np.isinf(Y[~allowed]).all() and np.isfinite(Y[allowed]).any()
    # the pair angles are in the order of the types
    assert len(pair_angles(st)) == len(types)


def test_partitioned_prefix_by_hand():
    # N = 4, N* = 2, M = 2; prefix of 5 scores: subsegments [0, 2) and [2, 5)
    s = np.array([1.0, 5.0, 2.0, 9.0, 3.0])
    assert pooled_by_definition(s, "partNbest", 4, 2) == pytest.approx((5 + 1 + 9 + 3) / 4)
    # global N-best would take 9, 5, 3, 2 instead: the longer shaft is not favoured by partNbest
    assert pooled_by_definition(s, "Nbest", 4, 2) == pytest.approx((9 + 5 + 3 + 2) / 4)


def test_nrandom_is_seeded_and_bounded(rng):
    T = rng.normal(size=(5, 9, 11))
    st = border_stripe((9, 11))
    a, _ = pool_shafts(T, st, ANGLES, rule="Nrandom", seed=3)
    b, _ = pool_shafts(T, st, ANGLES, rule="Nrandom", seed=3)
    c, _ = pool_shafts(T, st, ANGLES, rule="Nrandom", seed=4)
    best, _ = pool_shafts(T, st, ANGLES, rule="Nbest")
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    ok = np.isfinite(a)
    assert (a[ok] <= best[ok] + 1e-12).all()


@pytest.mark.parametrize("rule", RULES)
def test_constant_tables_pool_to_the_constant(rule):
    T = np.full((5, 8, 8), 0.7)
    Y, X = pool_shafts(T, border_stripe((8, 8)), ANGLES, rule=rule)
    ok = np.isfinite(Y)
    assert ok.any() and np.allclose(Y[ok], 0.7)
    assert (X[ok] >= 0).all()


def test_a_bright_shaft_is_found_with_its_entry_point():
    T = np.zeros((1, 20, 30))
    line = raster_line(0, 4, 12, 20)  # enters at the top border, ends inside at (12, 20)
    T[0, line[:, 0], line[:, 1]] = 1.0
    st = border_stripe((20, 30))
    Y, X = pool_shafts(T, st, [0.0], rule="partNbest")
    assert Y[0, 12, 20] == pytest.approx(1.0)
    # partNbest needs only N* bright cells per subsegment, so neighbouring lines can tie
    assert np.abs(X[0, 12, 20] - [0, 4]).max() <= 1
    # with the mean every cell counts: the best line is the one from the true entry point (segments
    # run between border cells, so their rasters only approximate the drawn line: mean < 1)
    Y, X = pool_shafts(T, st, [0.0], rule="mean")
    assert Y[0, 12, 20] > 0.8 and tuple(X[0, 12, 20]) == (0, 4)


def test_segment_types_follow_the_lapa_angle_convention():
    st = np.array([[0, 5], [10, 5]])  # (y, x): b1 at the top, b2 below it
    # segment (b1 -> b2): from the ending b2 towards the entry b1 points up, angle -90 degrees
    types = segment_types(st, np.radians([-90.0, 90.0]))
    assert types.tolist() == [0, 1]


def test_stripes():
    r = border_stripe((5, 6))
    assert len(r) == 2 * 6 + 2 * 3
    c = border_stripe((21, 21), kind="circle")
    d = np.hypot(c[:, 0] + 0.5 - 10.5, c[:, 1] + 0.5 - 10.5)
    assert d.max() <= 10.5 and d.min() > 8.5
    fov = np.zeros((10, 10), bool)
    fov[2:8, 3:9] = True
    f = border_stripe((10, 10), fov=fov)
    assert {tuple(p) for p in f} == {(y, x) for y in range(2, 8) for x in range(3, 9)} - \
        {(y, x) for y in range(3, 7) for x in range(4, 8)}


def test_bad_arguments(rng):
    T = rng.normal(size=(2, 5, 5))
    st = border_stripe((5, 5))
    with pytest.raises(InputError, match="unknown pooling rule"):
        pool_shafts(T, st, [0, 1], rule="max")
    with pytest.raises(InputError, match="multiple"):
        pool_shafts(T, st, [0, 1], n_best=5, n_star=3)
    with pytest.raises(InputError, match="angles"):
        pool_shafts(T, st, [0])
    with pytest.raises(InputError, match="outside"):
        pool_shafts(T, st + 10, [0, 1])
