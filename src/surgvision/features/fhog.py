"""FHOG features of Felzenszwalb et al. (2010), as defined by the voc-dpm ``features.cc``.

Per pixel the colour channel with the largest gradient magnitude is kept; its orientation is snapped
to one of 18 signed bins (9 unsigned); magnitudes are voted bilinearly into cells of ``sbin`` pixels;
each cell is normalised by the energies of the four 2x2-cell blocks that contain it, values are
clipped at 0.2 and the 1-cell border is dropped. The full descriptor has 18 contrast-sensitive, 9
contrast-insensitive and 4 texture channels plus a truncation channel (32). The RPMM paper uses a
*reduced* descriptor: the 9 contrast-insensitive channels plus the truncation channel (10), which
is 0 inside the image and 1 in cells padded beyond it (:func:`pad_features`).

References
----------
.. [1] P. F. Felzenszwalb, R. B. Girshick, D. McAllester and D. Ramanan, "Object detection with
       discriminatively trained part-based models", IEEE TPAMI 32(9), 2010.
       https://doi.org/10.1109/TPAMI.2009.167
.. [2] K. Wesierski and A. Jezierska, "Instrument detection and pose estimation with rigid part
       mixtures model in video-assisted surgeries", Medical Image Analysis 46, 2018, sec. 5.2.
       https://doi.org/10.1016/j.media.2018.03.012
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from surgvision.errors import InputError

EPS = 1e-4
CLIP = 0.2
N_FULL = 32
N_REDUCED = 10
TEXTURE_WEIGHT = 0.2357  # 1 / sqrt(18), as in voc-dpm
# row bands voted in parallel; fixed (not the thread count) so results are the same on any machine
N_PARTS = 4

# unit vectors of the 9 unsigned orientations, k * 20 degrees (voc-dpm's uu, vv)
_UU = np.cos(np.arange(9) * np.pi / 9)
_VV = np.sin(np.arange(9) * np.pi / 9)


@njit(cache=True, nogil=True, inline="always")
def _vote_band(im, sbin, uu, vv, n_parts, part, col_i, col_w, col_s, hist):
    """Vote the pixel rows of band ``part`` of ``n_parts`` into ``hist`` (see :func:`_histograms`)."""
    H, W, C = im.shape
    bh, bw = hist.shape[0], hist.shape[1]
    vis_w = col_i.shape[0]
    rows = bh * sbin - 2
    # votes of one pixel row, by horizontal cell (shifted by one: column 0 is cell -1); the
    # vertical weights are the same along a row, so a row is voted into two cell rows at once:
    # half the scattered additions of voting every pixel into four cells
    row = np.zeros((bw + 2, 18), np.float32)
    y0 = 1 + (rows * part) // n_parts
    y1 = 1 + (rows * (part + 1)) // n_parts
    for y in range(y0, y1):
        sy = min(y, H - 2)
        yp = (y + 0.5) / sbin - 0.5
        iyp = int(np.floor(yp))
        vy0 = np.float32(yp - iyp)
        vy1 = np.float32(1.0) - vy0
        row[:] = 0.0
        for x in range(1, vis_w - 1):
            sx = col_s[x]
            best_v = -1.0
            dx = 0.0
            dy = 0.0
            # selects rather than branches: which channel and orientation win is noise-like,
            # and mispredicted branches were most of this loop's time
            for c in range(C):
                ddx = im[sy, sx + 1, c] - im[sy, sx - 1, c]
                ddy = im[sy + 1, sx, c] - im[sy - 1, sx, c]
                v = ddx * ddx + ddy * ddy
                take = v > best_v
                best_v = v if take else best_v
                dx = ddx if take else dx
                dy = ddy if take else dy
            v = np.sqrt(best_v)
            # voc-dpm's snapping: the largest |<u_o, g>| over 9 directions, the sign picks o or o+9
            best_dot = 0.0
            best_o = 0
            best_s = 0.0
            for o in range(9):
                dot = uu[o] * dx + vv[o] * dy
                a = abs(dot)
                take = a > best_dot
                best_dot = a if take else best_dot
                best_o = o if take else best_o
                best_s = dot if take else best_s
            best_o += 9 if best_s < 0.0 else 0
            ixp = col_i[x]
            vx0 = col_w[x]
            row[ixp + 1, best_o] += (1.0 - vx0) * v
            row[ixp + 2, best_o] += vx0 * v
        if iyp >= 0:
            for ix in range(bw):
                for o in range(18):
                    hist[iyp, ix, o] += vy1 * row[ix + 1, o]
        if iyp + 1 < bh:
            for ix in range(bw):
                for o in range(18):
                    hist[iyp + 1, ix, o] += vy0 * row[ix + 1, o]


@njit(cache=True, nogil=True)
def _columns(W, sbin, vis_w):
    """Per-column bilinear cells and weights and clamped source columns, computed once per image."""
    col_i = np.empty(vis_w, np.int64)
    col_w = np.empty(vis_w, np.float32)
    col_s = np.empty(vis_w, np.int64)
    for x in range(vis_w):
        xp = (x + 0.5) / sbin - 0.5
        ix = int(np.floor(xp))
        col_i[x] = ix
        col_w[x] = xp - ix
        col_s[x] = min(x, W - 2)
    return col_i, col_w, col_s


@njit(cache=True, nogil=True, parallel=True)
def _histograms(im, sbin, uu, vv, n_parts):
    """Cell histograms ``(bh, bw, 18)`` of signed orientations, bilinear spatial voting.

    Rows are split into ``n_parts`` bands voted into separate histograms in parallel, then summed,
    so the result does not depend on the number of threads beyond float32 rounding of that sum.
    """
    bh = int(np.floor(im.shape[0] / sbin + 0.5))
    bw = int(np.floor(im.shape[1] / sbin + 0.5))
    parts = np.zeros((n_parts, bh, bw, 18), np.float32)
    col_i, col_w, col_s = _columns(im.shape[1], sbin, bw * sbin)
    for part in prange(n_parts):
        _vote_band(im, sbin, uu, vv, n_parts, part, col_i, col_w, col_s, parts[part])
    out = parts[0].copy()
    for part in range(1, n_parts):
        out += parts[part]
    return out


@njit(cache=True, nogil=True)
def _histograms_serial(im, sbin, uu, vv, n_parts):
    """:func:`_histograms` with the bands voted one after the other on one thread: the same sums in the
    same order, so the same result; for small images, where starting threads costs more."""
    bh = int(np.floor(im.shape[0] / sbin + 0.5))
    bw = int(np.floor(im.shape[1] / sbin + 0.5))
    parts = np.zeros((n_parts, bh, bw, 18), np.float32)
    col_i, col_w, col_s = _columns(im.shape[1], sbin, bw * sbin)
    for part in range(n_parts):
        _vote_band(im, sbin, uu, vv, n_parts, part, col_i, col_w, col_s, parts[part])
    out = parts[0].copy()
    for part in range(1, n_parts):
        out += parts[part]
    return out


@njit(cache=True, nogil=True)
def _normalise(hist, reduced):
    bh, bw, _ = hist.shape
    norm = np.zeros((bh, bw), np.float32)
    for y in range(bh):
        for x in range(bw):
            s = 0.0
            for o in range(9):
                a = hist[y, x, o] + hist[y, x, o + 9]
                s += a * a
            norm[y, x] = s
    oh = max(bh - 2, 0)
    ow = max(bw - 2, 0)
    nc = 10 if reduced else 32
    feat = np.zeros((oh, ow, nc), np.float32)
    for y in range(oh):
        for x in range(ow):
            n1 = 1.0 / np.sqrt(norm[y + 1, x + 1] + norm[y + 1, x + 2] + norm[y + 2, x + 1] + norm[y + 2, x + 2] + EPS)
            n2 = 1.0 / np.sqrt(norm[y, x + 1] + norm[y, x + 2] + norm[y + 1, x + 1] + norm[y + 1, x + 2] + EPS)
            n3 = 1.0 / np.sqrt(norm[y + 1, x] + norm[y + 1, x + 1] + norm[y + 2, x] + norm[y + 2, x + 1] + EPS)
            n4 = 1.0 / np.sqrt(norm[y, x] + norm[y, x + 1] + norm[y + 1, x] + norm[y + 1, x + 1] + EPS)
            src = hist[y + 1, x + 1]
            off = 0
            if not reduced:
                t1 = 0.0
                t2 = 0.0
                t3 = 0.0
                t4 = 0.0
                for o in range(18):
                    h1 = min(src[o] * n1, CLIP)
                    h2 = min(src[o] * n2, CLIP)
                    h3 = min(src[o] * n3, CLIP)
                    h4 = min(src[o] * n4, CLIP)
                    feat[y, x, o] = 0.5 * (h1 + h2 + h3 + h4)
                    t1 += h1
                    t2 += h2
                    t3 += h3
                    t4 += h4
                feat[y, x, 27] = TEXTURE_WEIGHT * t1
                feat[y, x, 28] = TEXTURE_WEIGHT * t2
                feat[y, x, 29] = TEXTURE_WEIGHT * t3
                feat[y, x, 30] = TEXTURE_WEIGHT * t4
                off = 18
            for o in range(9):
                s = src[o] + src[o + 9]
                h1 = min(s * n1, CLIP)
                h2 = min(s * n2, CLIP)
                h3 = min(s * n3, CLIP)
                h4 = min(s * n4, CLIP)
                feat[y, x, off + o] = 0.5 * (h1 + h2 + h3 + h4)
    return feat


def check_image(image, source=None) -> np.ndarray:
    """Validate an image for FHOG and return it as ``H x W x C`` float32 (C = 1 or 3).

    Greyscale ``H x W`` or ``H x W x 1`` images are accepted (one channel competes for the maximum
    gradient); RGBA is refused (drop or composite the alpha first); non-finite values are refused.
    """
    im = np.asarray(image)
    if im.ndim == 2:
        im = im[..., None]
    if im.ndim != 3 or im.shape[2] not in (1, 3):
        raise InputError(f"expected an H x W (grey) or H x W x 3 (RGB) image, got shape {np.shape(image)}"
                         + ("; drop the alpha channel first" if im.ndim == 3 and im.shape[2] == 4 else ""),
                         source, "image")
    if im.shape[0] == 0 or im.shape[1] == 0:
        raise InputError("empty image", source, "image")
    im = np.ascontiguousarray(im, dtype=np.float32)
    if not np.all(np.isfinite(im)):
        raise InputError("image has NaN or inf values", source, "image")
    return im


def fhog(image, sbin: int = 8, reduced: bool = True, parallel: bool = True) -> np.ndarray:
    """FHOG features of an image.

    Parameters
    ----------
    image : (H, W[, C]) array_like
        RGB (or grey) image, any numeric dtype; intensities as given (voc-dpm uses 0..255).
    sbin : int
        Cell size in pixels (paper: 8, or 16 for large frames); at least 2.
    reduced : bool
        True: the paper's 10 channels (9 contrast-insensitive + truncation). False: all 32.
    parallel : bool
        Vote the cells on numba's threads (True) or on one (False): the same result bit for bit. One
        thread suits small images on a busy machine, where a parallel call waits for its threads.

    Returns
    -------
    (h, w, 10 or 32) float32 ndarray
        ``h = round(H / sbin) - 2``, ``w = round(W / sbin) - 2`` (0 for images under 3 cells). The
        truncation channel (last) is 0 here; :func:`pad_features` sets it to 1 in padding.

    Examples
    --------
    >>> import numpy as np
    >>> fhog(np.zeros((64, 48, 3), np.uint8)).shape
    (6, 4, 10)
    """
    return fhog_checked(check_image(image), check_sbin(sbin), bool(reduced), bool(parallel))


def check_sbin(sbin) -> int:
    """The cell size as an int; an integer >= 2 or :class:`InputError`."""
    if isinstance(sbin, bool) or not isinstance(sbin, (int, np.integer)) or sbin < 2:
        raise InputError(f"sbin must be an integer >= 2, got {sbin!r}", field="sbin")
    return int(sbin)


def fhog_checked(im: np.ndarray, sbin: int, reduced: bool, parallel: bool = True) -> np.ndarray:
    """:func:`fhog` of an image already validated by :func:`check_image` (no copy, no checks);
    ``parallel=False`` votes on one thread (the same result)."""
    if im.shape[0] < 3 or im.shape[1] < 3:
        bh, bw = int(np.floor(im.shape[0] / sbin + 0.5)), int(np.floor(im.shape[1] / sbin + 0.5))
        return np.zeros((max(bh - 2, 0), max(bw - 2, 0), N_REDUCED if reduced else N_FULL), np.float32)
    hist = (_histograms if parallel else _histograms_serial)(im, sbin, _UU, _VV, N_PARTS)
    return _normalise(hist, reduced)


def pad_features(feat, pad_y: int, pad_x: int) -> np.ndarray:
    """Pad a feature map with ``pad_y`` / ``pad_x`` cells on each side; the truncation channel
    (last) is 1 in the padding, all other channels 0 (voc-dpm ``featpyramid``)."""
    out = np.pad(feat, ((pad_y, pad_y), (pad_x, pad_x), (0, 0)))
    if pad_y or pad_x:
        out[:pad_y, :, -1] = 1
        out[out.shape[0] - pad_y:, :, -1] = 1
        out[:, :pad_x, -1] = 1
        out[:, out.shape[1] - pad_x:, -1] = 1
    return out
