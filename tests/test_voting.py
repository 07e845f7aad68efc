import numpy as np
import pytest

from surgvision.bench.table import _fuse_shapely_allpairs, synthetic_views
from surgvision.mapping.locmap import ViewMap
from surgvision.mapping.voting import MultiViewMap, assign_classes, fuse


def box(x0, y0, x1, y1):
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float)


def test_class_assignment_worked_example_with_tie():
    # Paper steps 1-4, worked by hand (classes A=0, B=1, C=2):
    #   c0 {A:4, B:1}  c1 {A:2, B:3}  c2 {B:3, C:1}  c3 {C:2}  c4 {A:1}
    # max 4 -> c0 takes A (drop c0 and all A votes); max 3 is B at c1 and c2 -> conflict, B is not
    # matched; max 2 -> c3 takes C; no unmatched class is left.
    V = np.array([[4, 1, 0], [2, 3, 0], [0, 3, 1], [0, 0, 2], [1, 0, 0]])
    a, conflicts = assign_classes(V)
    assert a.tolist() == [0, -1, -1, 2, -1]
    assert conflicts == [1]


def test_tie_between_two_classes_of_one_candidate_uses_scores():
    V = np.array([[2, 2], [1, 0]])
    S = np.array([[1.0, 1.5], [0.9, 0.0]])
    a, conflicts = assign_classes(V, S)
    assert a.tolist() == [1, 0] and conflicts == []


def test_stops_when_no_votes_left():
    a, conflicts = assign_classes(np.array([[0, 0], [0, 1]]))
    assert a.tolist() == [-1, 1] and conflicts == []


def test_eq2_final_polygon_by_hand():
    # P0 = [0,10]x[0,2]; P1 = P0 shifted by 1: IoU(P0,P1) = 18/22; P2 = [0,5]x[0,2] (truncated):
    # IoU(P0,P2) = 10/20, IoU(P1,P2) = 8/22. Sums: P0 1.318, P1 1.182, P2 0.864 -> P0.
    views = [ViewMap(1, box(0, 0, 10, 2)[None], [0], [0.5]),
             ViewMap(2, box(1, 0, 11, 2)[None], [0], [0.9]),
             ViewMap(3, box(0, 0, 5, 2)[None], [1], [0.99])]
    fm = fuse(views, n_classes=2)
    assert len(fm.candidates) == 1
    c = fm.candidates[0]
    assert c.final == 0
    assert c.votes == {0: 2, 1: 1} and c.class_id == 0


def test_matching_is_transitive_and_strict():
    # A~B (IoU 0.6) and B~C (IoU 0.6) but IoU(A, C) = 0.25: one candidate (connected components)
    a, b, c = box(0, 0, 10, 1), box(2.5, 0, 12.5, 1), box(5, 0, 15, 1)
    fm = fuse([ViewMap(1, a[None], [0], [1]), ViewMap(2, b[None], [0], [1]), ViewMap(3, c[None], [0], [1])], 1)
    assert len(fm.candidates) == 1
    # with threshold 0.7 nothing matches
    fm = fuse([ViewMap(1, a[None], [0], [1]), ViewMap(2, b[None], [0], [1])], 1, match_iou=0.7)
    assert len(fm.candidates) == 2


def test_two_polygons_of_one_view_join_and_both_vote():
    v = ViewMap(1, np.stack([box(0, 0, 10, 2), box(0, 0, 6, 2)]), [0, 0], [0.9, 0.5])
    fm = fuse([v], 1)
    assert len(fm.candidates) == 1 and fm.candidates[0].votes == {0: 2}


def test_unassigned_candidates_keep_their_votes():
    views = [ViewMap(1, np.stack([box(0, 0, 10, 2), box(50, 0, 60, 2)]), [0, 0], [0.9, 0.8])]
    fm = fuse(views, 1)  # two candidates with one vote each for class 0: conflict
    assert [c.class_id for c in fm.candidates] == [None, None]
    assert [c.status for c in fm.candidates] == ["conflict", "conflict"]
    assert all(c.votes == {0: 1} for c in fm.candidates)
    assert fm.conflicts == [0]


def test_conflict_status_names_the_candidates_whose_best_class_was_withheld():
    # Worked by hand (classes A=0, B=1): X {A:3, B:1}, Y {A:4}, Z {B:2}, W {B:2}.
    # Max 4: Y takes A. Max 2: B is held by Z and W alike, so B is withheld. X lost its best class,
    # A, to a stronger candidate, not to the conflict: it is unassigned, although it voted for B.
    at = {"X": 0, "Y": 100, "Z": 200, "W": 300}
    labels = {"X": [0, 0, 0, 1], "Y": [0, 0, 0, 0], "Z": [1, 1], "W": [1, 1]}
    polygons = [(n, k) for n in labels for k in labels[n]]
    views = [ViewMap(i + 1, box(at[n], 0, at[n] + 10, 10)[None], [k], [0.9]) for i, (n, k) in enumerate(polygons)]
    fm = fuse(views, 2)
    by_x = {int(round(fm.corners[c.final][:, 0].min())): c for c in fm.candidates}
    status = {n: by_x[x].status for n, x in at.items()}
    assert status == {"X": "unassigned", "Y": "assigned", "Z": "conflict", "W": "conflict"}
    assert by_x[0].votes == {0: 3, 1: 1} and fm.conflicts == [1]


@pytest.mark.parametrize("n_views, seed", [(5, 0), (15, 1), (30, 2)])
def test_agrees_with_plain_all_pairs_shapely(n_views, seed):
    views = synthetic_views(n_views, seed=seed)
    fm = fuse(views, 25)
    cands, finals, assignment = _fuse_shapely_allpairs(views, 25)
    assert [c.members.tolist() for c in fm.candidates] == [m.tolist() for m in cands]
    assert [c.final for c in fm.candidates] == finals
    assert [(-1 if c.class_id is None else c.class_id) for c in fm.candidates] == assignment.tolist()


def test_incremental_equals_batch():
    views = synthetic_views(12, seed=3)
    m = MultiViewMap(25)
    for k, v in enumerate(views, 1):
        m.add_view(v)
        inc = m.result()
        batch = fuse(views[:k], 25)
        assert [c.members.tolist() for c in inc.candidates] == [c.members.tolist() for c in batch.candidates]
        assert [c.class_id for c in inc.candidates] == [c.class_id for c in batch.candidates]
    assert m.n_views == 12


def test_empty_views_and_bad_class():
    m = MultiViewMap(3)
    m.add_view(ViewMap(1, np.zeros((0, 4, 2)), [], []))
    assert m.result().candidates == []
    with pytest.raises(ValueError, match="class id"):
        m.add_view(ViewMap(2, box(0, 0, 1, 1)[None], [5], [1.0]))


def test_tie_order_within_one_vote_count():
    # c0 {A:3, B:3}, c1 {A:3}: assigning first gives B to c0 (its sole holder) and then A to c1;
    # withholding ties first loses A to the conflict and c1 gets nothing
    V = np.array([[3, 3], [3, 0]])
    a, conflicts = assign_classes(V)
    assert a.tolist() == [1, 0] and conflicts == []
    a, conflicts = assign_classes(V, assign_first=False)
    assert a.tolist() == [1, -1] and conflicts == [0]


@pytest.mark.parametrize("assign_first", [True, False])
def test_both_tie_orders_agree_with_the_reference(assign_first):
    views = synthetic_views(15, seed=4)
    fm = fuse(views, 25, assign_first=assign_first)
    _, _, assignment = _fuse_shapely_allpairs(views, 25, assign_first=assign_first)
    assert [(-1 if c.class_id is None else c.class_id) for c in fm.candidates] == assignment.tolist()
