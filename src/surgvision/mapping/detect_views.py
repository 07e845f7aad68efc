"""Run a per-view detector over captures: COCO results per capture, named in its ``capture.json``.

This is the seam between pixels and the voting (MVVS paper, Fig. 3b → 3c: the detector's predictions
per view feed the location maps): the mapping reads only the COCO results, so a capture filled by
any detector (classical, Mask R-CNN, an outside model) maps the same way. ``predictions.json`` is
written first and ``capture.json`` rewritten after it (both atomically), so an interrupted run
leaves each capture either as it was or complete; a capture whose ``capture.json`` already names
this file as predictions of the same model file, ``--top`` and image contents is skipped (resume).
"""

from __future__ import annotations

import time

import numpy as np

from surgvision.detection import load_detector, model_stamp
from surgvision.errors import InputError
from surgvision.io.atomic import write_json
from surgvision.io.digest import files_digest
from surgvision.io.images import read_rgb
from surgvision.io.jsonfile import read_json
from surgvision.log import progress as bar
from surgvision.mapping.capture import find_captures, read_capture


def detect_capture(cap_path, det, stamp: str, out_name: str = "predictions.json", force: bool = False,
                   top: int = 1) -> dict:
    """Predict every view of one capture; returns a summary (views, predictions, ms per view).

    ``top`` = 1 keeps one class per instance: the voting counts each prediction as a detection, so
    the ranked second guesses that COCO AP rewards (``table val``) would be redundant detections
    here (the paper's "redundant" error).

    Parameters
    ----------
    cap_path : str or Path
        The capture folder or its ``capture.json``.
    det : Detector
        A loaded detector (:func:`~surgvision.detection.load_detector`) with the capture's classes,
        in the same order.
    stamp : str
        Model stamp (:func:`~surgvision.detection.model_stamp`); recorded with ``/topN/IMAGES``
        appended as ``predicted_by`` in ``capture.json``, ``IMAGES`` the first 16 hex digits of
        a SHA-256 over the views' image files (names, sizes and contents).
    out_name : str
        File name of the COCO results, in the capture folder.
    force : bool
        Predict even when ``capture.json`` already names ``out_name`` as predictions of the same
        stamp, top and images.
    top : int
        Classes kept per instance.

    Returns
    -------
    dict
        ``capture`` (name) and either ``skipped: True`` or ``views``, ``predictions`` (count) and
        ``median_ms_per_view``.

    Raises
    ------
    InputError
        An invalid capture, classes other than the model's (a capture without classes takes the
        model's), a view without an image, or an image
        of another size than the intrinsics.
    """
    cap = read_capture(cap_path)
    raw = read_json(cap.source, "capture")
    for i, v in enumerate(cap.views):
        if v.image is None:
            raise InputError("view has no image to detect on", cap.source, f"views[{i}].image")
    # the model, the setting and the images' content: new images under the same names are predicted again
    stamp = f"{stamp}/top{top}/{files_digest([v.image for v in cap.views], mtime=False)[:16]}"
    out_path = cap.root / out_name
    if (not force and raw.get("predicted_by") == stamp and cap.predictions is not None
            and cap.predictions.resolve() == out_path.resolve() and out_path.is_file()):
        return {"capture": cap.name, "skipped": True}
    if not cap.classes:  # a capture from 'table selfcal': it takes the model's class list
        cap.classes = list(det.class_names)
        raw["classes"] = cap.classes
    if list(cap.classes) != list(det.class_names):
        raise InputError(f"the capture's classes {cap.classes[:3]}... are not the model's "
                         f"{det.class_names[:3]}... (same names, same order)", cap.source, "classes")
    results, times = [], []
    for v in cap.views:
        img = read_rgb(v.image)
        if img.shape[:2] != (cap.camera.height, cap.camera.width):
            raise InputError(f"image is {img.shape[1]}x{img.shape[0]} but the intrinsics say "
                             f"{cap.camera.width}x{cap.camera.height}", v.image)
        t0 = time.perf_counter()
        inst = det.predict(img, top=top)
        times.append(time.perf_counter() - t0)
        results += inst.to_coco(v.id)
    write_json(out_path, results, indent=None)
    raw["predictions"] = out_name
    raw["predicted_by"] = stamp
    write_json(cap.source, raw)
    return {"capture": cap.name, "views": len(cap.views), "predictions": len(results),
            "median_ms_per_view": round(1e3 * float(np.median(times)), 1)}


def detect_dataset(path, model_path, force: bool = False, top: int = 1, show_progress: bool | None = None) -> list[dict]:
    """:func:`detect_capture` for a capture folder or every capture below ``path``.

    Parameters
    ----------
    path : str or Path
        A capture folder, or a folder of captures (:func:`~surgvision.mapping.capture.find_captures`).
    model_path : str or Path
        The detector model (:func:`~surgvision.detection.load_detector`).
    force : bool
        Predict even captures already predicted by this model.
    top : int
        Classes kept per instance.
    show_progress : bool, optional
        Progress bar on stderr; None: on when stderr is a terminal.

    Returns
    -------
    list of dict
        The summary of :func:`detect_capture` per capture.

    Raises
    ------
    InputError
        No captures, an unreadable model, or a capture with bad input.
    """
    det = load_detector(model_path)
    stamp = model_stamp(model_path)
    caps = find_captures(path)
    return [detect_capture(c, det, stamp, force=force, top=top)
            for c in bar(caps, "captures", enabled=show_progress)]
