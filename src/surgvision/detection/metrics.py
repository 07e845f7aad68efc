"""COCO box and mask AP of per-view instrument predictions (pycocotools), per class and overall."""

from __future__ import annotations

import contextlib
import io
import time

import numpy as np
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO
from pycocotools.cocoeval import COCOeval

from surgvision.detection.datasets import label_images_to_coco
from surgvision.io.images import read_rgb
from surgvision.log import progress as bar


def coco_ap(gt: dict, results: list[dict]) -> dict:
    """COCO box and mask AP of per-view predictions (pycocotools), in percent.

    Per-class AP is COCOeval's precision averaged over recall and IoU thresholds for that class (all
    areas, 100 detections); classes without ground truth are left out.

    Parameters
    ----------
    gt : dict
        COCO ground truth: ``images``, ``annotations``, ``categories``
        (:func:`~surgvision.detection.datasets.label_images_to_coco`).
    results : list of dict
        COCO results (:meth:`~surgvision.detection.instances.Instances.to_coco`).

    Returns
    -------
    dict
        Per kind, ``"bbox"`` and ``"segm"``: ``AP`` (IoU 0.5:0.95), ``AP50``, ``per_class_AP`` by class
        name, and ``pr50`` and ``pr75``, the precision at the 101 recall points at IoU 0.5 and 0.75,
        averaged over the classes (absent, and every AP 0, where there are no results).
    """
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


def validate_detector(det, data, show_progress: bool | None = None) -> tuple[dict, dict, list[dict]]:
    """COCO box and mask AP of a detector on a label-image folder.

    Parameters
    ----------
    det : Detector
        A trained detector; its ``predict`` is called with its defaults.
    data : str or Path
        A label-image folder (``im_N.png`` + ``masks/``).
    show_progress : bool, optional
        Progress bar on stderr: None (default) when stderr is a terminal, True always, False never.

    Returns
    -------
    report : dict
        :func:`coco_ap` plus ``images``, ``instances``, ``median_predict_s``, ``confusion``
        (:func:`confusion`), ``single_view`` (:func:`single_view_figures`) and ``class_names`` (its rows' and columns' classes; soft voting reads
        the matrix as ``P(class | predicted label)``).
    gt : dict
        The COCO ground truth, categories named by ``det.class_names``.
    results : list of dict
        The COCO results of every view.

    Raises
    ------
    InputError
        A folder of the wrong layout, or a class id the detector does not know.
    """
    gt, paths = label_images_to_coco(data, len(det.class_names))
    gt["categories"] = [{"id": c + 1, "name": n} for c, n in enumerate(det.class_names)]
    results, times = [], []
    for im, p in zip(gt["images"], bar(paths, "views", enabled=show_progress)):
        img = read_rgb(p)
        t0 = time.perf_counter()
        inst = det.predict(img)
        times.append(time.perf_counter() - t0)
        results += inst.to_coco(im["id"])
    report = coco_ap(gt, results)
    report["images"] = len(paths)
    report["instances"] = len(gt["annotations"])
    report["median_predict_s"] = round(float(np.median(times)), 4)
    report["confusion"] = confusion(gt, results, len(det.class_names))
    report["single_view"] = single_view_figures(gt, results)
    report["class_names"] = list(det.class_names)
    return report, gt, results


def confusion(gt: dict, results: list[dict], n_classes: int, iou: float = 0.5) -> list[list[int]]:
    """Confusion matrix of annotated instances against predicted classes.

    Each annotated instance takes the class of the highest-scoring prediction of its image whose mask
    overlaps it with IoU >= ``iou``, or "missed".

    Parameters
    ----------
    gt : dict
        COCO ground truth with RLE segmentations.
    results : list of dict
        COCO results with RLE segmentations.
    n_classes : int
        Number of classes (category ids 1..n).
    iou : float
        Smallest mask IoU of a prediction that counts for an instance.

    Returns
    -------
    list of list of int
        ``(n_classes, n_classes + 1)``: rows the true class 1..n, columns the predicted class 1..n,
        then "missed".
    """
    C = np.zeros((n_classes, n_classes + 1), int)
    by_image: dict = {}
    for r in results:
        by_image.setdefault(r["image_id"], []).append(r)
    for a in gt["annotations"]:
        preds = sorted(by_image.get(a["image_id"], []), key=lambda r: -r["score"])
        g = {"size": a["segmentation"]["size"], "counts": a["segmentation"]["counts"].encode("ascii")}
        col = n_classes
        if preds:
            d = [{"size": r["segmentation"]["size"], "counts": r["segmentation"]["counts"].encode("ascii")} for r in preds]
            ious = mask_utils.iou(d, [g], [0])[:, 0]
            hit = np.flatnonzero(ious >= iou)
            if hit.size:
                col = preds[hit[0]]["category_id"] - 1
        C[a["category_id"] - 1, col] += 1
    return C.tolist()


def single_view_figures(gt: dict, results: list[dict], iou: float = 0.5, cover: float = 0.5) -> dict:
    """How a detector's single views go wrong, per annotated instrument: named right, merged, cut.

    The figures the multi-view twin is calibrated on (real validation images against rendered home
    views): an instrument is **named right** when the highest-scoring prediction overlapping it with
    mask IoU >= ``iou`` has its class; **merged** when one prediction covers at least ``cover`` of it
    and of another instrument of the same image (two instruments taken for one); **cut by the frame**
    when its mask touches the image border.

    Parameters
    ----------
    gt : dict
        COCO ground truth with RLE segmentations.
    results : list of dict
        COCO results with RLE segmentations.
    iou : float
        Smallest mask IoU of a prediction that names an instrument.
    cover : float
        Share of each of two instruments one prediction must cover for a merge.

    Returns
    -------
    dict
        ``instruments`` (count) and the shares ``named_right``, ``merged`` and ``cut_by_frame``, each
        in [0, 1] (None without instruments).
    """
    def rle(r):
        return {"size": r["segmentation"]["size"], "counts": r["segmentation"]["counts"].encode("ascii")}

    by_image: dict = {}
    for r in results:
        by_image.setdefault(r["image_id"], []).append(r)
    anns: dict = {}
    for a in gt["annotations"]:
        anns.setdefault(a["image_id"], []).append(a)
    n = right = merged = cut = 0
    for img, gs in anns.items():
        g = [rle(a) for a in gs]
        preds = sorted(by_image.get(img, []), key=lambda r: -r["score"])
        d = [rle(r) for r in preds]
        n += len(gs)
        for a, m in zip(gs, mask_utils.decode(g).transpose(2, 0, 1)):
            cut += bool(m[0].any() or m[-1].any() or m[:, 0].any() or m[:, -1].any())
        if not d:
            continue
        ious = np.asarray(mask_utils.iou(d, g, [0] * len(g))).reshape(len(d), len(g))
        covered = np.asarray(mask_utils.iou(g, d, [1] * len(d))).reshape(len(g), len(d))  # inter / area(gt)
        for j, a in enumerate(gs):
            hit = np.flatnonzero(ious[:, j] >= iou)
            right += bool(hit.size) and preds[hit[0]]["category_id"] == a["category_id"]
            merged += bool(any(covered[j, i] >= cover and (np.delete(covered[:, i], j) >= cover).any()
                               for i in range(len(d))))
    share = (lambda k: round(k / n, 4)) if n else (lambda k: None)
    return {"instruments": n, "named_right": share(right), "merged": share(merged), "cut_by_frame": share(cut)}
