"""Where a ray leaves an axis-aligned box (a shaft's entry point at the frame's edge)."""

from __future__ import annotations

import numpy as np


def ray_exit(centre, angle, box) -> np.ndarray:
    """Where the ray from ``centre`` in direction ``angle`` (rad, image axes) leaves the box
    ``(x0, y0, x1, y1)``; ``centre`` itself when the ray never reaches an edge ahead.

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
    """``(0, 0, W - 1, H - 1)`` of an ``(H, W, ...)`` shape."""
    return 0.0, 0.0, shape[1] - 1.0, shape[0] - 1.0
