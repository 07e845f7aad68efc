"""The shaft's orientation refined along its whole length (issue 20: where the shaft estimate loses).

Algorithm 1's pooling (:func:`surgvision.pose.pooling.pool_shafts`) scores a segment by its ``N``
best sub-parts (``partNbest``: the ``N*`` best of each of ``N / N*`` subsegments; paper: 6 and 3).
Six good cells fix where a segment runs only loosely: every entry point whose line meets three good
cells in each half of the shaft scores alike, so the orientation from the ending to the chosen entry
point scatters over the width of a shaft type's bin. The orientation is therefore re-estimated from
the ending (the tool centre) by the *mean* sub-part response along the whole ray to the field of
view's edge, over a fine fan of directions around the pooled one, each direction read in the shaft
type nearest to it: the same tables and types, a longer pooling. Why, with its validation figures:
``docs/benchmarks.md`` ("Tracking and the shaft").
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import map_coordinates


def refine_orientation(tables, mask, type_angles, end, angle: float, half_width: float, step: float,
                       max_angle: float | None = None, start: float = 1.0, within=None) -> tuple[float, float]:
    """The direction from ``end`` whose ray has the best mean shaft response.

    Parameters
    ----------
    tables : (n_S, h, w) float ndarray
        Sub-part responses of each shaft type on one pyramid level (shaft-table grid: ``(y, x)`` is a
        sub-part window's top-left cell).
    mask : (h, w) bool ndarray
        Positions inside the image (or field of view); a ray stops where it leaves them.
    type_angles : (n_S,) array_like
        Orientation of each shaft type (ending -> entry point, radians, image axes).
    end : (float, float)
        The shaft ending ``(x, y)`` in the shaft-table grid (fractional).
    angle : float
        The pooled orientation, radians.
    half_width, step : float
        Directions ``angle + k * step`` within ``half_width`` are tried (radians).
    max_angle : float, optional
        A direction farther than this from every type's orientation is not tried
        (:func:`surgvision.pose.pooling.pool_shafts`'s rule for segments).
    start : float
        Distance in cells from the ending before the first sample (the jaws lie around the ending).
    within : (float, float), optional
        ``(angle, half_width)``: only directions inside this cone are tried (a window search's tables
        hold responses only there).

    Returns
    -------
    (float, float)
        The refined orientation (``angle`` itself where no direction has a sample) and its mean
        response (NaN then).

    Examples
    --------
    A bright line of one type's responses at 30 degrees from the ending is found to the degree:

    >>> t = np.zeros((1, 40, 40))
    >>> for r in np.arange(0, 30, 0.25):
    ...     t[0, int(round(5 + r * np.sin(np.radians(30)))), int(round(5 + r * np.cos(np.radians(30))))] = 1
    >>> a, s = refine_orientation(t, np.ones((40, 40), bool), [np.radians(30)], (5, 5), np.radians(22),
    ...                           np.radians(12), np.radians(1))
    >>> round(float(np.degrees(a)))
    30
    """
    tables = np.asarray(tables)
    n_s, h, w = tables.shape
    type_angles = np.asarray(type_angles, float)
    k = int(np.floor(half_width / step + 1e-9))
    cands = angle + step * np.arange(-k, k + 1)
    # nearest type per direction (circular distance), as pooling assigns a segment its type
    d = np.abs((cands[:, None] - type_angles[None, :] + np.pi) % (2 * np.pi) - np.pi)
    types = np.argmin(d, axis=1)
    ok = np.ones(len(cands), bool) if max_angle is None else d[np.arange(len(cands)), types] <= max_angle
    if within is not None:
        ok &= np.abs((cands - within[0] + np.pi) % (2 * np.pi) - np.pi) <= within[1] + 1e-9
    r = start + 0.5 * np.arange(int(2 * np.hypot(h, w)))
    xs = float(end[0]) + np.cos(cands)[:, None] * r[None, :]   # (directions, samples)
    ys = float(end[1]) + np.sin(cands)[:, None] * r[None, :]
    inside = (xs >= 0) & (xs <= w - 1) & (ys >= 0) & (ys <= h - 1)
    inside &= np.asarray(mask, bool)[np.clip(np.rint(ys).astype(int), 0, h - 1),
                                     np.clip(np.rint(xs).astype(int), 0, w - 1)]
    # a ray ends where it first leaves the image
    valid = np.cumprod(inside, axis=1).astype(bool) & ok[:, None]
    n = valid.sum(axis=1)
    if not n.any():
        return float(angle), float("nan")
    js = np.broadcast_to(types[:, None], xs.shape).astype(float)
    # integer type coordinates: the linear interpolation mixes neighbouring cells, never two types
    v = map_coordinates(tables, [js, np.clip(ys, 0, h - 1), np.clip(xs, 0, w - 1)], order=1, mode="nearest")
    with np.errstate(invalid="ignore", divide="ignore"):
        means = np.where(n > 0, (v * valid).sum(axis=1) / np.maximum(n, 1), -np.inf)
    b = int(np.argmax(means))
    return float(np.angle(np.exp(1j * cands[b]))), float(means[b])
