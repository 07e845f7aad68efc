"""``table selfcal``: read a capture's views, calibrate from the scene, write a capture folder.

The folder written holds only ``capture.json``: the estimated intrinsics, ``cam2ee`` and table
plane, what the estimate is worth (``selfcal``: residual, standard deviations, statistics) and the
views, whose images are referenced through ``images_root`` rather than copied. ``table detect`` and
``table map`` read it like any capture.
"""

from __future__ import annotations

import time
from pathlib import Path

import cv2
import numpy as np

from surgvision.errors import InputError
from surgvision.geometry.camera import PinholeCamera
from surgvision.geometry.matching import detect_features
from surgvision.io.atomic import write_json
from surgvision.io.images import is_black, read_rgb
from surgvision.mapping.capture import Capture, View, a0_views, capture_to_dict, is_a0_layout, read_capture
from surgvision.mapping.selfcal import check_rotations, self_calibrate


def check_guess(guess, width: int, height: int, fld: str = "intrinsics_guess") -> PinholeCamera:
    """An intrinsics guess ``(fx, fy, cx, cy)`` for images of ``width x height``, validated.

    Parameters
    ----------
    guess : sequence of 4 float
        Focal lengths and principal point, pixels.
    width, height : int
        Image size.
    fld : str
        The field named in errors.

    Returns
    -------
    camera : PinholeCamera
        The guess, for images of ``width x height``.

    Raises
    ------
    InputError
        Not 4 finite numbers, a focal length that is not positive, or a principal point outside the image.
    """
    g = np.asarray(guess, float).ravel()
    if g.shape != (4,) or not np.isfinite(g).all():
        raise InputError(f"expected 4 numbers FX,FY,CX,CY, got {list(guess)}", field=fld)
    fx, fy, cx, cy = g
    if fx <= 0 or fy <= 0:
        raise InputError(f"focal lengths must be positive, got fx={fx:g}, fy={fy:g}", field=fld)
    if not (0 <= cx < width and 0 <= cy < height):
        raise InputError(f"principal point ({cx:g}, {cy:g}) lies outside the {width}x{height} image", field=fld)
    return PinholeCamera(float(fx), float(fy), float(cx), float(cy), width, height)


def _views(path: Path):
    """``(views, source, capture or None)`` of a capture folder or the A0 layout."""
    if path.is_dir() and is_a0_layout(path) and not (path / "capture.json").exists():
        return a0_views(path), path, None
    cap = read_capture(path, calibrated=False)  # what it lacks is what selfcal estimates
    return cap.views, cap.source, cap


def _images(views, source):
    """Grey images of the views, all of one size, and where the colour stream is black (no features)."""
    grey, masks = [], []
    for i, v in enumerate(views):
        if v.image is None:
            raise InputError("view has no image to calibrate from", source, f"views[{i}].image")
        rgb = read_rgb(v.image)
        if grey and rgb.shape[:2] != grey[0].shape:
            raise InputError(f"image is {rgb.shape[1]}x{rgb.shape[0]} but the first view's is "
                             f"{grey[0].shape[1]}x{grey[0].shape[0]}: all views must come from one camera",
                             v.image, f"views[{i}].image")
        grey.append(cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY))
        # black pixels are invalid depth (A0 and rendered views): their edges are not on the scene
        masks.append(cv2.erode((~is_black(rgb)).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0)
    return grey, masks


def selfcal_job(capture, out, intrinsics: PinholeCamera | None = None, guess=None, refine: bool = False,
                seed: int = 0) -> dict:
    """Calibrate a capture from its own views and write the calibrated capture folder ``out``.

    Parameters
    ----------
    capture : str or Path
        A capture folder (its ``capture.json``) or the authors' A0 layout.
    out : str or Path
        Folder for the new ``capture.json``.
    intrinsics : PinholeCamera, optional
        Known intrinsics (default: the capture's own; A0 has none).
    guess : sequence of 4 float, optional
        ``(fx, fy, cx, cy)`` to start from instead (:func:`check_guess`); implies ``refine``.
    refine : bool
        Also estimate the focal scale and the principal point.
    seed : int
        Seed of :func:`~surgvision.mapping.selfcal.self_calibrate`.

    Returns
    -------
    dict
        Summary: capture, views, seconds, residual_px, cam2ee, table_plane, intrinsics, std, stats.

    Raises
    ------
    InputError
        Fewer than 3 views, poses without rotation or about one axis, images of different sizes,
        no intrinsics, or an intrinsics guess that is not positive or outside the image.
    CalibrationError
        Too few feature tracks.
    """
    t0 = time.perf_counter()
    path = Path(capture)
    if not path.exists():
        raise InputError("no such capture", source=path)
    views, source, cap = _views(path)
    check_rotations([v.ee2base for v in views], source)
    grey, masks = _images(views, source)
    h, w = grey[0].shape
    if guess is not None:
        if intrinsics is not None:
            raise InputError("give known intrinsics or a guess, not both", field="intrinsics, intrinsics_guess")
        camera, refine = check_guess(guess, w, h), True
    else:
        camera = intrinsics or (cap.camera if cap is not None else None)
        if camera is None:
            what = "the A0 layout has" if cap is None else "the capture has"
            raise InputError(f"{what} no intrinsics: give them, or a guess to refine", source, "intrinsics")
    if (camera.width, camera.height) != (w, h):
        raise InputError(f"intrinsics are for {camera.width}x{camera.height} images but the views are {w}x{h}",
                         field="intrinsics")
    feats = [detect_features(g, mask=m) for g, m in zip(grey, masks)]
    res = self_calibrate(feats, [v.ee2base for v in views], camera, refine, shape=(h, w), seed=seed, images=grey,
                         masks=masks)
    out = Path(out)
    img_root = Path((cap.images_root or cap.root) if cap is not None else path).resolve()
    # images referenced in place; clouds are not carried over (they would lie outside the new folder)
    refs = [View(v.id, v.pose, v.ee2base, Path(v.image).resolve()) for v in views]
    new = Capture(out, res.camera, res.cam2ee, list(cap.classes) if cap is not None else [], refs, res.plane,
                  name=cap.name if cap is not None else path.name, images_root=img_root)
    doc = capture_to_dict(new)
    seconds = time.perf_counter() - t0
    # no timing in the file: the same inputs give the same capture.json (the summary has the seconds)
    doc["selfcal"] = {"source": str(source), "refined_intrinsics": bool(refine), "intrinsics_start": camera.to_dict(),
                      **res.to_dict()}
    write_json(out / "capture.json", doc)
    return {"capture": new.name, "views": len(views), "seconds": seconds, "residual_px": res.residual_px,
            "cam2ee": res.cam2ee.tolist(), "table_plane": res.plane.to_dict(), "intrinsics": res.camera.to_dict(),
            "std": res.std, "stats": res.stats}
