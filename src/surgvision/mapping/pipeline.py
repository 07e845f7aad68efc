"""From a capture to per-view maps and the incremental final maps (no evaluation, no I/O of results)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from surgvision.errors import InputError
from surgvision.io.coco import decode_mask
from surgvision.mapping.capture import Capture, predictions_by_view, read_capture
from surgvision.mapping.locmap import ViewMap, view_map
from surgvision.mapping.soft_voting import SoftVoting
from surgvision.mapping.voting import FinalMap, MultiViewMap


@dataclass
class MappingRun:
    """Everything the mapping of one capture produced.

    Attributes
    ----------
    capture : Capture
        The capture mapped.
    view_maps : list of ViewMap
        Per-view location maps, in capture order (home view first).
    maps : list of FinalMap
        The final location map after 1, 2, ..., N views.
    """

    capture: Capture
    view_maps: list
    maps: list  # FinalMap after 1, 2, ..., N views

    @property
    def final(self) -> FinalMap:
        """The final location map after all views."""
        return self.maps[-1]

    def rejected(self) -> list:
        """Every instance that could not be lifted, over all views.

        Returns
        -------
        list of dict
            The ``ViewMap.rejected`` entries with ``view_id`` added.
        """
        return [dict(r, view_id=vm.view_id) for vm in self.view_maps for r in vm.rejected]


def decode_view_predictions(cap: Capture, records: list):
    """Masks, 0-based class ids and scores of one view's prediction records, validated.

    Parameters
    ----------
    cap : Capture
        The capture; its camera gives the image size and ``cap.predictions`` the file named in errors.
    records : list of dict
        COCO result records of one view (:func:`~surgvision.mapping.capture.predictions_by_view`),
        each with an RLE ``segmentation``, a 1-based ``category_id``, a ``score`` and ``_index``.

    Returns
    -------
    masks : list of (H, W) uint8 ndarray
        Decoded instance masks.
    class_ids : (N,) int64 ndarray
        0-based class ids (``category_id - 1``).
    scores : (N,) ndarray
        Detection scores.
    class_scores : (N, K) ndarray or None
        The records' ``class_scores`` (a row of NaN for a record without it); None when no record
        of the view has them.

    Raises
    ------
    InputError
        A corrupt RLE, a mask of another size than the image, or a mask of zero area.
    """
    H, W = cap.camera.height, cap.camera.width
    masks, cls, sc = [], [], []
    dist = np.full((len(records), len(cap.classes)), np.nan)
    for r in records:
        f = f"[{r['_index']}].segmentation"
        m = decode_mask(r["segmentation"], cap.predictions, f)
        if m.shape != (H, W):
            raise InputError(f"mask is {m.shape[1]}x{m.shape[0]} but the image is {W}x{H}", cap.predictions, f"{f}.size")
        if not m.any():
            raise InputError("mask has zero area", cap.predictions, f)
        masks.append(m)
        cls.append(r["category_id"] - 1)
        sc.append(float(r["score"]))
        if "class_scores" in r:  # validated by read_results
            dist[len(masks) - 1] = r["class_scores"]
    has = bool(np.isfinite(dist).all(axis=1).any())
    return masks, np.array(cls, np.int64), np.array(sc), dist if has else None


def lift_capture(cap: Capture, radius: int = 4) -> list[ViewMap]:
    """Per-view location maps of every view, in capture order (home view first).

    Eq. 1 and the projection onto the table plane (:func:`~surgvision.mapping.locmap.view_map`)
    for each view, with the capture's table plane (given, or fitted on its clouds).

    Parameters
    ----------
    cap : Capture
        The capture, with predictions.
    radius : int
        Neighbourhood (pixels) searched for a valid point where the depth is invalid.

    Returns
    -------
    list of ViewMap

    Raises
    ------
    InputError
        No or invalid predictions or point clouds, or no table plane to be had.
    """
    preds = predictions_by_view(cap)
    plane = cap.plane()
    maps = []
    for v in cap.views:
        masks, cls, sc, dist = decode_view_predictions(cap, preds[v.id])
        cloud = cap.load_cloud(v)
        maps.append(view_map(v.id, masks, cls, sc, cap.camera, v.ee2base, cap.cam2ee, plane, cloud, radius,
                             class_scores=dist))
    return maps


def vote_incrementally(view_maps, n_classes: int, match_iou: float = 0.3,
                       assign_first: bool = True, soft: SoftVoting | None = None) -> list[FinalMap]:
    """The final map after each added view (the paper's incremental protocol).

    Views are added in order (home view first), as for MNVC and Fig. 6.

    Parameters
    ----------
    view_maps : iterable of ViewMap
        Per-view location maps.
    n_classes : int
        Number of instrument classes.
    match_iou : float
        Matching threshold (paper: 0.3).
    assign_first : bool
        Tie order of :func:`~surgvision.mapping.voting.assign_classes`.
    soft : SoftVoting, optional
        Soft voting instead of the paper's class steps (:mod:`surgvision.mapping.soft_voting`).

    Returns
    -------
    list of FinalMap
        Entry ``n - 1`` is the final map after ``n`` views.

    Raises
    ------
    InputError
        ``match_iou`` outside ``[0, 1)`` or a class id outside ``0 .. n_classes-1``.
    """
    mv = MultiViewMap(n_classes, match_iou, assign_first, soft)
    out = []
    for vm in view_maps:
        mv.add_view(vm)
        out.append(mv.result())
    return out


def map_capture(cap: Capture | str | Path, match_iou: float = 0.3, radius: int = 4,
                assign_first: bool = True, soft: SoftVoting | None = None) -> MappingRun:
    """Lift every view (Eq. 1) and vote incrementally (matching, Eq. 2, class steps 1-4).

    Parameters
    ----------
    cap : Capture, str or Path
        The capture, with predictions, or its folder (read by
        :func:`~surgvision.mapping.capture.read_capture`).
    match_iou : float
        Matching threshold (paper: 0.3).
    radius : int
        Neighbourhood (pixels) searched for a valid point where the depth is invalid.
    assign_first : bool
        Tie order of :func:`~surgvision.mapping.voting.assign_classes`.
    soft : SoftVoting, optional
        Soft voting instead of the paper's class steps (:mod:`surgvision.mapping.soft_voting`).

    Returns
    -------
    MappingRun

    Raises
    ------
    InputError
        Invalid predictions, clouds or table plane (see :func:`lift_capture`), ``match_iou``
        outside ``[0, 1)``, or a confusion matrix of other classes than the capture's.
    """
    if isinstance(cap, (str, Path)):
        cap = read_capture(cap)
    if soft is not None:
        soft.check_classes(cap.classes, cap.source)
    vms = lift_capture(cap, radius)
    return MappingRun(cap, vms, vote_incrementally(vms, len(cap.classes), match_iou, assign_first, soft))
