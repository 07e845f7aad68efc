"""The per-view result every instrument detector returns: instance masks, classes and scores.

One small validated dataclass (in the manner of supervision's ``Detections``) that the backends
(:mod:`~surgvision.detection.classical`, :mod:`~surgvision.detection.maskrcnn`) produce and the
mapping consumes through COCO results (MVVS sec. 2.1: "masks and classes" per view).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

import numpy as np

from surgvision.errors import InputError
from surgvision.io.coco import encode_mask


@dataclass
class Instances:
    """Instance predictions of one view.

    Parameters
    ----------
    masks : (N, H, W) bool ndarray
        One binary mask per instance.
    class_ids : (N,) int ndarray
        Category ids, 1-based (0 is the background), as in COCO.
    scores : (N,) float ndarray
        Detection scores in [0, 1].
    class_scores : (N, K) float ndarray, optional
        The detector's probability of each of the K classes for each instance (rows sum to 1),
        written to COCO results as the extension field ``class_scores`` for soft voting.

    Raises
    ------
    InputError
        Arrays of disagreeing lengths, a mask stack that is not 3-D, a class id below 1, a score
        that is not finite, or class scores that are not probabilities.

    Examples
    --------
    >>> import numpy as np
    >>> m = np.zeros((2, 4, 5), bool); m[0, 1:3, 1:4] = True; m[1, 0, 0] = True
    >>> inst = Instances(m, np.array([3, 1]), np.array([0.9, 0.2]))
    >>> len(inst), inst[inst.scores > 0.5].class_ids.tolist()
    (2, [3])
    >>> inst.boxes()[0].tolist()
    [1.0, 1.0, 3.0, 2.0]
    """

    masks: np.ndarray
    class_ids: np.ndarray
    scores: np.ndarray
    class_scores: np.ndarray | None = None

    def __post_init__(self):
        self.masks = np.asarray(self.masks, dtype=bool)
        self.class_ids = np.asarray(self.class_ids, dtype=np.int64).reshape(-1)
        self.scores = np.asarray(self.scores, dtype=np.float64).reshape(-1)
        if self.masks.ndim != 3:
            raise InputError(f"masks must be (N, H, W), got shape {self.masks.shape}", field="masks")
        n = len(self.masks)
        if len(self.class_ids) != n or len(self.scores) != n:
            raise InputError(f"{n} masks, {len(self.class_ids)} class ids and {len(self.scores)} scores: "
                             "one of each per instance", field="instances")
        if n and self.class_ids.min() < 1:
            raise InputError(f"class ids start at 1 (0 is the background), got {int(self.class_ids.min())}",
                             field="class_ids")
        if not np.all(np.isfinite(self.scores)):
            raise InputError("scores must be finite", field="scores")
        if self.class_scores is not None:
            cs = np.asarray(self.class_scores, dtype=np.float64)
            if cs.ndim != 2 or len(cs) != n:
                raise InputError(f"class_scores must be (N, K) with N = {n}, got {cs.shape}", field="class_scores")
            if n and (not np.all(np.isfinite(cs)) or (cs < 0).any() or np.abs(cs.sum(axis=1) - 1).max() > 1e-3):
                raise InputError("each row of class_scores must be probabilities summing to 1", field="class_scores")
            self.class_scores = cs

    def __len__(self) -> int:
        return len(self.masks)

    def __getitem__(self, index) -> Instances:
        """The instances selected by a boolean mask, an index array or a slice."""
        if isinstance(index, (int, np.integer)):
            index = [int(index)]
        cs = None if self.class_scores is None else self.class_scores[index]
        return Instances(self.masks[index], self.class_ids[index], self.scores[index], cs)

    @property
    def image_shape(self) -> tuple[int, int]:
        """``(H, W)`` of the view."""
        return tuple(self.masks.shape[1:3])

    @classmethod
    def empty(cls, height: int, width: int) -> Instances:
        """No instances in an ``height x width`` view.

        Parameters
        ----------
        height, width : int
            The view's size in pixels.

        Returns
        -------
        Instances
            With masks of shape ``(0, height, width)``.
        """
        return cls(np.zeros((0, height, width), bool), np.zeros(0, np.int64), np.zeros(0))

    @classmethod
    def merge(cls, parts: Iterable[Instances]) -> Instances:
        """Concatenate the instances of several results of one view (same image size).

        Parameters
        ----------
        parts : iterable of Instances
            Results of one view, in the order their instances are wanted.

        Returns
        -------
        Instances
            All instances of ``parts``.

        Raises
        ------
        InputError
            No parts, or parts of different image sizes.
        """
        parts = list(parts)
        if not parts:
            raise InputError("nothing to merge", field="instances")
        shapes = {p.image_shape for p in parts}
        if len(shapes) > 1:
            raise InputError(f"instances of different image sizes: {sorted(shapes)}", field="instances")
        cs = None
        if all(p.class_scores is not None for p in parts):
            cs = np.concatenate([p.class_scores for p in parts])
        return cls(np.concatenate([p.masks for p in parts]), np.concatenate([p.class_ids for p in parts]),
                   np.concatenate([p.scores for p in parts]), cs)

    def boxes(self) -> np.ndarray:
        """COCO boxes of the instances: the extent of each mask.

        Returns
        -------
        (N, 4) float64 ndarray
            ``x, y, width, height`` in pixels; all 0 for an empty mask.
        """
        out = np.zeros((len(self), 4))
        for k, m in enumerate(self.masks):
            ys, xs = np.nonzero(m)
            if len(xs):
                out[k] = [xs.min(), ys.min(), xs.max() - xs.min() + 1, ys.max() - ys.min() + 1]
        return out

    def to_coco(self, image_id: int) -> list[dict]:
        """COCO results of this view: RLE mask, box, category id and score per instance.

        Parameters
        ----------
        image_id : int
            The view's id (a capture's ``views[].id``, or the COCO image id).

        Returns
        -------
        list of dict
            One record per instance, in order, as ``pycocotools`` ``loadRes`` reads them, with
            ``class_scores`` (rounded to 4 digits) where the detector gave them.
        """
        out = [{"image_id": int(image_id), "category_id": int(c), "score": float(s),
                "segmentation": encode_mask(m), "bbox": [float(v) for v in b]}
               for m, c, s, b in zip(self.masks, self.class_ids, self.scores, self.boxes())]
        if self.class_scores is not None:
            for rec, row in zip(out, self.class_scores):
                rec["class_scores"] = [round(float(v), 4) for v in row]
        return out
