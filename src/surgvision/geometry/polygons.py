"""IoU of convex polygons, compiled with numba: the hot loop of polygon matching.

Every polygon of a location map is the projection of a minimal-area rectangle onto the table plane,
so it is a convex quadrilateral; the intersection of two convex polygons is found by
Sutherland-Hodgman clipping. :func:`pairwise_iou` prefilters pairs by bounding box.
"""

from __future__ import annotations

import numpy as np
from numba import njit

MAXV = 16


@njit(cache=True, fastmath=False)
def _area(px, py, n):
    s = 0.0
    for k in range(n):
        k2 = (k + 1) % n
        s += px[k] * py[k2] - px[k2] * py[k]
    return 0.5 * s


@njit(cache=True)
def _clip_area(P, Q):
    """Area of the intersection of two convex counter-clockwise polygons (Sutherland-Hodgman).

    Public as :data:`clip_area` (oriented-box NMS uses it).

    Parameters
    ----------
    P, Q : (K, 2) float ndarray
        Convex polygons, counter-clockwise, of any number of vertices (the work buffers are sized
        for ``2 (len(P) + len(Q))`` points and grow where a pass needs more).

    Returns
    -------
    float
        ``area(P ∩ Q)``; 0 when they do not overlap.
    """
    # Clipping a convex polygon of n vertices by a half-plane gives at most n + 1 vertices, but each
    # input vertex can emit two points (e.g. for a non-convex input), so a pass writes at most 2 n:
    # the buffers are sized, and grown, for that bound rather than for a fixed count.
    n = P.shape[0]
    m = Q.shape[0]
    cap = max(MAXV, 2 * (n + m))
    ax = np.empty(cap)
    ay = np.empty(cap)
    bx = np.empty(cap)
    by = np.empty(cap)
    for k in range(n):
        ax[k] = P[k, 0]
        ay[k] = P[k, 1]
    for e in range(m):
        if n == 0:
            return 0.0
        x1 = Q[e, 0]
        y1 = Q[e, 1]
        x2 = Q[(e + 1) % m, 0]
        y2 = Q[(e + 1) % m, 1]
        ex = x2 - x1
        ey = y2 - y1
        if ex == 0.0 and ey == 0.0:
            continue
        if 2 * n > cap:
            cap = 2 * cap if 2 * cap >= 2 * n else 2 * n
            nax = np.empty(cap)
            nay = np.empty(cap)
            for k in range(n):
                nax[k] = ax[k]
                nay[k] = ay[k]
            ax = nax
            ay = nay
            bx = np.empty(cap)
            by = np.empty(cap)
        cnt = 0
        for k in range(n):
            cx = ax[k]
            cy = ay[k]
            k2 = (k + 1) % n
            dx = ax[k2]
            dy = ay[k2]
            sc = ex * (cy - y1) - ey * (cx - x1)
            sd = ex * (dy - y1) - ey * (dx - x1)
            if sc >= 0.0:
                bx[cnt] = cx
                by[cnt] = cy
                cnt += 1
            if (sc >= 0.0) != (sd >= 0.0):
                t = sc / (sc - sd)
                bx[cnt] = cx + t * (dx - cx)
                by[cnt] = cy + t * (dy - cy)
                cnt += 1
        n = cnt
        for k in range(n):
            ax[k] = bx[k]
            ay[k] = by[k]
    if n < 3:
        return 0.0
    return abs(_area(ax, ay, n))


@njit(cache=True)
def _pairs(A, Abox, Aarea, B, Bbox, Barea, same, out_i, out_j, out_iou):
    cnt = 0
    for i in range(A.shape[0]):
        j0 = i + 1 if same else 0
        for j in range(j0, B.shape[0]):
            if (Abox[i, 0] >= Bbox[j, 2] or Bbox[j, 0] >= Abox[i, 2]
                    or Abox[i, 1] >= Bbox[j, 3] or Bbox[j, 1] >= Abox[i, 3]):
                continue
            inter = _clip_area(A[i], B[j])
            if inter <= 0.0:
                continue
            union = Aarea[i] + Barea[j] - inter
            if cnt == out_i.shape[0]:
                return -1
            out_i[cnt] = i
            out_j[cnt] = j
            out_iou[cnt] = inter / union if union > 0 else 0.0
            cnt += 1
    return cnt


# public name for other modules (oriented-box NMS): area of the intersection of two convex CCW polygons
clip_area = _clip_area


def orient_ccw(corners) -> np.ndarray:
    """Return ``(N, K, 2)`` polygons with counter-clockwise vertex order.

    Parameters
    ----------
    corners : (N, K, 2) array_like
        Polygons, ``(x, y)`` vertices in either order.

    Returns
    -------
    (N, K, 2) float64 ndarray
        A copy in which clockwise polygons (negative signed area, y up) have their vertex order
        reversed; the others are unchanged.
    """
    c = np.ascontiguousarray(corners, dtype=np.float64)
    flip = _signed_areas(c) < 0
    c[flip] = c[flip, ::-1]
    return c


def areas(corners) -> np.ndarray:
    """Shoelace areas of ``(N, K, 2)`` polygons (absolute).

    Parameters
    ----------
    corners : (N, K, 2) ndarray
        Simple polygons, either vertex order.

    Returns
    -------
    (N,) float ndarray
        Areas in squared units of the coordinates (mm² on the table plane).
    """
    return np.abs(_signed_areas(np.asarray(corners, dtype=np.float64)))


def _signed_areas(c: np.ndarray) -> np.ndarray:
    """Shoelace sums of ``(..., K, 2)`` polygons: positive counter-clockwise (y up)."""
    x, y = c[..., 0], c[..., 1]
    # each vertex's successor by concatenation: np.roll costs ten times as much on a view's few polygons
    xn = np.concatenate([x[..., 1:], x[..., :1]], axis=-1)
    yn = np.concatenate([y[..., 1:], y[..., :1]], axis=-1)
    return 0.5 * np.sum(x * yn - xn * y, axis=-1)


def bboxes(corners) -> np.ndarray:
    """``(N, 4)`` boxes ``xmin, ymin, xmax, ymax``.

    Parameters
    ----------
    corners : (N, K, 2) ndarray
        Polygons.

    Returns
    -------
    (N, 4) ndarray
        Axis-aligned bounding box of each polygon, ``xmin, ymin, xmax, ymax``.
    """
    return np.concatenate([corners.min(axis=1), corners.max(axis=1)], axis=1)


def pairwise_iou(A, B=None, A_area=None, B_area=None, A_box=None, B_box=None):
    """Sparse IoU of convex CCW polygons.

    Parameters
    ----------
    A : (N, K, 2) ndarray
        Convex polygons, counter-clockwise (:func:`orient_ccw`).
    B : (M, K, 2) ndarray, optional
        Second set; when omitted, pairs ``i < j`` within ``A`` are returned.
    A_area, B_area, A_box, B_box : ndarray, optional
        Precomputed areas ``(N,)``, ``(M,)`` and boxes ``(N, 4)``, ``(M, 4)`` (:func:`quad_stats`).

    Returns
    -------
    i, j : (P,) int ndarray
        Indices into A and B of the pairs with positive intersection.
    iou : (P,) float ndarray
        Intersection over union of each pair, the overlap measure of the MVVS paper's polygon
        matching (Sect. "Polygon matching").

    Notes
    -----
    Pairs whose bounding boxes do not overlap are skipped before clipping; the output buffers grow
    fourfold until every pair fits.
    """
    same = B is None
    A = np.ascontiguousarray(A, dtype=np.float64)
    B = A if same else np.ascontiguousarray(B, dtype=np.float64)
    Aa = areas(A) if A_area is None else A_area
    Ab = bboxes(A) if A_box is None else A_box
    Ba = Aa if same else (areas(B) if B_area is None else B_area)
    Bb = Ab if same else (bboxes(B) if B_box is None else B_box)
    cap = max(64, 8 * (len(A) + len(B)))
    while True:
        oi = np.empty(cap, np.int64)
        oj = np.empty(cap, np.int64)
        ov = np.empty(cap, np.float64)
        n = _pairs(A, Ab, Aa, B, Bb, Ba, same, oi, oj, ov)
        if n >= 0:
            return oi[:n], oj[:n], ov[:n]
        cap *= 4


@njit(cache=True)
def quad_stats(P):
    """Areas ``(N,)`` and boxes ``(N, 4)`` of ``(N, K, 2)`` polygons in one pass.

    Parameters
    ----------
    P : (N, K, 2) float ndarray
        Polygons.

    Returns
    -------
    area : (N,) float ndarray
        Absolute shoelace areas, as :func:`areas`.
    box : (N, 4) float ndarray
        ``xmin, ymin, xmax, ymax``, as :func:`bboxes`.
    """
    n, k = P.shape[0], P.shape[1]
    area = np.empty(n)
    box = np.empty((n, 4))
    for i in range(n):
        s = 0.0
        x0 = P[i, 0, 0]
        y0 = P[i, 0, 1]
        x1 = x0
        y1 = y0
        for a in range(k):
            b = (a + 1) % k
            s += P[i, a, 0] * P[i, b, 1] - P[i, b, 0] * P[i, a, 1]
            x0 = min(x0, P[i, a, 0])
            x1 = max(x1, P[i, a, 0])
            y0 = min(y0, P[i, a, 1])
            y1 = max(y1, P[i, a, 1])
        area[i] = abs(0.5 * s)
        box[i, 0] = x0
        box[i, 1] = y0
        box[i, 2] = x1
        box[i, 3] = y1
    return area, box
