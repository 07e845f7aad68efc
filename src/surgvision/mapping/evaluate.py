"""Evaluation against ground truth (MVVS paper, sections "Determination of suitable IoU thresholds"
and "Evaluation of the proposed multi-view voting scheme", Fig. 1 and 5, Table 1).

An instrument is correct when a predicted polygon of its class overlaps its ground-truth polygon with
IoU >= 0.3 (the evaluation threshold, separate from the matching threshold). The error taxonomy of
Fig. 1, applied in this order with one-to-one greedy matching by decreasing IoU:

1. correct: same class, IoU >= threshold;
2. misclassification: a remaining prediction of another class overlaps a remaining ground truth
   with IoU >= threshold (one error per instrument);
3. omission: a ground-truth instrument left without any overlapping prediction;
4. redundancy: a remaining prediction overlapping (IoU >= threshold) an instrument already taken;
5. false detection: a remaining prediction overlapping no instrument.

The error count is per instrument, as the paper counts it ("356 instruments out of the 360 ...
correctly identified" for M1, whose EMV sum is 4; Fig. 5: "15 out of 18 instruments are correctly
identified ... three different errors"): an instrument is an error when it is not correctly
identified, i.e. misclassified or omitted (no prediction of any class with IoU >= the threshold).
Redundancies and false detections are reported beside it, as the taxonomy of Fig. 1, but an
instrument's identification does not depend on them. ESV is the count for the home view's
predictions alone (the detector without voting); EMV the count of the final map at convergence
(MNVC views), or of the last view when not converged; mIoU is the mean IoU of the correct
instruments of that map.

IoU here is computed with shapely, independently of the compiled kernel used for matching.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import shapely

from surgvision.mapping.convergence import mnvc as compute_mnvc


@dataclass
class ErrorReport:
    """Outcome of comparing predicted polygons with ground truth (the error taxonomy of Fig. 1, Fig. 5).

    Indices refer to the ground-truth and prediction lists given to :func:`match_errors`.

    Attributes
    ----------
    correct : list of tuple
        ``(gt, pred, iou)`` of each correctly identified instrument.
    misclassified : list of tuple
        ``(gt, pred, iou)`` of each instrument found with another class.
    omitted : list of int
        Ground-truth instruments without any overlapping prediction.
    redundant : list of tuple
        ``(pred, gt)``: a further prediction on an instrument already taken, and that instrument.
    false : list of int
        Predictions overlapping no instrument (false detections).
    """

    correct: list = field(default_factory=list)         # (gt, pred, iou)
    misclassified: list = field(default_factory=list)   # (gt, pred, iou)
    omitted: list = field(default_factory=list)         # gt
    redundant: list = field(default_factory=list)       # (pred, gt)
    false: list = field(default_factory=list)           # pred

    @property
    def n_errors(self) -> int:
        """Instruments not correctly identified: misclassified or omitted (the paper's count)."""
        return len(self.misclassified) + len(self.omitted)

    @property
    def n_detection_errors(self) -> int:
        """All four kinds of Fig. 1: misclassifications, omissions, redundancies, false detections."""
        return len(self.misclassified) + len(self.omitted) + len(self.redundant) + len(self.false)

    @property
    def n_correct(self) -> int:
        """Number of correctly identified instruments."""
        return len(self.correct)

    @property
    def ious(self) -> list:
        """IoU of each correctly identified instrument (the terms of mIoU)."""
        return [iou for _, _, iou in self.correct]

    def counts(self) -> dict:
        """The counts of each kind, for JSON.

        Returns
        -------
        dict[str, int]
            ``correct``, ``misclassification``, ``omission``, ``redundancy``, ``false_detection``,
            ``errors`` (instruments not correctly identified, :attr:`n_errors`) and
            ``detection_errors`` (all four kinds, :attr:`n_detection_errors`).
        """
        return {"correct": len(self.correct), "misclassification": len(self.misclassified),
                "omission": len(self.omitted), "redundancy": len(self.redundant),
                "false_detection": len(self.false), "errors": self.n_errors,
                "detection_errors": self.n_detection_errors}


def iou_matrix(polys_a, polys_b) -> np.ndarray:
    """Dense IoU between two lists of polygons (``(K, 2)`` arrays), by shapely.

    Parameters
    ----------
    polys_a : sequence of (K, 2) array_like
        Polygons (table plane, mm); invalid ones are repaired with ``shapely.make_valid``.
    polys_b : sequence of (K, 2) array_like
        Second list, likewise.

    Returns
    -------
    (len(polys_a), len(polys_b)) ndarray
        IoU of every pair; 0 where the union has no area.
    """
    A = [shapely.make_valid(shapely.Polygon(p)) for p in polys_a]
    B = [shapely.make_valid(shapely.Polygon(p)) for p in polys_b]
    if not A or not B:
        return np.zeros((len(A), len(B)))
    a = np.array(A, dtype=object)[:, None]
    b = np.array(B, dtype=object)[None, :]
    inter = shapely.area(shapely.intersection(a, b))
    union = shapely.area(a) + shapely.area(b) - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(union > 0, inter / union, 0.0)


def _greedy(M, ok):
    pairs = []
    if M.size == 0:
        return pairs
    idx = np.argwhere(ok)
    order = np.argsort(-M[ok], kind="stable")
    used_r, used_c = set(), set()
    for r, c in idx[order]:
        if r in used_r or c in used_c:
            continue
        used_r.add(int(r))
        used_c.add(int(c))
        pairs.append((int(r), int(c), float(M[r, c])))
    return pairs


def match_errors(pred_classes, pred_polys, gt_classes, gt_polys, iou_threshold: float = 0.3) -> ErrorReport:
    """Classify predictions and ground truth into the paper's error taxonomy (module docstring).

    Section "Determination of suitable IoU thresholds": an instrument is correct when the classes
    match and the IoU reaches the evaluation threshold.

    Parameters
    ----------
    pred_classes, gt_classes : sequence of int
        Class ids (0-based) of the predictions and the ground-truth instruments.
    pred_polys, gt_polys : sequence of (K, 2) array_like
        Polygons on the table plane (mm), one per class id.
    iou_threshold : float
        Evaluation threshold (paper: 0.3); a match needs IoU >= this.

    Returns
    -------
    ErrorReport
        Indices into the ground-truth and prediction sequences as given.
    """
    pc = np.asarray(pred_classes, dtype=np.int64).reshape(-1)
    gc = np.asarray(gt_classes, dtype=np.int64).reshape(-1)
    M = iou_matrix(gt_polys, pred_polys)  # (G, P)
    hit = M >= iou_threshold
    rep = ErrorReport()
    same = gc[:, None] == pc[None, :] if M.size else np.zeros(M.shape, bool)
    rep.correct = _greedy(M, hit & same)
    g_used = {g for g, _, _ in rep.correct}
    p_used = {p for _, p, _ in rep.correct}
    ok = hit.copy()
    if ok.size:
        ok[list(g_used), :] = False
        ok[:, list(p_used)] = False
    rep.misclassified = _greedy(M, ok)
    g_used |= {g for g, _, _ in rep.misclassified}
    p_used |= {p for _, p, _ in rep.misclassified}
    rep.omitted = [g for g in range(len(gc)) if g not in g_used]
    for p in range(len(pc)):
        if p in p_used:
            continue
        gs = np.flatnonzero(hit[:, p]) if M.size else []
        if len(gs):
            rep.redundant.append((p, int(gs[np.argmax(M[gs, p])])))
        else:
            rep.false.append(p)
    return rep


@dataclass
class ArrangementResult:
    """Table-1 figures of one capture (one arrangement).

    Attributes
    ----------
    id : str
        Capture name (Table 1's ``Arr``).
    esv : int
        Errors with a single viewpoint: the home view's predictions alone.
    emv : int
        Errors with multiple viewpoints: the final map at MNVC views, or after the last view when
        not converged.
    mnvc : int or None
        Minimum number of viewpoints for convergence; None when not converged (Table 1's "-").
    miou : float or None
        Mean IoU of the correct instruments of the EMV map; None when there are none.
    single : ErrorReport
        The errors behind ``esv``.
    multi : ErrorReport
        The errors behind ``emv``.
    correct_per_view : list of int
        Correctly identified instruments of the final map after 1, 2, ... views (Fig. 6).
    errors_per_view : list of int
        Errors of the final map after 1, 2, ... views.
    n_views : int
        Number of views of the capture.
    """

    id: str
    esv: int
    emv: int
    mnvc: int | None
    miou: float | None
    single: ErrorReport
    multi: ErrorReport
    correct_per_view: list
    errors_per_view: list
    n_views: int

    def to_dict(self) -> dict:
        """The figures as a JSON-ready dict (one entry of ``evaluation.json``'s ``arrangements``).

        Returns
        -------
        dict
            ``id``, ``esv``, ``emv``, ``mnvc``, ``miou`` (rounded to 6 digits), ``n_views``, the error
            counts ``single_view_errors`` and ``multi_view_errors`` (:meth:`ErrorReport.counts`),
            ``correct_per_view`` and ``errors_per_view``.
        """
        return {"id": self.id, "esv": self.esv, "emv": self.emv, "mnvc": self.mnvc,
                "miou": None if self.miou is None else round(self.miou, 6), "n_views": self.n_views,
                "single_view_errors": self.single.counts(), "multi_view_errors": self.multi.counts(),
                "correct_per_view": self.correct_per_view, "errors_per_view": self.errors_per_view}


def evaluate_run(name: str, view_maps, maps, gt_classes, gt_polys, iou_threshold: float = 0.3,
                 min_extra: int = 3) -> ArrangementResult:
    """ESV, EMV, MNVC and mIoU of one capture from its per-view maps and incremental final maps.

    Section "Evaluation of the proposed multi-view voting scheme" and Table 1, read as in the module
    docstring.

    Parameters
    ----------
    name : str
        Capture name, kept as :attr:`ArrangementResult.id`.
    view_maps : sequence of ViewMap
        Per-view location maps, home view first; ESV is taken from ``view_maps[0]``.
    maps : sequence of FinalMap
        The final map after 1, 2, ..., N views (:func:`~surgvision.mapping.pipeline.vote_incrementally`).
    gt_classes : sequence of int
        Ground-truth class ids (0-based).
    gt_polys : sequence of (K, 2) array_like
        Ground-truth polygons on the table plane (mm).
    iou_threshold : float
        Evaluation threshold (paper: 0.3).
    min_extra : int
        Confirming views required for convergence (paper: 3), see
        :func:`~surgvision.mapping.convergence.mnvc`.

    Returns
    -------
    ArrangementResult

    Raises
    ------
    InputError
        ``min_extra`` is not a whole number >= 0.
    """
    home = view_maps[0]
    single = match_errors(home.class_ids, list(home.corners), gt_classes, gt_polys, iou_threshold)
    reports = []
    for fm in maps:
        cls, polys = fm.instruments()
        reports.append(match_errors(cls, polys, gt_classes, gt_polys, iou_threshold))
    n = compute_mnvc([fm.class_layout() for fm in maps], min_extra)
    at = (n if n is not None else len(maps)) - 1
    multi = reports[at]
    miou = float(np.mean(multi.ious)) if multi.ious else None
    return ArrangementResult(name, single.n_errors, multi.n_errors, n, miou, single, multi,
                             [r.n_correct for r in reports], [r.n_errors for r in reports], len(maps))


def summarize(results: list) -> dict:
    """Sums, means and the error reduction ``(sum ESV - sum EMV) / sum ESV`` over arrangements.

    The ``Sum`` and ``Ave`` columns of Table 1 and the error reduction of its discussion (M1: 95.9 %).

    Parameters
    ----------
    results : list of ArrangementResult

    Returns
    -------
    dict
        ``sum`` (``esv``, ``emv``, ``mnvc``) and ``mean`` (``esv``, ``emv``, ``mnvc``, ``miou``);
        MNVC sums and means are over the converged arrangements only (as in Table 1), mIoU over all
        correct instruments of all arrangements; ``not_converged`` (count) and ``error_reduction``
        (None when the ESV sum is 0). Without arrangements the means are None and the ESV and EMV
        sums 0; without converged ones the MNVC sum and mean are None.
    """
    esv = [r.esv for r in results]
    emv = [r.emv for r in results]
    mn = [r.mnvc for r in results if r.mnvc is not None]
    ious = [i for r in results for i in r.multi.ious]
    s_esv, s_emv = int(np.sum(esv)), int(np.sum(emv))
    return {
        "sum": {"esv": s_esv, "emv": s_emv, "mnvc": int(np.sum(mn)) if mn else None},
        "mean": {"esv": float(np.mean(esv)) if esv else None, "emv": float(np.mean(emv)) if emv else None,
                 "mnvc": float(np.mean(mn)) if mn else None,
                 "miou": float(np.mean(ious)) if ious else None},
        "not_converged": sum(r.mnvc is None for r in results),
        "error_reduction": (s_esv - s_emv) / s_esv if s_esv else None,
    }
