"""A detector run on a view resampled to the pixel scale it was trained at.

A per-view detector learns instruments at the scale of its training images. The robot's views show
the table at another scale (the authors' single-instrument photos at 1.7 px/mm, A0's home view at
0.96 px/mm, an oblique view less), and a detector of hand-made features such as the classical
backend does not carry over: on the rendered twin of A0 (20 tables, 15 views each, held-out photos)
it made 4.8 errors per table of 18 in the home view at the view's own scale and 1.3 with every
view resampled to 1.7 px/mm (docs/benchmarks.md, "pixels to map at the detector's scale"). The view is
resampled by ``k``, detected, and the masks are brought back to the view's pixels, so the mapping
downstream sees predictions of the view's size as always.
"""

from __future__ import annotations

import cv2
import numpy as np

from surgvision.detection.instances import Instances
from surgvision.errors import InputError

# a factor this close to 1 changes nothing a detector would notice: the view is detected as it is
SAME_SCALE = 0.05
# beyond these the resampled view is a thumbnail or 16 times the pixels: a wrong scale, not a view
MIN_FACTOR, MAX_FACTOR = 0.2, 4.0


def resized(image, size) -> np.ndarray:
    """``image`` resampled to ``size`` (width, height): area averaging where pixels are merged, bilinear
    where they are made (OpenCV's advice); the one resampling of a view to the detector's scale and
    back (:func:`predict_at_scale`, :func:`~surgvision.detection.classical.coarsened`)."""
    H, W = image.shape[:2]
    grows = size[0] * size[1] > W * H
    return cv2.resize(image, size, interpolation=cv2.INTER_LINEAR if grows else cv2.INTER_AREA)


def predict_at_scale(detector, image, factor: float, top: int = 1) -> Instances:
    """``detector.predict`` on ``image`` resampled by ``factor``, masks returned at ``image``'s size.

    Parameters
    ----------
    detector : Detector
        Any per-view detector (:class:`~surgvision.detection.Detector`).
    image : (H, W, 3) uint8 ndarray
        RGB view.
    factor : float
        Resampling factor (``> 1`` enlarges): the detector's pixels per mm over the view's.
    top : int
        Guesses per instance, as :meth:`Detector.predict`.

    Returns
    -------
    Instances
        Masks of ``H x W`` (each resampled back with area averaging or bilinear interpolation and
        kept where at least half covered; an instance left with no pixel is dropped); classes,
        scores and class scores as the detector gave them.

    Raises
    ------
    InputError
        ``factor`` not finite or outside 0.2-4 (field ``px_per_mm``).
    """
    factor = float(factor)
    if not np.isfinite(factor) or not MIN_FACTOR <= factor <= MAX_FACTOR:
        raise InputError(f"a resampling factor of {factor:.3g} is outside {MIN_FACTOR}-{MAX_FACTOR}: the "
                         "detector's pixels per mm and the view's disagree by more than any rig would",
                         field="px_per_mm")
    if abs(factor - 1.0) <= SAME_SCALE:
        return detector.predict(image, top=top)
    H, W = image.shape[:2]
    size = (max(1, int(round(W * factor))), max(1, int(round(H * factor))))
    inst = detector.predict(resized(image, size), top=top)
    if not len(inst.scores):
        return Instances(np.zeros((0, H, W), bool), inst.class_ids, inst.scores, inst.class_scores)
    masks = np.stack([resized(m.astype(np.float32), (W, H)) >= 0.5 for m in inst.masks])
    keep = masks.reshape(len(masks), -1).any(axis=1)
    return Instances(masks[keep], inst.class_ids[keep], inst.scores[keep],
                     None if inst.class_scores is None else inst.class_scores[keep])
