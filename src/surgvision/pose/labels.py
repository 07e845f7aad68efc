"""Mixture labels and window radii for learning (paper sec. 4.2 "Mixture labels", Fig. 3, sec. 5.2).

* Shaft type ``j``: the shaft direction binned in angular intervals (paper: 20 degrees).
* End-effector type ``i``: the end-effector keypoints binned in a coarse polar grid around the
  tool centre (paper: 10 degrees for the forceps tips, 45 degrees for the head); the tuple of bins
  is the articulation. An annotation without tips (LAPA) bins what it has: the direction of the
  jaws, opposite to the shaft, at the forceps resolution. With multiresolution on, examples whose
  radius falls below the canonical radius form types of their own (resolution 1).
* Only bins that occur in the data become types ("the number of components follows from the
  data"); a type with fewer than ``min_examples`` examples is merged into the nearest type of the
  same resolution (bin distance), or dropped when there is none, and both are said.
"""

from __future__ import annotations

from collections import Counter

import numpy as np

from surgvision.log import logger


def iir_smooth(values, groups=None, alpha: float = 0.1) -> np.ndarray:
    """The paper's IIR filter ``d(t) = alpha d(t) + (1 - alpha) d(t-1)`` along each sequence (sec. 5.2
    "Positive examples"; paper: ``alpha = 0.1``).

    ``d(t-1)`` is the filtered previous value; the first value of a group passes unchanged.
    ``groups`` (same length) restarts the filter where the group changes (a new track).

    Parameters
    ----------
    values : (n,) array_like
        Window radii ``d`` in sequence order.
    groups : (n,) sequence of hashable, optional
        Group of each value, e.g. ``(sequence, track)``; consecutive equal groups are one run. None:
        one run.
    alpha : float
        Weight of the new value.

    Returns
    -------
    (n,) float ndarray
        The filtered values.

    Examples
    --------
    >>> iir_smooth([10.0, 20.0, 20.0]).round(2).tolist()
    [10.0, 11.0, 11.9]
    """
    v = np.asarray(values, float)
    g = np.zeros(len(v), int) if groups is None else list(groups)
    out = v.copy()
    for t in range(1, len(v)):
        if g[t] == g[t - 1]:
            out[t] = alpha * v[t] + (1 - alpha) * out[t - 1]
    return out


def angle_bin(angle, width_deg: float) -> np.ndarray:
    """Index of the ``width_deg`` interval of ``[0, 360)`` that holds each angle (radians).

    Parameters
    ----------
    angle : float or array_like
        Angles in radians, any range (taken modulo 360 degrees).
    width_deg : float
        Bin width in degrees.

    Returns
    -------
    int ndarray
        Bin indices ``0 .. round(360 / width_deg) - 1``, the shape of ``angle``.
    """
    a = np.mod(np.degrees(np.asarray(angle, float)), 360.0)
    n = int(round(360.0 / width_deg))
    return np.minimum((a // width_deg).astype(int), n - 1)


def shaft_keys(angles, width_deg: float = 20.0) -> np.ndarray:
    """Shaft-type bin of each shaft direction: the image plane sliced into angular intervals (sec. 4.2
    "Mixture labels"; paper: 20 degrees).

    Parameters
    ----------
    angles : array_like
        Shaft directions in radians (image axes, centre -> entry point).
    width_deg : float
        Interval width in degrees.

    Returns
    -------
    int ndarray
        Bin index of each direction (:func:`angle_bin`).
    """
    return angle_bin(angles, width_deg)


def end_effector_key(center, angle, points: dict, forceps_deg: float = 10.0, head_deg: float = 45.0) -> tuple:
    """The polar-grid articulation key of one (augmented) example (sec. 4.2 "Mixture labels", Fig. 3).

    Tips are binned by their direction from the centre at ``forceps_deg``, the head at
    ``head_deg``; without tips, the jaw direction (``angle + pi``) at ``forceps_deg``.

    Parameters
    ----------
    center : (2,) array_like
        The tool centre ``(x, y)``.
    angle : float
        Shaft direction in radians (image axes, centre -> entry point), after augmentation.
    points : dict of str to (2,) array_like
        Labelled ``left_tip``, ``right_tip`` and ``head`` in the same frame as ``center``.
    forceps_deg, head_deg : float
        Polar-bin widths in degrees (paper: 10 and 45).

    Returns
    -------
    tuple of (str, int)
        ``("t", bin)`` per labelled tip (left first), or ``("j", bin)`` of the jaw direction when
        there is none, then ``("h", bin)`` when the head is labelled.
    """
    c = np.asarray(center, float)
    key = []
    for name in ("left_tip", "right_tip"):
        if name in points:
            d = np.asarray(points[name], float) - c
            key.append(("t", int(angle_bin(np.arctan2(d[1], d[0]), forceps_deg))))
    if not key:
        key.append(("j", int(angle_bin(angle + np.pi, forceps_deg))))
    if "head" in points:
        d = np.asarray(points["head"], float) - c
        key.append(("h", int(angle_bin(np.arctan2(d[1], d[0]), head_deg))))
    return tuple(key)


def _key_distance(a, b, n_bins) -> float:
    """Bin distance of two keys of the same layout (inf when layouts differ): circular for the
    element kinds ``n_bins`` gives a bin count, plain difference for the others."""
    if len(a) != len(b) or any(x[0] != y[0] for x, y in zip(a, b)):
        return np.inf
    total = 0.0
    for (kind, i), (_, j) in zip(a, b):
        d = abs(i - j)
        total += min(d, n_bins[kind] - d) if kind in n_bins else d
    return float(total)


def assign_types(keys, resolutions, min_examples: int = 5, n_bins=None, what: str = "end-effector"):
    """Map example keys to consecutive type indices, merging or dropping small types.

    Parameters
    ----------
    keys : list of hashable tuples
        Articulation key per example (:func:`end_effector_key`, or ``(bin,)`` for shafts).
    resolutions : list of int
        Resolution type per example; types never mix resolutions.
    min_examples : int
        Types with fewer examples are merged into their nearest type of the same resolution and key
        layout (smallest first, circular bin distance), or dropped when there is none; both are
        logged as warnings.
    n_bins : dict, optional
        Bins per key element kind (for circular distances), e.g. ``{"t": 36, "j": 36, "h": 8}``; a
        kind without an entry is compared by the plain bin difference.
    what : str
        The part named in the warnings.

    Returns
    -------
    labels : (n,) int ndarray
        Type per example, ``-1`` for dropped examples.
    types : list of (key, resolution)
        The kept types in index order (sorted by resolution, then key).
    """
    n_bins = n_bins or {}
    full = [(k, r) for k, r in zip(keys, resolutions)]
    size = Counter(full)
    target = {t: t for t in size}          # type -> the type it was merged into
    alive = set(size)
    n_merged = n_dropped = 0
    # the smallest type joins its nearest neighbour (same resolution and key layout), repeatedly,
    # until every type has min_examples; a small type with no neighbour is dropped
    while True:
        small = sorted((t for t in alive if size[t] < min_examples), key=lambda t: (size[t], t[1], t[0]))
        if not small:
            break
        t = small[0]
        cands = [(_key_distance(t[0], u[0], n_bins), -size[u], u[1], u[0], u) for u in alive if u != t and u[1] == t[1]]
        cands = [c for c in cands if np.isfinite(c[0])]
        alive.discard(t)
        if cands:
            u = min(cands)[4]
            size[u] += size[t]
            target[t] = u
            n_merged += 1
        else:
            target[t] = None
            n_dropped += size[t]

    def final(t):
        while t is not None and target[t] != t:
            t = target[t]
        return t

    if n_merged:
        logger.warning("%d %s types with fewer than %d examples merged into their nearest types", n_merged, what,
                       min_examples)
    if n_dropped:
        logger.warning("%d %s examples dropped: their types have fewer than %d examples and no neighbour",
                       n_dropped, what, min_examples)
    kept = sorted(alive, key=lambda t: (t[1], t[0]))
    target = {t: final(t) for t in target}
    index = {t: i for i, t in enumerate(kept)}
    labels = np.array([index[target[t]] if target[t] is not None else -1 for t in full], int)
    return labels, kept
