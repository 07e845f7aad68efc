"""The compiled core of multi-view voting: union-find over polygons, candidate tables (Eq. 2 and
votes), the class-assignment loop (steps 1-4) and soft voting's evidence summed per candidate.
:mod:`surgvision.mapping.voting` wraps them."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def _find(parent, a):
    root = a
    while parent[root] != root:
        root = parent[root]
    while parent[a] != root:
        nxt = parent[a]
        parent[a] = root
        a = nxt
    return root


@njit(cache=True)
def union_edges(parent, ei, ej, iou, threshold):
    """Union-find merge of every edge with ``iou > threshold``; the smaller index becomes the root.

    The matching step (section "Polygon matching"): polygons with IoU strictly greater than the
    threshold are joined, transitively. Roots stay the smallest member of their component.

    Parameters
    ----------
    parent : (N,) int64 ndarray
        Union-find parent array, modified in place.
    ei, ej : (E,) int64 ndarray
        Polygon indices of each edge.
    iou : (E,) float64 ndarray
        IoU of each edge.
    threshold : float
        Matching threshold (paper: 0.3).
    """
    for e in range(ei.shape[0]):
        if iou[e] > threshold:
            ra = _find(parent, ei[e])
            rb = _find(parent, ej[e])
            if ra < rb:
                parent[rb] = ra
            elif rb < ra:
                parent[ra] = rb


@njit(cache=True)
def roots(parent, n):
    """Root of each of the first ``n`` elements.

    Parameters
    ----------
    parent : (M,) int64 ndarray
        Union-find parent array, ``M >= n``; paths are compressed in place.
    n : int
        Number of elements.

    Returns
    -------
    (n,) int64 ndarray
        The root (smallest member of its component) of each element.
    """
    out = np.empty(n, np.int64)
    for i in range(n):
        out[i] = _find(parent, i)
    return out


@njit(cache=True)
def candidate_tables(parent, n, ei, ej, ev, scores, class_ids, n_classes):
    """Components, Eq. 2 final polygons and vote tables in one pass.

    Parameters
    ----------
    parent : (M,) int64 ndarray
        Union-find parent array after :func:`union_edges`, ``M >= n``.
    n : int
        Number of polygons.
    ei, ej : (E,) int64 ndarray
        Polygon indices of every pair with positive overlap (each pair once).
    ev : (E,) float64 ndarray
        IoU of each pair; Eq. 2 sums it over the pairs inside one component.
    scores : (n,) float64 ndarray
        Detection score per polygon.
    class_ids : (n,) int64 ndarray
        Class (0-based) per polygon, in ``0 .. n_classes-1``.
    n_classes : int
        Number of classes.

    Returns
    -------
    comp : (n,) int64 ndarray
        Component (candidate) label per polygon, labels ordered by smallest member.
    final : (C,) int64 ndarray
        Polygon index per component (Eq. 2): max summed IoU with the other members, then max
        score, then lowest index.
    V : (C, n_classes) int64 ndarray
        Votes: number of member polygons of each class.
    S : (C, n_classes) float64 ndarray
        Summed detection scores of those votes.
    """
    root = roots(parent, n)
    label = np.full(n, -1, np.int64)
    C = 0
    for i in range(n):  # roots are the smallest member, so labels follow the smallest member
        if root[i] == i:
            label[i] = C
            C += 1
    comp = np.empty(n, np.int64)
    for i in range(n):
        comp[i] = label[root[i]]
    s = np.zeros(n)
    for e in range(ei.shape[0]):
        a, b = ei[e], ej[e]
        if comp[a] == comp[b]:
            s[a] += ev[e]
            s[b] += ev[e]
    final = np.full(C, -1, np.int64)
    V = np.zeros((C, n_classes), np.int64)
    S = np.zeros((C, n_classes))
    for i in range(n):
        c = comp[i]
        f = final[c]
        if f < 0 or s[i] > s[f] or (s[i] == s[f] and scores[i] > scores[f]):
            final[c] = i
        V[c, class_ids[i]] += 1
        S[c, class_ids[i]] += scores[i]
    return comp, final, V, S


@njit(cache=True)
def assign_core(V, S, assign_first):
    """The class-assignment loop of :func:`surgvision.mapping.voting.assign_classes`.

    Steps 1-4 and the conflict rule of section "Determination of the final instrument classes",
    with the tie order of the :mod:`surgvision.mapping.voting` module docstring.

    Parameters
    ----------
    V : (C, K) float64 ndarray
        Votes of each candidate for each class, C-contiguous.
    S : (C, K) float64 ndarray
        Summed detection scores of those votes, C-contiguous.
    assign_first : bool
        True: at one vote count, assign classes held there by one candidate alone before declaring
        a conflict; False: withhold every tied class first.

    Returns
    -------
    assignment : (C,) int64 ndarray
        Class per candidate, -1 where none.
    conflict : (K,) bool ndarray
        True for the classes withheld by the conflict rule.
    """
    C, K = V.shape
    assignment = np.full(C, -1, np.int64)
    conflict = np.zeros(K, np.bool_)
    eligible = np.ones(C, np.bool_)
    open_cls = np.ones(K, np.bool_)
    n_elig, n_open = C, K
    count = np.zeros(K, np.int64)
    while n_elig > 0 and n_open > 0:
        m = 0.0
        for c in range(C):
            if eligible[c]:
                for k in range(K):
                    if open_cls[k] and V[c, k] > m:
                        m = V[c, k]
        if m <= 0:
            break
        for k in range(K):
            count[k] = 0
            if open_cls[k]:
                for c in range(C):
                    if eligible[c] and V[c, k] == m:
                        count[k] += 1
        # lowest candidate at the maximum for a class it alone holds there; within that candidate the
        # higher score sum, then the lower class
        best_c, best_k = -1, -1
        for c in range(C):
            if eligible[c]:
                for k in range(K):
                    if open_cls[k] and V[c, k] == m and count[k] == 1:
                        if best_c < 0:
                            best_c, best_k = c, k
                        elif c == best_c and S[c, k] > S[c, best_k]:
                            best_k = k
                if best_c >= 0:
                    break
        clash = False
        if best_c < 0 or not assign_first:
            for k in range(K):
                if open_cls[k] and count[k] >= 2:
                    conflict[k] = True
                    open_cls[k] = False
                    n_open -= 1
                    clash = True
        if clash or best_c < 0:
            continue
        assignment[best_c] = best_k
        eligible[best_c] = False
        open_cls[best_k] = False
        n_elig -= 1
        n_open -= 1
    return assignment, conflict


@njit(cache=True)
def sum_rows_by_group(group, X, n_groups):
    """``out[g] = sum of X[i] over i with group[i] == g``, each group's rows added in index order.

    A candidate's evidence is the sum of its members' (soft voting, step 2).

    Parameters
    ----------
    group : (N,) int64 ndarray
        In ``0 .. n_groups-1`` (not checked: the voting's own candidate index).
    X : (N, K) float64 ndarray
    n_groups : int

    Returns
    -------
    (n_groups, K) float64 ndarray
    """
    out = np.zeros((n_groups, X.shape[1]))
    for i in range(X.shape[0]):
        g = group[i]
        for k in range(X.shape[1]):
            out[g, k] += X[i, k]
    return out
