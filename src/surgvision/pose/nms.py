"""Greedy non-maximum suppression of oriented boxes (RPMM paper sec. 5.2: overlap threshold 10 %).

Overlap is the IoU of the two convex boxes, computed by the same exact convex-polygon kernel as the
table mapping (:func:`surgvision.table.polyiou.pairwise_iou`).
"""

from __future__ import annotations

import numpy as np

from surgvision.errors import InputError
from surgvision.table.polyiou import orient_ccw, pairwise_iou


def nms_oriented(boxes, scores, overlap: float = 0.1) -> np.ndarray:
    """Indices of the boxes kept, best first.

    Parameters
    ----------
    boxes : (n, 4, 2) array_like
        Corners ``(x, y)`` of oriented boxes, in either winding order.
    scores : (n,) array_like
    overlap : float
        A box whose IoU with an already kept box exceeds this is suppressed (paper: 0.1).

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
    i, j, v = pairwise_iou(P)
    hit = v > overlap
    neighbours = [[] for _ in range(n)]
    for a, b in zip(i[hit].tolist(), j[hit].tolist()):
        neighbours[a].append(b)  # a < b: a scores higher
    suppressed = np.zeros(n, bool)
    keep = []
    for a in range(n):
        if suppressed[a]:
            continue
        keep.append(a)
        for b in neighbours[a]:
            suppressed[b] = True
    return order[np.array(keep, np.int64)]
