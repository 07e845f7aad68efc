"""Run a per-view detector over captures: COCO results per capture, named in its ``capture.json``.

This is the seam between pixels and the voting (MVVS paper, Fig. 3b → 3c: the detector's predictions
per view feed the location maps): the mapping reads only the COCO results, so a capture filled by
any detector (classical, Mask R-CNN, an outside model) maps the same way. ``predictions.json`` is
written first and ``capture.json`` rewritten after it (both atomically), so an interrupted run
leaves each capture either as it was or complete; a capture whose ``capture.json`` already names
this file as predictions of the same model file, ``--top``, scale and image contents is skipped
(resume).

With ``px_per_mm`` (the pixels per mm of the detector's training images) each view is resampled to
that scale before detection (:func:`surgvision.detection.rescale.predict_at_scale`), by its own
scale at the image centre (:func:`view_px_per_mm`).
"""

from __future__ import annotations

import time

import numpy as np

from surgvision.detection import load_detector, model_stamp
from surgvision.detection.rescale import predict_at_scale
from surgvision.errors import InputError
from surgvision.geometry.camera import valid_depth
from surgvision.io.atomic import write_json
from surgvision.io.digest import files_digest
from surgvision.io.images import read_rgb
from surgvision.io.jsonfile import read_json
from surgvision.log import progress as bar
from surgvision.mapping.capture import find_captures, read_capture
from surgvision.mapping.locmap import lift_pixels

# the central part of a view whose depth gives its scale: the table under the camera's axis, not
# the far edge of an oblique view
CENTRE_FRACTION = 1 / 3


def view_px_per_mm(cap, view) -> float:
    """Pixels per mm of table at the view's image centre, ``f / z`` (pinhole camera).

    ``z`` is the camera-frame depth of the table there: the median of the valid cloud points in the
    central third of the view (width and height), or, where the view has no valid depth there,
    the depth at which the principal ray meets the table plane (Eq. 1 of the MVVS paper, as the
    lifting's plane fallback).

    Parameters
    ----------
    cap : Capture
        The capture (camera, hand-eye, table plane or clouds).
    view : View
        One of its views.

    Returns
    -------
    float
        ``(fx + fy) / 2 / z``.

    Raises
    ------
    InputError
        No valid depth at the centre and no table plane (given or fitted), or a principal ray that
        does not meet the plane in front of the camera (field ``views[i].pose``).
    """
    cam = cap.camera
    f = 0.5 * (cam.fx + cam.fy)
    cloud = cap.load_cloud(view)
    if cloud is not None:
        H, W = cloud.shape[:2]
        h0, w0 = int(H * (1 - CENTRE_FRACTION) / 2), int(W * (1 - CENTRE_FRACTION) / 2)
        centre = cloud[h0:H - h0, w0:W - w0]
        ok = valid_depth(centre)
        if ok.any():
            return f / float(np.median(centre[..., 2][ok]))
    # the principal point lifted by the lifting's own plane fallback; its depth along the camera's axis
    (hit,), _ = lift_pixels([[cam.cx, cam.cy]], cam, view.ee2base, cap.cam2ee, cap.plane())
    if not np.all(np.isfinite(hit)):
        i = cap.views.index(view)
        raise InputError("the camera's axis does not meet the table plane in front of it: no scale for this view",
                         cap.source, f"views[{i}].pose")
    cam2base = view.ee2base @ cap.cam2ee
    return f / float((hit - cam2base[:3, 3]) @ cam2base[:3, 2])


def detect_capture(cap_path, det, stamp: str, out_name: str = "predictions.json", force: bool = False,
                   top: int = 1, px_per_mm: float | None = None) -> dict:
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
    px_per_mm : float, optional
        Pixels per mm of the detector's training images: each view is resampled by
        ``px_per_mm / view_px_per_mm`` before detection (:func:`view_px_per_mm`); recorded in the
        stamp as ``/pxP``. None: views are detected as they are.

    Returns
    -------
    dict
        ``capture`` (name) and either ``skipped: True`` or ``views``, ``predictions`` (count),
        ``median_ms_per_view`` and (with ``px_per_mm``) ``median_factor``, the views' median
        resampling factor.

    Raises
    ------
    InputError
        An invalid capture, classes other than the model's (a capture without classes takes the
        model's), a view without an image, or an image of another size than the intrinsics; with
        ``px_per_mm``, a view whose scale cannot be told (:func:`view_px_per_mm`) or is more than
        4 times off.
    """
    cap = read_capture(cap_path)
    raw = read_json(cap.source, "capture")
    for i, v in enumerate(cap.views):
        if v.image is None:
            raise InputError("view has no image to detect on", cap.source, f"views[{i}].image")
    # the model, the setting and the images' content: new images under the same names are predicted again
    scale = "" if px_per_mm is None else f"/px{float(px_per_mm):g}"
    stamp = f"{stamp}/top{top}{scale}/{files_digest([v.image for v in cap.views], mtime=False)[:16]}"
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
    results, times, factors = [], [], []
    for i, v in enumerate(cap.views):
        img = read_rgb(v.image)
        if img.shape[:2] != (cap.camera.height, cap.camera.width):
            raise InputError(f"image is {img.shape[1]}x{img.shape[0]} but the intrinsics say "
                             f"{cap.camera.width}x{cap.camera.height}", v.image)
        t0 = time.perf_counter()
        if px_per_mm is None:
            inst = det.predict(img, top=top)
        else:
            factors.append(float(px_per_mm) / view_px_per_mm(cap, v))
            try:
                inst = predict_at_scale(det, img, factors[-1], top=top)
            except InputError as e:
                raise InputError(f"{e.reason} (the view shows {px_per_mm / factors[-1]:.2f} px/mm, the "
                                 f"detector's images {px_per_mm:g})", cap.source, f"views[{i}]") from None
        times.append(time.perf_counter() - t0)
        results += inst.to_coco(v.id)
    write_json(out_path, results, indent=None)
    raw["predictions"] = out_name
    raw["predicted_by"] = stamp
    write_json(cap.source, raw)
    out = {"capture": cap.name, "views": len(cap.views), "predictions": len(results),
           "median_ms_per_view": round(1e3 * float(np.median(times)), 1)}
    if factors:
        out["median_factor"] = round(float(np.median(factors)), 3)
    return out


def detect_dataset(path, model_path, force: bool = False, top: int = 1, show_progress: bool | None = None,
                   px_per_mm: float | None = None) -> list[dict]:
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
    px_per_mm : float, optional
        The detector's pixels per mm: views resampled to it (:func:`detect_capture`).

    Returns
    -------
    list of dict
        The summary of :func:`detect_capture` per capture.

    Raises
    ------
    InputError
        No captures, an unreadable model, or a capture with bad input.
    """
    if px_per_mm is not None and not (np.isfinite(px_per_mm) and px_per_mm > 0):
        raise InputError(f"pixels per mm must be a positive number, got {px_per_mm}", field="px_per_mm")
    det = load_detector(model_path)
    stamp = model_stamp(model_path)
    caps = find_captures(path)
    return [detect_capture(c, det, stamp, force=force, top=top, px_per_mm=px_per_mm)
            for c in bar(caps, "captures", enabled=show_progress)]
