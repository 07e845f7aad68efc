"""Feature pyramids (RPMM paper sec. 5.2: K = 13 levels, the last one half the size of the first)."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from surgvision.errors import InputError
from surgvision.features.fhog import check_image, check_sbin, fhog_checked, pad_features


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
                    parallel: bool = True) -> FeaturePyramid:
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
        levels.append(pad_features(fhog_checked(np.ascontiguousarray(scaled), int(sbin), bool(reduced), parallel),
                                   int(pad[0]), int(pad[1])))
    return FeaturePyramid(levels, scales, int(sbin), (int(pad[0]), int(pad[1])), (H, W))
