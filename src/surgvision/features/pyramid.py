"""Feature pyramids (RPMM paper sec. 5.2: K = 13 levels, the last one half the size of the first)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from surgvision.errors import InputError
from surgvision.features.fhog import N_FULL, N_REDUCED, check_image, check_sbin, fhog_checked, pad_features


@dataclass
class FeaturePyramid:
    """FHOG maps of an image at geometrically spaced scales.

    Attributes
    ----------
    levels : list of (h, w, c) float32 ndarray or None
        Padded feature maps, finest first; None for a level that was not asked for (``only``).
    scales : (K,) ndarray
        Image scale of each level (1 = original size).
    sbin : int
    pad : tuple of int
        ``(pad_y, pad_x)`` cells of truncation padding on each side.
    image_shape : tuple of int
        ``(H, W)`` of the original image.
    """

    levels: list
    scales: np.ndarray
    sbin: int
    pad: tuple
    image_shape: tuple

    def cell_to_pixel(self, level: int, y, x):
        """Pixel ``(x, y)`` of the top-left corner of cell ``(y, x)`` of a padded level, in the
        original image (cells start one cell in, since FHOG drops the border)."""
        s = self.sbin / self.scales[level]
        return (np.asarray(x) - self.pad[1] + 1) * s, (np.asarray(y) - self.pad[0] + 1) * s


def feature_pyramid(image, sbin: int = 8, n_levels: int = 13, min_scale: float = 0.5,
                    pad: tuple[int, int] = (0, 0), reduced: bool = True, only=None,
                    parallel: bool = True, regions: dict | None = None) -> FeaturePyramid:
    """Build a FHOG pyramid.

    Parameters
    ----------
    image : (H, W[, 3]) array_like
    sbin : int
        FHOG cell size (paper: 8; 16 for large frames).
    n_levels : int
        Number of levels K (paper: 13).
    min_scale : float
        Scale of the last level (paper: 0.5, "two times smaller").
    pad : (int, int)
        Cells of truncation padding added on each side, ``(pad_y, pad_x)``.
    reduced : bool
        The paper's 10-channel features (True) or the full 32.
    only : iterable of int, optional
        Compute only these levels (a tracker searches the levels near a tool's scale); the others
        are None. Each computed level equals the full pyramid's.
    parallel : bool
        FHOG on all threads, or on one (the same features; a tracker's few levels).
    regions : dict of int to (int, int, int, int), optional
        Per level, the cells ``(y0, y1, x0, x1)`` (padded coordinates, ends exclusive) that are
        needed: FHOG runs on a cell-aligned crop of the scaled image around them, and those cells
        equal the full level's; the level's other cells are 0 (a tracker's window, see
        :func:`surgvision.pose.detect.search_region`).

    Returns
    -------
    FeaturePyramid
        Level k has scale ``min_scale ** (k / (K - 1))``.

    Raises
    ------
    InputError
        For ``n_levels < 1``, ``min_scale`` outside ``(0, 1]``, a bad ``pad``, ``sbin`` or image, or a
        level in ``only`` outside ``0 .. n_levels - 1``.
    """
    if not isinstance(n_levels, (int, np.integer)) or n_levels < 1:
        raise InputError(f"n_levels must be a positive integer, got {n_levels!r}", field="n_levels")
    if not 0 < min_scale <= 1:
        raise InputError(f"min_scale must be in (0, 1], got {min_scale!r}", field="min_scale")
    if any((not isinstance(p, (int, np.integer))) or p < 0 for p in pad):
        raise InputError(f"pad must be two non-negative integers, got {pad!r}", field="pad")
    sbin = check_sbin(sbin)
    im = check_image(image)
    H, W = im.shape[:2]
    scales = np.array([min_scale ** (k / (n_levels - 1)) if n_levels > 1 else 1.0 for k in range(n_levels)])
    wanted = set(range(n_levels)) if only is None else {int(k) for k in only}
    if any(not 0 <= k < n_levels for k in wanted):
        raise InputError(f"levels must be in 0..{n_levels - 1}, got {sorted(wanted)}", field="only")
    levels = []
    for k, s in enumerate(scales):
        if k not in wanted:
            levels.append(None)
            continue
        if s == 1.0:
            scaled = im
        else:
            size = (max(1, int(round(W * s))), max(1, int(round(H * s))))
            scaled = cv2.resize(im, size, interpolation=cv2.INTER_AREA)
            if scaled.ndim == 2:
                scaled = scaled[..., None]
        if regions is not None and k in regions:
            feat = _fhog_cropped(scaled, int(sbin), bool(reduced), parallel, regions[k], pad)
        else:
            feat = fhog_checked(np.ascontiguousarray(scaled), int(sbin), bool(reduced), parallel)
        levels.append(pad_features(feat, int(pad[0]), int(pad[1])))
    return FeaturePyramid(levels, scales, int(sbin), (int(pad[0]), int(pad[1])), (H, W))


def _fhog_cropped(scaled, sbin, reduced, parallel, region, pad):
    """FHOG of the whole scaled image, computed exactly only at the cells of ``region`` (padded
    coordinates): a crop aligned to the cell grid has the same histograms except in its outermost
    ring of cells where it lies inside the image, and a feature cell reads its histogram cell and
    the eight around it, so the crop extends two cells beyond the feature cells on such sides."""
    Hs, Ws = scaled.shape[:2]
    bh, bw = int(np.floor(Hs / sbin + 0.5)), int(np.floor(Ws / sbin + 0.5))
    oh, ow = max(bh - 2, 0), max(bw - 2, 0)
    y0, y1, x0, x1 = region
    # feature cells (unpadded) o <-> histogram cell o + 1 <-> pixels [(o + 1) sbin, (o + 2) sbin)
    oy0, oy1 = max(int(y0) - pad[0], 0), min(int(y1) - pad[0], oh)
    ox0, ox1 = max(int(x0) - pad[1], 0), min(int(x1) - pad[1], ow)
    out = np.zeros((oh, ow, N_REDUCED if reduced else N_FULL), np.float32)
    if oy1 <= oy0 or ox1 <= ox0:
        return out
    hy0, hx0 = max(oy0 - 1, 0), max(ox0 - 1, 0)          # histogram cells of the crop
    hy1, hx1 = oy1 + 3, ox1 + 3
    py1 = Hs if hy1 >= bh else hy1 * sbin                 # the image's own end where the crop reaches it
    px1 = Ws if hx1 >= bw else hx1 * sbin
    crop = np.ascontiguousarray(scaled[hy0 * sbin:py1, hx0 * sbin:px1])
    f = fhog_checked(crop, sbin, reduced, parallel)      # its cell k is the level's cell hy0 + k
    out[oy0:oy1, ox0:ox1] = f[oy0 - hy0:oy1 - hy0, ox0 - hx0:ox1 - hx0]
    return out
