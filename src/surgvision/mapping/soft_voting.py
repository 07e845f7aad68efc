"""Voting that uses everything the detector knows: class evidence summed, one global assignment.

The paper's voting (:func:`~surgvision.mapping.voting.assign_classes`) counts hard labels and
assigns classes greedily; the MVVS paper names better voting as future work. This one keeps the
paper's candidates (matching by IoU, Eq. 2) and replaces the class steps:

1. **Evidence per polygon.** Each prediction carries a distribution ``s`` over the K classes: the
   detector's own ``class_scores`` (a COCO-results extension field), or, from a label alone, the
   confusion-calibrated likelihood ``P(class | predicted label)`` of a validation run
   (:func:`likelihood_from_confusion`), or, failing both, the label with its score and the rest of
   the mass spread evenly (:func:`label_distribution`). The detector's own distribution and the
   label's are trusted only in part: with probability ``label_noise`` a prediction says nothing
   about the instrument (:func:`robust_distribution`), so one confident wrong view cannot outweigh
   several right ones. Before that, the detector's ``class_scores`` of one view are scaled to a
   view that shows each instrument at most once (:func:`one_per_view`): two components cannot both
   be one class, so a class that both claim is shared between them by how much each claims it (two
   polygons of one view that the matching joins are one instrument detected twice, one component).
   Its evidence for class k is the log-likelihood ratio ``log(K s_k)``
   against a prediction that says nothing (uniform ``1/K``).
2. **Evidence per candidate**: the sum over its member polygons, i.e. the log-likelihood ratio of
   "this candidate is an instrument of class k" when the views are independent given the class
   (a polygon cut by its view's frame, :func:`cut_by_frame`, weighted by ``cut_weight``);
   plus, for every view that saw the candidate's whole final polygon (inside the view's footprint
   on the table) and had no polygon there (none of its polygons is a member or overlaps the final
   polygon, so an instrument split over two candidates is not missed by either), the
   log-likelihood ratio of a miss,
   ``log(miss_rate)`` against an empty place that is rarely detected. A false detection seen once
   by views that all saw its place is then weak evidence, however confident its one prediction.
3. **One global assignment.** A scrub-nurse set holds each instrument once, so candidates and
   classes are matched one to one by the assignment that maximises the summed evidence (scipy's
   ``linear_sum_assignment`` over the candidate x (classes + none) matrix); a candidate takes a class
   only on evidence above ``min_evidence`` (weak evidence is not an instrument), unless step 4 says
   it must have one.
4. **The set is complete.** The table holds every instrument of the set (except those known to be
   with the surgeon), so a candidate seen in at least ``fill_views`` views (an object, not a one-view
   false detection) and not lying mostly inside the polygon of a candidate seen in more views (a
   piece: a partial or redundant view of it, :func:`pieces`) is *solid*: an instrument of the set,
   most likely, even where its views misnamed it. The assignment of step 3 places as many solid
   candidates as it can, and among those assignments takes the one of most evidence
   (:func:`assign_the_set`); a solid candidate may take a class against its evidence where no
   candidate but a piece claims that class. Both in one assignment: where the solid candidates were
   paired only after step 3, a piece could take a class on weak evidence that a whole instrument
   needed, and an instrument could lose its class to a look-alike whose own class was free.

With pure candidates (every member of a candidate predicts the same class, one-hot), no two
candidates with equal evidence for one class and none a piece of another, steps 1-3 give the
paper's result: the candidate with the most votes for a class gets it (step 4 then only pairs the
solid candidates left over with the classes left over, since theirs is the only positive evidence).
With mixed candidates it differs on purpose: a candidate whose members disagree is weaker evidence
for each of its classes than one whose members agree.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.optimize import linear_sum_assignment

from surgvision.errors import InputError
from surgvision.geometry.polygons import areas, pairwise_iou

#: floor of a probability before its logarithm: a one-hot distribution still has finite evidence
EPS = 1e-4
#: default evidence a candidate needs to be an instrument: any positive evidence. Chosen on simulated
#: captures of a seed that is not reported (60 arrangements of each profile: 0 gave a lower MNVC than
#: 3 for M1, M2 and M3, and a higher error reduction for M2 and M3; docs/benchmarks.md)
MIN_EVIDENCE = 0.0
#: default probability that a view misses an instrument it sees whole; 0: views without a polygon at
#: a candidate's place are not counted. Chosen like MIN_EVIDENCE: 0.2 raised the MNVC and, for M2 and
#: M3, the errors (a view's polygon that the matching put elsewhere is taken for a miss)
MISS_RATE = 0.0
#: default number of views a candidate must have been seen in to be solid (step 4); 0 turns step 4 off.
#: Chosen like MIN_EVIDENCE (60 arrangements of each profile), when step 4 paired the leftovers after
#: step 3: 2 against off gave errors 3 / 5 / 21 against 2 / 5 / 28 for M1 / M2 / M3, MNVC 3.15 / 4.90 /
#: 6.32 against 3.32 / 5.24 / 6.33 (3 and 5 gave M3 21 and 18 errors, but 3 raised its MNVC to 6.45
#: and 5 its non-converged arrangements from 8 to 12)
FILL_VIEWS = 2
#: default share of predictions whose class distribution is taken to say nothing (step 1). Chosen like
#: MIN_EVIDENCE (60 arrangements of each profile), 0.7 against 0 / 0.05 / 0.2 / 0.4 / 0.9: errors M2 3, M3
#: 14 (0: 5 and 21), MNVC 3.07 / 4.73 / 5.37 (0: 3.15 / 4.90 / 6.32), M3's non-converged arrangements 11
#: (0: 7). Evidence then grows nearly linearly with a view's probability, close to counting votes
#: weighted by confidence: the detectors' scores are less reliable than their log suggests
LABEL_NOISE = 0.7
#: default weight of the evidence of a polygon cut by its view's frame; 1: as much as a whole one
CUT_WEIGHT = 1.0
#: a polygon with a corner closer than this to its view's footprint edge (or beyond it) is cut by the
#: frame: a mask that touches the image border has its rectangle's edge within a pixel of it (about 1 mm
#: at A0's scale, more in oblique views' far rows)
CUT_MARGIN_MM = 2.0
#: weight of "this component is no instrument of the set" against its class probabilities when a
#: view's class_scores are scaled to one instrument per class (step 1, :func:`one_per_view`). Chosen
#: on twin captures rendered for tuning only (seeds 21 and 22, 40 captures; docs/benchmarks.md):
#: 0.3 / 0.1 / 0.01 / 0.001 gave 43 / 36 / 29 / 22 errors in the 40 maps, against 51 without the
#: scaling; 1e-4 and 1e-6 gave 22 as well and converged 3-4 more captures (28-29 of 40 against 25),
#: but the scaling then takes 2-3 times the iterations (median 80 and 128 against 39 over those 600
#: views; 1e-6 stops at the cap in 21 of them), and soft voting may add at most 1 ms to a 15-view
#: fuse. So the largest weight at the fewest errors. It stays above 0 so that a view with more
#: components than classes (false detections) has a scaling
FALSE_WEIGHT = 1e-3
#: smallest class weight in that scaling: a class a detector gave 0 can still take the mass that has
#: nowhere else to go
VIEW_FLOOR = 1e-6
#: column-sum error at which that scaling stops, and its most iterations: at FALSE_WEIGHT the views of
#: the tuning twins take 39 at the median and 58 at most; one stopped at the cap still has every row a
#: distribution, with its columns off by more than VIEW_TOL
VIEW_TOL = 1e-6
VIEW_MAX_ITER = 500
_NEVER = -1e12  # the value of an impossible pairing (finite, so the solver stays exact)


@dataclass(frozen=True)
class SoftVoting:
    """The settings of soft voting (module docstring).

    Parameters
    ----------
    min_evidence : float
        Evidence a candidate needs for a class (step 3).
    confusion : (K, K + 1) ndarray, optional
        A validation confusion matrix (:meth:`from_report`); when given, each prediction's
        evidence is the likelihood of its label (:func:`likelihood_from_confusion`), whatever
        ``class_scores`` it carries.
    classes : tuple of str, optional
        The classes of ``confusion``'s rows and columns; a capture of other classes is refused
        (:meth:`check_classes`).
    miss_rate : float
        The probability that a view misses an instrument it sees whole (step 2); 0 ignores the
        views that predicted nothing.
    fill_views : int
        Views a candidate must have been seen in to be solid, one that takes a class of any evidence
        (step 4); 0 turns step 4 off.
    label_noise : float
        In ``[0, 1)``: the share of predictions whose class distribution (``class_scores``, or a
        label and its score) says nothing about the instrument (step 1). Not used with
        ``confusion``, which is calibrated already.
    cut_weight : float
        In ``[0, 1]``: the weight of the evidence of a polygon cut by its view's frame
        (:func:`cut_by_frame`), against 1 for a whole one (step 2).
    view_matching : bool
        Scale each view's ``class_scores`` to one instrument per class (step 1,
        :func:`one_per_view`); not used with ``confusion``, whose likelihoods depend on the label alone.
    """

    min_evidence: float = MIN_EVIDENCE
    confusion: np.ndarray | None = None
    classes: tuple | None = None
    miss_rate: float = MISS_RATE
    fill_views: int = FILL_VIEWS
    label_noise: float = LABEL_NOISE
    cut_weight: float = CUT_WEIGHT
    view_matching: bool = True

    def __post_init__(self):
        if not 0.0 <= self.label_noise < 1.0:
            raise InputError(f"expected a label noise in [0, 1), got {self.label_noise!r}", field="label_noise")
        if not 0.0 <= self.cut_weight <= 1.0:
            raise InputError(f"expected a weight in [0, 1], got {self.cut_weight!r}", field="cut_weight")
        if not isinstance(self.view_matching, (bool, np.bool_)):
            raise InputError(f"expected true or false, got {self.view_matching!r}", field="view_matching")

    @classmethod
    def from_report(cls, doc, source=None, min_evidence: float = MIN_EVIDENCE) -> SoftVoting:
        """Soft voting with the confusion matrix of a ``table val`` report.

        Parameters
        ----------
        doc : dict
            The report (``report.json``): ``confusion`` (rows true, columns predicted, then
            missed) and ``class_names``.
        source : str or Path, optional
            The file named in errors.
        min_evidence : float

        Returns
        -------
        SoftVoting

        Raises
        ------
        InputError
            Not a report, or counts that are not a ``K x (K + 1)`` matrix of non-negative numbers.
        """
        if not isinstance(doc, dict) or "confusion" not in doc:
            raise InputError("expected a 'table val' report with a confusion matrix", source, "confusion")
        names = doc.get("class_names")
        if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
            raise InputError("expected the list of class names the matrix is for", source, "class_names")
        K = len(names)
        try:
            C = np.asarray(doc["confusion"], float)
        except (TypeError, ValueError):
            raise InputError("expected a matrix of counts", source, "confusion") from None
        if C.shape != (K, K + 1) or not np.all(np.isfinite(C)) or (C < 0).any():
            raise InputError(f"expected {K} x {K + 1} non-negative counts, got shape {C.shape}", source, "confusion")
        return cls(float(min_evidence), C, tuple(names))

    def check_classes(self, classes, source=None) -> None:
        """Refuse a capture whose classes are not those of the confusion matrix.

        Parameters
        ----------
        classes : sequence of str
            The capture's class names, in category-id order.
        source : str or Path, optional
            The capture file named in errors.

        Raises
        ------
        InputError
            The confusion matrix is for another class set.
        """
        if self.classes is not None and tuple(classes) != self.classes:
            raise InputError(f"the confusion matrix is for the classes {list(self.classes)!r:.60}..., the capture "
                             f"has {list(classes)!r:.60}...", source, "classes")

    def distributions(self, class_ids, scores, class_scores, n_classes: int) -> np.ndarray:
        """Class distributions of one view's predictions (step 1).

        Parameters
        ----------
        class_ids : (N,) int array_like
            0-based predicted classes.
        scores : (N,) array_like
            Detection scores.
        class_scores : (N, K) array_like or None
            The detector's distributions, where it gave them (rows of NaN where one prediction
            has none).
        n_classes : int

        Returns
        -------
        (N, K) float64 ndarray
        """
        if self.confusion is not None:
            return likelihood_from_confusion(self.confusion, class_ids)
        out = label_distribution(class_ids, scores, n_classes)
        if class_scores is not None:
            given = np.asarray(class_scores, float).reshape(len(out), n_classes)
            has = np.all(np.isfinite(given), axis=1)
            out[has] = given[has]
        return robust_distribution(out, self.label_noise)

    def view_scores(self, class_scores, groups=None):
        """One view's ``class_scores`` as step 1 reads them: scaled by :func:`one_per_view` where
        ``view_matching`` is on and no confusion matrix replaces them, else as they are.

        Parameters
        ----------
        class_scores : (N, K) array_like or None
            Rows of NaN where a prediction has none.
        groups : (N,) int array_like, optional
            The view's double detections (:func:`one_per_view`).

        Returns
        -------
        (N, K) array_like or None
            ``class_scores`` itself where it is not scaled.
        """
        if class_scores is None or not self.view_matching or self.confusion is not None:
            return class_scores
        return one_per_view(class_scores, groups=groups)


def one_per_view(class_scores, false_weight: float = FALSE_WEIGHT, groups=None) -> np.ndarray:
    """One view's class distributions, scaled to a view that shows each instrument at most once.

    A scrub-nurse set holds each instrument once, so no two components of one view are the same
    class. The detector's distributions ``s_i`` say what each component looks like alone. The matrix
    of a view's distributions, bordered by a column "no instrument of the set" (weight
    ``false_weight``) and a row "class not in the view" (weight 1), is scaled to the margins of a
    one-to-one labelling: each component's row 1, each class's column 1, the absent row K and the
    no-instrument column N (Sinkhorn scaling, :func:`one_per_view_scaling`). Each component's
    distribution becomes ``s_i(k) v_k``, renormalised, with one factor ``v_k`` per class for the
    whole view: a class that two components claim is made dearer for both, so a lean that a
    detector gives both (look-alike instruments) cancels, and each keeps more of the class that it
    claims more than its neighbour does.

    It is a scaling with those margins, not the exact marginals of the one-to-one labellings (those
    of a component alone in its view would be its own distribution, while the scaling compresses its
    odds: 0.6 / 0.4 with two classes becomes 0.55 / 0.45). Measured on the rendered twin
    (docs/benchmarks.md, "one instrument per class in each view"), that compression alone is not
    what helps the maps.

    This is the constraint that step 3 applies across views, applied within each view before its
    evidence is summed: the MVVS paper's per-view detectors do not apply it (a Mask R-CNN may name
    two instruments of one view alike), and its voting cannot undo an error that the same lean
    repeats in every view.

    Parameters
    ----------
    class_scores : (N, K) array_like
        One distribution per prediction of one view; rows with a NaN (no distribution given) are
        returned as they are and take no part.
    false_weight : float
        Weight of "no instrument of the set" against the class probabilities, > 0 (default
        :data:`FALSE_WEIGHT`).
    groups : (N,) int array_like, optional
        Predictions with the same value are one instrument detected twice in the view (their
        polygons overlap; the voting joins them in one candidate): they take part as one component,
        the mean of their distributions, and each is scaled by the view's class factors. Default:
        every prediction its own.

    Returns
    -------
    (N, K) float64 ndarray
        Rows summing to 1 (NaN rows kept).

    Raises
    ------
    InputError
        ``false_weight`` is not a positive finite number, or ``groups`` has another length.

    Examples
    --------
    Two components that both lean to class 1, the first less: it takes class 0.

    >>> p = one_per_view([[0.45, 0.55], [0.05, 0.95]])
    >>> bool(p[0, 0] > 0.5 and p[1, 1] > 0.5)
    True

    A double detection of class 1 beside an instrument of class 0: as two components, the weaker
    of the pair is pushed to class 2; as one instrument (``groups``), both keep class 1.

    >>> dup = [[0.1, 0.6, 0.3], [0.1, 0.55, 0.35], [0.9, 0.05, 0.05]]
    >>> one_per_view(dup).argmax(axis=1).tolist(), one_per_view(dup, groups=[0, 0, 2]).argmax(axis=1).tolist()
    ([1, 2, 0], [1, 1, 0])
    """
    if not (np.isfinite(false_weight) and false_weight > 0):
        raise InputError(f"expected a positive weight, got {false_weight!r}", field="false_weight")
    G = np.array(class_scores, dtype=np.float64, ndmin=2)
    if groups is None:
        labels = np.arange(len(G), dtype=np.int64)
    else:
        g = np.asarray(groups).reshape(-1)
        if len(g) != len(G):
            raise InputError(f"expected {len(G)} group labels, got {len(g)}", field="groups")
        labels = np.unique(g, return_inverse=True)[1].astype(np.int64).reshape(-1)
    if G.shape[1] == 0:
        return G
    return one_per_view_scaling(G, labels, VIEW_FLOOR, float(false_weight), VIEW_TOL, VIEW_MAX_ITER)


@njit(cache=True)
def one_per_view_scaling(P, labels, floor, false_weight, tol, max_iter):
    """Sinkhorn scaling of one view's class distributions to a view that shows each class at most once.

    The components are the groups of ``labels`` (one row each: the mean of its predictions'
    distributions, floored at ``floor``). The augmented ``(C + 1) x (K + 1)`` matrix ``M`` of the C
    components holds their rows, a last column of weight ``false_weight`` (the component is no
    instrument of the set) and a last row of weight 1 (the class is not in the view). It is scaled
    to ``diag(u) M diag(v)`` with each component's row summing to 1, the absent row to K, each
    class's column to 1 and the no-instrument column to C (Sinkhorn and Knopp 1967): ``u`` and ``v``
    are updated in turn, ``M`` is only read, until every column sum is within ``tol`` after a row
    step, or for ``max_iter`` steps.

    Parameters
    ----------
    P : (N, K) float64 ndarray
        Class distributions of the view's predictions; a row with a non-finite value (no
        distribution given) takes no part and is returned as it is.
    labels : (N,) int64 ndarray
        The component of each prediction, in ``0 .. N-1``.
    floor : float
        Smallest weight of a class: a class given 0 can still take mass where it is the only room.
    false_weight : float
        Weight of "no instrument of the set" against the distribution's classes.
    tol : float
        Largest column-sum error at which the scaling stops.
    max_iter : int

    Returns
    -------
    (N, K) float64 ndarray
        Each prediction's floored distribution times the class factors ``v``, normalised to sum 1.
    """
    n, K = P.shape
    given = np.ones(n, np.bool_)
    for i in range(n):
        for k in range(K):
            if not np.isfinite(P[i, k]):
                given[i] = False
    dense = np.full(n, -1, np.int64)
    comp = np.full(n, -1, np.int64)
    c = 0
    for i in range(n):
        if given[i]:
            if dense[labels[i]] < 0:
                dense[labels[i]] = c
                c += 1
            comp[i] = dense[labels[i]]
    out = P.copy()
    if c == 0:
        return out
    M = np.zeros((c + 1, K + 1))
    count = np.zeros(c)
    for i in range(n):
        if not given[i]:
            continue
        count[comp[i]] += 1.0
        for k in range(K):
            M[comp[i], k] += max(P[i, k], floor)
    for g in range(c):
        for k in range(K):
            M[g, k] /= count[g]
        M[g, K] = false_weight
    M[c, :] = 1.0
    u = np.ones(c + 1)
    v = np.ones(K + 1)
    b = np.empty(K + 1)
    for _ in range(max_iter):
        for i in range(c + 1):  # rows: u = r / (M v)
            s = 0.0
            for k in range(K + 1):
                s += M[i, k] * v[k]
            u[i] = (1.0 if i < c else float(K)) / s
        b[:] = 0.0  # columns: b = M^T u, whose sums v_k b_k must reach their margins
        for i in range(c + 1):
            for k in range(K + 1):
                b[k] += M[i, k] * u[i]
        err = 0.0
        for k in range(K + 1):
            target = 1.0 if k < K else float(c)
            err = max(err, abs(v[k] * b[k] - target))
            v[k] = target / b[k]
        if err < tol:
            break
    for i in range(n):
        if not given[i]:
            continue
        s = 0.0
        for k in range(K):
            out[i, k] = max(P[i, k], floor) * v[k]
            s += out[i, k]
        for k in range(K):
            out[i, k] /= s
    return out


def robust_distribution(distributions, label_noise: float) -> np.ndarray:
    """The class likelihood of a prediction that is uninformative with probability ``label_noise``.

    ``(1 - e) s + e / K``: with probability ``1 - e`` the detector's distribution ``s`` describes
    the instrument, else (a view where the instrument looks like another, a detector whose scores
    are overconfident) it says nothing. One confident wrong view then costs at most ``-log(e)`` of
    evidence (step 1) instead of up to ``-log(K EPS)``, so a candidate named right by most of its
    views keeps its class. Chosen on simulated detectors that give ``class_scores``; for a label and
    its score alone (:func:`label_distribution`) it is not calibrated.

    Parameters
    ----------
    distributions : (N, K) array_like
    label_noise : float
        ``e``, in ``[0, 1)``.

    Returns
    -------
    (N, K) float64 ndarray
    """
    D = np.asarray(distributions, float)
    if not 0.0 <= label_noise < 1.0:
        raise InputError(f"expected a label noise in [0, 1), got {label_noise!r}", field="label_noise")
    return (1.0 - label_noise) * D + label_noise / D.shape[1] if label_noise else D


def label_distribution(class_ids, scores, n_classes: int) -> np.ndarray:
    """Class distributions of predictions that carry only a label and a score.

    Parameters
    ----------
    class_ids : (N,) int array_like
        0-based predicted classes.
    scores : (N,) array_like
        Detection scores, clipped to ``[0, 1]``: the label's probability.
    n_classes : int

    Returns
    -------
    (N, n_classes) float64 ndarray
        ``s[label] = score``, the rest ``(1 - score) / (K - 1)`` each.
    """
    c = np.asarray(class_ids, np.int64).reshape(-1)
    p = np.clip(np.asarray(scores, float).reshape(-1), 0.0, 1.0)
    out = np.repeat(((1.0 - p) / max(n_classes - 1, 1))[:, None], n_classes, axis=1)
    out[np.arange(len(c)), c] = p
    return out


def likelihood_from_confusion(confusion, class_ids, smoothing: float = 1.0) -> np.ndarray:
    """``P(class | predicted label)`` of each prediction, from a validation confusion matrix.

    Parameters
    ----------
    confusion : (K, K[+1]) array_like
        Counts: rows the true class, columns the predicted class (a last "missed" column, as
        ``table val`` writes it, is ignored).
    class_ids : (N,) int array_like
        0-based predicted classes.
    smoothing : float
        Added to every count (a label never seen in validation says nothing).

    Returns
    -------
    (N, K) float64 ndarray
        Column ``label`` of the normalised confusion matrix for each prediction.
    """
    C = np.asarray(confusion, float)
    K = C.shape[0]
    P = C[:, :K] + smoothing
    total = P.sum(axis=0, keepdims=True)
    P = np.divide(P, total, out=np.full_like(P, 1.0 / K), where=total > 0)  # an unseen label: uniform
    return P[:, np.asarray(class_ids, np.int64).reshape(-1)].T


def log_evidence(distributions) -> np.ndarray:
    """Evidence of each prediction for each class: ``log(K s_k)`` (step 1 of the module docstring).

    Parameters
    ----------
    distributions : (N, K) array_like
        One class distribution per prediction.

    Returns
    -------
    (N, K) float64 ndarray
    """
    D = np.asarray(distributions, float)
    return np.log(D.shape[1] * np.clip(D, EPS, 1.0))


def cut_by_frame(polygons, footprint, margin: float = CUT_MARGIN_MM) -> np.ndarray:
    """Which polygons of one view are cut by the image frame (lie on or beyond its footprint's edge).

    The detector sees only part of such an instrument, and its class is less sure: a shorter piece
    looks like a shorter instrument (on the rendered twin at 1.7 px/mm, 29 % of the polygons cut by the
    frame were misnamed against 18 % of the whole ones; docs/benchmarks.md).

    Parameters
    ----------
    polygons : (N, 4, 2) array_like
        The view's polygons on the table plane (mm).
    footprint : (4, 2) array_like or None
        The view's image rectangle on the plane, counter-clockwise
        (:func:`~surgvision.mapping.locmap.view_footprint`); None: nothing is taken to be cut.
    margin : float
        Distance (mm) inside the footprint's edge within which a corner counts as on it.

    Returns
    -------
    (N,) bool ndarray
    """
    P = np.asarray(polygons, float).reshape(-1, 4, 2)
    if footprint is None or not len(P):
        return np.zeros(len(P), bool)
    F = np.asarray(footprint, float)
    edge = np.roll(F, -1, axis=0) - F                                    # (4 edges, 2)
    rel = P[:, :, None, :] - F[None, None, :, :]                         # (N, 4 corners, 4 edges, 2)
    dist = (edge[:, 0] * rel[..., 1] - edge[:, 1] * rel[..., 0]) / np.linalg.norm(edge, axis=1)
    return dist.min(axis=(1, 2)) < margin


def misses(polygons, member_candidate, member_view, footprints) -> np.ndarray:
    """Per candidate, the views that saw its whole polygon and had nothing there (step 2).

    Parameters
    ----------
    polygons : (C, 4, 2) array_like
        Each candidate's final polygon (plane 2D frame, mm).
    member_candidate, member_view : (N,) int array_like
        Pairs (candidate ``0 .. C-1``, view id) of the views that had a polygon at a candidate's place:
        :class:`~surgvision.mapping.voting.MultiViewMap` gives its members and every polygon that
        overlaps its final polygon.
    footprints : list of (int, (4, 2) ndarray or None)
        ``(view id, footprint)`` of every view added (:func:`~surgvision.mapping.locmap.view_footprint`),
        counter-clockwise.

    Returns
    -------
    (C,) int64 ndarray
    """
    P = np.asarray(polygons, float).reshape(-1, 4, 2)
    fps = [(vid, fp) for vid, fp in footprints if fp is not None]
    if not fps or not len(P):
        return np.zeros(len(P), np.int64)
    ids = np.array([vid for vid, _ in fps], np.int64)
    F = np.stack([np.asarray(fp, float) for _, fp in fps])        # (V, 4, 2)
    edge = np.roll(F, -1, axis=1) - F                               # (V, 4 edges, 2)
    rel = P[:, None, :, None, :] - F[None, :, None, :, :]           # (C, V, 4 corners, 4 edges, 2)
    cross = edge[None, :, None, :, 0] * rel[..., 1] - edge[None, :, None, :, 1] * rel[..., 0]
    inside = (cross >= 0).all(axis=(2, 3))                          # (C, V)
    uniq, col_of_fp = np.unique(ids, return_inverse=True)
    mv = np.asarray(member_view, np.int64)
    ucol = np.clip(np.searchsorted(uniq, mv), 0, len(uniq) - 1)
    hit = uniq[ucol] == mv                                          # members from views with a footprint
    seen = np.zeros(len(P) * len(uniq), bool)
    seen[np.asarray(member_candidate, np.int64)[hit] * len(uniq) + ucol[hit]] = True
    seen = seen.reshape(len(P), len(uniq))[:, col_of_fp]            # (C, V)
    return (inside & ~seen).sum(axis=1).astype(np.int64)


def assign_by_evidence(evidence, min_evidence: float = MIN_EVIDENCE) -> np.ndarray:
    """One class per candidate and each class at most once, maximising the summed evidence (step 3).

    Parameters
    ----------
    evidence : (C, K) array_like
        Summed evidence of each candidate for each class.
    min_evidence : float
        A pairing must have more evidence than this.

    Returns
    -------
    (C,) int64 ndarray
        Class per candidate, -1 where none.

    Examples
    --------
    Two candidates both most likely class 0: the stronger takes it and the other its second class.

    >>> assign_by_evidence(np.array([[9.0, 4.0], [6.0, 5.0]]), min_evidence=1.0).tolist()
    [0, 1]
    """
    E = np.asarray(evidence, float)
    return assign_the_set(E, np.zeros(len(E), bool), min_evidence)


def pieces(polygons, support, max_covered: float = 0.5) -> np.ndarray:
    """The candidates that are a piece of another (step 4): a partial or redundant view of an instrument.

    A candidate whose final polygon lies more than ``max_covered`` inside the final polygon of a
    candidate seen in more views (equal views: a larger one; equal in both: one of lower index) is a
    piece of it: on a scrub-nurse table two instruments do not lie on top of each other.

    Parameters
    ----------
    polygons : (C, 4, 2) array_like
        Each candidate's final polygon (plane 2D frame, mm), counter-clockwise.
    support : (C,) int array_like
        Views per candidate (of its member polygons).
    max_covered : float

    Returns
    -------
    (C,) bool ndarray
    """
    sup = np.asarray(support).reshape(-1)
    out = np.zeros(len(sup), bool)
    if len(sup) < 2:
        return out
    P = np.asarray(polygons, float)
    a = areas(P)
    i, j, iou = pairwise_iou(P, P)
    inter = iou * (a[i] + a[j]) / (1.0 + iou)
    # more views, then a larger polygon, then (two candidates alike) the lower index is the whole one
    stronger = (sup[j] > sup[i]) | ((sup[j] == sup[i]) & ((a[j] > a[i]) | ((a[j] == a[i]) & (j < i))))
    out[i[(i != j) & stronger & (inter / np.maximum(a[i], 1e-12) > max_covered)]] = True
    return out


def assign_the_set(evidence, solid, min_evidence: float = MIN_EVIDENCE, absent=(), piece=None) -> np.ndarray:
    """Steps 3 and 4: one class per candidate and each class at most once, the solid candidates placed.

    A candidate takes a class on evidence above ``min_evidence`` (step 3). A *solid* candidate (seen in
    enough views and not a :func:`pieces` of another) may also take a class against its evidence, if
    no candidate that is not a piece has evidence above ``min_evidence`` for it and it is not in
    ``absent`` (with the surgeon): the table holds every instrument of the set, so a well-observed
    object and a class that nothing claims are most likely one instrument whose views were misnamed.
    Among the assignments that place the most solid candidates, the one of most summed evidence,
    each pairing counted by its evidence less ``min_evidence`` (scipy's ``linear_sum_assignment``).

    Deciding both in one assignment, not the solid candidates after the others, keeps a class from
    going to a piece of an instrument on weak evidence while a whole instrument that needs it is left
    without one; a class that a candidate other than a piece claims is never given against the
    evidence. A piece may so lose a class it claims to a candidate elsewhere that claims it less,
    where the paper's vote count would have given it to the piece.

    Parameters
    ----------
    evidence : (C, K) array_like
        Summed evidence of each candidate for each class; ``-inf``: never that class.
    solid : (C,) bool array_like
    min_evidence : float
    absent : iterable of int
        Class indices; those outside ``0 .. K-1`` are ignored.
    piece : (C,) bool array_like, optional
        The candidates that are pieces of another (:func:`pieces`); their claims do not keep a class
        from completing the set. Default: none.

    Returns
    -------
    (C,) int64 ndarray
        Class per candidate, -1 where none.

    Raises
    ------
    InputError
        Evidence that is NaN or ``+inf``.

    Examples
    --------
    The second candidate's evidence for class 1 is negative, but it is solid and nothing claims class 1:

    >>> E = np.array([[9.0, -2.0], [6.0, -1.0]])
    >>> assign_the_set(E, [False, False]).tolist(), assign_the_set(E, [False, True]).tolist()
    ([0, -1], [0, 1])
    """
    E = np.asarray(evidence, float)
    C, K = E.shape
    if C == 0:
        return np.zeros(0, np.int64)
    if np.isnan(E).any() or np.isposinf(E).any():
        raise InputError("expected finite evidence (or -inf: never that class)", field="evidence")
    possible = np.isfinite(E)
    E = np.where(possible, E, 0.0)
    solid = np.asarray(solid, bool).reshape(-1)
    piece = np.zeros(C, bool) if piece is None else np.asarray(piece, bool).reshape(-1)
    claimed = possible & (E > min_evidence)
    excess = E - min_evidence
    value = np.full((C, K + C), _NEVER)
    value[:, :K] = np.where(claimed, excess, _NEVER)
    if solid.any():
        free = ~claimed[~piece].any(axis=0)
        gone = np.asarray([k for k in absent if 0 <= int(k) < K], np.int64)
        free[gone] = False
        # a bonus larger than any difference of summed value: placing one more solid candidate comes first
        bonus = 1.0 + 2.0 * np.abs(np.where(possible, excess, 0.0)).sum()
        ok = solid[:, None] & possible & (claimed | free[None, :])
        value[:, :K] = np.where(ok, excess + bonus, value[:, :K])
    value[np.arange(C), K + np.arange(C)] = 0.0  # each candidate's own "none"
    rows, cols = linear_sum_assignment(value, maximize=True)
    out = np.full(C, -1, np.int64)
    pick = cols < K
    pick[pick] = value[rows[pick], cols[pick]] > _NEVER / 2
    out[rows[pick]] = cols[pick]
    return out
