"""Write rendered scrub-nurse captures: pixels, depth and ground truth, no predictions.

Each arrangement is a folder ``arr_NN/`` with ``rgb/view_K.png`` (the colour stream),
``depth/view_K.png`` (16-bit, 0.1 mm units, 0 = invalid), ``gt_views_coco.json`` (COCO instance
masks of every view; image id = view id), ``ground_truth.geojson`` (the true minimal-area
rectangles of the footprints), ``sim.json`` (which cut-out lies where), ``preview.png`` (four views
with the true outlines) and ``capture.json``,
written last: a folder without it is unfinished and is redone on resume. A per-view detector fills
in the predictions (``surgvision table detect``).

As in the authors' published views, bright instrument pixels whose depth is invalid (specular metal)
are black: their RGB is aligned to the depth stream. Their cloth shows few such holes, so the cloth's
depth holes are left out of the colour image.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from surgvision.batch import InProcess, TaskFailure
from surgvision.errors import InputError
from surgvision.geometry.poses import matrix_from_xyzabc
from surgvision.geometry.viewpoints import PoseSampler
from surgvision.io.atomic import atomic_path, ensure_dir, write_json
from surgvision.io.coco import decode_mask, encode_mask
from surgvision.io.geojson import ground_truth_geojson, write_geojson
from surgvision.mapping.capture import Capture, View, capture_to_dict
from surgvision.sim.cutouts import SINGLES_PX_PER_MM, CutoutSet, procedural_cutouts, singles_cutouts
from surgvision.sim.render import compose_table, photometric, render_geometry, view_scene
from surgvision.sim.scene import Rig
from surgvision.sim.table_capture import DEPTH_SCALE_MM, claim_dataset, depth_image, pixel_grid

_CUTSETS: dict = {}


@dataclass(frozen=True)
class Geometry:
    """How a rendered table is laid out and seen: the rig, the poses, the clearance between
    instruments and the scale of the singles photos (pixels per mm of the instrument).

    ``a0`` (the default) is the authors' A0 capture: its self-calibrated rig (:meth:`Rig.a0`), poses
    drawn with the spread of its published ones (:meth:`PoseSampler.like_a0`), gaps of 15-40 mm as
    on their tray, and the photos at their real scale, 1.7 px/mm (each instrument's
    median length in its photos over its length in the A0 location map, median over the 18:
    1.69, quartiles 1.63-1.85). The home view then shows the set at A0's pixel scale. ``compact``
    is the earlier twin: the TCP rig of :meth:`Rig.default`, Eq. 3 as printed, 4 mm gaps and the photos at 1 px/mm,
    so that the 18 instruments, too large by that scale, lie close together at the validation
    images' pixel scale (the pixels demo and the self-calibration benchmark use it).
    """

    name: str
    rig: Callable[[], Rig]
    sampler: Callable[[], PoseSampler]
    gap_mm: tuple[float, float]
    singles_px_per_mm: float


GEOMETRIES = {"a0": Geometry("a0", Rig.a0, PoseSampler.like_a0, (15.0, 40.0), 1.7),
              "compact": Geometry("compact", Rig.default, PoseSampler, (4.0, 4.0), SINGLES_PX_PER_MM)}


def table_geometry(name) -> Geometry:
    """The :class:`Geometry` called ``name`` (``a0`` or ``compact``), or ``name`` itself if it is one."""
    if isinstance(name, Geometry):
        return name
    if name not in GEOMETRIES:
        raise InputError(f"unknown table geometry {name!r}; known: {', '.join(GEOMETRIES)}", field="geometry")
    return GEOMETRIES[name]


def cutout_set(singles=None, photos=None, backgrounds=None, px_per_mm: float = SINGLES_PX_PER_MM) -> CutoutSet:
    """The real cut-outs of ``singles`` (the photos and empty tables numbered in ``photos`` and
    ``backgrounds``, all by default, at ``px_per_mm``) or, with ``None``, the procedural ones (kept
    per process)."""
    key = (str(singles), photos and tuple(sorted(photos)), backgrounds and tuple(sorted(backgrounds)),
           float(px_per_mm)) if singles else None
    if key not in _CUTSETS:
        _CUTSETS[key] = singles_cutouts(singles, px_per_mm, photos=photos, backgrounds=backgrounds) if singles \
            else procedural_cutouts()
    return _CUTSETS[key]


def specular_holes(rgb, depth, instruments) -> np.ndarray:
    """Instrument pixels with invalid depth that are among the brightest quarter of the instrument
    pixels: where the real colour stream turns black (specular metal)."""
    sel = instruments & (depth == 0)
    if not sel.any():
        return sel
    v = rgb.max(axis=2)
    return sel & (v >= np.percentile(v[instruments], 75))


def view_annotations(labels, view_id: int, class_ids, min_area: int = 30) -> list[dict]:
    """COCO annotations of one rendered view's instance labels (instruments of at least
    ``min_area`` visible pixels)."""
    anns = []
    for i, c in enumerate(class_ids):
        m = (labels == i + 1).astype(np.uint8)
        a = int(m.sum())
        if a < min_area:
            continue
        anns.append({"image_id": view_id, "category_id": int(c), "segmentation": encode_mask(m), "area": a,
                     "bbox": [float(v) for v in cv2.boundingRect(m)], "iscrowd": 0, "instrument": i})
    return anns


def render_capture(out, cutset: CutoutSet, n_views: int, rng: np.random.Generator, rig: Rig | None = None,
                   sampler: PoseSampler | None = None, n_instruments: int | None = None, name: str = "",
                   photo_per_view: bool = True, gap_mm=4.0) -> Path:
    """Render one arrangement seen from the home pose and ``n_views - 1`` Eq. 3 poses into ``out``.

    With ``photo_per_view``, every view after the home view draws each instrument from a photo of it
    picked at random (:func:`~surgvision.sim.render.view_scene`), so that a detector's mistake on one
    photo is not repeated from every viewpoint; the footprints, and the ground truth, are the home
    view's. ``rig`` (default :meth:`Rig.default`) and ``gap_mm`` (a clearance or a range, as for
    :func:`~surgvision.sim.render.compose_table`): see :class:`Geometry`."""
    rig = rig or Rig.default()
    sampler = sampler or PoseSampler()
    out = Path(out)
    for d in ("rgb", "depth"):
        ensure_dir(out / d)
    poses = sampler.plan(n_views, int(rng.integers(2**31)))
    T = [matrix_from_xyzabc(p) for p in poses]
    n_cls = len(cutset.names)
    ids = (np.arange(1, n_cls + 1) if n_instruments is None or n_instruments >= n_cls
           else np.sort(rng.choice(np.arange(1, n_cls + 1), n_instruments, replace=False)))
    scene = compose_table(cutset, rig, T[0], rng, ids, gap_mm=gap_mm)
    pix = pixel_grid(rig.camera)
    anns, views, shown = [], [], []
    for vi, (pose, ee2base) in enumerate(zip(poses, T)):
        vid = vi + 1
        seen = view_scene(scene, cutset, rng) if photo_per_view and vi > 0 else scene
        rgb, lab = render_geometry(seen, rig, ee2base)
        inst = lab > 0
        # the home view at full strength too: the same camera under the same lights. At half strength the
        # detector named 87.0 % of the home views' instruments right at its scale (1.7 px/mm; seeds 11-13)
        # against 81.2 % of the real validation images', at full strength 81.0 % (A0's scale: 66.7 against
        # 70.8 %); docs/benchmarks.md, "the home view rendered like every other view"
        rgb = photometric(rgb, inst, rng)
        depth = depth_image(rig, rig.cam2base(ee2base), pix, inst, rng)
        rgb[specular_holes(rgb, depth, inst)] = 0
        anns += view_annotations(lab, vid, scene.class_ids)
        if vi < 4:
            shown.append((vid, rgb))
        with atomic_path(out / "rgb" / f"view_{vid}.png") as tmp:
            cv2.imwrite(str(tmp), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        with atomic_path(out / "depth" / f"view_{vid}.png") as tmp:
            cv2.imwrite(str(tmp), depth)
        views.append({"id": vid, "pose": [round(float(x), 9) for x in pose]})
    for k, a in enumerate(anns, start=1):
        a["id"] = k
    _write_preview(out, shown, anns)
    cam = rig.camera
    write_json(out / "gt_views_coco.json", {
        "images": [{"id": v["id"], "width": cam.width, "height": cam.height, "file_name": f"rgb/view_{v['id']}.png"}
                   for v in views],
        "annotations": anns, "categories": [{"id": i + 1, "name": c} for i, c in enumerate(cutset.names)]},
        indent=None)
    write_geojson(out / "ground_truth.geojson",
                  ground_truth_geojson([c - 1 for c in scene.class_ids], scene.rectangles(), cutset.names, rig.plane))
    write_json(out / "sim.json", {"renderer": "surgvision.sim.render", "cutouts": cutset.source,
                                  "px_per_mm_of_photos": cutset.cloth_px_per_mm,
                                  "photos": cutset.notes.get("photos"), "backgrounds": cutset.notes.get("backgrounds"),
                                  "photo_per_view": photo_per_view,
                                  "instruments": [{"class": cutset.names[c - 1], "outline_mm": np.round(o, 2).tolist()}
                                                  for c, o in zip(scene.class_ids, scene.outlines)]})
    cap = Capture(out, cam, rig.cam2ee, list(cutset.names),
                  [View(v["id"], np.asarray(v["pose"]), matrix_from_xyzabc(v["pose"]),
                        image=out / "rgb" / f"view_{v['id']}.png", depth=out / "depth" / f"view_{v['id']}.png")
                   for v in views],
                  ground_truth={"location_map": out / "ground_truth.geojson"}, depth_scale_mm=DEPTH_SCALE_MM,
                  name=name or out.name)
    write_json(out / "capture.json", capture_to_dict(cap))
    return out


def _write_preview(out: Path, shown, anns) -> None:
    """``preview.png``: the first four views at half size, each instrument outlined in its class
    colour (the ground truth the detector is measured against)."""
    tiles = []
    for vid, rgb in shown:  # the views as rendered: no second read from disk
        img = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
        for a in anns:
            if a["image_id"] == vid:
                m = decode_mask(a["segmentation"]).astype(np.uint8)
                cs, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
                hue = int(a["category_id"] * 179 / 19) % 180
                col = cv2.cvtColor(np.uint8([[[hue, 255, 255]]]), cv2.COLOR_HSV2BGR)[0, 0].tolist()
                cv2.drawContours(img, cs, -1, col, 2)
        cv2.putText(img, f"view {vid}", (10, 30), cv2.FONT_HERSHEY_SIMPLEX, 1.0, (255, 255, 255), 2)
        tiles.append(cv2.resize(img, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA))
    while len(tiles) < 4:
        tiles.append(np.zeros_like(tiles[0]))
    with atomic_path(out / "preview.png") as tmp:
        cv2.imwrite(str(tmp), np.vstack([np.hstack(tiles[:2]), np.hstack(tiles[2:4])]))


def _render_one(item, st) -> str:
    a, child = item
    folder = Path(st["out"]) / f"arr_{a:02d}"
    geo = GEOMETRIES[st["geometry"]]
    cutset = st["cutset"] if st["cutset"] is not None else cutout_set(st["singles"], st["photos"], st["backgrounds"],
                                                                      geo.singles_px_per_mm)
    render_capture(folder, cutset, st["n_views"], np.random.default_rng(child), rig=geo.rig(), sampler=geo.sampler(),
                   n_instruments=st["n_instruments"], name=f"arr_{a:02d}", photo_per_view=st["photo_per_view"],
                   gap_mm=geo.gap_mm)
    return str(folder)


def render_dataset(out, n_arrangements: int, n_views: int, seed: int, singles=None, n_instruments=None,
                   show_progress: bool | None = None, executor=None, photos=None, backgrounds=None,
                   photo_per_view: bool = True, geometry="a0") -> list[Path]:
    """Render ``n_arrangements`` captures into ``out/arr_NN``; finished ones are kept (resume).

    Each arrangement draws from its own child of ``SeedSequence(seed)`` (order- and
    machine-independent, like :func:`surgvision.sim.table_capture.simulate_dataset`). ``singles``:
    a singles folder, a :class:`~surgvision.sim.cutouts.CutoutSet`, or None for the procedural
    instruments; ``photos`` and ``backgrounds`` the photo numbers of a singles folder to render from
    (:func:`~surgvision.detection.datasets.list_singles`), e.g. those a detector never saw;
    ``photo_per_view`` as for :func:`render_capture`; ``geometry``: the layout and rig,
    :class:`Geometry` (a given :class:`~surgvision.sim.cutouts.CutoutSet` keeps its own scale)."""
    geo = table_geometry(geometry)
    given = singles if isinstance(singles, CutoutSet) else None
    if given is None:
        if (photos is not None or backgrounds is not None) and not singles:
            raise InputError("a selection of photos needs a singles folder", field="photos")
        cutout_set(singles, photos, backgrounds, geo.singles_px_per_mm)  # validate the folder before any task starts
    out = Path(out)
    settings = {"kind": "rendered", "seed": int(seed), "views": int(n_views),
                "singles": str(singles) if singles and given is None else None,
                "instruments": n_instruments, "photo_per_view": bool(photo_per_view)}
    if geo.name != "compact":  # folders rendered before there was a choice are compact ones
        settings["geometry"] = geo.name
    claim_dataset(out, settings)
    children = np.random.SeedSequence(seed).spawn(n_arrangements)
    todo = [(a, children[a]) for a in range(n_arrangements) if not (out / f"arr_{a:02d}" / "capture.json").is_file()]
    st = {"out": str(out), "singles": str(singles) if singles and given is None else None, "cutset": given,
          "n_views": n_views, "n_instruments": n_instruments, "photos": photos, "backgrounds": backgrounds,
          "photo_per_view": bool(photo_per_view), "geometry": geo.name}
    for r in (executor or InProcess()).map(_render_one, todo, shared=st, desc="render", show_progress=show_progress):
        if isinstance(r, TaskFailure):
            raise InputError(r.error)
    return [out / f"arr_{a:02d}" for a in range(n_arrangements)]


def write_rendered_singles(folder, cutset: CutoutSet | None = None, views: int = 6, backgrounds: int = 4,
                           seed: int = 0, rig: Rig | None = None) -> Path:
    """A singles folder (``inst_XX/inst_XX_K.png`` + ``masks/``, ``BG/bg_K.png``) of rendered
    photos: each instrument alone on the cloth, seen from the home pose shifted by up to 60 mm and
    turned by up to 5 degrees, with the colour stream's effects. Trains a detector for rendered
    captures with no data at all (``surgvision demo``, the tests)."""
    cutset = cutset or procedural_cutouts()
    rig = rig or Rig.default()
    rng = np.random.default_rng(seed)
    root = Path(folder)
    home = PoseSampler().home

    def shot(class_ids):
        pose = home + np.r_[rng.uniform(-60, 60, 2), 0.0, np.radians(rng.uniform(-5, 5)), 0.0, 0.0]
        T = matrix_from_xyzabc(pose)
        scene = compose_table(cutset, rig, T, rng, class_ids, margin_mm=80.0)
        rgb, lab = render_geometry(scene, rig, T)
        return photometric(rgb, lab > 0, rng, strength=0.7), lab > 0

    for c, name in enumerate(cutset.names, start=1):
        (root / name / "masks").mkdir(parents=True, exist_ok=True)
        for k in range(1, views + 1):
            rgb, m = shot([c])
            with atomic_path(root / name / f"{name}_{k}.png") as tmp:
                cv2.imwrite(str(tmp), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
            with atomic_path(root / name / "masks" / f"{name}_{k}.png") as tmp:
                cv2.imwrite(str(tmp), m.astype(np.uint8) * 255)
    (root / "BG").mkdir(parents=True, exist_ok=True)
    for k in range(1, backgrounds + 1):
        rgb, _ = shot([])
        with atomic_path(root / "BG" / f"bg_{k}.png") as tmp:
            cv2.imwrite(str(tmp), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    return root
