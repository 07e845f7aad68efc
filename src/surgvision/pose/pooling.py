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
along one segment every subsegment keeps its ``N*`` best scores and their positions; growing the
prefix by one cell moves each boundary by at most one cell, so a score enters (inserted) or leaves
(a rescan of that subsegment only if the leaving score was kept). ``Nbest`` keeps the ``N`` best of
the growing prefix.

The shaft type of a segment is the component whose orientation is nearest to the segment's angle,
measured from the shaft ending towards the entry point (``atan2(dy, dx)``, image axes, y down: the
LAPA convention).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from surgvision.errors import InputError

RULES = ("partNbest", "Nbest", "mean", "Nmedian", "Nrandom")
# entry-point ranges pooled in parallel; fixed, so results do not depend on the thread count
N_CHUNKS = 8


def check_pooling(cfg, source=None) -> dict:
    """Validate pooling settings ``{"rule", "n_best", "n_star"[, "max_angle_deg"]}`` (paper:
    partNbest, 6, 3; see :func:`pool_shafts` for ``max_angle_deg``)."""
    if not isinstance(cfg, dict):
        raise InputError("expected {rule, n_best, n_star}", source, "pooling")
    rule, n, ns = cfg.get("rule"), cfg.get("n_best"), cfg.get("n_star")
    if rule not in RULES:
        raise InputError(f"unknown pooling rule {rule!r}; one of {', '.join(RULES)}", source, "pooling.rule")
    for key, v in (("n_best", n), ("n_star", ns)):
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise InputError(f"must be a positive integer, got {v!r}", source, f"pooling.{key}")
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
    width : int
        Stripe width in cells.
    kind : {"rect", "circle"}
        The table's outer rectangle, or the ring of the largest centred circle (a round
        laparoscope field of view).
    fov : (H, W) bool ndarray, optional
        The actual field of view (e.g. inside a black laparoscope frame): the stripe is the inner
        rim of this mask, ``width`` cells wide. Overrides ``kind``.
    """
    import cv2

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
    """Cells of the Bresenham line from ``(y0, x0)`` to ``(y1, x1)``, both included, in order."""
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
        e2 = 2 * err
        if e2 > -dy:
            err -= dy
            x += sx
        if e2 < dx:
            err += dx
            y += sy
    return n


@njit(cache=True)
def _insert_top_idx(vals, idxs, k, filled, v, i):
    """Insert (v, i) into the descending top-k buffers; returns the new fill."""
    if filled < k:
        t = filled
        filled += 1
    elif v > vals[k - 1]:
        t = k - 1
    else:
        return filled
    while t > 0 and vals[t - 1] < v:
        vals[t] = vals[t - 1]
        idxs[t] = idxs[t - 1]
        t -= 1
    vals[t] = v
    idxs[t] = i
    return filled


@njit(cache=True)
def _refill(s, lo, hi, vals, idxs, k):
    filled = 0
    for t in range(lo, hi):
        filled = _insert_top_idx(vals, idxs, k, filled, s[t], t)
    return filled


@njit(cache=True)
def _pool_prefixes_work(s, L, N, n_star, rule, out, topv, topi, cnt, bnd, rem, grow, grow_i):
    """Pooled score of every prefix ``s[:q]``, ``q = N .. L``, into ``out[q - N]``.

    partNbest keeps, for each of the M subsegments, its best N* scores with their positions. As q
    grows by one the new cell enters the last subsegment and every interior boundary
    ``b_m = floor(m q / M)`` moves right by 0 or 1 (tracked by its remainder ``m q mod M``): the cell
    at the old boundary leaves subsegment m (rescanned only if it was kept there) and enters m - 1.
    Going through m downwards keeps every rescan range current. Nbest keeps the best N of the
    growing prefix; mean a running sum. ``bnd`` and ``rem`` are (M,) work arrays.
    """
    M = N // n_star
    k = n_star
    cnt[:] = 0
    bnd[:] = 0
    rem[:] = 0
    g_fill = 0
    running = 0.0
    for q in range(1, L + 1):
        v = s[q - 1]
        running += v
        if rule == 1:
            g_fill = _insert_top_idx(grow, grow_i, N, g_fill, v, q - 1)
        elif rule == 0:
            cnt[M - 1] = _insert_top_idx(topv[M - 1], topi[M - 1], k, cnt[M - 1], v, q - 1)
            for m in range(M - 1, 0, -1):
                rem[m] += m
                if rem[m] >= M:
                    rem[m] -= M
                    e = bnd[m]
                    bnd[m] = e + 1
                    cnt[m - 1] = _insert_top_idx(topv[m - 1], topi[m - 1], k, cnt[m - 1], s[e], e)
                    for t in range(cnt[m]):
                        if topi[m, t] == e:
                            end = bnd[m + 1] if m + 1 < M else q
                            cnt[m] = _refill(s, e + 1, end, topv[m], topi[m], k)
                            break
        if q < N:
            continue
        if rule == 0:
            tot = 0.0
            for m in range(M):
                for t in range(cnt[m]):
                    tot += topv[m, t]
            out[q - N] = tot / N
        elif rule == 1:
            tot = 0.0
            for t in range(g_fill):
                tot += grow[t]
            out[q - N] = tot / N
        elif rule == 2:
            out[q - N] = running / q
        elif rule == 3:
            srt = np.sort(s[:q])
            a = (q - N) // 2
            out[q - N] = srt[a:a + N].sum() / N
        else:
            idx = np.random.permutation(q)[:N]
            tot = 0.0
            for t in idx:
                tot += s[t]
            out[q - N] = tot / N


@njit(cache=True)
def _pool_range(tables, stripe, seg_type, a0, a1, N, n_star, rule, Y, X):
    """Segments entering at stripe cells ``a0 .. a1 - 1``, in order; strict ``>`` keeps the first."""
    K = stripe.shape[0]
    nS, H, W = tables.shape
    max_len = max(H, W) + 1
    cells = np.empty((max_len, 2), np.int64)
    sc = np.empty(max_len)
    Q = np.empty(max_len)
    M = N // n_star
    topv = np.empty((M, n_star))
    topi = np.empty((M, n_star), np.int64)
    cnt = np.empty(M, np.int64)
    lo = np.empty(M, np.int64)
    hi = np.empty(M, np.int64)
    grow = np.empty(max(N, 1))
    grow_i = np.empty(max(N, 1), np.int64)
    for a in range(a0, a1):
        for b in range(K):
            if a == b:
                continue
            j = seg_type[a * (K - 1) + (b if b < a else b - 1)]
            if j < 0:
                continue
            L = _raster_into(stripe[a, 0], stripe[a, 1], stripe[b, 0], stripe[b, 1], cells)
            if L < N:
                continue
            for t in range(L):
                sc[t] = tables[j, cells[t, 0], cells[t, 1]]
            _pool_prefixes_work(sc, L, N, n_star, rule, Q, topv, topi, cnt, lo, hi, grow, grow_i)
            for q in range(N, L + 1):
                y, x = cells[q - 1, 0], cells[q - 1, 1]
                if Q[q - N] > Y[j, y, x]:
                    Y[j, y, x] = Q[q - N]
                    X[j, y, x, 0] = stripe[a, 0]
                    X[j, y, x, 1] = stripe[a, 1]


@njit(cache=True)
def _pool_sequential(tables, stripe, seg_type, N, n_star, rule, seed, Y, X):
    np.random.seed(seed)  # Nrandom: one stream, one thread, reproducible
    _pool_range(tables, stripe, seg_type, 0, stripe.shape[0], N, n_star, rule, Y, X)


@njit(cache=True, parallel=True)
def _pool_parallel(tables, stripe, seg_type, N, n_star, rule, n_chunks, Y, X):
    """Entry points split into ``n_chunks`` ranges pooled in parallel into private tables, then
    merged in range order with strict ``>``: the result equals the sequential one exactly."""
    K = stripe.shape[0]
    nS, H, W = tables.shape
    Yp = np.full((n_chunks, nS, H, W), -np.inf)
    Xp = np.full((n_chunks, nS, H, W, 2), -1, np.int64)
    for c in prange(n_chunks):
        _pool_range(tables, stripe, seg_type, (K * c) // n_chunks, (K * (c + 1)) // n_chunks, N, n_star, rule,
                    Yp[c], Xp[c])
    for c in range(n_chunks):
        for j in range(nS):
            for y in range(H):
                for x in range(W):
                    if Yp[c, j, y, x] > Y[j, y, x]:
                        Y[j, y, x] = Yp[c, j, y, x]
                        X[j, y, x, 0] = Xp[c, j, y, x, 0]
                        X[j, y, x, 1] = Xp[c, j, y, x, 1]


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
    ``-1`` (not pooled) where even the nearest is more than ``max_angle`` (rad) away.

    Cached by stripe, angles and limit (read-only result): consecutive frames of one video have the
    same level shapes, and recomputing the types cost 7 % of a 640 x 480 frame."""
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


def pool_shafts(tables, stripe, angles, n_best: int = 6, n_star: int = 3, rule: str = "partNbest",
                seed: int = 0, max_angle: float | None = None):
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

    Returns
    -------
    Y : (n_S, H, W) float64 ndarray
        Best pooled score of a shaft of type j ending at each cell (``-inf`` where none ends).
    X : (n_S, H, W, 2) int64 ndarray
        Entry point ``(y, x)`` of that shaft (-1 where none).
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
    X = np.full(T.shape + (2,), -1, np.int64)
    if len(st) >= 2:
        types = segment_types(st, ang, max_angle)
        if rule == "Nrandom":
            _pool_sequential(T, st, types, int(n_best), int(n_star), RULES.index(rule), int(seed), Y, X)
        else:
            _pool_parallel(T, st, types, int(n_best), int(n_star), RULES.index(rule), N_CHUNKS, Y, X)
    return Y, X
