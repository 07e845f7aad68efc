"""Multi-view voting (MVVS paper, section "Multi-view voting scheme").

Three steps over the polygons of all views:

1. **Matching.** Every pair of polygons whose IoU exceeds the matching threshold (default 0.3) is
   joined. The paper says "match together all polygons with IoU greater than this value"; we read
   that as the connected components of the IoU graph, so matching is transitive: A~B and B~C put A,
   B and C in one candidate even if IoU(A, C) is small. Two polygons of *one* view are treated like
   any other pair: a redundant double detection of one instrument therefore lands in the same
   candidate, and each polygon casts its own vote (the paper counts "the instrument classes of the
   overlapping polygons", not views).
2. **Final polygon** (Eq. 2): the member maximising the sum of its IoU with all other members of
   the candidate (all members, not only those above the threshold). Ties go to the higher detection
   score, then to the earlier polygon.
3. **Classes** (steps 1-4 of the paper): repeatedly take the (candidate, class) pair with the most
   votes among eligible candidates and unmatched classes, assign it, drop the candidate and all votes
   for that class. *Conflict*: when the current maximum is reached by two or more candidates for the
   same class, that class is not matched at all and its votes are dropped. The paper leaves the order
   within one vote count open; by default pairs whose class is held at that count by one candidate
   alone are assigned first, and a class is declared in conflict only when nothing else is left at
   that count (assigning first can dissolve a tie: a candidate tied for class A that is the sole
   holder of class B takes B, and A goes to the other candidate). ``assign_first=False`` withholds
   every tied class first. A candidate whose top count ties between two classes takes the class
   with the higher summed score of its votes, then the lower class id. The loop ends when all
   classes are matched, no eligible candidate is left, or no votes for unmatched classes remain.
   Candidates that get no class stay in the output as unassigned, with their votes.

:class:`MultiViewMap` adds views one at a time (home view first) and gives the final location map
after each view; union-find makes matching incremental because candidates only ever merge.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from surgvision.errors import InputError
from surgvision.geometry.polygons import pairwise_iou, quad_stats
from surgvision.mapping.locmap import ViewMap
from surgvision.mapping.soft_voting import (
    SoftVoting,
    assign_the_set,
    cut_by_frame,
    log_evidence,
    misses,
    pieces,
)
from surgvision.mapping.voting_kernels import assign_core, candidate_tables, roots, sum_rows_by_group, union_edges


@dataclass
class Candidate:
    """One candidate of the final location map: a group of matched polygons and its votes.

    The paper's candidate (section "Multi-view voting scheme", "Polygon matching"): a connected
    component of the IoU graph over the polygons of all views added so far.

    Attributes
    ----------
    members : (M,) int ndarray
        Indices of its polygons in the map (``MultiViewMap.corners``, ``FinalMap.corners``), ascending.
    final : int
        Index of the final polygon (Eq. 2) in the map, one of ``members``.
    votes : dict[int, int]
        Class id (0-based) -> number of member polygons of that class; only classes with votes.
    class_id : int or None
        The assigned class (0-based, steps 1-4 of section "Determination of the final instrument
        classes"), None when unassigned.
    status : str
        ``"assigned"``, ``"unassigned"`` (lost every class), or ``"conflict"`` (its best class
        was withheld by the conflict rule and it got no other); soft voting has no conflicts.
    evidence : dict[int, float] or None
        Soft voting only: class id -> summed evidence (log-likelihood ratio) of the classes it has
        votes for and of its assigned class.
    """

    members: np.ndarray
    final: int
    votes: dict
    class_id: int | None = None
    status: str = "unassigned"
    evidence: dict | None = None


@dataclass
class FinalMap:
    """The final location map after some number of views (Fig. 4b).

    Attributes
    ----------
    n_views : int
        Number of views added so far (views without polygons included).
    candidates : list of Candidate
        Every candidate, ordered by its smallest member polygon index; unassigned ones included.
    corners : (N, 4, 2) ndarray
        All polygons of all views added so far (table-plane 2D frame, mm, counter-clockwise): the
        combined location map of Fig. 4a. ``Candidate.members`` and ``Candidate.final`` index it.
    view_ids : (N,) int ndarray
        View id of each polygon.
    class_ids : (N,) int ndarray
        Predicted class (0-based) of each polygon: its vote.
    scores : (N,) ndarray
        Detection score of each polygon.
    conflicts : list of int
        Classes withheld by the conflict rule (section "Determination of the final instrument
        classes"), ascending.
    """

    n_views: int
    candidates: list
    corners: np.ndarray
    view_ids: np.ndarray
    class_ids: np.ndarray
    scores: np.ndarray
    conflicts: list = field(default_factory=list)

    @property
    def assigned(self) -> list:
        """The candidates that hold a class, in candidate order."""
        return [c for c in self.candidates if c.class_id is not None]

    def class_layout(self) -> dict:
        """Where each assigned class is: the input of :func:`~surgvision.mapping.convergence.mnvc`.

        Returns
        -------
        dict[int, frozenset of int]
            Class id -> frozenset of the member polygon indices of the candidate holding it.
        """
        return {c.class_id: frozenset(c.members.tolist()) for c in self.assigned}

    def instruments(self):
        """``(class_ids, polygons)`` of the assigned candidates: what the robot acts on.

        Returns
        -------
        class_ids : list of int
            Assigned class (0-based) per assigned candidate, in candidate order.
        polygons : list of (4, 2) ndarray
            The final polygon (Eq. 2) of each, table-plane 2D frame (mm).
        """
        a = self.assigned
        return [c.class_id for c in a], [self.corners[c.final] for c in a]


def assign_classes(votes: np.ndarray, score_sums: np.ndarray | None = None, assign_first: bool = True):
    """The paper's class-assignment steps 1-4 with its conflict rule.

    Section "Determination of the final instrument classes"; the tie order the paper leaves open is
    read as in the module docstring (point 3).

    Parameters
    ----------
    votes : (C, K) int ndarray
        Votes of each candidate for each class (class ids 0-based).
    score_sums : (C, K) float ndarray, optional
        Summed detection scores of those votes, used only to break a tie between two classes of
        one candidate.
    assign_first : bool
        Order within one vote count (the paper does not say): True (default) first assigns the
        pairs whose class is held at that count by one candidate alone and declares a conflict only
        when nothing else is left at that count; False withholds every tied class first.

    Returns
    -------
    assignment : (C,) int ndarray
        Class id per candidate, -1 where none.
    conflicts : list of int
        Classes withheld by the conflict rule, ascending.

    Raises
    ------
    InputError
        ``votes`` is not two-dimensional, or ``score_sums`` has another shape.

    Examples
    --------
    Candidates 0 and 1 both have 3 votes for class 1: conflict, class 1 is not matched. Class 0
    then goes to candidate 2, its strongest supporter.

    >>> import numpy as np
    >>> a, conf = assign_classes(np.array([[0, 3], [1, 3], [2, 0]]))
    >>> a.tolist(), conf
    ([-1, -1, 0], [1])
    """
    V = np.asarray(votes, dtype=np.float64)
    S = np.zeros_like(V) if score_sums is None else np.asarray(score_sums, dtype=np.float64)
    if V.ndim != 2 or S.shape != V.shape:
        raise InputError("votes and score_sums must be (candidates, classes) arrays of one shape", field="votes")
    assignment, conflict = assign_core(np.ascontiguousarray(V), np.ascontiguousarray(S), bool(assign_first))
    return assignment, [int(k) for k in np.flatnonzero(conflict)]


class MultiViewMap:
    """Incremental multi-view voting over per-view location maps.

    The three steps of section "Multi-view voting scheme" (matching by IoU, the final polygon of
    Eq. 2, the class steps 1-4), recomputed by :meth:`result` after any number of added views: the
    incremental protocol behind MNVC and Fig. 6.

    Parameters
    ----------
    n_classes : int
        Number of instrument classes (class ids ``0 .. n_classes-1``).
    match_iou : float
        Matching threshold in ``[0, 1)``; polygons with IoU strictly greater are joined (paper: 0.3,
        section "Determination of suitable IoU thresholds").
    assign_first : bool
        Tie order of :func:`assign_classes`.
    soft : SoftVoting, optional
        Replace the class steps 1-4 by soft voting (:mod:`surgvision.mapping.soft_voting`): class
        evidence summed over each candidate's polygons, one global assignment. None: the paper's.

    Attributes
    ----------
    corners : (N, 4, 2) ndarray
        All polygons added so far (table-plane 2D frame, mm), in the order added.
    view_ids, class_ids, det_index : (N,) int ndarray
        Per polygon: its view id, its class (0-based) and its index in its view's prediction list.
    scores : (N,) ndarray
        Per polygon, its detection score.
    n_views : int
        Number of views added so far.

    Raises
    ------
    InputError
        ``match_iou`` is outside ``[0, 1)``.

    Examples
    --------
    >>> import numpy as np
    >>> from surgvision.mapping.locmap import ViewMap
    >>> sq = np.array([[[0, 0], [10, 0], [10, 10], [0, 10]]], float)
    >>> m = MultiViewMap(n_classes=2)
    >>> m.add_view(ViewMap(1, sq, np.array([1]), np.array([0.9])))
    >>> m.add_view(ViewMap(2, sq + 1, np.array([1]), np.array([0.8])))
    >>> [c.class_id for c in m.result().candidates]
    [1]
    """

    def __init__(self, n_classes: int, match_iou: float = 0.3, assign_first: bool = True,
                 soft: SoftVoting | None = None):
        if not 0.0 <= match_iou < 1.0:
            raise InputError(f"must be in [0, 1), got {match_iou}", field="match_iou")
        self.soft = soft
        self._evidence: list[np.ndarray] = []  # soft voting: (n, K) per added view
        self._footprints: list = []  # soft voting: (view id, footprint or None) per added view
        self._pending: list = []  # soft voting: (class ids, scores, class scores) of views not yet in _evidence
        self.n_classes = int(n_classes)
        self.match_iou = float(match_iou)
        self.assign_first = bool(assign_first)
        self.corners = np.zeros((0, 4, 2))
        self._area = np.zeros(0)
        self._box = np.zeros((0, 4))
        self.view_ids = np.zeros(0, np.int64)
        self.class_ids = np.zeros(0, np.int64)
        self.scores = np.zeros(0)
        self.det_index = np.zeros(0, np.int64)
        self._ei: list[np.ndarray] = []
        self._ej: list[np.ndarray] = []
        self._ev: list[np.ndarray] = []
        self._parent = np.zeros(64, np.int64)
        self.n_views = 0

    def add_view(self, view: ViewMap) -> None:
        """Add the polygons of one view: IoU against every polygon so far, then merge candidates.

        Pairs within the view are matched too (a double detection joins its instrument's candidate).

        Parameters
        ----------
        view : ViewMap
            The view's location map; a view without polygons still counts as a view.

        Raises
        ------
        InputError
            A class id of the view is outside ``0 .. n_classes-1``.
        """
        P = view.corners
        n0 = len(self.corners)
        n = len(P)
        if n and (view.class_ids.min() < 0 or view.class_ids.max() >= self.n_classes):
            raise InputError(f"class id outside 0..{self.n_classes - 1}", field=f"view {view.view_id}: class_ids")
        self.n_views += 1
        if self.soft is not None:
            self._footprints.append((int(view.view_id), view.footprint))
        if n == 0:
            return
        a, b = quad_stats(P)
        wi, wj, wv = pairwise_iou(P, None, a, None, b, None)  # pairs within the view
        if self.soft is not None:
            # the evidence is computed in result(), for all views added since in one call
            groups = None
            if self.soft.view_matching and view.class_scores is not None and (wv > self.match_iou).any():
                # a double detection (its polygons matched within the view) is one instrument in the
                # view's one-per-class scaling, not two that compete for its class
                local = np.arange(n, dtype=np.int64)
                union_edges(local, wi, wj, wv, self.match_iou)
                groups = roots(local, n)
            given = self.soft.view_scores(view.class_scores, groups)
            if given is None:
                given = np.full((n, self.n_classes), np.nan)
            w = self.soft.cut_weight
            weight = np.ones(n) if w == 1.0 else np.where(cut_by_frame(P, view.footprint), w, 1.0)
            self._pending.append((view.class_ids, view.scores, given, weight))
        edges_i, edges_j, edges_v = [], [], []
        if n0:
            i, j, v = pairwise_iou(P, self.corners, a, self._area, b, self._box)
            edges_i.append(i + n0)
            edges_j.append(j)
            edges_v.append(v)
        edges_i.append(wi + n0)
        edges_j.append(wj + n0)
        edges_v.append(wv)
        self.corners = np.concatenate([self.corners, P])
        self._area = np.concatenate([self._area, a])
        self._box = np.concatenate([self._box, b])
        self.view_ids = np.concatenate([self.view_ids, np.full(n, view.view_id, np.int64)])
        self.class_ids = np.concatenate([self.class_ids, view.class_ids.astype(np.int64)])
        self.scores = np.concatenate([self.scores, view.scores.astype(float)])
        self.det_index = np.concatenate([self.det_index, view.det_index.astype(np.int64)])
        if n0 + n > len(self._parent):
            grown = np.arange(max(2 * len(self._parent), n0 + n), dtype=np.int64)
            grown[:n0] = self._parent[:n0]
            self._parent = grown
        self._parent[n0:n0 + n] = np.arange(n0, n0 + n)
        for ei, ej, ev in zip(edges_i, edges_j, edges_v):
            self._ei.append(ei)
            self._ej.append(ej)
            self._ev.append(ev)
            union_edges(self._parent, ei, ej, ev, self.match_iou)

    def edges(self):
        """All polygon pairs with positive overlap, each pair once (not only those above the threshold).

        Returns
        -------
        i, j : (P,) int ndarray
            Polygon indices into :attr:`corners` of each pair.
        iou : (P,) ndarray
            Their IoU.
        """
        if not self._ei:
            e = np.zeros(0, np.int64)
            return e, e, np.zeros(0)
        if len(self._ei) > 1:  # consolidate once, so later calls and views concatenate less
            self._ei = [np.concatenate(self._ei)]
            self._ej = [np.concatenate(self._ej)]
            self._ev = [np.concatenate(self._ev)]
        return self._ei[0], self._ej[0], self._ev[0]

    def result(self, absent=()) -> FinalMap:
        """Candidates, final polygons (Eq. 2) and classes (steps 1-4) for the views added so far.

        Parameters
        ----------
        absent : iterable of int
            Classes known not to be on the table (e.g. with the surgeon): soft voting's step 4,
            which assumes the whole set is there, does not place them.

        Returns
        -------
        FinalMap
            The final location map after :attr:`n_views` views; later :meth:`add_view` calls do not
            change it.
        """
        N = len(self.corners)
        if N == 0:
            return FinalMap(self.n_views, [], self.corners, self.view_ids, self.class_ids, self.scores)
        ei, ej, ev = self.edges()
        comp, final_of, V, S = candidate_tables(self._parent, N, ei, ej, ev, self.scores, self.class_ids,
                                                self.n_classes)
        C = len(final_of)
        evidence = None
        if self.soft is None:
            assignment, conflicts = assign_classes(V, S, self.assign_first)
        else:
            if self._pending:
                cls, sc, given, weight = (np.concatenate(x) for x in zip(*self._pending))
                ev = log_evidence(self.soft.distributions(cls, sc, given, self.n_classes))
                self._evidence.append(ev * weight[:, None])
                self._pending = []
            if len(self._evidence) > 1:
                self._evidence = [np.concatenate(self._evidence)]
            evidence = sum_rows_by_group(comp, self._evidence[0], C)  # summed per candidate
            if self.soft.miss_rate > 0:
                # a view "saw something there" where one of its polygons is a member or overlaps the final
                # polygon at all: an instrument split over two candidates is not counted missed by either
                cand_of = np.full(N, -1, np.int64)
                cand_of[final_of] = np.arange(C)
                ci, cj = cand_of[ei], cand_of[ej]
                at_c = np.concatenate([comp, ci[ci >= 0], cj[cj >= 0]])
                at_v = np.concatenate([self.view_ids, self.view_ids[ej[ci >= 0]], self.view_ids[ei[cj >= 0]]])
                n_miss = misses(self.corners[final_of], at_c, at_v, self._footprints)
                evidence += (n_miss * np.log(self.soft.miss_rate))[:, None]
            solid = piece = np.zeros(C, bool)
            if self.soft.fill_views > 0:
                # support: the distinct views of a candidate's members (two polygons of one view are one sighting)
                ids, view_of = np.unique(self.view_ids, return_inverse=True)
                pairs = np.unique(comp * len(ids) + view_of)  # (candidate, view) as one int: 1-D unique is fast
                views_per = np.bincount(pairs // len(ids), minlength=C)
                piece = pieces(self.corners[final_of], views_per)
                solid = (views_per >= self.soft.fill_views) & ~piece
            assignment = assign_the_set(evidence, solid, self.soft.min_evidence, absent, piece)
            conflicts = []
        members_sorted = np.argsort(comp, kind="stable")
        bounds = np.searchsorted(comp[members_sorted], np.arange(C + 1))
        conflict_set = set(conflicts)
        # every candidate's votes from one nonzero() (row-major: grouped by candidate), as Python ints
        vr, vk = np.nonzero(V)
        vstart = np.searchsorted(vr, np.arange(C + 1)).tolist()
        vk_l, vn_l, assigned = vk.tolist(), V[vr, vk].tolist(), np.asarray(assignment).tolist()
        cands = []
        for c in range(C):
            mem = members_sorted[bounds[c]:bounds[c + 1]]
            votes = dict(zip(vk_l[vstart[c]:vstart[c + 1]], vn_l[vstart[c]:vstart[c + 1]]))
            k = int(assigned[c])
            if k >= 0:
                cls, status = k, "assigned"
            else:
                cls = None
                # its best class: most votes, then the higher summed score, then the lower id (as assigned)
                best = max(votes, key=lambda q: (V[c, q], S[c, q], -q))
                status = "conflict" if best in conflict_set else "unassigned"
            # the classes voted for, and the assigned one (step 4 of soft voting may give a class without a vote)
            ev = None if evidence is None else {q: round(float(evidence[c, q]), 3)
                                                for q in sorted(set(votes) | ({k} if k >= 0 else set()))}
            cands.append(Candidate(mem, int(final_of[c]), votes, cls, status, ev))
        return FinalMap(self.n_views, cands, self.corners, self.view_ids, self.class_ids, self.scores,
                        sorted(conflict_set))


def fuse(views, n_classes: int, match_iou: float = 0.3, assign_first: bool = True,
         soft: SoftVoting | None = None) -> FinalMap:
    """Fuse all views at once: the final location map of :class:`MultiViewMap`.

    Parameters
    ----------
    views : iterable of ViewMap
        Per-view location maps, home view first.
    n_classes : int
        Number of instrument classes.
    match_iou : float
        Matching threshold (paper: 0.3).
    assign_first : bool
        Tie order of :func:`assign_classes`.
    soft : SoftVoting, optional
        Soft voting instead of the paper's class steps (:mod:`surgvision.mapping.soft_voting`).

    Returns
    -------
    FinalMap
        The final location map after all views.

    Raises
    ------
    InputError
        ``match_iou`` outside ``[0, 1)`` or a class id outside ``0 .. n_classes-1``.
    """
    m = MultiViewMap(n_classes, match_iou, assign_first, soft)
    for v in views:
        m.add_view(v)
    return m.result()
