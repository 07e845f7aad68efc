"""Where a ray leaves an axis-aligned box (a shaft's entry point at the frame's edge)."""

from __future__ import annotations

import numpy as np


def ray_exit(centre, angle, box) -> np.ndarray:
    """Where the ray from ``centre`` in direction ``angle`` (rad, image axes) leaves the box
    ``(x0, y0, x1, y1)``; ``centre`` itself when the ray never reaches an edge ahead.

    A shaft runs from its ending (the tool centre) to where it enters the image, on the border
    stripe of the RPMM paper (Sect. 3.1, the locations ``L_b``); this finds that entry point from
    the shaft's orientation.

    Parameters
    ----------
    centre : (2,) array_like
        Start of the ray, pixel ``(x, y)``; normally inside the box.
    angle : float
        Direction ``atan2(dy, dx)`` in image axes (x right, y down), radians.
    box : (4,) sequence of float
        ``(x0, y0, x1, y1)``, e.g. :func:`frame_box`.

    Returns
    -------
    (2,) float ndarray
        The first point ahead (``t > 0``) where the ray meets one of the box's edge lines, pixel
        ``(x, y)``.

    Examples
    --------
    >>> ray_exit((10, 10), 0.0, (0, 0, 99, 49)).tolist()
    [99.0, 10.0]
    """
    c = np.asarray(centre, float)
    d = np.array([np.cos(angle), np.sin(angle)])
    x0, y0, x1, y1 = box
    ts = []
    for lim, k in ((x0, 0), (x1, 0), (y0, 1), (y1, 1)):
        if abs(d[k]) > 1e-12:
            t = (lim - c[k]) / d[k]
            if t > 0:
                ts.append(t)
    return c + d * (min(ts) if ts else 0.0)


def frame_box(shape) -> tuple[float, float, float, float]:
    """``(0, 0, W - 1, H - 1)`` of an ``(H, W, ...)`` shape.

    Parameters
    ----------
    shape : tuple of int
        An image's shape, ``(H, W)`` or ``(H, W, C)``.

    Returns
    -------
    x0, y0, x1, y1 : float
        The box spanned by the centres of the corner pixels, for :func:`ray_exit`.
    """
    return 0.0, 0.0, shape[1] - 1.0, shape[0] - 1.0
