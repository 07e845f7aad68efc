"""Step 2 of the RPMM detector: pooling shaft sub-part scores along line segments (Algorithm 1).

Line segments run between every ordered pair of cells ``(b1, b2)`` of the border stripe ``L_b``
(``|W| = |L_b|^2``), rasterised (Bresenham) from the tool's entry point ``b1``. For every prefix of
``q >= N`` cells, i.e. a shaft entering at ``b1`` and ending at the q-th cell, ``N`` sub-part scores
of the segment's shaft type are pooled; the best pooled score of each type at each ending cell goes
to ``Y[j]`` and its entry point to ``X[j]``.

Pooling rules (sec. 5.4.2), over the scores ``s_1..s_q`` of the prefix, each divided by ``N`` as in
Eq. 4 (``mean`` divides by ``q``):

* ``partNbest`` (the paper's choice, Algorithm 1): the prefix is split into ``M = N / N*``
  subsegments with equal numbers of sub-parts (boundaries ``floor(m q / M)``) and the ``N*`` best
  scores of each are summed;
* ``Nbest``: the ``N`` best of the prefix;
* ``mean``: the mean of the prefix;
* ``Nmedian``: the ``N`` middle values of the sorted prefix (from index ``(q - N) // 2``);
* ``Nrandom``: ``N`` distinct positions of the prefix drawn at random (seeded).

Reuse of shorter prefixes (the paper's "auxiliary array of sorted scores in each subsegment"):
along one segment the pooled score of every prefix comes from the previous prefix's state. The
subsegment boundaries ``floor(m q / M)`` only move right as the prefix grows, so each subsegment
is a queue whose cells enter at its end and leave at its start; it is kept as a two-stack queue (a
back holding its best ``N*`` values, a front holding suffix sums of its best 1..N* values, rebuilt
from the back when the front runs empty), and the best ``N*`` of the subsegment is the best split
between front and back. Amortised O(N*) per cell, no rescans, no data-dependent branches. ``Nbest``
is the case of one subsegment that never loses a cell.

The shaft type of a segment is the component whose orientation is nearest to the segment's angle,
measured from the shaft ending towards the entry point (``atan2(dy, dx)``, image axes, y down: the
LAPA convention); with ``max_angle_deg`` set (learned models) a segment farther than that from every
component is not pooled. Why, and what made pooling fast: ``docs/design/pose-learning.md``.
"""

from __future__ import annotations

import cv2
import numpy as np
from numba import njit, prange

from surgvision.errors import InputError
from surgvision.io.fields import check_keys

RULES = ("partNbest", "Nbest", "mean", "Nmedian", "Nrandom")
# entry-point ranges pooled in parallel; fixed, so results do not depend on the thread count
N_CHUNKS = 8


def check_pooling(cfg, source=None) -> dict:
    """Validate pooling settings ``{"rule", "n_best", "n_star"[, "max_angle_deg"]}`` (paper:
    partNbest, 6, 3; see :func:`pool_shafts` for ``max_angle_deg``).

    Parameters
    ----------
    cfg : dict
        ``rule`` one of :data:`RULES`; ``n_best`` (``N``) and ``n_star`` (``N*``) integers in 1..1000, ``N``
        a multiple of ``N*`` for partNbest; ``max_angle_deg`` optional, None or degrees in ``(0, 180]``.
    source : str or Path, optional
        The file named in the error.

    Returns
    -------
    dict
        ``cfg`` itself.

    Raises
    ------
    InputError
        For a setting that breaks these rules.
    """
    if not isinstance(cfg, dict):
        raise InputError("expected {rule, n_best, n_star}", source, "pooling")
    check_keys(cfg, ("rule", "n_best", "n_star", "max_angle_deg"), source, "pooling")
    rule, n, ns = cfg.get("rule"), cfg.get("n_best"), cfg.get("n_star")
    if rule not in RULES:
        raise InputError(f"unknown pooling rule {rule!r}; one of {', '.join(RULES)}", source, "pooling.rule")
    for key, v in (("n_best", n), ("n_star", ns)):
        if not isinstance(v, int) or isinstance(v, bool) or not 1 <= v <= 1000:
            raise InputError(f"must be an integer in [1, 1000], got {v!r}", source, f"pooling.{key}")
    if rule == "partNbest" and n % ns:
        raise InputError(f"n_best ({n}) must be a multiple of n_star ({ns})", source, "pooling")
    m = cfg.get("max_angle_deg")
    if m is not None and (not isinstance(m, (int, float)) or isinstance(m, bool) or not 0 < m <= 180):
        raise InputError(f"must be null or a number of degrees in (0, 180], got {m!r}", source,
                         "pooling.max_angle_deg")
    return cfg


def border_stripe(shape, width: int = 1, kind: str = "rect", fov=None) -> np.ndarray:
    """Cells ``(y, x)`` of the border stripe of an ``H x W`` score table.

    Parameters
    ----------
    shape : (int, int)
        ``(H, W)`` of the table.
    width : int
        Stripe width in cells.
    kind : {"rect", "circle"}
        The table's outer rectangle, or the ring of the largest centred circle (a round
        laparoscope field of view).
    fov : (H, W) bool ndarray, optional
        The actual field of view (e.g. inside a black laparoscope frame): the stripe is the inner
        rim of this mask, ``width`` cells wide. Overrides ``kind``.

    Returns
    -------
    (K, 2) int64 ndarray
        The stripe cells ``L_b`` in row-major order.

    Raises
    ------
    InputError
        For ``width < 1``, an unknown ``kind`` or a ``fov`` mask of another shape.
    """
    H, W = int(shape[0]), int(shape[1])
    if width < 1:
        raise InputError(f"stripe width must be >= 1, got {width}", field="width")
    if fov is not None:
        m = np.asarray(fov, bool)
        if m.shape != (H, W):
            raise InputError(f"field-of-view mask is {m.shape}, tables are {(H, W)}", field="fov")
    elif kind == "rect":
        m = np.ones((H, W), bool)
    elif kind == "circle":
        yy, xx = np.mgrid[:H, :W]
        r = min(H, W) / 2.0
        m = (yy + 0.5 - H / 2) ** 2 + (xx + 0.5 - W / 2) ** 2 <= r * r
    else:
        raise InputError(f"kind must be 'rect' or 'circle', got {kind!r}", field="kind")
    padded = np.pad(m, 1).astype(np.uint8)
    inner = cv2.erode(padded, np.ones((3, 3), np.uint8), iterations=width)[1:-1, 1:-1].astype(bool)
    return np.argwhere(m & ~inner).astype(np.int64)


@njit(cache=True)
def raster_line(y0, x0, y1, x1):
    """Cells of the Bresenham line from ``(y0, x0)`` to ``(y1, x1)``, both included, in order.

    Parameters
    ----------
    y0, x0 : int
        The first cell.
    y1, x1 : int
        The last cell.

    Returns
    -------
    (max(|dy|, |dx|) + 1, 2) int64 ndarray
        Cells ``(y, x)``, the ones the pooling kernels visit.
    """
    out = np.empty((max(abs(x1 - x0), abs(y1 - y0)) + 1, 2), np.int64)
    _raster_into(y0, x0, y1, x1, out)
    return out


@njit(cache=True)
def _raster_into(y0, x0, y1, x1, out):
    """:func:`raster_line` into ``out``; returns the number of cells."""
    dy = abs(y1 - y0)
    dx = abs(x1 - x0)
    n = max(dx, dy) + 1
    sy = 1 if y1 >= y0 else -1
    sx = 1 if x1 >= x0 else -1
    err = dx - dy
    y, x = y0, x0
    for k in range(n):
        out[k, 0] = y
        out[k, 1] = x
        err, y, x = _step(err, y, x, dy, dx, sy, sx)
    return n


NEG = -np.inf


@njit(cache=True, inline="always")
def _segment(stripe, seg_type, a, b):
    """Shaft type ``j`` of the segment entering at stripe cell ``a`` towards ``b`` (-1: not
    pooled) and its Bresenham set-up ``(L, dy, dx, sy, sx)``, as :func:`raster_line` draws it."""
    K = stripe.shape[0]
    j = seg_type[a * (K - 1) + (b if b < a else b - 1)] if a != b else -1
    dy = abs(stripe[b, 0] - stripe[a, 0])
    dx = abs(stripe[b, 1] - stripe[a, 1])
    sy = 1 if stripe[b, 0] >= stripe[a, 0] else -1
    sx = 1 if stripe[b, 1] >= stripe[a, 1] else -1
    return j, max(dx, dy) + 1, dy, dx, sy, sx


@njit(cache=True, inline="always")
def _step(err, y, x, dy, dx, sy, sx):
    """One Bresenham step: the next ``(err, y, x)``."""
    e2 = 2 * err
    if e2 > -dy:
        err -= dy
        x += sx
    if e2 < dx:
        err += dx
        y += sy
    return err, y, x


@njit(cache=True, inline="always")
def _insert(buf, off, k, v):
    """Insert ``v`` into the descending top-k ``buf[off:off + k]`` (``-inf`` = empty slot).

    Branch-free (min/max only): the scores are noise-like, so an insertion test mispredicts often."""
    for t in range(k - 1, 0, -1):
        buf[off + t] = max(buf[off + t], min(buf[off + t - 1], v))
    buf[off] = max(buf[off], v)


@njit(cache=True)
def _range_63(tables, stripe, seg_type, entries, a0, a1, Y, E):
    """partNbest with the paper's N = 6, N* = 3 (two subsegments), its state in scalars.

    Subsegment 0 of the prefix ``s[:q]`` is ``[0, q // 2)``: a growing prefix, top 3 in
    ``p0 >= p1 >= p2``. Subsegment 1 is ``[q // 2, q)``: both ends only move right, so it is kept as
    a two-stack queue: a back ``[mid, q)`` with its top 3 in ``c0..c2`` and a front ``[lo, mid)``
    whose suffix sums of the 1, 2, 3 best (``f1..f3``) were computed when the back last became the
    front. The best 3 of front and back is the best split ``max(f3, f2 + c0, f1 + c0 + c1,
    c0 + c1 + c2)``. Each cell is inserted at most three times per segment; nothing is rescanned.
    Kept apart from :func:`_range_topk` because its scalars stay in registers (the paper's setting is
    the common case; timings in ``docs/design/pose-learning.md``)."""
    K = stripe.shape[0]
    _, H, W = tables.shape
    max_len = max(H, W) + 1
    sc = np.empty(max_len)
    f1 = np.empty(max_len)
    f2 = np.empty(max_len)
    f3 = np.empty(max_len)
    for ai in range(a0, a1):
        a = entries[ai]
        y0, x0 = stripe[a, 0], stripe[a, 1]
        for b in range(K):
            j, L, dy, dx, sy, sx = _segment(stripe, seg_type, a, b)
            if j < 0 or L < 6:
                continue
            err = dx - dy
            y, x = y0, x0
            p0 = p1 = p2 = NEG
            c0 = c1 = c2 = NEG
            lo = mid = 0
            Tj = tables[j]
            Yj = Y[j]
            Ej = E[j]
            for q in range(1, L + 1):
                v = Tj[y, x]
                sc[q - 1] = v
                c2 = max(c2, min(c1, v))
                c1 = max(c1, min(c0, v))
                c0 = max(c0, v)
                if q % 2 == 0:  # the boundary q // 2 moves: cell lo leaves subsegment 1 for 0
                    w = sc[lo]
                    lo += 1
                    p2 = max(p2, min(p1, w))
                    p1 = max(p1, min(p0, w))
                    p0 = max(p0, w)
                    if lo >= mid:  # front exhausted: the back becomes the front
                        r0 = r1 = r2 = NEG
                        for i in range(q - 1, lo - 1, -1):
                            u = sc[i]
                            r2 = max(r2, min(r1, u))
                            r1 = max(r1, min(r0, u))
                            r0 = max(r0, u)
                            f1[i] = r0
                            f2[i] = r0 + r1
                            f3[i] = (r0 + r1) + r2
                        mid = q
                        c0 = c1 = c2 = NEG
                if q >= 6:
                    if lo < mid:
                        d2 = c0 + c1
                        best = max(max(f3[lo], f2[lo] + c0), max(f1[lo] + d2, d2 + c2))
                    else:
                        best = (c0 + c1) + c2
                    tot = (((p0 + p1) + p2) + best) / 6
                    if tot > Yj[y, x]:
                        Yj[y, x] = tot
                        Ej[y, x] = a
                err, y, x = _step(err, y, x, dy, dx, sy, sx)


@njit(cache=True)
def _range_topk(tables, stripe, seg_type, entries, a0, a1, N, n_star, rule, Y, E):
    """partNbest (any N, N*), Nbest (M = 1, k = N) and mean: the scheme of :func:`_range_63`
    with M subsegments in arrays. Subsegment m is ``[floor(m q / M), floor((m + 1) q / M))``;
    as q grows each interior boundary moves right by 0 or 1 (its remainder ``m q mod M`` says
    when), so every subsegment is a queue with a back (top k) and a front (suffix sums ``suf``)."""
    K = stripe.shape[0]
    _, H, W = tables.shape
    max_len = max(H, W) + 1
    sc = np.empty(max_len)
    M = N // n_star if rule == 0 else 1
    k = n_star if rule == 0 else N
    # suf[i, t]: sum of the t best of sc[i:mid] (-inf where fewer); row max_len is an empty front
    suf = np.empty((max_len + 1, k + 1))
    suf[:, 0] = 0.0
    suf[max_len, 1:] = NEG
    run = np.empty(k)
    back = np.empty(M * k)
    lo = np.empty(M, np.int64)
    mid = np.empty(M, np.int64)
    hi = np.empty(M, np.int64)
    rem = np.empty(M, np.int64)
    for ai in range(a0, a1):
        a = entries[ai]
        y0, x0 = stripe[a, 0], stripe[a, 1]
        for b in range(K):
            j, L, dy, dx, sy, sx = _segment(stripe, seg_type, a, b)
            if j < 0 or L < N:
                continue
            err = dx - dy
            y, x = y0, x0
            lo[:] = 0
            mid[:] = 0
            hi[:] = 0
            rem[:] = 0
            back[:] = NEG
            running = 0.0
            for q in range(1, L + 1):
                v = tables[j, y, x]
                sc[q - 1] = v
                if rule == 2:
                    running += v
                else:
                    _insert(back, (M - 1) * k, k, v)
                    hi[M - 1] = q
                    for m in range(M - 1, 0, -1):
                        rem[m] += m
                        if rem[m] < M:
                            continue
                        rem[m] -= M
                        e = lo[m]
                        lo[m] = e + 1
                        if lo[m] >= mid[m] and lo[m] < hi[m]:
                            run[:] = NEG
                            for i in range(hi[m] - 1, lo[m] - 1, -1):
                                _insert(run, 0, k, sc[i])
                                acc = 0.0
                                for t in range(k):
                                    acc += run[t]
                                    suf[i, t + 1] = acc
                            mid[m] = hi[m]
                            back[m * k:(m + 1) * k] = NEG
                        _insert(back, (m - 1) * k, k, sc[e])
                        hi[m - 1] = e + 1
                if q >= N:
                    if rule == 2:
                        tot = running / q
                    else:
                        tot = 0.0
                        for m in range(M):
                            r = lo[m] if lo[m] < mid[m] else max_len
                            best = suf[r, k]
                            acc = 0.0
                            for t in range(1, k + 1):
                                acc += back[m * k + t - 1]
                                best = max(best, suf[r, k - t] + acc)
                            tot += best
                        tot = tot / N
                    if tot > Y[j, y, x]:
                        Y[j, y, x] = tot
                        E[j, y, x] = a
                err, y, x = _step(err, y, x, dy, dx, sy, sx)


@njit(cache=True)
def _range_sorted(tables, stripe, seg_type, entries, a0, a1, N, rule, Y, E):
    """Nmedian and Nrandom, recomputed per prefix (diagnostic rules of sec. 5.4.2 only)."""
    K = stripe.shape[0]
    _, H, W = tables.shape
    cells = np.empty((max(H, W) + 1, 2), np.int64)
    sc = np.empty(max(H, W) + 1)
    for ai in range(a0, a1):
        a = entries[ai]
        for b in range(K):
            if a == b:
                continue
            j = seg_type[a * (K - 1) + (b if b < a else b - 1)]
            if j < 0:
                continue
            L = _raster_into(stripe[a, 0], stripe[a, 1], stripe[b, 0], stripe[b, 1], cells)
            for t in range(L):
                sc[t] = tables[j, cells[t, 0], cells[t, 1]]
            for q in range(N, L + 1):
                if rule == 3:
                    srt = np.sort(sc[:q])
                    lo = (q - N) // 2
                    tot = srt[lo:lo + N].sum() / N
                else:
                    idx = np.random.permutation(q)[:N]
                    tot = 0.0
                    for t in idx:
                        tot += sc[t]
                    tot = tot / N
                y, x = cells[q - 1, 0], cells[q - 1, 1]
                if tot > Y[j, y, x]:
                    Y[j, y, x] = tot
                    E[j, y, x] = a


@njit(cache=True)
def _pool_range(tables, stripe, seg_type, entries, a0, a1, N, n_star, rule, Y, E):
    """Segments entering at stripe cells ``entries[a0:a1]``, in order; strict ``>`` keeps the first.
    ``E`` receives the index of the entry cell in the stripe."""
    if rule == 0 and N == 6 and n_star == 3:
        _range_63(tables, stripe, seg_type, entries, a0, a1, Y, E)
    elif rule <= 2:
        _range_topk(tables, stripe, seg_type, entries, a0, a1, N, n_star, rule, Y, E)
    else:
        _range_sorted(tables, stripe, seg_type, entries, a0, a1, N, rule, Y, E)


@njit(cache=True)
def _pool_sequential(tables, stripe, seg_type, entries, N, n_star, rule, seed, Y, E):
    np.random.seed(seed)  # Nrandom: one stream, one thread, reproducible
    _pool_range(tables, stripe, seg_type, entries, 0, entries.shape[0], N, n_star, rule, Y, E)


@njit(cache=True, parallel=True)
def _pool_parallel(tables, stripe, seg_type, entries, N, n_star, rule, n_chunks, Y, E):
    """Entry points split into ``n_chunks`` ranges pooled in parallel into private tables, then
    merged in range order with strict ``>``: the result equals the sequential one exactly."""
    K = entries.shape[0]
    nS, H, W = tables.shape
    Yp = np.full((n_chunks, nS, H, W), -np.inf)
    Ep = np.full((n_chunks, nS, H, W), -1, np.int64)
    for c in prange(n_chunks):
        _pool_range(tables, stripe, seg_type, entries, (K * c) // n_chunks, (K * (c + 1)) // n_chunks, N, n_star,
                    rule, Yp[c], Ep[c])
    for c in range(n_chunks):
        for j in range(nS):
            for y in range(H):
                for x in range(W):
                    if Yp[c, j, y, x] > Y[j, y, x]:
                        Y[j, y, x] = Yp[c, j, y, x]
                        E[j, y, x] = Ep[c, j, y, x]


@njit(cache=True)
def _segment_types(st, angles, max_angle):
    K = st.shape[0]
    out = np.empty(K * (K - 1), np.int64)
    p = 0
    for a in range(K):
        for b in range(K):
            if a == b:
                continue
            ang = np.arctan2(st[a, 0] - st[b, 0], st[a, 1] - st[b, 1])  # b1 - b2: ending -> entry
            best, best_j = 10.0, 0
            for j in range(angles.shape[0]):
                d = abs((ang - angles[j] + np.pi) % (2 * np.pi) - np.pi)
                if d < best - 1e-12:
                    best, best_j = d, j
            out[p] = best_j if best <= max_angle else -1
            p += 1
    return out


_TYPES_CACHE: dict = {}
_TYPES_CACHE_SIZE = 64  # a video's frames share their levels' stripes: a few dozen entries suffice


def segment_types(stripe, angles, max_angle: float | None = None) -> np.ndarray:
    """Shaft type of every ordered pair ``(b1, b2)``, ``b1 != b2``, in :func:`pool_shafts` order:
    the component whose angle is nearest (circularly) to that of ``b1 - b2`` (ending -> entry);
    ``-1`` (not pooled) where even the nearest is more than ``max_angle`` (rad) away (Algorithm 1,
    line 2).

    Cached by stripe, angles and limit (read-only result, the last 64 kept): consecutive frames of
    one video have the same level shapes, so the types are computed once per level shape.

    Parameters
    ----------
    stripe : (K, 2) array_like
        Border-stripe cells ``(y, x)``.
    angles : (n_S,) array_like
        Orientation (rad) of each shaft component, ending -> entry point.
    max_angle : float, optional
        Angular limit in radians; None: every pair takes its nearest type.

    Returns
    -------
    (K (K - 1),) int64 ndarray
        Read-only; entry ``a (K - 1) + (b if b < a else b - 1)`` is the type of the segment entering
        at stripe cell ``a`` and ending at ``b``.
    """
    st = np.ascontiguousarray(stripe, dtype=np.float64).reshape(-1, 2)
    ang = np.ascontiguousarray(angles, dtype=np.float64).reshape(-1)
    lim = np.inf if max_angle is None else float(max_angle)
    key = (st.tobytes(), ang.tobytes(), lim)
    out = _TYPES_CACHE.get(key)
    if out is None:
        out = _segment_types(st, ang, lim)
        out.flags.writeable = False
        if len(_TYPES_CACHE) >= _TYPES_CACHE_SIZE:
            _TYPES_CACHE.pop(next(iter(_TYPES_CACHE)))
        _TYPES_CACHE[key] = out
    return out


_ANGLES_CACHE: dict = {}


def pair_angles(stripe) -> np.ndarray:
    """Orientation (rad) of every ordered pair ``(b1, b2)`` of stripe cells, ``b1 - b2`` (ending ->
    entry), in :func:`segment_types` order; cached like the types (read-only result).

    Parameters
    ----------
    stripe : (K, 2) array_like
        Border-stripe cells ``(y, x)``.

    Returns
    -------
    (K (K - 1),) float64 ndarray
        ``atan2(dy, dx)`` of each segment's direction.
    """
    st = np.ascontiguousarray(stripe, dtype=np.float64).reshape(-1, 2)
    key = st.tobytes()
    out = _ANGLES_CACHE.get(key)
    if out is None:
        d = st[:, None, :] - st[None, :, :]                  # (a, b): entry a minus far end b
        full = np.arctan2(d[..., 0], d[..., 1])
        out = full[~np.eye(len(st), dtype=bool)]             # row-major without the diagonal
        out.flags.writeable = False
        if len(_ANGLES_CACHE) >= _TYPES_CACHE_SIZE:
            _ANGLES_CACHE.pop(next(iter(_ANGLES_CACHE)))
        _ANGLES_CACHE[key] = out
    return out


@njit(cache=True)
def _restrict(types, pair_ang, entries, ok_type, angle, half, n):
    """:func:`restrict_types` on the rows of the entry cells (the others are never read); ``n``
    stripe cells."""
    out = types.copy()
    for ai in range(entries.shape[0]):
        a = entries[ai]
        for p in range(a * (n - 1), (a + 1) * (n - 1)):
            j = out[p]
            if j < 0:
                continue
            d = abs((pair_ang[p] - angle + np.pi) % (2 * np.pi) - np.pi)
            if not ok_type[j] or d > half:
                out[p] = -1
    return out


def restrict_types(types, stripe, allowed=None, direction=None, entries=None) -> np.ndarray:
    """The segment types of :func:`segment_types` with the segments a windowed search skips set to
    ``-1``: those of a shaft type not ``allowed``, and those whose orientation lies farther than
    ``half_width`` from ``angle`` (``direction = (angle, half_width)``, rad, ending -> entry).

    Parameters
    ----------
    types : (K (K - 1),) int ndarray
        :func:`segment_types` of ``stripe``.
    stripe : (K, 2) array_like
        Border-stripe cells ``(y, x)``.
    allowed : (n_S,) bool array_like, optional
        Shaft types that may be pooled; None: all.
    direction : (float, float), optional
        ``(angle, half_width)`` in radians; None: every orientation.
    entries : (k,) int array_like, optional
        Only the segments entering at these stripe cells are restricted (the others are left as
        they are: a search over these entries never reads them); None: all.

    Returns
    -------
    (K (K - 1),) int64 ndarray
        A new array; the segments kept have their type unchanged, so a restricted search pools
        exactly what the full search pools there.
    """
    st = np.ascontiguousarray(stripe, dtype=np.int64).reshape(-1, 2)
    t = np.ascontiguousarray(types, dtype=np.int64)
    n_types = int(t.max()) + 1 if t.size else 0
    ok = np.ones(max(n_types, 1), np.bool_) if allowed is None else np.asarray(allowed, np.bool_)
    if len(ok) < n_types:
        raise InputError(f"{len(ok)} allowed flags for {n_types} shaft types", field="allowed")
    angle, half = (0.0, 4.0) if direction is None else (float(direction[0]), float(direction[1]))
    ent = np.arange(len(st), dtype=np.int64) if entries is None else np.asarray(entries, np.int64)
    return _restrict(t, pair_angles(st), ent, ok, angle, half, len(st))


def pool_shafts(tables, stripe, angles, n_best: int = 6, n_star: int = 3, rule: str = "partNbest",
                seed: int = 0, max_angle: float | None = None, allowed=None, direction=None, parallel: bool = True,
                entries=None):
    """Algorithm 1: pooled shaft score tables ``Y`` and entry points ``X``.

    Parameters
    ----------
    tables : (n_S, H, W) array_like
        Shaft sub-part score tables ``I^j`` (Step 1 responses), one per shaft component.
    stripe : (K, 2) int array_like
        Border-stripe cells ``(y, x)`` (:func:`border_stripe`).
    angles : (n_S,) array_like
        Orientation (rad) of each shaft component, ending -> entry point.
    n_best, n_star : int
        ``N`` and ``N*`` (paper: 6 and 3); ``N`` must be a multiple of ``N*`` for ``partNbest``.
    rule : str
        One of :data:`RULES`.
    seed : int
        Seed of ``Nrandom``.
    max_angle : float, optional
        Segments whose orientation is farther than this (rad) from every component's are not
        pooled: a shaft type is learned from an angular interval (paper: 20 degrees) and says
        nothing about orientations outside it. None: every segment takes its nearest type.
    allowed, direction : optional
        Restrict the segments pooled to some shaft types and orientations (a tracker's window
        search, :func:`restrict_types`); a segment that is pooled is pooled as without them.
    parallel : bool
        Entry points on all threads, or on one (a restricted search; the same result).
    entries : (k,) int array_like, optional
        Only segments entering at these stripe cells (indices into ``stripe``, ascending) are
        pooled; None: all.

    Returns
    -------
    Y : (n_S, H, W) float64 ndarray
        Best pooled score of a shaft of type j ending at each cell (``-inf`` where none ends).
    X : (n_S, H, W, 2) int64 ndarray
        Entry point ``(y, x)`` of that shaft (-1 where none).

    Raises
    ------
    InputError
        For tables that are not 3-D, an unknown rule, ``N < 1``, ``N* < 1`` or (partNbest) ``N`` not a
        multiple of ``N*``, stripe cells outside the tables, or a number of angles other than
        ``n_S``.
    """
    T = np.ascontiguousarray(tables, dtype=np.float64)
    if T.ndim != 3:
        raise InputError(f"tables must be (n_S, H, W), got shape {T.shape}", field="tables")
    if rule not in RULES:
        raise InputError(f"unknown pooling rule {rule!r}; one of {', '.join(RULES)}", field="rule")
    if n_best < 1 or n_star < 1 or (rule == "partNbest" and n_best % n_star):
        raise InputError(f"need N >= 1, N* >= 1 and N a multiple of N* (got {n_best}, {n_star})", field="n_best")
    st = np.ascontiguousarray(stripe, dtype=np.int64).reshape(-1, 2)
    if len(st) and (st.min() < 0 or st[:, 0].max() >= T.shape[1] or st[:, 1].max() >= T.shape[2]):
        raise InputError("stripe cells outside the tables", field="stripe")
    ang = np.asarray(angles, float).reshape(-1)
    if len(ang) != T.shape[0]:
        raise InputError(f"{len(ang)} shaft angles for {T.shape[0]} tables", field="angles")
    Y = np.full(T.shape, -np.inf)
    E = np.full(T.shape, -1, np.int64)
    if len(st) >= 2:
        types = segment_types(st, ang, max_angle)
        ent = np.arange(len(st), dtype=np.int64) if entries is None else np.ascontiguousarray(entries, np.int64)
        if len(ent) and (ent.min() < 0 or ent.max() >= len(st)):
            raise InputError("entry cells outside the stripe", field="entries")
        if allowed is not None or direction is not None:
            types = restrict_types(types, st, allowed, direction, ent)
            # read-only like segment_types' cached arrays: numba compiles a kernel once per
            # writeable flag, and each parallel compile of the pooling costs seconds
            types.flags.writeable = False
        args = (T, st, types, ent, int(n_best), int(n_star), RULES.index(rule))
        if rule == "Nrandom" or not parallel:
            _pool_sequential(*args, int(seed), Y, E)
        else:
            _pool_parallel(*args, N_CHUNKS, Y, E)
    X = np.full(T.shape + (2,), -1, np.int64)
    found = E >= 0
    X[found] = st[E[found]]
    return Y, X
