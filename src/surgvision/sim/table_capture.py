"""Write simulated scrub-nurse captures in the capture format (predictions only, no pixels).

Each arrangement is a folder ``arr_NN/`` with ``capture.json``, ``depth/view_K.png`` (16-bit, 0.1 mm
units, 0 = invalid depth), ``predictions.json`` (COCO results, RLE masks), ``ground_truth.geojson``
(the true minimal-area rectangles of the footprints), ``gt_home_coco.json`` (COCO annotations of the
home view, as the paper annotates) and ``sim.json`` (the injected errors, for diagnosis).
``capture.json`` is written last, so a folder without it is unfinished and is redone on resume.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import shapely

from surgvision.batch import InProcess, TaskFailure
from surgvision.errors import InputError
from surgvision.geometry.poses import matrix_from_xyzabc
from surgvision.geometry.viewpoints import PoseSampler
from surgvision.io.atomic import atomic_path, ensure_dir, write_json
from surgvision.io.coco import encode_mask
from surgvision.io.geojson import ground_truth_geojson, write_geojson
from surgvision.io.jsonfile import read_json
from surgvision.mapping.capture import Capture, View, capture_to_dict
from surgvision.sim.detector import DetectorProfile, class_distribution, draw_arrangement_errors, rate
from surgvision.sim.scene import CLASSES, Rig, random_arrangement

DEPTH_SCALE_MM = 0.1
THICKNESS_MM = 3.0
DATASET_FORMAT = "surgvision.simulated_dataset"


def claim_dataset(out: Path, settings: dict) -> None:
    """Record the settings of a simulated dataset in ``out/simulate.json``, or check them on resume.

    A rerun with the same settings resumes (finished captures are kept, more arrangements are
    added); captures made with other settings are never passed off as this run's: the run is
    refused, saying what differs and how to start afresh.

    Parameters
    ----------
    out : Path
        The dataset folder.
    settings : dict
        Everything a capture depends on except the number of arrangements (JSON-ready).

    Raises
    ------
    InputError
        ``out`` holds captures made with other settings, or captures of unknown settings (no
        ``simulate.json``), or cannot be written.
    """
    meta = out / "simulate.json"
    doc = {"format": DATASET_FORMAT, "version": 1, "settings": settings}
    if meta.is_file():
        old = read_json(meta, "simulation settings")
        prev = old.get("settings") if isinstance(old, dict) else None
        if prev != settings:
            prev = prev if isinstance(prev, dict) else {}
            diff = [k for k in sorted(set(settings) | set(prev)) if prev.get(k) != settings.get(k)]
            what = "; ".join(f"{k}: {prev.get(k)!r} there, {settings.get(k)!r} asked" for k in diff)
            raise InputError(f"the captures here were made with other settings ({what}); remove {out} or give "
                             "another folder to start afresh, or rerun with the same settings to resume",
                             source=meta, field=", ".join(diff) or "settings")
        return
    if out.is_dir() and any(out.glob("arr_*/capture.json")):
        raise InputError("holds captures of unknown settings (no simulate.json); remove them or give another "
                         "folder to start afresh", source=out)
    write_json(meta, doc)


def _rasterize(px, shape, rng=None, jitter=0.0, morph=0):
    H, W = shape
    p = np.asarray(px, float)
    if jitter and rng is not None:
        p = p + rng.normal(0.0, jitter, size=p.shape)
    m = np.zeros((H, W), np.uint8)
    cv2.fillPoly(m, [np.rint(p * 4).astype(np.int32)], 1, lineType=cv2.LINE_8, shift=2)
    if morph:
        k = np.ones((3, 3), np.uint8)
        m = cv2.dilate(m, k) if morph > 0 else cv2.erode(m, k)
    return m


def _holes(shape, frac, rng, scale=6.0):
    """A boolean map of blob-shaped holes covering about ``frac`` of the pixels."""
    if frac <= 0:
        return np.zeros(shape, bool)
    noise = rng.normal(size=shape).astype(np.float32)
    noise = cv2.GaussianBlur(noise, (0, 0), scale)
    thr = np.quantile(noise, 1.0 - frac)
    return noise > thr


def _tilt(rig: Rig, ee2base) -> float:
    axis = rig.cam2base(ee2base)[:3, 2]
    return float(np.arccos(np.clip(-axis @ np.asarray(rig.plane.normal), -1, 1)))


def _visible_fraction(poly_uv, view_uv) -> float:
    """Share of a footprint's area inside the view's footprint on the table."""
    if not np.all(np.isfinite(view_uv)):
        return 0.0
    p = shapely.Polygon(poly_uv)
    return float(p.intersection(shapely.Polygon(view_uv)).area / p.area)


@dataclass
class _Scene:
    """What stays fixed over the views of one simulated capture."""

    rig: Rig
    profile: DetectorProfile
    arr: object
    polys: list
    errs: object
    miss_rate: np.ndarray
    conf_rate: np.ndarray
    pix: np.ndarray


def _view_direction(scene: _Scene, i: int, cam_pos) -> np.ndarray:
    """Unit vector from instrument ``i`` to the camera, in the instrument's own frame."""
    d = cam_pos - scene.rig.plane.to_3d(scene.arr.centres[i])
    d /= np.linalg.norm(d)
    ca, sa = np.cos(-scene.arr.angles[i]), np.sin(-scene.arr.angles[i])
    return np.array([ca * d[0] - sa * d[1], sa * d[0] + ca * d[1], d[2]])


def _instrument_predictions(scene: _Scene, i, ee2base, view_uv, tilt, quality, cam_pos, rng, vid,
                            records, injected, shape) -> np.ndarray | None:
    """Predictions of instrument ``i`` in one view (appended to ``records``); returns its true mask."""
    px, front = scene.rig.project_table(ee2base, scene.polys[i])
    if not front.all():
        return None
    true_mask = _rasterize(px, shape)
    prof = scene.profile
    f = _visible_fraction(scene.polys[i], view_uv)
    if f < prof.min_visible:
        return true_mask
    d_local = _view_direction(scene, i, cam_pos)
    e = scene.errs.instruments[i]
    k = int(scene.arr.classes[i])
    if vid > 1 and k not in prof.weak_classes:
        quality = quality * prof.later_view_rate
    if e.miss.uniform(d_local) < rate(scene.miss_rate[k], tilt, f, quality, prof):
        injected.append({"view": vid, "instrument": i, "error": "miss"})
        return true_mask
    cls = k
    if e.confusion.uniform(d_local) < rate(scene.conf_rate[k], tilt, f, quality, prof):
        cls = e.confused_as
        injected.append({"view": vid, "instrument": i, "error": "confusion", "as": cls})
    mask = _rasterize(px, shape, rng, prof.mask_jitter_px, int(rng.integers(-1, 2)))
    if mask.any():
        records.append((mask, cls, float(rng.uniform(0.7, 1.0) if cls == k else rng.uniform(0.5, 0.9))))
    if e.redundant.uniform(d_local) < rate(prof.redundant, tilt, f, quality, prof):
        ppx, pfront = scene.rig.project_table(ee2base, scene.arr.partial_polygon(i, e.redundant_frac))
        if pfront.all():
            rm = _rasterize(ppx, shape, rng, prof.mask_jitter_px)
            if rm.any():
                rcls = e.confused_as if e.redundant_class_swap else cls
                records.append((rm, rcls, float(rng.uniform(0.4, 0.8))))
                injected.append({"view": vid, "instrument": i, "error": "redundant", "as": rcls})
    return true_mask


def _false_detections(scene: _Scene, ee2base, view_uv, tilt, quality, cam_pos, rng, vid, records, injected, shape):
    """Random false detections anywhere in the view, and the arrangement's persistent sites."""
    prof = scene.profile
    fds = []
    later = prof.later_view_rate if vid > 1 else 1.0
    n_false = rng.poisson(later * quality * prof.false_rate * (1 + prof.oblique_gain * tilt / (np.pi / 8)))
    for _ in range(int(n_false)):
        c = view_uv.mean(axis=0) + rng.uniform(-0.45, 0.45, 2) * (view_uv.max(axis=0) - view_uv.min(axis=0))
        fds.append((c, rng.uniform(-np.pi, np.pi), rng.uniform(40, 120), rng.uniform(8, 30), int(rng.integers(18)), "random"))
    for (c, a, L, Wd, sc, fld) in scene.errs.sites:
        d = cam_pos - scene.rig.plane.to_3d(c)
        if fld.uniform(d / np.linalg.norm(d)) < prof.persistent_rate:
            fds.append((c, a, L, Wd, sc, "persistent"))
    for (c, a, L, Wd, sc, kind) in fds:
        R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        rect = np.array([[-L / 2, -Wd / 2], [L / 2, -Wd / 2], [L / 2, Wd / 2], [-L / 2, Wd / 2]]) @ R.T + c
        px, front = scene.rig.project_table(ee2base, rect)
        if not front.all():
            continue
        m = _rasterize(px, shape, rng, prof.mask_jitter_px)
        if m.sum() < 30:
            continue
        records.append((m, sc, float(rng.uniform(0.5, 0.85))))
        injected.append({"view": vid, "error": f"false_{kind}", "as": sc})


def pixel_grid(camera) -> np.ndarray:
    """``(H * W, 2)`` pixel centres (u, v), row by row."""
    u, v = np.meshgrid(np.arange(camera.width, dtype=float), np.arange(camera.height, dtype=float))
    return np.stack([u, v], axis=-1).reshape(-1, 2)


def depth_image(rig: Rig, cam2base, pix, inst_union, rng) -> np.ndarray:
    """16-bit depth (``DEPTH_SCALE_MM`` units) by ray-plane intersection: instruments a raised plane
    ``THICKNESS_MM`` above the cloth, blob-shaped invalid-depth holes (0) on the cloth and specular
    spots on the instruments, as in the A0 ``BG_view`` images. ``pix`` is :func:`pixel_grid`."""
    cam = rig.camera
    H, W = cam.height, cam.width
    rays = cam.rays(pix)
    n_cam = cam2base[:3, :3].T @ np.asarray(rig.plane.normal)
    o_cam = cam2base[:3, :3].T @ (rig.plane.origin - cam2base[:3, 3])
    t = (o_cam @ n_cam) / (rays @ n_cam)
    t_top = (o_cam @ n_cam + THICKNESS_MM) / (rays @ n_cam)
    z = np.where(inst_union, t_top.reshape(H, W), t.reshape(H, W))
    holes = _holes((H, W), float(rng.uniform(0.01, 0.04)), rng) | (inst_union & _holes((H, W), 0.15, rng, 2.0))
    return np.where(holes | ~(z > 0), 0, np.rint(z / DEPTH_SCALE_MM)).astype(np.uint16)


def simulate_capture(out: Path, profile: DetectorProfile, n_views: int, rng: np.random.Generator,
                     rig: Rig | None = None, sampler: PoseSampler | None = None, name: str = "") -> Path:
    """Simulate and write one arrangement's capture into ``out``; returns the capture folder.

    The detector error model is :mod:`surgvision.sim.detector`'s; the views are the home pose and
    Eq. 3 poses (:class:`surgvision.geometry.viewpoints.PoseSampler`).
    """
    rig = rig or Rig.default()
    sampler = sampler or PoseSampler()
    out = Path(out)
    ensure_dir(out / "depth")
    poses = sampler.plan(n_views, int(rng.integers(2**31)))
    T = [matrix_from_xyzabc(p) for p in poses]
    arr = random_arrangement(rig, T[0], rng)
    polys = [arr.polygon(i) for i in range(len(arr))]
    home_view = rig.view_footprint(T[0])
    errs = draw_arrangement_errors(profile, arr.classes, (*home_view.min(axis=0) - 40, *home_view.max(axis=0) + 40), rng)
    cam = rig.camera
    H, W = cam.height, cam.width
    scene = _Scene(rig, profile, arr, polys, errs, *profile.class_rates(), pixel_grid(cam))
    preds, gt_anns, views, injected = [], [], [], []
    for vi, (pose, ee2base) in enumerate(zip(poses, T)):
        vid = vi + 1
        cam2base = rig.cam2base(ee2base)
        view_uv = rig.view_footprint(ee2base)
        tilt = _tilt(rig, ee2base)
        quality = 1.0 if vi == 0 else float(np.exp(rng.normal(0.0, profile.view_quality_sigma)))
        cam_pos = cam2base[:3, 3]
        inst_union = np.zeros((H, W), bool)
        records = []
        for i in range(len(polys)):
            true_mask = _instrument_predictions(scene, i, ee2base, view_uv, tilt, quality, cam_pos, rng, vid,
                                                records, injected, (H, W))
            if true_mask is None:
                continue
            inst_union |= true_mask.astype(bool)
            if vi == 0:
                gt_anns.append({"id": len(gt_anns) + 1, "image_id": vid, "category_id": int(arr.classes[i]) + 1,
                                "segmentation": encode_mask(true_mask), "area": int(true_mask.sum()),
                                "bbox": [float(v) for v in cv2.boundingRect(true_mask)], "iscrowd": 0})
        _false_detections(scene, ee2base, view_uv, tilt, quality, cam_pos, rng, vid, records, injected, (H, W))
        for j in rng.permutation(len(records)):
            m, cls, score = records[j]
            preds.append({"image_id": vid, "category_id": int(cls) + 1, "segmentation": encode_mask(m),
                          "score": round(score, 4), "class_scores": class_distribution(int(cls), round(score, 4))})
        depth = depth_image(rig, cam2base, scene.pix, inst_union, rng)
        with atomic_path(out / "depth" / f"view_{vid}.png") as tmp:
            cv2.imwrite(str(tmp), depth)
        views.append({"id": vid, "pose": [round(float(x), 9) for x in pose], "depth": f"depth/view_{vid}.png"})
    _write_capture_files(out, name or out.name, scene, preds, gt_anns, views, injected)
    return out


def _write_capture_files(out: Path, name: str, scene: _Scene, preds, gt_anns, views, injected) -> None:
    """Predictions, ground truths and diagnostics first, ``capture.json`` last (the resume marker)."""
    arr, rig, cam = scene.arr, scene.rig, scene.rig.camera
    write_json(out / "predictions.json", preds, indent=None)
    write_geojson(out / "ground_truth.geojson",
                  ground_truth_geojson([int(k) for k in arr.classes], [arr.rectangle(i) for i in range(len(arr))],
                                       CLASSES, rig.plane))
    write_json(out / "gt_home_coco.json", {
        "images": [{"id": 1, "width": cam.width, "height": cam.height, "file_name": "rgb/view_1.png"}],
        "annotations": gt_anns, "categories": [{"id": i + 1, "name": c} for i, c in enumerate(CLASSES)]}, indent=None)
    write_json(out / "sim.json", {"profile": scene.profile.to_dict(), "injected": injected,
                                  "instruments": [{"class": CLASSES[int(k)], "centre": arr.centres[i].round(3).tolist(),
                                                   "angle": round(float(arr.angles[i]), 6)}
                                                  for i, k in enumerate(arr.classes)]})
    cap = Capture(out, cam, rig.cam2ee, list(CLASSES),
                  [View(v["id"], np.asarray(v["pose"]), matrix_from_xyzabc(v["pose"]), depth=out / v["depth"])
                   for v in views],
                  predictions=out / "predictions.json", ground_truth={"location_map": out / "ground_truth.geojson"},
                  depth_scale_mm=DEPTH_SCALE_MM, name=name)
    write_json(out / "capture.json", capture_to_dict(cap))


def _simulate_one(item, st) -> str:
    """One arrangement (a batch task): ``item`` is ``(index, seed sequence)``."""
    a, child = item
    folder = Path(st["out"]) / f"arr_{a:02d}"
    simulate_capture(folder, st["profile"], st["n_views"], np.random.default_rng(child), name=f"arr_{a:02d}")
    return str(folder)


def simulate_dataset(out, n_arrangements: int, n_views: int, profile: DetectorProfile, seed: int,
                     show_progress: bool | None = None, executor=None) -> list[Path]:
    """Simulate ``n_arrangements`` captures into ``out/arr_NN``; finished ones are kept (resume).

    Each arrangement draws from its own child of ``SeedSequence(seed)``, so the captures do not
    depend on the order or the machine they are made on (``executor``, :mod:`surgvision.batch`).
    The settings are kept in ``out/simulate.json``; a rerun with other settings is refused
    (:func:`claim_dataset`)."""
    out = Path(out)
    claim_dataset(out, {"kind": "predictions", "seed": int(seed), "views": int(n_views),
                        "profile": profile.to_dict()})
    children = np.random.SeedSequence(seed).spawn(n_arrangements)
    todo = [(a, children[a]) for a in range(n_arrangements) if not (out / f"arr_{a:02d}" / "capture.json").is_file()]
    st = {"out": str(out), "profile": profile, "n_views": n_views}
    for r in (executor or InProcess()).map(_simulate_one, todo, shared=st, desc="simulate", show_progress=show_progress):
        if isinstance(r, TaskFailure):
            raise InputError(r.error)
    return [out / f"arr_{a:02d}" for a in range(n_arrangements)]
