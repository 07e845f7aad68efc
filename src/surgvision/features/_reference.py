"""The obviously correct FHOG: a line-by-line transcription of the published voc-dpm code.

Kept independent of :mod:`surgvision.features.fhog` (no shared helpers) so that the tests compare
two implementations, and so that ``surgvision bench features`` has a baseline.
"""

from __future__ import annotations

import math

import numpy as np


def reference_fhog(im, sbin):
    """A slow, literal transcription of voc-dpm ``features.cc`` (float64 loops; row = y, col = x).

    For tests and baselines only: pure Python, about a second for 64 x 64 pixels. Returns the full
    ``(h, w, 32)`` descriptor with the truncation channel 0, like :func:`surgvision.features.fhog.fhog`.
    """
    im = np.asarray(im, dtype=np.float64)
    if im.ndim == 2:
        im = im[..., None]
    H, W, C = im.shape
    uu = [math.cos(k * math.pi / 9) for k in range(9)]
    vv = [math.sin(k * math.pi / 9) for k in range(9)]
    bh, bw = int(math.floor(H / sbin + 0.5)), int(math.floor(W / sbin + 0.5))
    hist = np.zeros((bh, bw, 18))
    for x in range(1, bw * sbin - 1):
        for y in range(1, bh * sbin - 1):
            sx, sy = min(x, W - 2), min(y, H - 2)
            best = None
            for c in range(C):
                dx = im[sy, sx + 1, c] - im[sy, sx - 1, c]
                dy = im[sy + 1, sx, c] - im[sy - 1, sx, c]
                v = dx * dx + dy * dy
                if best is None or v > best[0]:
                    best = (v, dx, dy)
            v, dx, dy = best
            v = math.sqrt(v)
            best_dot, best_o = 0.0, 0
            for o in range(9):
                dot = uu[o] * dx + vv[o] * dy
                if dot > best_dot:
                    best_dot, best_o = dot, o
                elif -dot > best_dot:
                    best_dot, best_o = -dot, o + 9
            xp, yp = (x + 0.5) / sbin - 0.5, (y + 0.5) / sbin - 0.5
            ixp, iyp = math.floor(xp), math.floor(yp)
            vx0, vy0 = xp - ixp, yp - iyp
            vx1, vy1 = 1 - vx0, 1 - vy0
            for (cx, cy, wgt) in ((ixp, iyp, vx1 * vy1), (ixp + 1, iyp, vx0 * vy1),
                                  (ixp, iyp + 1, vx1 * vy0), (ixp + 1, iyp + 1, vx0 * vy0)):
                if 0 <= cx < bw and 0 <= cy < bh:
                    hist[cy, cx, best_o] += wgt * v
    norm = ((hist[..., :9] + hist[..., 9:]) ** 2).sum(axis=2)
    oh, ow = max(bh - 2, 0), max(bw - 2, 0)
    feat = np.zeros((oh, ow, 32))
    for y in range(oh):
        for x in range(ow):
            def n(y0, x0):
                return 1.0 / math.sqrt(norm[y0, x0] + norm[y0, x0 + 1] + norm[y0 + 1, x0] + norm[y0 + 1, x0 + 1] + 1e-4)
            ns = [n(y + 1, x + 1), n(y, x + 1), n(y + 1, x), n(y, x)]
            src = hist[y + 1, x + 1]
            t = [0.0] * 4
            for o in range(18):
                hs = [min(src[o] * nk, 0.2) for nk in ns]
                feat[y, x, o] = 0.5 * sum(hs)
                t = [a + b for a, b in zip(t, hs)]
            for o in range(9):
                hs = [min((src[o] + src[o + 9]) * nk, 0.2) for nk in ns]
                feat[y, x, 18 + o] = 0.5 * sum(hs)
            feat[y, x, 27:31] = [0.2357 * tk for tk in t]
    return feat
