"""Soft voting: evidence summed per candidate, one global assignment (mapping.soft_voting)."""

import itertools
import json

import numpy as np
import pytest
import shapely

from surgvision.cli import main
from surgvision.errors import InputError
from surgvision.mapping.locmap import ViewMap
from surgvision.mapping.soft_voting import (
    SoftVoting,
    assign_by_evidence,
    assign_the_set,
    cut_by_frame,
    label_distribution,
    likelihood_from_confusion,
    misses,
    one_per_view,
    pieces,
    robust_distribution,
)
from surgvision.mapping.voting import MultiViewMap, fuse
from surgvision.mapping.voting_kernels import sum_rows_by_group

#: the tests that work steps 1-4 by hand read each polygon's distribution as given: scaled to one
#: instrument per class in its view (on by default), a view of one polygon would have its odds
#: compressed by the row "class not in the view" (the tests of one_per_view below cover that step)
RAW = {"view_matching": False}


def box(x0, y0=0.0, w=10.0, h=10.0):
    return np.array([[x0, y0], [x0 + w, y0], [x0 + w, y0 + h], [x0, y0 + h]], float)


def _brute_force(E, tau):
    """The best total of any one-to-one partial assignment, enumerated."""
    C, K = E.shape
    best = 0.0
    for labels in itertools.product(range(-1, K), repeat=C):
        used = [k for k in labels if k >= 0]
        if len(used) != len(set(used)):
            continue
        if any(k >= 0 and E[c, k] <= tau for c, k in enumerate(labels)):
            continue
        best = max(best, sum(E[c, k] - tau for c, k in enumerate(labels) if k >= 0))
    return best


@pytest.mark.parametrize("seed", range(12))
def test_global_assignment_is_the_best_one_to_one_assignment(seed):
    rng = np.random.default_rng(seed)
    C, K = rng.integers(1, 5), rng.integers(1, 4)
    E = rng.normal(2.0, 3.0, (C, K)).round(2)
    tau = float(rng.uniform(0, 2))
    a = assign_by_evidence(E, tau)
    used = [k for k in a if k >= 0]
    assert len(used) == len(set(used)) and all(E[c, k] > tau for c, k in enumerate(a) if k >= 0)
    total = sum(E[c, k] - tau for c, k in enumerate(a) if k >= 0)
    assert total == pytest.approx(_brute_force(E, tau))


@pytest.mark.parametrize("seed", range(10))
def test_soft_equals_paper_on_one_hot_pure_candidates_without_ties(seed):
    """Every member of a candidate predicts the same class with score 1; vote counts differ between
    candidates of one class. The paper gives each class to its candidate with the most votes, and
    so must soft voting (a log-likelihood of n votes grows with n)."""
    rng = np.random.default_rng(seed)
    n_classes = 5
    cands = []
    for k in range(n_classes):
        for n in rng.choice(np.arange(1, 8), size=rng.integers(1, 3), replace=False):  # distinct counts
            cands.append((k, int(n)))
    rng.shuffle(cands)
    views = []
    for v in range(max(n for _, n in cands)):
        polys = [(i, k) for i, (k, n) in enumerate(cands) if v < n]
        views.append(ViewMap(v + 1, np.stack([box(40.0 * i) for i, _ in polys]), [k for _, k in polys],
                             np.ones(len(polys)), class_scores=np.eye(n_classes)[[k for _, k in polys]]))
    paper = fuse(views, n_classes)
    soft = fuse(views, n_classes, soft=SoftVoting(min_evidence=0.5))
    assert [c.class_id for c in soft.candidates] == [c.class_id for c in paper.candidates]
    assert sorted(c for c in (c.class_id for c in paper.candidates) if c is not None) == list(range(n_classes))


def test_soft_voting_fixes_what_the_greedy_steps_get_wrong():
    """Worked by hand (classes A=0, B=1). Instrument X (truly A) is seen 7 times: 4 times called B,
    unsure (B 0.55, A 0.45), 3 times called A, sure (0.95). Instrument Y (truly B) is called B 3
    times (0.9). The paper's steps: X has the most votes for one class (4 for B), takes B; Y then
    has only B votes and stays unassigned; A is lost: two errors. Evidence (log 2 s, two classes):
    X for A 4 log 0.9 + 3 log 1.9 = 1.504, X for B 4 log 1.1 + 3 log 0.1 = -6.527; Y for B
    3 log 1.8 = 1.763 (no label noise). The best assignment, X -> A and Y -> B, is right."""
    preds = [("X", 1, 0.55, [0.45, 0.55])] * 4 + [("X", 0, 0.95, [0.95, 0.05])] * 3 + \
            [("Y", 1, 0.9, [0.1, 0.9])] * 3
    at = {"X": 0.0, "Y": 100.0}
    views = [ViewMap(i + 1, box(at[who])[None], [k], [s], class_scores=[d]) for i, (who, k, s, d) in enumerate(preds)]
    paper = fuse(views, 2)
    soft = fuse(views, 2, soft=SoftVoting(min_evidence=1.0, label_noise=0.0, **RAW))

    def by_place(fm):
        return {("X" if fm.corners[c.final][0, 0] < 50 else "Y"): c.class_id for c in fm.candidates}

    assert by_place(paper) == {"X": 1, "Y": None}
    assert by_place(soft) == {"X": 0, "Y": 1}
    x = next(c for c in soft.candidates if c.class_id == 0)
    assert x.evidence == {0: pytest.approx(1.504, abs=1e-3), 1: pytest.approx(-6.527, abs=1e-3)}


def test_label_noise_bounds_what_one_confident_wrong_view_costs():
    """Worked by hand (A=0, B=1; step 4 off, to see step 1 alone). X (truly A): 4 views say A, unsure
    (0.7, 0.3), one says B, certain (0, 1). Y (truly B): 2 views (0.2, 0.8). Without label noise (s
    clipped at EPS = 1e-4; log 2 s): X for A 4 log 1.4 + log 2e-4 = -7.171, for B 4 log 0.6 + log 2 =
    -1.350, so X is dropped and A is lost. With e = 0.7 (s' = 0.3 s + 0.35): X for A
    4 log 1.12 + log 0.7 = 0.097, for B 4 log 0.88 + log 1.3 = -0.249; Y for B 2 log 1.18 = 0.331:
    X -> A, Y -> B, as the paper's vote count has it."""
    preds = [("X", 0, [0.7, 0.3])] * 4 + [("X", 1, [0.0, 1.0])] + [("Y", 1, [0.2, 0.8])] * 2
    at = {"X": 0.0, "Y": 100.0}
    views = [ViewMap(i + 1, box(at[who])[None], [k], [max(d)], class_scores=[d])
             for i, (who, k, d) in enumerate(preds)]

    def voted(e):
        fm = fuse(views, 2, soft=SoftVoting(fill_views=0, label_noise=e, **RAW))
        return {("X" if fm.corners[c.final][0, 0] < 50 else "Y"): (c.class_id, c.evidence) for c in fm.candidates}

    plain, robust = voted(0.0), voted(0.7)
    assert plain["X"][0] is None and plain["Y"][0] == 1
    assert plain["X"][1] == {0: pytest.approx(-7.171, abs=1e-3), 1: pytest.approx(-1.350, abs=1e-3)}
    assert robust["X"][0] == 0 and robust["Y"][0] == 1
    assert robust["X"][1] == {0: pytest.approx(0.097, abs=1e-3), 1: pytest.approx(-0.249, abs=1e-3)}
    assert robust["Y"][1][1] == pytest.approx(0.331, abs=1e-3)
    paper = fuse(views, 2)
    assert {("X" if paper.corners[c.final][0, 0] < 50 else "Y"): c.class_id for c in paper.candidates} == {"X": 0, "Y": 1}


@pytest.mark.parametrize("e", [0.0, 0.3, 0.7, 0.99])
def test_robust_distribution_is_a_distribution_with_a_floor(e):
    rng = np.random.default_rng(3)
    D = rng.dirichlet(np.ones(6) * 0.2, 50)
    R = robust_distribution(D, e)
    assert np.allclose(R.sum(axis=1), 1.0) and R.min() >= e / 6 - 1e-12
    assert np.all(np.argmax(R, 1) == np.argmax(D, 1))
    # the mixture: a prediction right with probability 1 - e, else uniform
    assert R[0, 2] == pytest.approx((1 - e) * D[0, 2] + e / 6)


@pytest.mark.parametrize("e", [-0.1, 1.0, float("nan")])
def test_label_noise_outside_zero_one_is_refused(e):
    with pytest.raises(InputError, match="label noise"):
        robust_distribution(np.full((1, 3), 1 / 3), e)
    with pytest.raises(InputError, match="label noise"):
        SoftVoting(label_noise=e)


@pytest.mark.parametrize("w", [-0.1, 1.5, float("nan")])
def test_cut_weight_outside_zero_one_is_refused(w):
    with pytest.raises(InputError, match="weight"):
        SoftVoting(cut_weight=w)


@pytest.mark.parametrize("seed", range(6))
def test_cut_by_frame_is_a_corner_within_the_margin_of_the_footprint_edge(seed):
    """Against shapely: cut exactly when the polygon is not inside the footprint shrunk by the margin."""
    rng = np.random.default_rng(seed)
    fp = np.array([[0.0, 0.0], [300.0, 20.0], [320.0, 240.0], [-10.0, 200.0]])  # counter-clockwise, oblique
    polys = np.stack([box(x, y) for x, y in rng.uniform(-60, 330, (40, 2))]) + rng.normal(0, 3, (40, 4, 2))
    want = [not shapely.Polygon(fp).buffer(-2.0, join_style="mitre").contains(shapely.Polygon(p)) for p in polys]
    np.testing.assert_array_equal(cut_by_frame(polys, fp, 2.0), want)
    assert 0 < sum(want) < len(want)
    assert not cut_by_frame(polys, None).any()


def test_a_polygon_cut_by_the_frame_counts_as_much_as_cut_weight():
    """Two views of one place, one whole (class 0, sure) and one cut by the frame (class 1, sure): the
    candidate's evidence for class 1 is the cut view's, times cut_weight."""
    fp = np.array([[0.0, 0.0], [200.0, 0.0], [200.0, 200.0], [0.0, 200.0]])
    whole = ViewMap(1, box(50.0, 50.0)[None], [0], [0.9], class_scores=[[0.9, 0.1]], footprint=fp)
    # the same place, 1 mm inside the second view's left edge
    cut = ViewMap(2, box(50.0, 50.0)[None], [1], [0.9], class_scores=[[0.1, 0.9]], footprint=fp + [49.0, 0.0])
    assert cut_by_frame(cut.corners, cut.footprint).tolist() == [True]
    assert not cut_by_frame(whole.corners, whole.footprint).any()
    e = 0.5
    for w in (1.0, 0.5, 0.0):
        c = fuse([whole, cut], 2, soft=SoftVoting(label_noise=e, cut_weight=w, **RAW)).candidates[0]
        s_whole, s_cut = (1 - e) * np.array([0.9, 0.1]) + e / 2, (1 - e) * np.array([0.1, 0.9]) + e / 2
        want = np.log(2 * s_whole) + w * np.log(2 * s_cut)
        assert [c.evidence[0], c.evidence[1]] == pytest.approx(want.round(3), abs=1e-3)


def _brute_force_set(E, solid, tau, absent, piece):
    """Every one-to-one labelling: a pairing counts its evidence less tau; it is allowed above tau, or for a
    solid candidate on a class that no candidate but a piece has above tau and that is not absent. The
    best places the most solid candidates, then has the most summed value."""
    C, K = E.shape
    claimed_by_whole = [any(E[c, k] > tau for c in range(C) if not piece[c]) for k in range(K)]
    best = None
    for labels in itertools.product(range(-1, K), repeat=C):
        used = [k for k in labels if k >= 0]
        if len(used) != len(set(used)):
            continue
        placed, total, ok = 0, 0.0, True
        for c, k in enumerate(labels):
            if k < 0:
                continue
            if E[c, k] > tau or (solid[c] and not claimed_by_whole[k] and k not in absent):
                total += E[c, k] - tau
            else:
                ok = False
                break
            placed += bool(solid[c])
        if ok and (best is None or (placed, total) > (best[0], best[1] + 1e-9)):
            best = (placed, total)
    return best


@pytest.mark.parametrize("seed", range(24))
def test_the_set_assignment_places_the_most_solid_candidates_then_the_most_evidence(seed):
    """Steps 3 and 4 against enumeration of every one-to-one labelling."""
    rng = np.random.default_rng(seed)
    C, K = int(rng.integers(2, 6)), int(rng.integers(2, 5))
    E = rng.normal(-1.0, 3.0, (C, K)).round(2)
    piece = rng.uniform(size=C) < 0.25
    solid = (rng.uniform(size=C) < 0.6) & ~piece
    tau = float(rng.choice([0.0, 0.7]))
    absent = [int(rng.integers(K))] if seed % 3 == 0 else []
    a = assign_the_set(E, solid, tau, absent, piece)
    used = [k for k in a if k >= 0]
    assert len(used) == len(set(used))
    claimed_by_whole = (E[~piece] > tau).any(axis=0)
    value = 0.0
    for c, k in enumerate(a):
        if k >= 0:
            assert E[c, k] > tau or (solid[c] and not claimed_by_whole[k] and k not in absent)
            value += E[c, k] - tau
    placed = int(sum(solid[c] for c, k in enumerate(a) if k >= 0))
    want = _brute_force_set(E, solid, tau, absent, piece)
    assert placed == want[0] and value == pytest.approx(want[1])
    # no solid candidate: step 3 alone
    np.testing.assert_array_equal(assign_the_set(E, np.zeros(C, bool), tau), assign_by_evidence(E, tau))


def test_completing_the_set_never_moves_a_candidate_off_the_class_it_claims_most():
    """A solid candidate claiming class 0 (5.1) above min_evidence 5 keeps it; class 1 (4.9, unclaimed) would
    count more only if its evidence were not reduced by min_evidence like every pairing's."""
    assert assign_the_set(np.array([[5.1, 4.9]]), [True], 5.0).tolist() == [0]
    assert assign_the_set(np.array([[4.9, 5.1]]), [True], 5.0).tolist() == [1]
    with pytest.raises(InputError, match="finite"):
        assign_the_set(np.array([[np.nan, 1.0]]), [True])
    # -inf: never that class, and the others as if it were not there
    assert assign_the_set(np.array([[-np.inf, -3.0], [2.0, -1.0]]), [True, True]).tolist() == [1, 0]
    assert assign_the_set(np.array([[1.0, -1.0]]), [True], absent=[1, 7, -1]).tolist() == [0]


def test_a_piece_of_an_instrument_does_not_take_the_class_a_whole_one_needs():
    """Worked by hand, the pattern of the twin's look-alikes (classes A=0, B=1). Candidate P (truly A,
    14 views) has evidence 14.3 for B and 7.6 for A: its views often name it B. Q (truly B, 12 views)
    has 6.6 for B and -1.0 for A. R, seen once, lies inside P's polygon and has 0.9 for A. In one
    assignment of the positive evidence, R keeps A (14.3 + 0.9 = 15.2 against 14.2 for P=A, Q=B) and Q,
    whose class was taken, is left without one. Q is solid, so it must be placed: on A it cannot be
    (P claims A), so P=A, Q=B."""
    E = np.array([[7.6, 14.3], [-1.0, 6.6], [0.9, -2.0]])
    assert assign_by_evidence(E).tolist() == [1, -1, 0]
    P, Q, R = box(0.0, w=150.0, h=10.0), box(0.0, 200.0, w=140.0, h=10.0), box(10.0, 1.0, w=20.0, h=8.0)
    piece = pieces(np.stack([P, Q, R]), [14, 12, 1])
    assert piece.tolist() == [False, False, True]
    assert assign_the_set(E, [True, True, False], piece=piece).tolist() == [0, 1, -1]
    # were A claimed by no whole candidate (P's evidence for it negative too), the set is completed the
    # other way: P keeps B, and Q takes A against its evidence
    E2 = E.copy()
    E2[0, 0] = -0.5
    assert assign_the_set(E2, [True, True, False], piece=piece).tolist() == [1, 0, -1]


def test_the_map_does_not_let_a_piece_keep_a_class_from_a_whole_instrument():
    """The same pattern through the map (classes A=0, B=1; no label noise, no view matching). P, seen in
    views 1-3, is called A (0.9): evidence 3 log 1.8 for A. Q, far from it in views 1 and 2, is called
    A (0.6): 2 log 1.2 for A, 2 log 0.8 < 0 for B. R, a short polygon inside P's (IoU 0.11, so its own
    candidate), seen in views 4 and 5, is called B (0.6): 2 log 1.2 for B. R is a piece of P (2 views
    against 3): its claim on B does not keep Q, whose A went to P, from completing the set with B."""
    P, Q, R = box(0.0, w=150.0, h=10.0), box(0.0, 300.0, w=150.0, h=10.0), box(10.0, 1.0, w=20.0, h=8.0)
    views = [ViewMap(v, np.stack([P, Q]), [0, 0], [0.9, 0.6], class_scores=[[0.9, 0.1], [0.6, 0.4]]) for v in (1, 2)]
    views += [ViewMap(3, P[None], [0], [0.9], class_scores=[[0.9, 0.1]])]
    views += [ViewMap(v, R[None], [1], [0.6], class_scores=[[0.4, 0.6]]) for v in (4, 5)]

    def by_place(fm):
        return {("Q" if fm.corners[c.final][0, 1] > 100 else "R" if fm.corners[c.final][1, 0] < 100 else "P"): c.class_id
                for c in fm.candidates}

    soft = SoftVoting(label_noise=0.0, **RAW)
    assert by_place(fuse(views, 2, soft=soft)) == {"P": 0, "Q": 1, "R": None}
    # the paper's steps give B to R, its only voter, and leave Q without a class
    assert by_place(fuse(views, 2)) == {"P": 0, "Q": None, "R": 1}
    # without step 4 soft voting does the same
    assert by_place(fuse(views, 2, soft=SoftVoting(label_noise=0.0, fill_views=0, **RAW))) == {"P": 0, "Q": None, "R": 1}


@pytest.mark.parametrize("seed", [0, 2, 4])
def test_a_candidate_mostly_inside_one_seen_more_is_a_piece(seed):
    # second method: shapely's intersection of each candidate with every candidate seen in more views
    rng = np.random.default_rng(seed)
    C = 14
    centres = rng.uniform(0, 60, (C, 2))  # crowded: some lie mostly inside others
    polys = np.stack([np.asarray(shapely.box(x, y, x + rng.uniform(20, 60), y + rng.uniform(5, 20)).exterior.coords)[:4]
                      for x, y in centres])
    support = rng.integers(1, 5, C)
    want = np.zeros(C, bool)
    for c in range(C):
        me = shapely.Polygon(polys[c])
        stronger = [d for d in range(C) if d != c and (support[d] > support[c] or
                                                       (support[d] == support[c] and shapely.Polygon(polys[d]).area > me.area))]
        want[c] = max([me.intersection(shapely.Polygon(polys[d])).area / me.area for d in stronger], default=0.0) > 0.5
    np.testing.assert_array_equal(pieces(polys, support), want)
    assert want.any() and not want.all()


def test_a_misnamed_instrument_takes_the_class_the_set_still_misses():
    """Worked by hand (classes A=0, B=1; no label noise). Instrument X (truly A) is called B in 3 views (0.8); Y
    (truly B) is called B in 5 views (0.9). Y takes B (evidence 5 log 1.8 against 3 log 1.6). X's
    evidence for A, 3 log(2 x 0.2) = -2.75, is negative: without step 4 X stays unassigned and A is
    missing from the map; the paper's steps too leave X without a class (it has no vote for A). The
    set holds A, X was seen 3 times: step 4 gives it A."""
    preds = [("X", [0.2, 0.8])] * 3 + [("Y", [0.1, 0.9])] * 5
    at = {"X": 0.0, "Y": 100.0}
    views = [ViewMap(i + 1, box(at[who])[None], [1], [d[1]], class_scores=[d]) for i, (who, d) in enumerate(preds)]

    def by_place(fm):
        return {("X" if fm.corners[c.final][0, 0] < 50 else "Y"): c.class_id for c in fm.candidates}

    assert by_place(fuse(views, 2)) == {"X": None, "Y": 1}
    assert by_place(fuse(views, 2, soft=SoftVoting(fill_views=0, label_noise=0.0, **RAW))) == {"X": None, "Y": 1}
    filled = fuse(views, 2, soft=SoftVoting(label_noise=0.0, **RAW))
    assert by_place(filled) == {"X": 0, "Y": 1}
    x = next(c for c in filled.candidates if c.class_id == 0)
    assert x.evidence == {0: pytest.approx(3 * np.log(0.4), abs=1e-3), 1: pytest.approx(3 * np.log(1.6), abs=1e-3)}
    # seen once only, it is not taken for an instrument, nor when that one view has it twice
    assert by_place(fuse(views[2:], 2, soft=SoftVoting(label_noise=0.0, **RAW))) == {"X": None, "Y": 1}
    twice = ViewMap(3, np.stack([box(0.0), box(0.5)]), [1, 1], [0.8, 0.8], class_scores=[[0.2, 0.8]] * 2)
    assert by_place(fuse([twice] + views[3:], 2, soft=SoftVoting(label_noise=0.0, **RAW))) == {"X": None, "Y": 1}
    # A is known to be with the surgeon: the set on the table is not complete in A
    m = MultiViewMap(2, soft=SoftVoting(label_noise=0.0, **RAW))
    for v in views:
        m.add_view(v)
    assert by_place(m.result(absent=[0])) == {"X": None, "Y": 1} and by_place(m.result()) == {"X": 0, "Y": 1}


def test_weak_evidence_stays_unassigned():
    one = [ViewMap(1, box(0.0)[None], [0], [0.6], class_scores=[[0.6, 0.4]])]
    # log 1.2 < 1
    assert fuse(one, 2, soft=SoftVoting(min_evidence=1.0, label_noise=0.0, **RAW)).candidates[0].class_id is None
    assert fuse(one, 2, soft=SoftVoting(min_evidence=0.1, label_noise=0.0, **RAW)).candidates[0].class_id == 0


@pytest.mark.parametrize("seed", range(5))
def test_misses_count_views_that_saw_a_candidate_and_had_none_of_it(seed):
    # second method: shapely containment per (candidate, view) and the views of each candidate's members
    rng = np.random.default_rng(seed)
    C, N, V = 12, 40, 6
    centres = rng.uniform(0, 300, (C, 2))
    polys = np.stack([c + rng.uniform(-20, 20, (4, 2)) for c in centres])
    polys = np.stack([np.asarray(shapely.convex_hull(shapely.multipoints(p)).exterior.coords)[:4] for p in polys])
    member_candidate, member_view = rng.integers(0, C, N), rng.integers(1, V + 1, N)
    footprints = []
    for vid in range(1, V + 1):
        x0, y0 = rng.uniform(-50, 150, 2)
        fp = np.array([[x0, y0], [x0 + 250, y0], [x0 + 250, y0 + 250], [x0, y0 + 250]])
        footprints.append((vid, None if vid == 3 else fp))
    footprints.append((2, footprints[1][1]))  # a view id twice: both footprints count
    want = np.zeros(C, int)
    for c in range(C):
        members = set(member_view[member_candidate == c].tolist())
        for vid, fp in footprints:
            if fp is not None and vid not in members and shapely.Polygon(fp).covers(shapely.Polygon(polys[c])):
                want[c] += 1
    assert want.any() and not want.all()
    np.testing.assert_array_equal(misses(polys, member_candidate, member_view, footprints), want)


def test_label_distribution_and_confusion_likelihood():
    d = label_distribution([2, 0], [0.7, 1.0], 3)
    np.testing.assert_allclose(d, [[0.15, 0.15, 0.7], [1.0, 0.0, 0.0]])
    # 8 instruments of class 0 were called 1, 2 of class 1 were called 1: a label 1 is 0.8 class 0
    C = np.array([[0, 8, 0], [0, 2, 0]])
    np.testing.assert_allclose(likelihood_from_confusion(C, [1], smoothing=0.0), [[0.8, 0.2]])


@pytest.fixture
def capture(sim_dataset, tmp_path):
    import shutil

    dst = tmp_path / "cap"
    shutil.copytree(sim_dataset / "arr_00", dst)
    return dst


def test_simulated_predictions_carry_class_scores_and_both_votings_map_them(capture, capsys):
    preds = json.loads((capture / "predictions.json").read_text())
    assert all(len(p["class_scores"]) == 18 and abs(sum(p["class_scores"]) - 1) < 0.01 for p in preds)
    assert all(np.argmax(p["class_scores"]) == p["category_id"] - 1 for p in preds)
    assert main(["table", "evaluate", str(capture), "--voting", "paper,soft", "--json"]) == 0
    both = json.loads(capsys.readouterr().out)
    assert set(both) == {"paper", "soft"} and both["soft"]["config"]["voting"] == "soft"
    assert both["soft"]["config"]["fill_views"] == SoftVoting().fill_views == 2  # the CLI's default is the library's
    assert both["soft"]["config"]["label_noise"] == SoftVoting().label_noise == 0.7
    assert main(["table", "evaluate", str(capture), "--voting", "soft", "--fill-views", "0", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["config"]["fill_views"] == 0
    with pytest.raises(SystemExit) as e:
        main(["table", "evaluate", str(capture), "--voting", "soft", "--fill-views", "-1"])
    assert e.value.code == 2
    assert "--fill-views" in capsys.readouterr().err
    assert main(["table", "evaluate", str(capture), "--voting", "soft", "--label-noise", "1"]) == 2
    assert "--label-noise" in capsys.readouterr().err
    assert both["soft"]["config"]["cut_weight"] == SoftVoting().cut_weight
    assert main(["table", "evaluate", str(capture), "--voting", "soft", "--cut-weight", "1.5"]) == 2
    assert "--cut-weight" in capsys.readouterr().err
    assert both["soft"]["config"]["view_matching"] is SoftVoting().view_matching is True
    assert main(["table", "evaluate", str(capture), "--voting", "soft", "--no-view-matching", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["config"]["view_matching"] is False
    report = capture.parent / "report.json"
    report.write_text(json.dumps({"class_names": [f"inst_{i:02d}" for i in range(18)],
                                  "confusion": np.eye(18, 19, dtype=int).tolist()}))
    assert main(["table", "evaluate", str(capture), "--voting", "soft", "--confusion", str(report),
                 "--no-view-matching"]) == 2
    assert "--no-view-matching" in capsys.readouterr().err
    assert both["paper"]["arrangements"][0]["esv"] == both["soft"]["arrangements"][0]["esv"]
    out = capture.parent / "eval_both"
    assert main(["table", "evaluate", str(capture), "--voting", "paper,soft", "--out", str(out)]) == 0
    assert (out / "evaluation.json").is_file() and (out / "evaluation_soft.json").is_file()
    assert (out / "errors_by_views.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("value, message", [
    ([0.5, 0.5], "one probability per category"),
    ([-0.1] + [1.1 / 17] * 17, "must not be negative"),
    (["NaN"] * 18, "finite number"),
    ([0.5] * 18, "sum to 1"),
])
def test_bad_class_scores_are_one_line_errors(capture, capsys, value, message):
    preds = json.loads((capture / "predictions.json").read_text())
    preds[3]["class_scores"] = value
    if value == ["NaN"] * 18:
        (capture / "predictions.json").write_text(json.dumps(preds).replace('"NaN"', "NaN"))
    else:
        (capture / "predictions.json").write_text(json.dumps(preds))
    assert main(["table", "map", str(capture), "--out", str(capture / "run"), "--no-plot"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "predictions.json: [3].class_scores" in err[0] and message in err[0]


def test_a_confusion_matrix_of_another_class_set_is_refused(capture, tmp_path, capsys):
    report = {"confusion": np.zeros((3, 4)).tolist(), "class_names": ["a", "b", "c"]}
    (tmp_path / "report.json").write_text(json.dumps(report))
    args = ["table", "map", str(capture), "--out", str(tmp_path / "run"), "--no-plot", "--voting", "soft",
            "--confusion", str(tmp_path / "report.json")]
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "capture.json: classes: the confusion matrix is for the classes" in err[0]
    with pytest.raises(InputError, match="3 x 4 non-negative counts"):
        SoftVoting.from_report({"confusion": [[1, 2]], "class_names": ["a", "b", "c"]})
    assert main(args + ["--label-noise", "0.5"]) == 2  # label noise is for distributions, not calibrated counts
    assert "--label-noise: not used with --confusion" in capsys.readouterr().err


def test_a_held_out_photo_split_never_mixes(tmp_path, capsys):
    """Train on photos 1-2 and empty tables 1-2, render from photos 3-4 and table 3: the model file
    and the rendered capture name the photos each used, and they are disjoint."""
    from surgvision.detection.datasets import photo_id
    from surgvision.sim.singles import write_singles

    singles = write_singles(tmp_path / "s", n_classes=2, views=4, backgrounds=3)
    assert main(["table", "train", "--data", str(singles), "--out", str(tmp_path / "m"), "--photos", "1-2",
                 "--backgrounds", "1,2"]) == 0
    assert main(["table", "simulate", str(tmp_path / "r"), "--render", "--singles", str(singles), "--photos",
                 "3-4", "--backgrounds", "3", "--arrangements", "1", "--views", "2"]) == 0
    trained = json.loads((tmp_path / "m.json").read_text())["training"]
    rendered = json.loads((tmp_path / "r" / "arr_00" / "sim.json").read_text())
    assert sorted({photo_id(p) for p in trained["photos"]}) == [1, 2] and len(trained["photos"]) == 4
    assert sorted({photo_id(p) for p in rendered["photos"]}) == [3, 4] and len(rendered["photos"]) == 4
    assert set(trained["photos"]).isdisjoint(rendered["photos"])
    assert trained["backgrounds"] == ["bg_1.png", "bg_2.png"] and rendered["backgrounds"] == ["bg_3.png"]
    capsys.readouterr()
    assert main(["table", "train", "--data", str(singles), "--out", str(tmp_path / "m2"), "--photos", "3-9"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "inst_00: no photo numbered 5, 6, 7, 8, 9" in err[0]
    assert main(["table", "train", "--data", str(singles), "--out", str(tmp_path / "m3"), "--photos", "2-1"]) == 2
    assert "--photos: expected photo numbers like 1-8" in capsys.readouterr().err


def test_single_view_figures_on_a_hand_worked_image():
    from surgvision.detection.metrics import single_view_figures
    from surgvision.io.coco import encode_mask

    def box(y0, y1, x0, x1):
        m = np.zeros((100, 100), np.uint8)
        m[y0:y1, x0:x1] = 1
        return encode_mask(m)

    gt = {"images": [{"id": 1, "width": 100, "height": 100}],
          "annotations": [{"id": i + 1, "image_id": 1, "category_id": c, "segmentation": s, "iscrowd": 0}
                          for i, (c, s) in enumerate([(1, box(10, 20, 10, 60)), (2, box(25, 35, 10, 60)),
                                                      (3, box(0, 10, 80, 100)), (5, box(50, 60, 10, 60))])]}
    results = [{"image_id": 1, "category_id": 1, "score": 0.9, "segmentation": box(10, 35, 10, 60)},  # A and B as one
               {"image_id": 1, "category_id": 4, "score": 0.8, "segmentation": box(0, 10, 80, 100)},  # C misnamed
               {"image_id": 1, "category_id": 5, "score": 0.7, "segmentation": box(50, 60, 12, 60)}]  # D named right
    # A: IoU 500/1250 < 0.5 with the merged box; C touches the top and right border
    assert single_view_figures(gt, results) == {"instruments": 4, "named_right": 0.25, "merged": 0.5,
                                                "cut_by_frame": 0.25}


def _sinkhorn_by_hand(P, false_weight=1e-3, floor=1e-6, iters=20_000):
    """A second implementation: the bordered matrix normalised row by row and column by column."""
    n, K = P.shape
    M = np.ones((n + 1, K + 1))
    M[:n, :K] = np.maximum(P, floor)
    M[:n, K] = false_weight
    r, c = np.r_[np.ones(n), K], np.r_[np.ones(K), n]
    for _ in range(iters):
        M *= (r / M.sum(1))[:, None]
        M *= (c / M.sum(0))[None, :]
    return M


@pytest.mark.parametrize("seed", range(6))
def test_one_per_view_is_a_diagonal_scaling_to_one_instrument_per_class(seed):
    """Against a plain NumPy Sinkhorn of the bordered matrix (rows 1 and K, columns 1 and N), whose
    margins are checked first; the result restricted to the classes is ``r_i M_ik c_k``
    renormalised per row, so ``log(out / M)`` is a sum of a row and a column term; with every
    component an instrument (a tiny no-instrument weight, fewer components than classes) no class
    takes more than one component's mass in the view (renormalised over the classes, a row also holds
    what it gave to "no instrument", which is tiny where the view has room)."""
    rng = np.random.default_rng(seed)
    n, K = int(rng.integers(2, 7)), int(rng.integers(9, 19))  # room for each: the no-instrument mass stays tiny
    P = rng.dirichlet(np.full(K, 0.3), size=n)
    j = int(rng.integers(K))  # two components that claim class j, so that its column holds 1.5
    P[0] = 0.6 * np.eye(K)[j] + 0.4 * rng.dirichlet(np.ones(K))
    P[1] = 0.9 * np.eye(K)[j] + 0.1 * rng.dirichlet(np.ones(K))
    out = one_per_view(P)
    M = _sinkhorn_by_hand(P)
    np.testing.assert_allclose(M.sum(1), np.r_[np.ones(n), K], atol=1e-9)
    np.testing.assert_allclose(M.sum(0), np.r_[np.ones(K), n], atol=1e-9)
    ref = M[:n, :K] / M[:n, :K].sum(1, keepdims=True)
    np.testing.assert_allclose(out, ref, atol=1e-5)
    assert np.allclose(out.sum(1), 1.0)
    L = np.log(out / np.maximum(P, 1e-6))
    a = L[:, :1] - L[:1, :1]  # row terms relative to row 0, from column 0
    assert np.allclose(L - a - L[:1, :], 0.0, atol=1e-6)
    assert out.sum(0).max() <= 1.0 + 1e-3 and P.sum(0).max() >= 1.5


def test_one_per_view_shares_a_class_that_two_components_claim():
    """Two components of one view lean to class 1, the first less (0.55 against 0.95): it cannot
    also be class 1, so it takes class 0. Alone in its view the same component keeps its lean, and a
    row without a distribution (NaN) is left as it is."""
    both = one_per_view([[0.45, 0.55], [0.05, 0.95]])
    assert both[0].argmax() == 0 and both[1].argmax() == 1
    alone = one_per_view([[0.45, 0.55]])
    assert alone[0].argmax() == 1
    mixed = one_per_view([[np.nan, np.nan], [0.45, 0.55], [0.05, 0.95]])
    assert np.isnan(mixed[0]).all() and np.allclose(mixed[1:], both)


def test_one_per_view_keeps_distinct_one_hot_labels_one_hot():
    """Components already named apart, sure of it: the scaling changes nothing that matters."""
    out = one_per_view(np.eye(5)[[3, 0, 4]])
    assert np.array_equal(out.argmax(1), [3, 0, 4]) and out.max(1).min() > 0.999


def test_view_matching_fixes_a_lean_that_every_view_repeats():
    """X (truly A) and Y (truly B) are seen together in 6 views; the detector leans to B for both
    (X: A 0.45, B 0.55; Y: A 0.05, B 0.95), as a detector does for look-alikes. Summed view by view,
    X's evidence for A is negative (6 log 0.9, no label noise) and Y's for B beats X's: Y -> B, X
    unassigned, A lost (and the paper's voting gives B to X and Y a conflict). In each view the two
    cannot both be B: with view matching X -> A and Y -> B."""
    views = [ViewMap(v + 1, np.stack([box(0.0), box(100.0)]), [1, 1], [0.55, 0.95],
                     class_scores=[[0.45, 0.55], [0.05, 0.95]]) for v in range(6)]

    def by_place(fm):
        return {("X" if fm.corners[c.final][0, 0] < 50 else "Y"): c.class_id for c in fm.candidates}

    settings = dict(label_noise=0.0, fill_views=0)
    assert by_place(fuse(views, 2, soft=SoftVoting(**settings, view_matching=False))) == {"X": None, "Y": 1}
    assert by_place(fuse(views, 2, soft=SoftVoting(**settings))) == {"X": 0, "Y": 1}
    assert by_place(fuse(views, 2, soft=SoftVoting())) == {"X": 0, "Y": 1}  # the defaults


def test_view_matching_is_a_flag():
    with pytest.raises(InputError, match="view_matching"):
        SoftVoting(view_matching="no")


def test_evidence_is_summed_per_candidate_as_numpy_adds_it():
    rng = np.random.default_rng(3)
    group, X = rng.integers(0, 7, 200), rng.normal(size=(200, 5))
    want = np.zeros((9, 5))
    np.add.at(want, group, X)
    np.testing.assert_allclose(sum_rows_by_group(group, X, 9), want, rtol=1e-12, atol=1e-12)


def test_a_double_detection_is_one_instrument_in_its_view():
    """X is detected twice in each of its views (two overlapping polygons, both leaning to its class
    1: 0.1 / 0.6 / 0.3 and 0.1 / 0.55 / 0.35), Y once (class 0, 0.9). As two components the
    duplicates compete for class 1 and the weaker one is pushed to class 2; matched within the view
    they are one instrument: both keep class 1, scaled by the view's class factors as their mean
    would be as a single component."""
    dup = [[0.1, 0.6, 0.3], [0.1, 0.55, 0.35], [0.9, 0.05, 0.05]]
    apart = one_per_view(dup)
    joined = one_per_view(dup, groups=[0, 0, 2])
    assert apart[1].argmax() == 2
    assert joined[0].argmax() == 1 and joined[1].argmax() == 1 and joined[2].argmax() == 0
    mean = np.array([0.1, 0.575, 0.325])
    alone = one_per_view([mean, dup[2]])
    v = alone[0] / mean  # the class factors of the view (up to a constant)
    np.testing.assert_allclose(joined[1], np.array(dup[1]) * v / (np.array(dup[1]) * v).sum(), atol=1e-9)
    views = [ViewMap(k + 1, np.stack([box(0.0), box(1.0), box(100.0)]), [1, 1, 0], [0.6, 0.55, 0.9],
                     class_scores=dup) for k in range(4)]
    fm = fuse(views, 3, soft=SoftVoting(label_noise=0.0, fill_views=0))
    got = {("X" if fm.corners[c.final][0, 0] < 50 else "Y"): c.class_id for c in fm.candidates}
    assert got == {"X": 1, "Y": 0}
    x = next(c for c in fm.candidates if c.class_id == 1)  # the voting passes the view's duplicates on
    assert x.evidence[1] == pytest.approx(4 * np.log(3 * joined[:2, 1]).sum(), abs=2e-3)


def test_view_matching_works_within_a_view_not_across_views():
    """X (truly A, leaning to B: 0.45 / 0.55) and Y (B, 0.05 / 0.95) are never in the same view: no
    view holds two claims of B, so nothing is shared and X keeps its lean (unassigned, as without view
    matching); scaled across the views together, X would have been pushed to A."""
    views = [ViewMap(k + 1, box(0.0)[None], [1], [0.55], class_scores=[[0.45, 0.55]]) for k in range(6)]
    views += [ViewMap(k + 7, box(100.0)[None], [1], [0.95], class_scores=[[0.05, 0.95]]) for k in range(6)]
    settings = dict(label_noise=0.0, fill_views=0)
    for soft in (SoftVoting(**settings), SoftVoting(**settings, view_matching=False)):
        fm = fuse(views, 2, soft=soft)
        got = {("X" if fm.corners[c.final][0, 0] < 50 else "Y"): c.class_id for c in fm.candidates}
        assert got == {"X": None, "Y": 1}


@pytest.mark.parametrize("weight", [0.0, -1.0, float("nan"), float("inf")])
def test_the_no_instrument_weight_must_be_positive(weight):
    with pytest.raises(InputError, match="false_weight"):
        one_per_view([[0.5, 0.5]], false_weight=weight)


def test_the_voting_record_says_view_matching_is_off_with_a_confusion_matrix():
    from surgvision.mapping.jobs import _voting_meta

    assert _voting_meta(SoftVoting())["view_matching"] is True
    calibrated = SoftVoting(confusion=np.eye(2, 3), classes=("a", "b"))
    assert _voting_meta(calibrated)["view_matching"] is False and _voting_meta(calibrated)["confusion"] is True
