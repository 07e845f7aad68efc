"""Greedy non-maximum suppression of oriented boxes (RPMM paper sec. 5.2: overlap threshold 10 %).

Overlap is the IoU of the two convex boxes, computed by the same exact convex-polygon clipping as the
table mapping (:mod:`surgvision.geometry.polygons`); each box is compared only with the boxes kept so far.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from surgvision.errors import InputError
from surgvision.geometry.polygons import clip_area, orient_ccw, quad_stats


@njit(cache=True)
def _greedy(P, area, box, overlap):
    n = P.shape[0]
    keep = np.empty(n, np.int64)
    k = 0
    for a in range(n):
        ok = True
        for t in range(k):
            b = keep[t]
            if (box[a, 0] >= box[b, 2] or box[b, 0] >= box[a, 2] or box[a, 1] >= box[b, 3]
                    or box[b, 1] >= box[a, 3]):
                continue
            inter = clip_area(P[a], P[b])
            union = area[a] + area[b] - inter
            if union > 0 and inter / union > overlap:
                ok = False
                break
        if ok:
            keep[k] = a
            k += 1
    return keep[:k]


def nms_oriented(boxes, scores, overlap: float = 0.1) -> np.ndarray:
    """Indices of the boxes kept, best first: greedy NMS (sec. 4.1 "Non-maximum suppression").

    Boxes are visited by descending score (ties in input order); a box is kept unless its IoU with a
    box kept so far exceeds ``overlap``.

    Parameters
    ----------
    boxes : (n, 4, 2) array_like
        Corners ``(x, y)`` of oriented boxes, in either winding order.
    scores : (n,) array_like
        Their scores.
    overlap : float
        A box whose IoU with an already kept box exceeds this is suppressed (paper: 0.1; see
        ``docs/design/pose-learning.md`` for the LAPA benchmark's 0.2).

    Returns
    -------
    (k,) int64 ndarray
        Indices into ``boxes`` of the kept boxes, by descending score.

    Raises
    ------
    InputError
        For boxes that are not ``(n, 4, 2)``, a number of scores other than ``n``, non-finite boxes or
        scores, or ``overlap`` outside ``[0, 1)``.

    Examples
    --------
    >>> import numpy as np
    >>> b = np.array([[[0, 0], [10, 0], [10, 4], [0, 4]]], float)
    >>> nms_oriented(np.concatenate([b, b + 1, b + 50]), [0.9, 0.8, 0.7]).tolist()
    [0, 2]
    """
    B = np.asarray(boxes, dtype=float)
    s = np.asarray(scores, dtype=float).reshape(-1)
    if B.ndim != 3 or B.shape[1:] != (4, 2) or len(B) != len(s):
        raise InputError(f"expected (n, 4, 2) boxes and n scores, got {B.shape} and {s.shape}", field="boxes")
    if not (np.all(np.isfinite(B)) and np.all(np.isfinite(s))):
        raise InputError("boxes and scores must be finite", field="boxes")
    if not 0 <= overlap < 1:
        raise InputError(f"overlap must be in [0, 1), got {overlap}", field="overlap")
    n = len(B)
    if n == 0:
        return np.zeros(0, np.int64)
    order = np.argsort(-s, kind="stable")
    P = orient_ccw(B[order])
    area, box = quad_stats(P)
    return order[_greedy(P, area, box, float(overlap))]
