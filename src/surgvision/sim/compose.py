"""Composed training images (``surgvision table compose``): cut-outs pasted on cloth, seen by the camera.

In the spirit of the authors' mask-based object insertion (Badilla-Solórzano et al. 2022, the source
of ``rsn-instruments-2022``): each image lays 2 to 8 distinct instruments (one cut-out of each
chosen class, at random positions and turns) on a cloth photo, and renders the table from the
home pose or an Eq. 3 pose (:mod:`surgvision.sim.render`), with the colour stream's effects and
black specular holes. Seeing the cut-outs through the camera rather than pasting them in image space
gives the scale of the table views (the singles photos are taken closer: 267 against 222 px median
length) and perspective. One image in ``empty_every`` has no instrument: the empty tables teach the
cloth model.

Layout written: the label-image layout of ``rsn-instruments-2022/val`` (``im_N.png``,
``masks/im_N.png`` with pixel = class id, at most one instance per class), so that ``table val``
and ``table train`` read it as is, plus ``annotations.json`` (COCO instances, RLE) and
``compose.json`` (parameters, class names, source). ``compose.json`` is written last; images
already written are kept on resume (each image has its own seed).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from surgvision.errors import InputError
from surgvision.geometry.poses import matrix_from_xyzabc
from surgvision.geometry.viewpoints import PoseSampler
from surgvision.io.atomic import atomic_path, ensure_dir, write_json
from surgvision.io.coco import encode_mask
from surgvision.log import progress as bar
from surgvision.sim.cutouts import CutoutSet
from surgvision.sim.render import compose_table, photometric, render_geometry
from surgvision.sim.rendered_capture import cutout_set, specular_holes
from surgvision.sim.scene import Rig
from surgvision.sim.table_capture import depth_image, pixel_grid

FORMAT = "surgvision.composed"
VERSION = 1


def compose_image(cutset, rig, rng, n_min: int = 2, n_max: int = 8, empty: bool = False):
    """One composed view: ``(rgb, label image with class ids)``."""
    sampler = PoseSampler()
    n_cls = len(cutset.names)
    k = 0 if empty else int(rng.integers(n_min, min(n_max, n_cls) + 1))
    ids = np.sort(rng.choice(np.arange(1, n_cls + 1), k, replace=False))
    pose = sampler.home if rng.uniform() < 0.3 else sampler.sample(1, rng)[0]
    T = matrix_from_xyzabc(pose)
    scene = compose_table(cutset, rig, matrix_from_xyzabc(sampler.home), rng, ids, margin_mm=60.0)
    rgb, inst = render_geometry(scene, rig, T)
    rgb = photometric(rgb, inst > 0, rng)
    depth = depth_image(rig, rig.cam2base(T), pixel_grid(rig.camera), inst > 0, rng)
    rgb[specular_holes(rgb, depth, inst > 0)] = 0
    lut = np.zeros(256, np.uint8)
    lut[1:len(scene.class_ids) + 1] = scene.class_ids
    return rgb, lut[inst]


def compose_dataset(singles, n: int, out, seed: int = 0, n_min: int = 2, n_max: int = 8,
                    empty_every: int = 20, show_progress: bool | None = None) -> Path:
    """Write ``n`` composed images into ``out`` (module docstring); returns ``out``.

    ``singles``: a singles folder, a :class:`~surgvision.sim.cutouts.CutoutSet`, or None for the
    procedural instruments."""
    if n_min < 0 or n_max < n_min:
        raise InputError(f"need 0 <= min <= max instruments per image, got {n_min}..{n_max}", field="per_image")
    cutset = singles if isinstance(singles, CutoutSet) else cutout_set(singles)
    rig = Rig.default()
    out = Path(out)
    ensure_dir(out / "masks")
    children = np.random.SeedSequence(seed).spawn(n)
    for i in bar(range(n), "compose", enabled=show_progress):
        img_path, lab_path = out / f"im_{i + 1}.png", out / "masks" / f"im_{i + 1}.png"
        if img_path.is_file() and lab_path.is_file():
            continue
        rgb, lab = compose_image(cutset, rig, np.random.default_rng(children[i]), n_min, n_max,
                                 empty=empty_every > 0 and i % empty_every == empty_every - 1)
        with atomic_path(lab_path) as tmp:  # the label first: an image without it is redone
            cv2.imwrite(str(tmp), lab)
        with atomic_path(img_path) as tmp:
            cv2.imwrite(str(tmp), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    images, anns = [], []
    for i in range(n):
        lab = cv2.imread(str(out / "masks" / f"im_{i + 1}.png"), cv2.IMREAD_UNCHANGED)
        images.append({"id": i + 1, "file_name": f"im_{i + 1}.png", "height": int(lab.shape[0]),
                       "width": int(lab.shape[1])})
        for c in np.unique(lab)[1:]:
            m = lab == c
            x, y, w, h = cv2.boundingRect(m.astype(np.uint8))
            anns.append({"id": len(anns) + 1, "image_id": i + 1, "category_id": int(c), "iscrowd": 0,
                         "area": float(m.sum()), "bbox": [float(x), float(y), float(w), float(h)],
                         "segmentation": encode_mask(m)})
    cats = [{"id": c + 1, "name": name} for c, name in enumerate(cutset.names)]
    write_json(out / "annotations.json", {"images": images, "annotations": anns, "categories": cats}, indent=None)
    write_json(out / "compose.json", {"format": FORMAT, "version": VERSION, "images": n, "seed": seed,
                                      "per_image": [n_min, n_max], "empty_every": empty_every,
                                      "cutouts": cutset.source, "class_names": list(cutset.names)})
    return out
