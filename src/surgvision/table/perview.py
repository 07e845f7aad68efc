"""Per-view instrument detectors behind one interface: train, load, validate (``table train/val``).

A detector maps an RGB view to :class:`~surgvision.table.classical.Instances` (masks, class ids,
scores), exported as COCO results; the voting reads only those (``table detect``,
:mod:`surgvision.table.detect_capture`). Backends: ``classical`` (:mod:`surgvision.table.classical`)
and ``maskrcnn`` (:mod:`surgvision.table.maskrcnn`, the optional PyTorch extra).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from surgvision.errors import InputError

BACKENDS = ("classical", "maskrcnn")


def train(data, backend: str = "classical", out=None, seed: int = 0, progress: bool = True, options=None):
    """Train a detector and write it to ``out`` (``.npz`` + ``.json``); returns the detector.

    ``data`` is a singles folder (:func:`surgvision.table.instruments.list_singles`) or a
    label-image folder (``im_N.png`` + ``masks/``, e.g. from ``table compose``; its images without
    instruments are the empty tables). Features are cached beside ``out`` (``out.cache/``) while
    training, so that an interrupted run resumes; the cache is removed when the model is written.

    ``backend="maskrcnn"`` trains torchvision's Mask R-CNN on a label-image folder into the run
    folder ``out`` (:func:`surgvision.table.maskrcnn.train_maskrcnn`); ``options`` are its
    :class:`~surgvision.table.maskrcnn.MaskRCNNConfig` fields plus ``val`` and ``max_steps``."""
    import shutil

    from surgvision.table.classical import ClassicalDetector

    if backend not in BACKENDS:
        raise InputError(f"unknown backend {backend!r}; available: {', '.join(BACKENDS)}", field="--backend")
    options = {k: v for k, v in (options or {}).items() if v is not None}
    root = Path(data)
    if backend == "maskrcnn":
        from surgvision.table.maskrcnn import (
            MaskRCNNConfig,
            require_torch,
            train_maskrcnn,
        )

        require_torch()
        if out is None:
            raise InputError("a Mask R-CNN run needs an output folder", field="--out")
        if not (root / "masks").is_dir():
            raise InputError("Mask R-CNN trains on a label-image folder (im_N.png + masks/), e.g. from "
                             "'table compose'", source=root)
        val, max_steps = options.pop("val", None), options.pop("max_steps", None)
        cfg = MaskRCNNConfig(seed=seed, **options).validate()
        return train_maskrcnn(root, out, cfg, val=val, progress=progress, max_steps=max_steps)
    if options:
        raise InputError(f"{', '.join('--' + k.replace('_', '-') for k in options)}: only for --backend maskrcnn",
                         field="--backend")
    cache = None if out is None else Path(out).with_suffix(".cache")
    if (root / "masks").is_dir() and not (root / "inst_00").is_dir():
        samples, backgrounds, names = labelled_samples(root)
        det = ClassicalDetector(names).fit_samples(samples, backgrounds, seed=seed, progress=progress, cache=cache)
    else:
        from surgvision.table.instruments import list_singles

        views, backgrounds, names = list_singles(root)
        det = ClassicalDetector(names).fit(views, backgrounds, seed=seed, progress=progress, cache=cache)
    if out is not None:
        det.save(out)
        shutil.rmtree(cache, ignore_errors=True)
    return det


def labelled_samples(folder, require_empty: bool = True):
    """Training samples of a label-image folder: ``(samples, empty-table images, class names)``.

    Class names come from ``compose.json`` or ``annotations.json`` when present, else
    ``inst_XX`` for ids 1..max."""
    import re

    from surgvision.io.jsonfile import read_json
    from surgvision.table.classical import TrainingSample
    from surgvision.table.instruments import read_mask, read_rgb

    root = Path(folder)
    images = sorted((q for q in root.iterdir() if q.suffix.lower() == ".png"),
                    key=lambda q: [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", q.name)])
    if not images:
        raise InputError("no .png images", source=root)
    samples, empty, max_id = [], [], 0  # empty: images without instruments (the empty tables)
    for q in images:
        m = root / "masks" / q.name
        if not m.is_file():
            raise InputError("image without its label image", source=q, field=f"masks/{q.name}")
        ids = np.unique(read_mask(m, binary=False))
        ids = ids[ids > 0]
        if not ids.size:
            empty.append(q)
            continue
        max_id = max(max_id, int(ids.max()))

        def load(q=q, m=m):
            im = read_rgb(q)
            lab = read_mask(m, im.shape, binary=False)
            return im, [(lab == c, int(c)) for c in np.unique(lab) if c > 0]

        samples.append(TrainingSample(q, (q, m), load))
    if require_empty and not empty:
        raise InputError("no image without instruments: the cloth model needs empty tables "
                         "('table compose' writes some)", source=root)
    names = None
    for meta_file in ("compose.json", "annotations.json"):
        if (root / meta_file).is_file():
            meta = read_json(root / meta_file, "dataset metadata")
            if not isinstance(meta, dict):
                raise InputError("expected an object", root / meta_file)
            names = meta.get("class_names") if meta_file == "compose.json" else \
                [c.get("name") for c in sorted(meta.get("categories", []), key=lambda c: c.get("id", 0))]
            if not isinstance(names, list) or not all(isinstance(n, str) for n in names) or len(names) < max_id:
                raise InputError(f"class names must be strings covering ids 1..{max_id}", root / meta_file,
                                 "class_names" if meta_file == "compose.json" else "categories")
            break
    names = names or [f"inst_{c:02d}" for c in range(max_id)]
    return samples, empty, names


def resolve_model(path) -> Path:
    """A model's base path (``M`` for ``M.json`` + arrays); a Mask R-CNN run folder stands for
    its exported ``model``."""
    p = Path(path)
    if p.is_dir() and (p / "model.json").is_file():
        return p / "model"
    return p.with_suffix("") if p.suffix in (".json", ".npz", ".pt") else p


def load(path):
    """Load a detector model (the backend is named in its JSON)."""
    from surgvision.io.jsonfile import read_json
    from surgvision.table.classical import load_classical

    base = resolve_model(path)
    jpath = Path(str(base) + ".json")
    meta = read_json(jpath, "detector metadata")
    backend = meta.get("backend") if isinstance(meta, dict) else None
    if backend == "maskrcnn":
        from surgvision.table.maskrcnn import load_maskrcnn, require_torch

        require_torch()
        return load_maskrcnn(base)
    if backend != "classical":
        raise InputError(f"unknown detector backend {backend!r}", jpath, "backend")
    return load_classical(base)


def validate(det, data, progress: bool = True) -> tuple[dict, dict, list[dict]]:
    """COCO box and mask AP of ``det`` on a label-image folder; returns (report, gt, results)."""
    import time

    from surgvision.log import progress as bar
    from surgvision.table.detval import coco_ap, predictions_to_coco
    from surgvision.table.instruments import label_images_to_coco, read_rgb

    gt, paths = label_images_to_coco(data, len(det.class_names))
    gt["categories"] = [{"id": c + 1, "name": n} for c, n in enumerate(det.class_names)]
    results, times = [], []
    for im, p in zip(gt["images"], bar(paths, "views", enabled=None if progress else False)):
        img = read_rgb(p)
        t0 = time.perf_counter()
        inst = det.predict(img)
        times.append(time.perf_counter() - t0)
        results += predictions_to_coco(inst, im["id"])
    report = coco_ap(gt, results)
    report["images"] = len(paths)
    report["instances"] = len(gt["annotations"])
    report["median_predict_s"] = round(float(np.median(times)), 4)
    report["confusion"] = confusion(gt, results, len(det.class_names))
    return report, gt, results


def confusion(gt: dict, results: list[dict], n_classes: int, iou: float = 0.5) -> list[list[int]]:
    """Rows: true class 1..n; columns: predicted class 1..n, then "missed". Each annotated instance
    takes the class of the highest-scoring prediction whose mask overlaps it with IoU >= ``iou``."""
    from pycocotools import mask as mask_utils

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


def plot_validation(report: dict, class_names, path) -> None:
    """Confusion matrix, per-class mask/box AP and precision-recall curves at IoU 0.5 and 0.75,
    one PNG (written atomically)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from surgvision.io.atomic import atomic_path

    C = np.array(report["confusion"])
    fig, (a, b, pr) = plt.subplots(1, 3, figsize=(20, 6), gridspec_kw={"width_ratios": [1.2, 1.2, 0.8]})
    a.imshow(C, cmap="Blues")
    a.set_xticks(range(C.shape[1]), [n[-2:] for n in class_names] + ["miss"], rotation=90)
    a.set_yticks(range(C.shape[0]), class_names)
    for (i, j), v in np.ndenumerate(C):
        if v:
            a.text(j, i, str(v), ha="center", va="center", fontsize=7)
    a.set_xlabel("predicted (best-scoring mask with IoU >= 0.5)")
    a.set_title("confusion on the validation instances")
    x = np.arange(len(class_names))
    for k, (kind, off) in enumerate((("segm", -0.2), ("bbox", 0.2))):
        per = report[kind]["per_class_AP"]
        b.bar(x + off, [per.get(n, 0.0) for n in class_names], 0.4,
              label=f"{'mask' if kind == 'segm' else 'box'} AP (all {report[kind]['AP']}, AP50 {report[kind]['AP50']})")
    b.set_xticks(x, class_names, rotation=90)
    b.set_ylabel("AP (IoU 0.5:0.95), %")
    b.legend()
    recall = np.linspace(0, 1, 101)
    for kind, colour in (("segm", "C0"), ("bbox", "C1")):
        for key, style in (("pr50", "-"), ("pr75", "--")):
            curve = report[kind].get(key) or []
            if curve:
                pr.plot(recall, curve, style, color=colour,
                        label=f"{'mask' if kind == 'segm' else 'box'} IoU {0.5 if key == 'pr50' else 0.75}")
    pr.set_xlabel("recall")
    pr.set_ylabel("precision (mean over classes)")
    pr.set_xlim(0, 1)
    pr.set_ylim(0, 1.02)
    pr.set_title("precision-recall")
    pr.legend()
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)
