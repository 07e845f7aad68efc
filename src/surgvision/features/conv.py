"""Many templates over a feature map in one call: im2col + one float32 BLAS product per template
size, in bounded-memory chunks of rows.

The response of template ``t`` at ``(y, x)`` is ``sum_{dy, dx, c} T[t, dy, dx, c] F[y+dy, x+dx, c]``
(a valid cross-correlation), the filter score of Eq. 4-5 of the RPMM paper.
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np

from surgvision.errors import InputError

CHUNK_BYTES = 64 * 2**20


def check_templates(templates, channels: int | None = None) -> np.ndarray:
    """Validate ``(n, h, w, c)`` templates and return them as float32."""
    T = np.asarray(templates)
    if T.ndim != 4 or 0 in T.shape:
        raise InputError(f"templates must be an (n, h, w, c) array, got shape {T.shape}", field="templates")
    if channels is not None and T.shape[3] != channels:
        raise InputError(f"templates have {T.shape[3]} channels, the features {channels}", field="templates")
    T = np.ascontiguousarray(T, dtype=np.float32)
    if not np.all(np.isfinite(T)):
        raise InputError("templates have NaN or inf values", field="templates")
    return T


def convolve_same_size(feat, templates, chunk_bytes: int = CHUNK_BYTES, checked: bool = False) -> np.ndarray:
    """Responses ``(n, H - h + 1, W - w + 1)`` of ``n`` templates of one size ``(h, w, c)``.

    A template larger than the map gives an empty ``(n, 0, ...)`` result. ``checked``: the templates
    are already a contiguous float32 ``(n, h, w, c)`` array that :func:`check_templates` passed (a
    detector calling this for many small windows checks them once).
    """
    F = np.ascontiguousarray(feat, dtype=np.float32)
    T = templates if checked else check_templates(templates, F.shape[2])
    n, h, w, c = T.shape
    H, W = F.shape[:2]
    oh, ow = H - h + 1, W - w + 1
    if oh <= 0 or ow <= 0:
        return np.zeros((n, max(oh, 0), max(ow, 0)), np.float32)
    Tm = T.reshape(n, h * w * c)
    out = np.empty((n, oh, ow), np.float32)
    windows = np.lib.stride_tricks.sliding_window_view(F, (h, w, c))[:, :, 0]  # (oh, ow, h, w, c)
    rows = max(1, int(chunk_bytes // (ow * h * w * c * 4)))
    for y0 in range(0, oh, rows):
        y1 = min(oh, y0 + rows)
        cols = windows[y0:y1].reshape((y1 - y0) * ow, h * w * c)  # the im2col copy
        np.matmul(Tm, cols.T, out=out[:, y0:y1].reshape(n, (y1 - y0) * ow))
    return out


def convolve(feat, templates) -> list[np.ndarray]:
    """Responses of templates of any sizes over one feature map.

    Parameters
    ----------
    feat : (H, W, c) ndarray
    templates : sequence of (h_i, w_i, c) ndarray, or one (n, h, w, c) ndarray

    Returns
    -------
    list of (H - h_i + 1, W - w_i + 1) float32 ndarray
        In the order of ``templates``; templates of one size share one matrix product.

    Examples
    --------
    >>> import numpy as np
    >>> F = np.arange(2 * 3 * 1, dtype=np.float32).reshape(2, 3, 1)
    >>> convolve(F, np.ones((1, 2, 2, 1)))[0].tolist()
    [[8.0, 12.0]]
    """
    groups = defaultdict(list)
    tlist = list(templates) if not isinstance(templates, np.ndarray) else list(templates)
    for i, t in enumerate(tlist):
        t = np.asarray(t)
        if t.ndim != 3:
            raise InputError(f"template {i} must be (h, w, c), got shape {t.shape}", field="templates")
        groups[t.shape].append(i)
    out = [None] * len(tlist)
    for idx in groups.values():
        R = convolve_same_size(feat, np.stack([tlist[i] for i in idx]))
        for k, i in enumerate(idx):
            out[i] = R[k]
    return out


def convolve_direct(feat, template) -> np.ndarray:
    """The obviously correct loop over template cells (float64), for tests and baselines."""
    F = np.asarray(feat, dtype=np.float64)
    t = np.asarray(template, dtype=np.float64)
    h, w, _ = t.shape
    H, W = F.shape[:2]
    oh, ow = H - h + 1, W - w + 1
    if oh <= 0 or ow <= 0:
        return np.zeros((max(oh, 0), max(ow, 0)))
    out = np.zeros((oh, ow))
    for dy in range(h):
        for dx in range(w):
            out += F[dy:dy + oh, dx:dx + ow] @ t[dy, dx]
    return out
