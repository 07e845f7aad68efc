"""Tool pose metrics of the RPMM paper (sec. 5.3): KT, strictPCP, KBB, APK and K+.

Keypoints are ``(x, y)`` pixels; a NaN keypoint is a missing detection (never correct); ground
truth keypoints that are NaN are not evaluated (the functions return NaN there).

References
----------
.. [1] R. Sznitman et al., "Data-driven visual tracking in retinal microsurgery", MICCAI 2012 (KT).
.. [2] V. Ferrari, M. Marin-Jimenez and A. Zisserman, "Progressive search space reduction for human
       pose estimation", CVPR 2008 (strictPCP).
.. [3] N. Rieke et al., "Real-time localization of articulated surgical instruments in retinal
       microsurgery", MedIA 34, 2016 (KBB). https://doi.org/10.1016/j.media.2016.05.003
.. [4] Y. Yang and D. Ramanan, "Articulated human detection with flexible mixtures of parts", IEEE
       TPAMI 35(12), 2013 (APK). https://doi.org/10.1109/TPAMI.2012.261
.. [5] M. Everingham et al., "The Pascal visual object classes (VOC) challenge", IJCV 88, 2010 (AP).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from surgvision.errors import InputError


def _dist(a, b):
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape[-1:] != (2,) or b.shape[-1:] != (2,):
        raise InputError(f"keypoints must be (..., 2) arrays of (x, y), got {a.shape} and {b.shape}", field="keypoints")
    return np.linalg.norm(a - b, axis=-1)


def _masked(ok, gt):
    """Bool result as float with NaN where the ground truth is missing."""
    missing = np.any(np.isnan(np.asarray(gt, float)), axis=-1)
    out = np.asarray(ok, float)
    return np.where(missing, np.nan, out)


def kt(pred, gt, T) -> np.ndarray:
    """KT, Eq. 10: ``||k - k_hat|| < T`` (pixels) (module reference [1]).

    Parameters
    ----------
    pred : (..., 2) array_like
        Detected keypoints ``(x, y)``; NaN = missed.
    gt : (..., 2) array_like
        Ground-truth keypoints ``(x, y)``; NaN = not evaluated.
    T : float
        Threshold in pixels.

    Returns
    -------
    (...) float ndarray
        1.0 where correct, 0.0 where not, NaN where the ground truth is missing.

    Raises
    ------
    InputError
        When the keypoints are not ``(..., 2)`` arrays.
    """
    d = _dist(pred, gt)
    return _masked(np.nan_to_num(d, nan=np.inf) < T, gt)


def strict_pcp(pred1, pred2, gt1, gt2, alpha) -> np.ndarray:
    """strictPCP, Eq. 11: both endpoints of a stick within ``alpha * D``, ``D = ||gt1 - gt2||``
    (module reference [2]).

    Parameters
    ----------
    pred1, pred2 : (..., 2) array_like
        Detected endpoints ``(x, y)`` of the stick; NaN = missed.
    gt1, gt2 : (..., 2) array_like
        Ground-truth endpoints; NaN in either = not evaluated.
    alpha : float
        Threshold relative to the stick's length.

    Returns
    -------
    (...) float ndarray
        1.0 where both endpoints are correct, 0.0 where not, NaN where an endpoint's ground truth is
        missing.

    Raises
    ------
    InputError
        When the keypoints are not ``(..., 2)`` arrays.
    """
    D = _dist(gt1, gt2)
    ok = (np.nan_to_num(_dist(pred1, gt1), nan=np.inf) < alpha * D) & \
         (np.nan_to_num(_dist(pred2, gt2), nan=np.inf) < alpha * D)
    return _masked(ok, np.concatenate([np.asarray(gt1, float), np.asarray(gt2, float)], axis=-1))


def ee_box_size(gt_keypoints) -> float:
    """``D = max(w, h)`` of the axis-aligned box of the end-effector's ground-truth keypoints (Eq. 12).

    Parameters
    ----------
    gt_keypoints : (K, 2) array_like
        Ground-truth end-effector keypoints ``(x, y)``; NaN rows are ignored.

    Returns
    -------
    float
        ``D`` in pixels; NaN without a labelled keypoint (0 with one).
    """
    k = np.asarray(gt_keypoints, float).reshape(-1, 2)
    k = k[~np.isnan(k).any(axis=1)]
    if len(k) == 0:
        return float("nan")
    w, h = k.max(axis=0) - k.min(axis=0)
    return float(max(w, h))


def kbb(pred, gt, D, alpha) -> np.ndarray:
    """KBB, Eq. 12: ``||k - k_hat|| / D < alpha`` with ``D`` from :func:`ee_box_size` (module reference [3]).

    Parameters
    ----------
    pred : (..., 2) array_like
        Detected keypoints ``(x, y)``; NaN = missed.
    gt : (..., 2) array_like
        Ground-truth keypoints; NaN = not evaluated.
    D : float or (...) array_like
        End-effector size per tool in pixels.
    alpha : float
        Threshold relative to ``D``.

    Returns
    -------
    (...) float ndarray
        1.0 where correct, 0.0 where not, NaN where the ground truth is missing or ``D`` is not
        positive (a tool without a size is not evaluated, rather than divided by zero).

    Raises
    ------
    InputError
        When the keypoints are not ``(..., 2)`` arrays.
    """
    D = np.asarray(D, float)
    bad = ~(D > 0)  # 0 (one labelled keypoint, or two at one pixel), negative or NaN: no size to judge by
    with np.errstate(divide="ignore", invalid="ignore"):
        d = _dist(pred, gt) / np.where(bad, 1.0, D)
    return np.where(bad, np.nan, _masked(np.nan_to_num(d, nan=np.inf) < alpha, gt))


def angle_difference(a, b) -> np.ndarray:
    """Absolute difference of two directions in ``[0, pi]`` (wraps around 2 pi).

    Parameters
    ----------
    a, b : float or array_like
        Directions in radians (broadcast together).

    Returns
    -------
    float ndarray
        ``|a - b|`` modulo 2 pi, folded into ``[0, pi]``.
    """
    d = np.mod(np.asarray(a, float) - np.asarray(b, float), 2 * np.pi)
    return np.minimum(d, 2 * np.pi - d)


def k_plus(pred_end, pred_angle, gt_end, gt_angle, D, D_phi, alpha) -> np.ndarray:
    """K+, Eq. 13 (sec. 5.3): ``||k - k_hat|| / D + |phi - phi_hat| / D_phi < alpha`` for the shaft
    ending and orientation (``D`` the KBB size or a fixed value, ``D_phi`` an angular step in rad).

    Parameters
    ----------
    pred_end : (..., 2) array_like
        Detected shaft endings ``(x, y)``; NaN = missed.
    pred_angle : float or (...) array_like
        Detected shaft orientations in radians (ending -> entry point).
    gt_end : (..., 2) array_like
        Ground-truth shaft endings; NaN = not evaluated.
    gt_angle : float or (...) array_like
        Ground-truth orientations in radians.
    D : float or (...) array_like
        Distance normaliser in pixels (sec. 5.4.2: 25 px).
    D_phi : float
        Angular normaliser in radians (sec. 5.4.2: 3 degrees).
    alpha : float
        Threshold (sec. 5.4.2: 1.0 to 3.5).

    Returns
    -------
    (...) float ndarray
        1.0 where correct, 0.0 where not, NaN where the ground-truth ending is missing or ``D`` is
        not positive.

    Raises
    ------
    InputError
        When the endings are not ``(..., 2)`` arrays, or ``D_phi`` is not a positive angle.
    """
    if not (np.isfinite(D_phi) and D_phi > 0):
        raise InputError(f"D_phi must be a positive angle, got {D_phi!r}", field="D_phi")
    D = np.asarray(D, float)
    bad = ~(D > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        v = _dist(pred_end, gt_end) / np.where(bad, 1.0, D) + angle_difference(pred_angle, gt_angle) / D_phi
    return np.where(bad, np.nan, _masked(np.nan_to_num(v, nan=np.inf) < alpha, gt_end))


@dataclass
class APKResult:
    """Average precision of one keypoint over a set of images (APK, module references [4], [5]).

    Attributes
    ----------
    ap : float
        The average precision (0 without ground truths or candidates).
    precision : (n,) float ndarray
        Precision after each candidate, candidates by descending score.
    recall : (n,) float ndarray
        Recall after each candidate (zeros without ground truths).
    n_gt : int
        Labelled ground-truth keypoints.
    n_tp, n_fp : int
        True and false positives among the candidates.
    """

    ap: float
    precision: np.ndarray
    recall: np.ndarray
    n_gt: int
    n_tp: int
    n_fp: int


def match_image(cand_xy, cand_score, gt_xy, gt_D, alpha):
    """The APK matching of one image for one keypoint (paper sec. 5.3).

    A candidate inside several ground-truth circles (radius ``alpha * D_j``) goes to the one with
    the longest radius; among the candidates of one ground truth the highest score is the true
    positive and the others are false positives, closer ones included; candidates inside no circle
    are false positives; ground truths without a true positive are false negatives.

    Parameters
    ----------
    cand_xy : (M, 2) array_like
        Candidate keypoints ``(x, y)``; NaN candidates lie in no circle.
    cand_score : (M,) array_like
        Their scores.
    gt_xy : (J, 2) array_like
        Ground-truth keypoints; NaN rows are not evaluated (and not counted).
    gt_D : (J,) array_like
        End-effector size ``D_j`` of each ground truth (Eq. 12).
    alpha : float
        Circle radius relative to ``D_j``.

    Returns
    -------
    tp : (M,) bool ndarray
        True positives.
    n_gt : int
        The number of labelled ground truths.
    """
    c = np.asarray(cand_xy, float).reshape(-1, 2)
    s = np.asarray(cand_score, float).reshape(-1)
    g = np.asarray(gt_xy, float).reshape(-1, 2)
    Dg = np.asarray(gt_D, float).reshape(-1)
    keep = ~np.isnan(g).any(axis=1)
    g, Dg = g[keep], Dg[keep]
    tp = np.zeros(len(c), bool)
    if len(g) == 0 or len(c) == 0:
        return tp, len(g)
    d = np.linalg.norm(c[:, None] - g[None], axis=2)
    inside = np.nan_to_num(d, nan=np.inf) < alpha * Dg[None]
    owner = np.full(len(c), -1)
    for m in range(len(c)):
        js = np.flatnonzero(inside[m])
        if len(js):
            owner[m] = js[np.argmax(Dg[js])]
    for j in range(len(g)):
        ms = np.flatnonzero(owner == j)
        if len(ms):
            tp[ms[np.argmax(s[ms])]] = True
    return tp, len(g)


def apk(images, alpha) -> APKResult:
    """APK over images (sec. 5.3): every candidate matched with :func:`match_image`, then AP of all
    candidates ranked by score.

    AP is the area under the precision-recall curve with precision made monotone (all-points
    interpolation, VOC 2010 onwards).

    Parameters
    ----------
    images : list of tuple
        One ``(cand_xy, cand_score, gt_xy, gt_D)`` per image, as :func:`match_image` takes them.
    alpha : float
        Circle radius relative to ``D_j``.

    Returns
    -------
    APKResult
    """
    scores, tps, n_gt = [], [], 0
    for cand_xy, cand_score, gt_xy, gt_D in images:
        tp, n = match_image(cand_xy, cand_score, gt_xy, gt_D, alpha)
        scores.append(np.asarray(cand_score, float).reshape(-1))
        tps.append(tp)
        n_gt += n
    s = np.concatenate(scores) if scores else np.zeros(0)
    t = np.concatenate(tps) if tps else np.zeros(0, bool)
    order = np.argsort(-s, kind="stable")
    t = t[order]
    ctp, cfp = np.cumsum(t), np.cumsum(~t)
    recall = ctp / n_gt if n_gt else np.zeros(len(t))
    precision = ctp / np.maximum(ctp + cfp, 1)
    if n_gt == 0 or len(t) == 0:
        return APKResult(0.0, precision, recall, n_gt, int(t.sum()), int((~t).sum()))
    mrec = np.concatenate([[0.0], recall, [1.0]])
    mpre = np.concatenate([[0.0], precision, [0.0]])
    mpre = np.maximum.accumulate(mpre[::-1])[::-1]
    idx = np.flatnonzero(mrec[1:] != mrec[:-1])
    ap = float(np.sum((mrec[idx + 1] - mrec[idx]) * mpre[idx + 1]))
    return APKResult(ap, precision, recall, n_gt, int(t.sum()), int((~t).sum()))
