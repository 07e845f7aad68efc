"""From a capture to per-view maps and the incremental final maps (no evaluation, no I/O of results)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from surgvision.errors import InputError
from surgvision.io.coco import decode_mask
from surgvision.mapping.capture import Capture, predictions_by_view
from surgvision.mapping.locmap import ViewMap, view_map
from surgvision.mapping.voting import FinalMap, MultiViewMap


@dataclass
class MappingRun:
    """Everything the mapping of one capture produced."""

    capture: Capture
    view_maps: list
    maps: list  # FinalMap after 1, 2, ..., N views

    @property
    def final(self) -> FinalMap:
        return self.maps[-1]

    def rejected(self) -> list:
        return [dict(r, view_id=vm.view_id) for vm in self.view_maps for r in vm.rejected]


def decode_view_predictions(cap: Capture, records: list):
    """Masks, 0-based class ids and scores of one view's prediction records, validated."""
    H, W = cap.camera.height, cap.camera.width
    masks, cls, sc = [], [], []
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
    return masks, np.array(cls, np.int64), np.array(sc)


def lift_capture(cap: Capture, radius: int = 4) -> list[ViewMap]:
    """Per-view location maps of every view, in capture order (home view first)."""
    preds = predictions_by_view(cap)
    plane = cap.plane()
    maps = []
    for v in cap.views:
        masks, cls, sc = decode_view_predictions(cap, preds[v.id])
        cloud = cap.load_cloud(v)
        maps.append(view_map(v.id, masks, cls, sc, cap.camera, v.ee2base, cap.cam2ee, plane, cloud, radius))
    return maps


def vote_incrementally(view_maps, n_classes: int, match_iou: float = 0.3,
                       assign_first: bool = True) -> list[FinalMap]:
    """The final map after each added view (the paper's incremental protocol)."""
    mv = MultiViewMap(n_classes, match_iou, assign_first)
    out = []
    for vm in view_maps:
        mv.add_view(vm)
        out.append(mv.result())
    return out


def map_capture(cap: Capture, match_iou: float = 0.3, radius: int = 4, assign_first: bool = True) -> MappingRun:
    """Lift every view and vote incrementally."""
    vms = lift_capture(cap, radius)
    return MappingRun(cap, vms, vote_incrementally(vms, len(cap.classes), match_iou, assign_first))
