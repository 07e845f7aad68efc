"""Greedy non-maximum suppression of oriented boxes (RPMM paper sec. 5.2: overlap threshold 10 %).

Overlap is the IoU of the two convex boxes, computed by the same exact convex-polygon clipping as the
table mapping (:mod:`surgvision.geometry.polygons`); each box is compared only with the boxes kept so far.

A tool's box spans its end-effector window and its shaft to the frame's edge, so the boxes of two
tools whose shafts cross (or lie side by side) overlap although their end-effectors are apart. With
``parts`` (the end-effector windows) and ``angles`` (the shafts' orientations) a box is suppressed
only where it is the kept box's tool: its part overlaps the kept one's too (the same head), or its
shaft runs within ``turn`` of the kept one's orientation (a false head along the same shaft). Two
heads in distinct places on shafts of distinct orientations are two tools (issue 20; figures in
``docs/benchmarks.md``, "Tracking and the shaft").
"""

from __future__ import annotations

import numpy as np
from numba import njit

from surgvision.errors import InputError
from surgvision.geometry.polygons import clip_area, orient_ccw, quad_stats


@njit(cache=True)
def _iou_above(P, area, box, a, b, overlap):
    if box[a, 0] >= box[b, 2] or box[b, 0] >= box[a, 2] or box[a, 1] >= box[b, 3] or box[b, 1] >= box[a, 3]:
        return False
    inter = clip_area(P[a], P[b])
    union = area[a] + area[b] - inter
    return union > 0 and inter / union > overlap


@njit(cache=True)
def _same_line(angle, a, b, turn):
    d = abs((angle[a] - angle[b] + np.pi) % (2 * np.pi) - np.pi)
    return not d >= turn  # an unknown orientation (NaN) may be the same line


@njit(cache=True)
def _greedy(P, area, box, Q, q_area, q_box, use_parts, angle, turn, overlap):
    n = P.shape[0]
    keep = np.empty(n, np.int64)
    k = 0
    for a in range(n):
        ok = True
        for t in range(k):
            b = keep[t]
            if _iou_above(P, area, box, a, b, overlap) and (
                    not use_parts or _iou_above(Q, q_area, q_box, a, b, overlap) or _same_line(angle, a, b, turn)):
                ok = False
                break
        if ok:
            keep[k] = a
            k += 1
    return keep[:k]


def nms_oriented(boxes, scores, overlap: float = 0.1, parts=None, angles=None, turn: float = np.radians(30)) -> np.ndarray:
    """Indices of the boxes kept, best first: greedy NMS (sec. 4.1 "Non-maximum suppression").

    Boxes are visited by descending score (ties in input order); a box is kept unless its IoU with a
    box kept so far exceeds ``overlap`` (and, with ``parts``, the IoU of its part with that box's part
    exceeds ``overlap`` as well, or with ``angles`` its orientation lies within ``turn`` of that
    box's).

    Parameters
    ----------
    boxes : (n, 4, 2) array_like
        Corners ``(x, y)`` of oriented boxes, in either winding order.
    scores : (n,) array_like
        Their scores.
    overlap : float
        A box whose IoU with an already kept box exceeds this is suppressed (paper: 0.1; see
        ``docs/design/pose-learning.md`` for the LAPA benchmark's 0.2).
    parts : (n, 4, 2) array_like, optional
        A second oriented box per box (a tool's end-effector window, module docstring): a box is
        suppressed only by a kept box whose part it overlaps too (or, with ``angles``, whose
        orientation it shares). None: the paper's NMS.
    angles : (n,) array_like, optional
        Orientations in radians (NaN: unknown, taken as the same), only with ``parts``.
    turn : float
        Orientations less than this apart (radians) are the same line (default 30 degrees: one and
        a half of the 20-degree shaft bins on LAPA, sec. 5.2).

    Returns
    -------
    (k,) int64 ndarray
        Indices into ``boxes`` of the kept boxes, by descending score.

    Raises
    ------
    InputError
        For boxes (or parts) that are not ``(n, 4, 2)``, a number of scores other than ``n``,
        non-finite boxes, parts or scores, or ``overlap`` outside ``[0, 1)``.

    Examples
    --------
    >>> import numpy as np
    >>> b = np.array([[[0, 0], [10, 0], [10, 4], [0, 4]]], float)
    >>> nms_oriented(np.concatenate([b, b + 1, b + 50]), [0.9, 0.8, 0.7]).tolist()
    [0, 2]

    Two long boxes crossing, their heads (parts) apart, are two tools:

    >>> a = np.array([[[0, 0], [100, 0], [100, 10], [0, 10]]], float)
    >>> h = np.array([[[0, 0], [10, 0], [10, 10], [0, 10]]], float)
    >>> nms_oriented(np.concatenate([a, a + [5, 0]]), [0.9, 0.8], 0.2).tolist()
    [0]
    >>> nms_oriented(np.concatenate([a, a + [5, 0]]), [0.9, 0.8], 0.2, parts=np.concatenate([h, h + [95, 0]])).tolist()
    [0, 1]
    """
    B = np.asarray(boxes, dtype=float)
    s = np.asarray(scores, dtype=float).reshape(-1)
    if B.ndim != 3 or B.shape[1:] != (4, 2) or len(B) != len(s):
        raise InputError(f"expected (n, 4, 2) boxes and n scores, got {B.shape} and {s.shape}", field="boxes")
    if not (np.all(np.isfinite(B)) and np.all(np.isfinite(s))):
        raise InputError("boxes and scores must be finite", field="boxes")
    if not 0 <= overlap < 1:
        raise InputError(f"overlap must be in [0, 1), got {overlap}", field="overlap")
    use_parts = parts is not None
    ang = np.zeros(len(B))  # no angles: never the same line (turn 0), the parts decide
    if angles is not None:
        if not use_parts:
            raise InputError("angles need parts", field="angles")
        ang = np.asarray(angles, dtype=float).reshape(-1)
        if ang.shape != s.shape:
            raise InputError(f"expected {len(s)} angles, got {ang.shape}", field="angles")
    if use_parts:
        Qb = np.asarray(parts, dtype=float)
        if Qb.shape != B.shape:
            raise InputError(f"expected (n, 4, 2) parts like the boxes {B.shape}, got {Qb.shape}", field="parts")
        if not np.all(np.isfinite(Qb)):
            raise InputError("parts must be finite", field="parts")
    n = len(B)
    if n == 0:
        return np.zeros(0, np.int64)
    order = np.argsort(-s, kind="stable")
    P = orient_ccw(B[order])
    area, box = quad_stats(P)
    if use_parts:
        Q = orient_ccw(Qb[order])
        q_area, q_box = quad_stats(Q)
    else:
        Q, q_area, q_box = P, area, box
    turn = float(turn) if angles is not None else 0.0
    return order[_greedy(P, area, box, Q, q_area, q_box, use_parts, ang[order], turn, float(overlap))]
