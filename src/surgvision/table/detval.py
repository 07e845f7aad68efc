"""COCO box and mask AP of per-view instrument predictions (pycocotools), per class and overall."""

from __future__ import annotations

import contextlib
import io

import numpy as np


def predictions_to_coco(instances, image_id: int) -> list[dict]:
    """COCO results (RLE masks, boxes, scores) of one view's :class:`~surgvision.table.classical.Instances`."""
    from surgvision.io.coco import encode_mask

    out = []
    for m, c, s in zip(instances.masks, instances.class_ids, instances.scores):
        ys, xs = np.nonzero(m)
        out.append({"image_id": int(image_id), "category_id": int(c), "score": float(s),
                    "segmentation": encode_mask(m),
                    "bbox": [float(xs.min()), float(ys.min()), float(xs.max() - xs.min() + 1),
                             float(ys.max() - ys.min() + 1)]})
    return out


def coco_ap(gt: dict, results: list[dict]) -> dict:
    """AP (IoU 0.5:0.95), AP50 and per-class AP for ``bbox`` and ``segm``, in percent.

    Per-class AP is COCOeval's precision averaged over recall and IoU thresholds for that class
    (all areas, 100 detections); classes without ground truth are left out."""
    from pycocotools.coco import COCO
    from pycocotools.cocoeval import COCOeval

    quiet = io.StringIO()
    with contextlib.redirect_stdout(quiet):
        cg = COCO()
        cg.dataset = {k: v for k, v in gt.items()}
        cg.createIndex()
        cd = cg.loadRes(results) if results else None
    out = {}
    names = {c["id"]: c["name"] for c in gt["categories"]}
    for kind in ("bbox", "segm"):
        if cd is None:
            out[kind] = {"AP": 0.0, "AP50": 0.0, "per_class_AP": {}}
            continue
        ev = COCOeval(cg, cd, kind)
        with contextlib.redirect_stdout(quiet):
            ev.evaluate()
            ev.accumulate()
            ev.summarize()
        prec = ev.eval["precision"]  # (T, R, K, A, M)
        per = {}
        for k, cid in enumerate(ev.params.catIds):
            p = prec[:, :, k, 0, -1]
            if (p > -1).any():
                per[names[cid]] = round(float(p[p > -1].mean()) * 100, 1)
        out[kind] = {"AP": round(float(ev.stats[0]) * 100, 1), "AP50": round(float(ev.stats[1]) * 100, 1),
                     "per_class_AP": per, "pr50": _pr_curve(prec, 0), "pr75": _pr_curve(prec, 5)}
    return out


def _pr_curve(prec, t: int) -> list:
    """COCOeval's interpolated precision at the 101 recall points for IoU threshold index ``t``
    (0 = 0.5, 5 = 0.75), averaged over the classes that have ground truth; -1 where no class
    reaches that recall. Its mean (with -1 as 0) is that threshold's AP."""
    p = prec[t, :, :, 0, -1]  # (R, K)
    has = (p > -1).any(axis=0)
    if not has.any():
        return []
    return [round(float(v), 4) for v in np.where(p[:, has] > -1, p[:, has], 0).mean(axis=1)]
