"""Convergence of the incremental map and the minimum number of viewpoints (MNVC).

The paper (section "Evaluation of the proposed multi-view voting scheme"): the method has converged
after n views when no additional view changes the classes of the final location map, with at least
three additional views without change, out of the 15 collected; MNVC is the smallest such n, which
therefore ranges from 1 to 12. When no n qualifies the capture has not converged and EMV is taken
from the last view.

A *class change* between the map after n views and after m > n views: the set of assigned classes
differs, or a class moved, i.e. the candidate holding it after m views does not contain the
candidate that held it after n views (candidates only grow by merging, so "contains" means "the same
instrument location, possibly with more polygons").
"""

from __future__ import annotations

from surgvision.errors import InputError


def same_classes(before: dict, after: dict) -> bool:
    """True when ``after`` keeps every class of ``before`` at the same location, and no other.

    No *class change* in the sense of the module docstring.

    Parameters
    ----------
    before, after : dict[int, frozenset of int]
        Class layouts (:meth:`~surgvision.mapping.voting.FinalMap.class_layout`) after n and after
        m > n views.

    Returns
    -------
    bool
        The same set of assigned classes, and each class's candidate in ``after`` contains its
        candidate in ``before``.
    """
    if before.keys() != after.keys():
        return False
    return all(before[k] <= after[k] for k in before)


def mnvc(layouts, min_extra: int = 3) -> int | None:
    """Minimum number of viewpoints for convergence (MNVC, Table 1).

    The reading of section "Evaluation of the proposed multi-view voting scheme" in the module
    docstring: the smallest n after which no later view changes the classes, with at least
    ``min_extra`` later views.

    Parameters
    ----------
    layouts : sequence of dict
        ``layouts[n-1]`` is the class layout (class id -> frozenset of polygon ids) after n views,
        e.g. :meth:`FinalMap.class_layout`.
    min_extra : int
        Views after n that must confirm it (paper: 3).

    Returns
    -------
    int or None
        MNVC (1-based), or None when not converged.

    Raises
    ------
    InputError
        ``min_extra`` is not a whole number >= 0.

    Examples
    --------
    Classes change at views 2 and 4, then stay for views 5..8: MNVC is 4.

    >>> a, b, c = {0: frozenset({0})}, {0: frozenset({0}), 1: frozenset({1})}, {1: frozenset({1})}
    >>> mnvc([a, b, b, c, c, c, c, c])
    4
    """
    if not isinstance(min_extra, int) or isinstance(min_extra, bool) or min_extra < 0:
        raise InputError(f"must be a whole number >= 0, got {min_extra!r}", field="min_extra")
    N = len(layouts)
    for n in range(1, N - min_extra + 1):
        ref = layouts[n - 1]
        if all(same_classes(ref, layouts[m - 1]) for m in range(n + 1, N + 1)):
            return n
    return None
