"""The shaft's orientation refined from the image (issue 20: where the shaft estimate loses).

Algorithm 1's pooling (:func:`surgvision.pose.pooling.pool_shafts`) scores a segment by its ``N``
best sub-parts (``partNbest``: the ``N*`` best of each of ``N / N*`` subsegments; paper: 6 and 3).
Six good cells fix where a segment runs only loosely: every entry point whose line meets three good
cells in each half of the shaft scores alike, so the orientation from the ending to the chosen entry
point scatters over the width of a shaft type's bin (20 degrees on LAPA: errors of +-8-12 degrees
around a type's own orientation on the validation frames). A shaft is a straight bar: its two long
edges give the strongest image gradients across it. The orientation is therefore re-estimated as
the direction perpendicular to the dominant gradient (the structure tensor's principal axis [1]_)
in a band along the pooled shaft, near the ending; the pooled orientation stays where the band's
direction is farther from it than ``max_change``. The mean sub-part response along the whole ray,
tried first, made the LAPA validation frames worse; both, with their figures: ``docs/benchmarks.md``
("Tracking and the shaft").

References
----------
.. [1] J. Bigun and G. H. Granlund, "Optimal orientation detection of linear symmetry", ICCV 1987.
"""

from __future__ import annotations

import cv2
import numpy as np

from surgvision.errors import InputError

#: the band, in pixels (chosen on the LAPA validation frames, 384 x 288): from 10 to 80 px along the
#: pooled shaft from its ending, 8 px to each side
BAND_START, BAND_STOP, BAND_HALF_WIDTH = 10.0, 80.0, 8.0
SMOOTHING_SIGMA = 1.5  # pixels, before the gradients


def shaft_orientation(image, end, angle: float, max_change: float, start: float = BAND_START,
                      stop: float = BAND_STOP, half_width: float = BAND_HALF_WIDTH) -> float:
    """The shaft's axis near its pooled orientation: perpendicular to the band's dominant gradient.

    Parameters
    ----------
    image : (H, W[, 3]) array_like
        The frame, RGB or grey.
    end : (float, float)
        The shaft ending ``(x, y)`` in pixels (the tool centre).
    angle : float
        The pooled orientation (ending -> entry point), radians, image axes.
    max_change : float
        The pooled orientation is kept where the band's axis lies farther from it (radians).
    start, stop, half_width : float
        The band: from ``start`` to ``stop`` pixels along ``angle`` from ``end``, ``half_width``
        pixels to each side.

    Returns
    -------
    float
        The refined orientation in ``(-pi, pi]`` (``angle`` itself where the band holds fewer than
        50 pixels of the image, or has no gradient, or its axis is too far).

    Raises
    ------
    InputError
        For a ``max_change`` that is not a positive angle, or a band not running forward from its start.

    Examples
    --------
    A bar at 30 degrees, found from a pooled guess of 22:

    >>> img = np.zeros((200, 200), np.uint8)
    >>> c = np.array([40.0, 40.0])
    >>> d = np.array([np.cos(np.radians(30)), np.sin(np.radians(30))])
    >>> _ = cv2.line(img, tuple(map(int, c)), tuple(map(int, c + 200 * d)), 255, 9, cv2.LINE_AA)
    >>> round(float(np.degrees(shaft_orientation(img, c, np.radians(22), np.radians(15)))))
    30
    """
    if not (np.isfinite(max_change) and max_change > 0):
        raise InputError(f"must be a positive angle, got {max_change!r}", field="max_change")
    if not (0 <= start < stop and half_width >= 0):
        raise InputError(f"the band must run from 0 <= start < stop, half width >= 0, got {start}, {stop}, "
                         f"{half_width}", field="band")
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(np.ascontiguousarray(img[..., :3]), cv2.COLOR_RGB2GRAY)
    H, W = img.shape[:2]
    u = np.array([np.cos(angle), np.sin(angle)])
    n = np.array([-u[1], u[0]])
    rs = np.arange(start, stop, 1.0)
    ss = np.arange(-half_width, half_width + 1.0, 1.0)
    P = np.asarray(end, float)[None, None] + rs[:, None, None] * u + ss[None, :, None] * n
    x, y = P[..., 0].ravel(), P[..., 1].ravel()
    ok = (x >= 0) & (x <= W - 1) & (y >= 0) & (y <= H - 1)
    if ok.sum() < 50:
        return float(angle)
    xi, yi = np.rint(x[ok]).astype(int), np.rint(y[ok]).astype(int)
    # gradients on a crop around the band only (a tracker refines a few shafts per frame)
    m = int(np.ceil(3 * SMOOTHING_SIGMA)) + 2
    x0, x1 = max(xi.min() - m, 0), min(xi.max() + m + 1, W)
    y0, y1 = max(yi.min() - m, 0), min(yi.max() + m + 1, H)
    g = cv2.GaussianBlur(img[y0:y1, x0:x1].astype(np.float32), (0, 0), SMOOTHING_SIGMA)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0)[yi - y0, xi - x0].astype(float)
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1)[yi - y0, xi - x0].astype(float)
    jxx, jyy, jxy = (gx * gx).sum(), (gy * gy).sum(), (gx * gy).sum()
    if jxx + jyy <= 0:
        return float(angle)
    axis = 0.5 * np.arctan2(2 * jxy, jxx - jyy) + np.pi / 2  # across the dominant gradient
    cands = np.array([axis, axis + np.pi])
    d = np.abs((cands - angle + np.pi) % (2 * np.pi) - np.pi)
    k = int(np.argmin(d))
    if d[k] > max_change:
        return float(angle)
    return float(np.angle(np.exp(1j * cands[k])))
