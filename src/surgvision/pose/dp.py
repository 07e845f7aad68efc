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

from surgvision.errors import InputError


@dataclass
class DPResult:
    """Best composition per end-effector location on one pyramid level.

    ``score`` is ``(H, W)``; ``component``, ``anchor`` and ``shaft`` are ``(H, W)`` int arrays
    (-1 where the score is ``-inf``).
    """

    score: np.ndarray
    component: np.ndarray
    anchor: np.ndarray
    shaft: np.ndarray


def _shifted(Y, dy, dx, H, W):
    """``Y[y + dy, x + dx]`` on an ``H x W`` grid, ``-inf`` outside ``Y``."""
    out = np.full((H, W), -np.inf)
    hy, hx = Y.shape
    y0, y1 = max(0, -dy), min(H, hy - dy)
    x0, x1 = max(0, -dx), min(W, hx - dx)
    if y0 < y1 and x0 < x1:
        out[y0:y1, x0:x1] = Y[y0 + dy:y1 + dy, x0 + dx:x1 + dx]
    return out


def compose(ee_responses, pooled, anchors, bias) -> DPResult:
    """Solve Eq. 5 at one level.

    Parameters
    ----------
    ee_responses : list of (H_i, W_i) ndarray
        End-effector responses ``E_i`` (sizes differ with the template size; the result grid is
        the largest).
    pooled : (n_S, Hs, Ws) ndarray
        Pooled shaft tables ``Y_j``.
    anchors : list of (A_i, 2) int ndarray
        Offsets ``(dy, dx)`` of each component's anchors.
    bias : (n_E, n_S) ndarray
        Co-occurrence biases ``b_ij``; ``-inf`` marks pairs that are not linked.
    """
    n_e = len(ee_responses)
    if len(anchors) != n_e or np.shape(bias) != (n_e, len(pooled)):
        raise InputError(f"{n_e} components but {len(anchors)} anchor sets and bias {np.shape(bias)}", field="model")
    H = max(r.shape[0] for r in ee_responses) if n_e else 0
    W = max(r.shape[1] for r in ee_responses) if n_e else 0
    best = np.full((H, W), -np.inf)
    comp = np.full((H, W), -1, np.int64)
    anc = np.full((H, W), -1, np.int64)
    sh = np.full((H, W), -1, np.int64)
    for i, E in enumerate(ee_responses):
        h, w = E.shape
        if h == 0 or w == 0:
            continue
        shaft_best = np.full((h, w), -np.inf)
        shaft_a = np.full((h, w), -1, np.int64)
        shaft_j = np.full((h, w), -1, np.int64)
        for j in np.flatnonzero(np.isfinite(bias[i])):
            for a, (dy, dx) in enumerate(np.asarray(anchors[i], np.int64).reshape(-1, 2)):
                cand = _shifted(pooled[j], int(dy), int(dx), h, w) + bias[i, j]
                better = cand > shaft_best
                shaft_best[better] = cand[better]
                shaft_a[better] = a
                shaft_j[better] = j
        total = E + shaft_best
        region = (slice(0, h), slice(0, w))
        better = total > best[region]
        best[region][better] = total[better]
        comp[region][better] = i
        anc[region][better] = shaft_a[better]
        sh[region][better] = shaft_j[better]
    return DPResult(best, comp, anc, sh)
