"""Step 3 of the RPMM detector: dynamic programming over end-effector components, their linked
shaft components and anchors (paper sec. 4.1, Eq. 4-5).

For every end-effector location ``l`` (top-left cell of its window in the response grid) and
component ``i``::

    S(l, i) = E_i(l) + max_{a in A_i, j linked to i} [ Y_j(l + a) + b_ij ]

where ``E_i`` is the end-effector response, ``Y_j`` the pooled shaft table of component ``j``
(Step 2) and ``A_i`` the anchor offsets (cells from ``l`` to the shaft ending, in the shaft table's
grid). The best component per location is kept with the anchor and shaft component that gave it, so
that the detection can be backtracked to its shaft segment. Options whose shaft ending falls
outside the table or where no shaft of that type ends score ``-inf``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, prange

from surgvision.errors import InputError


@dataclass
class DPResult:
    """Best composition per end-effector location on one pyramid level (Eq. 5), with what gave it.

    Attributes
    ----------
    score : (H, W) float ndarray
        ``max_i S(l, i)`` at each window location ``l`` (top-left cell); ``-inf`` where no option
        exists.
    component : (H, W) int ndarray
        The best end-effector component ``i`` (-1 where the score is ``-inf``).
    anchor : (H, W) int ndarray
        Index of the anchor in ``A_i`` that gave the score (-1 likewise).
    shaft : (H, W) int ndarray
        The linked shaft component ``j`` that gave the score (-1 likewise); with the anchor it
        backtracks the detection to its shaft segment.
    """

    score: np.ndarray
    component: np.ndarray
    anchor: np.ndarray
    shaft: np.ndarray


@njit(cache=True, inline="always")
def _compose_row(y, E, valid_h, valid_w, Y, anchors, n_anchors, bias, links, n_links, best, comp, anc, sh):
    # one row in the (i, a, j) order of the exhaustive search, x innermost so that E[i, y, :] and
    # Y[j, y + dy, :] are read contiguously
    n_e = E.shape[0]
    hs, ws = Y.shape[1], Y.shape[2]
    for i in range(n_e):
        if y >= valid_h[i]:
            continue
        for a in range(n_anchors[i]):
            yy = y + anchors[i, a, 0]
            dx = anchors[i, a, 1]
            if yy < 0 or yy >= hs:
                continue
            x0 = max(0, -dx)
            x1 = min(valid_w[i], ws - dx)
            for t in range(n_links[i]):  # only the shaft components linked to i
                j = links[i, t]
                b = bias[i, j]
                for x in range(x0, x1):
                    v = E[i, y, x] + Y[j, yy, x + dx] + b
                    if v > best[y, x]:
                        best[y, x] = v
                        comp[y, x] = i
                        anc[y, x] = a
                        sh[y, x] = j


@njit(cache=True, parallel=True)
def _compose(E, valid_h, valid_w, Y, anchors, n_anchors, bias, links, n_links, best, comp, anc, sh):
    for y in prange(E.shape[1]):  # rows in parallel
        _compose_row(y, E, valid_h, valid_w, Y, anchors, n_anchors, bias, links, n_links, best, comp, anc, sh)


@njit(cache=True)
def _compose_serial(E, valid_h, valid_w, Y, anchors, n_anchors, bias, links, n_links, best, comp, anc, sh):
    # the same rows on one thread, for small grids (a tracker's window): there starting the threads
    # costs more than the work
    for y in range(E.shape[1]):
        _compose_row(y, E, valid_h, valid_w, Y, anchors, n_anchors, bias, links, n_links, best, comp, anc, sh)


def links_table(anchors, bias):
    """The model-constant inputs of :func:`compose`: padded anchors, their counts, the biases and
    the linked shaft components of each end-effector component. A detector computes them once per
    image, not once per level (``docs/design/pose-learning.md``).

    Parameters
    ----------
    anchors : list of (A_i, 2) int array_like
        Offsets ``(dy, dx)`` of each end-effector component's anchors.
    bias : (n_E, n_S) array_like
        Co-occurrence biases ``b_ES^ij`` (Eq. 2); ``-inf`` marks pairs that are not linked.

    Returns
    -------
    A : (n_E, A_max, 2) int64 ndarray
        The anchors, zero-padded to the longest set (at least one row).
    n_a : (n_E,) int64 ndarray
        Number of anchors of each component.
    B : (n_E, n_S) float64 ndarray
        The biases.
    links : (n_E, L_max) int64 ndarray
        The shaft components linked to each end-effector component (finite bias), zero-padded.
    n_l : (n_E,) int64 ndarray
        Number of linked shaft components of each component.
    """
    n_e = len(anchors)
    a_max = max((len(np.reshape(a, (-1, 2))) for a in anchors), default=0)
    A = np.zeros((n_e, max(a_max, 1), 2), np.int64)
    n_a = np.zeros(n_e, np.int64)
    for i, a in enumerate(anchors):
        a = np.asarray(a, np.int64).reshape(-1, 2)
        A[i, :len(a)] = a
        n_a[i] = len(a)
    B = np.asarray(bias, np.float64)
    linked = [np.flatnonzero(np.isfinite(B[i])) for i in range(n_e)]
    links = np.zeros((n_e, max([len(l) for l in linked] + [1])), np.int64)
    n_l = np.zeros(n_e, np.int64)
    for i, l in enumerate(linked):
        links[i, :len(l)] = l
        n_l[i] = len(l)
    return A, n_a, B, links, n_l


def compose(ee_responses, pooled, anchors, bias, table=None, parallel: bool = True) -> DPResult:
    """Solve Eq. 5 at one level.

    Parameters
    ----------
    ee_responses : list of (H_i, W_i) ndarray, or one (n_E, H, W) ndarray
        End-effector responses ``E_i`` (sizes differ with the template size; the result grid is
        the largest). A stacked array (one template size) is used without copying.
    pooled : (n_S, Hs, Ws) ndarray
        Pooled shaft tables ``Y_j``.
    anchors : list of (A_i, 2) int ndarray
        Offsets ``(dy, dx)`` of each component's anchors.
    bias : (n_E, n_S) ndarray
        Co-occurrence biases ``b_ij``; ``-inf`` marks pairs that are not linked.
    table : tuple, optional
        :func:`links_table` of ``anchors`` and ``bias``, when already computed.
    parallel : bool
        Rows on all threads (a whole level), or on one (a small window; the same result).

    Returns
    -------
    DPResult
        The best score ``S(l, i)`` per window location with the component, anchor and shaft
        component that gave it.

    Raises
    ------
    InputError
        When the numbers of responses, anchor sets and bias rows and columns do not agree.
    """
    n_e = len(ee_responses)
    if len(anchors) != n_e or np.shape(bias) != (n_e, len(pooled)):
        raise InputError(f"{n_e} components but {len(anchors)} anchor sets and bias {np.shape(bias)}", field="model")
    if isinstance(ee_responses, np.ndarray) and ee_responses.ndim == 3:
        E = ee_responses  # one template size: already stacked, no copy
        H, W = E.shape[1:]
        vh = np.full(n_e, H, np.int64)
        vw = np.full(n_e, W, np.int64)
    else:
        H = max(r.shape[0] for r in ee_responses) if n_e else 0
        W = max(r.shape[1] for r in ee_responses) if n_e else 0
        E = np.full((n_e, H, W), -np.inf, np.result_type(*[np.asarray(r).dtype for r in ee_responses]))
        vh = np.zeros(n_e, np.int64)
        vw = np.zeros(n_e, np.int64)
        for i, r in enumerate(ee_responses):
            E[i, :r.shape[0], :r.shape[1]] = r
            vh[i], vw[i] = r.shape
    best = np.full((H, W), -np.inf)
    comp = np.full((H, W), -1, np.int64)
    anc = np.full((H, W), -1, np.int64)
    sh = np.full((H, W), -1, np.int64)
    Y = np.ascontiguousarray(pooled, dtype=np.float64)
    if Y.ndim != 3:
        Y = np.zeros((0, 1, 1))
    A, n_a, B, links, n_l = links_table(anchors, bias) if table is None else table
    (_compose if parallel else _compose_serial)(E, vh, vw, Y, A, n_a, B, links, n_l, best, comp, anc, sh)
    return DPResult(best, comp, anc, sh)
