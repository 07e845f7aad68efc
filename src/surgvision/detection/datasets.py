"""Real instrument images on disk: single-instrument photos for training, label images for validation.

Layouts (those of the MVVS authors' ``rsn-instruments-2022`` release, described in
``../shared/README.md``):

* singles: ``DIR/inst_XX/inst_XX_K.png`` with ``DIR/inst_XX/masks/inst_XX_K.png`` (binary mask of
  the one instrument), and ``DIR/BG/*.png`` empty-table images. Class id of ``inst_XX`` is
  ``XX + 1`` (0 is the background). Where a photo's own name says another instrument
  (``inst_00/inst_04_3.png``), the name wins and a warning names the folder: in the published
  release ``inst_00/`` and ``inst_04/`` hold each other's photos, and the annotated validation
  images agree with the file names (``docs/design/classical-detector.md``).
* label images: ``DIR/im_N.png`` with ``DIR/masks/im_N.png``, pixel value = class id (1..n), 0 =
  background, at most one instance per class per image.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from surgvision.errors import InputError
from surgvision.io.coco import encode_mask
from surgvision.io.images import read_image_size, read_mask, read_rgb
from surgvision.io.jsonfile import read_json
from surgvision.log import logger

_INST = re.compile(r"^inst_(\d+)$")
_PHOTO = re.compile(r"^inst_(\d+)_\d+\.png$", re.IGNORECASE)
_PHOTO_ID = re.compile(r"_(\d+)\.png$", re.IGNORECASE)  # inst_XX_K.png, bg_K.png: the photo's number K


def parse_photo_ids(spec: str | None, field: str = "photos") -> frozenset | None:
    """The photo numbers of a selection such as ``"1-8"`` or ``"1,3,9-12"`` (inclusive ranges).

    Parameters
    ----------
    spec : str or None
        The selection; None selects every photo.
    field : str
        Named in errors.

    Returns
    -------
    frozenset of int or None

    Raises
    ------
    InputError
        A part that is not a number or a range ``a-b`` with ``1 <= a <= b``.

    Examples
    --------
    >>> sorted(parse_photo_ids("1-3,7"))
    [1, 2, 3, 7]
    """
    if spec is None:
        return None
    out = set()
    for part in str(spec).split(","):
        m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", part)
        if not m or int(m.group(1)) < 1 or (m.group(2) and int(m.group(2)) < int(m.group(1))):
            raise InputError(f"expected photo numbers like 1-8 or 1,3,9-12, got {spec!r}", field=field)
        out.update(range(int(m.group(1)), int(m.group(2) or m.group(1)) + 1))
    return frozenset(out)


def photo_id(path) -> int | None:
    """The number K of a photo named ``..._K.png`` (None for other names)."""
    m = _PHOTO_ID.search(Path(path).name)
    return int(m.group(1)) if m else None


def _select(files, ids, where, what: str) -> list:
    """The files whose photo number is in ``ids``; every requested number must be there."""
    if ids is None:
        return list(files)
    have = {photo_id(f): f for f in files}
    missing = sorted(ids - set(have))
    if missing:
        raise InputError(f"no {what} numbered {', '.join(map(str, missing[:5]))} (there are "
                         f"{', '.join(str(k) for k in sorted(k for k in have if k is not None)[:12])})", source=where)
    return [f for f in files if photo_id(f) in ids]


@dataclass
class SingleView:
    """One photo of one instrument alone on the cloth.

    Attributes
    ----------
    image : Path
        The RGB photo.
    mask : Path
        Its binary mask of the instrument.
    class_id : int
        Class id, 1-based (0 is the background), from the photo's file name.
    """

    image: Path
    mask: Path
    class_id: int


def list_singles(folder, photos=None, backgrounds=None) -> tuple[list[SingleView], list[Path], list[str]]:
    """Single-instrument views, background images and class names of a singles folder.

    Every view needs its mask; a photo is labelled by its own file name where that names another
    instrument than its folder (module docstring). ``photos`` and ``backgrounds`` select photos by
    their number K (``inst_XX_K.png``, ``bg_K.png``), so that a detector can be trained on some
    photos and tables rendered from the others (a held-out split of the real material).

    Parameters
    ----------
    folder : str or Path
        The singles folder: ``inst_XX/`` class folders and ``BG/``.
    photos, backgrounds : collection of int, optional
        Photo numbers to use (:func:`parse_photo_ids`); every class folder (and ``BG/``) must
        hold each of them. None: all.

    Returns
    -------
    views : list of SingleView
        Every photo with its mask and class id.
    backgrounds : list of Path
        The empty-table images of ``BG/``.
    names : list of str
        Class names, ``inst_XX``; index = class id - 1.

    Raises
    ------
    InputError
        The folder is missing or has no ``inst_XX`` folders; class folders with gaps in their
        numbers; a class folder without images; a photo without its mask; a photo named after a class
        that has no folder; a ``BG`` folder missing or without images; a selected photo number
        that a folder does not hold.
    """
    root = Path(folder)
    if not root.is_dir():
        raise InputError("singles folder not found", source=root)
    photos = None if photos is None else frozenset(photos)
    backgrounds = None if backgrounds is None else frozenset(backgrounds)
    classes = sorted((p for p in root.iterdir() if p.is_dir() and _INST.match(p.name)),
                     key=lambda p: int(_INST.match(p.name).group(1)))
    if not classes:
        raise InputError("no inst_XX class folders", source=root)
    names = [f"inst_{int(_INST.match(p.name).group(1)):02d}" for p in classes]
    views = []
    for p in classes:
        cid = int(_INST.match(p.name).group(1)) + 1
        images = sorted(q for q in p.iterdir() if q.suffix.lower() == ".png")
        if not images:
            raise InputError("class folder has no images", source=p)
        images = _select(images, photos, p, "photo")
        renamed = set()
        for q in images:
            m = p / "masks" / q.name
            if not m.is_file():
                raise InputError("cut-out without its mask", source=q, field=str(m.relative_to(root)))
            own = _PHOTO.match(q.name)
            k = cid if own is None else int(own.group(1)) + 1
            if k != cid:
                renamed.add(f"inst_{k - 1:02d}")
            views.append(SingleView(q, m, k))
        if renamed:
            logger.warning("%s: photos named %s; labelled by their file names, not the folder",
                        p, ", ".join(sorted(renamed)))
    if [int(_INST.match(p.name).group(1)) for p in classes] != list(range(len(classes))):
        raise InputError("class folders must be inst_00 .. inst_{n-1} without gaps", source=root)
    stray = sorted({v.class_id for v in views} - set(range(1, len(classes) + 1)))
    if stray:
        raise InputError(f"photos named inst_{stray[0] - 1:02d}_*, but there is no class folder "
                         f"inst_{stray[0] - 1:02d}", source=root)
    bg_dir = root / "BG"
    empty = sorted(q for q in bg_dir.iterdir() if q.suffix.lower() == ".png") if bg_dir.is_dir() else []
    if not empty:
        raise InputError("background folder has no images", source=bg_dir)
    return views, _select(empty, backgrounds, bg_dir, "empty-table image"), names


def _label_images(folder) -> tuple[Path, list[Path]]:
    """The folder and its ``.png`` images in natural order (``im_2`` before ``im_10``)."""
    root = Path(folder)
    if not root.is_dir():
        raise InputError("folder not found", source=root)
    images = sorted((q for q in root.iterdir() if q.suffix.lower() == ".png"),
                    key=lambda q: [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", q.name)])
    if not images:
        raise InputError("no .png images", source=root)
    return root, images


def label_images_to_coco(folder, n_classes: int | None = None) -> tuple[dict, list[Path]]:
    """COCO instances of a label-image folder (one instance per class present in an image).

    Parameters
    ----------
    folder : str or Path
        ``im_N.png`` with ``masks/im_N.png`` label images.
    n_classes : int, optional
        Number of classes the model knows; a larger id is refused. Default: the largest id found.

    Returns
    -------
    coco : dict
        COCO ``images``, ``annotations`` (RLE masks, boxes, areas) and ``categories`` ``inst_XX``;
        image ids 1.. in natural order of the file names, which are relative to ``folder``.
    paths : list of Path
        The images, in the order of their ids.

    Raises
    ------
    InputError
        The folder is missing or has no ``.png`` images, an image has no label image, or a class id
        exceeds ``n_classes``.
    """
    root, images = _label_images(folder)
    out_images, anns = [], []
    max_id = 0
    for k, q in enumerate(images, start=1):
        mpath = root / "masks" / q.name
        if not mpath.is_file():
            raise InputError("image without its label image", source=q, field=f"masks/{q.name}")
        lab = read_mask(mpath, read_image_size(q), binary=False)
        out_images.append({"id": k, "file_name": q.name, "height": int(lab.shape[0]), "width": int(lab.shape[1])})
        for c in np.unique(lab):
            if c == 0:
                continue
            if n_classes is not None and c > n_classes:
                raise InputError(f"class id {int(c)} but the model knows {n_classes} classes", source=mpath)
            m = lab == c
            ys, xs = np.nonzero(m)
            anns.append({"id": len(anns) + 1, "image_id": k, "category_id": int(c), "iscrowd": 0,
                         "area": float(m.sum()), "segmentation": encode_mask(m),
                         "bbox": [float(xs.min()), float(ys.min()), float(xs.max() - xs.min() + 1),
                                  float(ys.max() - ys.min() + 1)]})
            max_id = max(max_id, int(c))
    n = n_classes or max_id
    cats = [{"id": c, "name": f"inst_{c - 1:02d}"} for c in range(1, n + 1)]
    return {"images": out_images, "annotations": anns, "categories": cats}, images


@dataclass
class TrainingSample:
    """An annotated training image, loaded on demand.

    Attributes
    ----------
    name : object
        The image's path, for messages and the seeds of the frame cuts.
    files : tuple of Path
        Files whose size and time key the feature cache.
    load : callable
        ``load()`` -> ``(rgb, [(mask, class id), ...])``: the ``(H, W, 3)`` uint8 image and its
        instruments as ``(H, W)`` bool masks with 1-based class ids.
    """

    name: object
    files: tuple
    load: object


def labelled_samples(folder, require_empty: bool = True):
    """Training samples of a label-image folder.

    Parameters
    ----------
    folder : str or Path
        ``im_N.png`` with ``masks/im_N.png`` label images; ``compose.json`` or ``annotations.json``
        may name the classes.
    require_empty : bool
        Refuse a folder without images that show no instrument (the classical detector's cloth model
        needs empty tables).

    Returns
    -------
    samples : list of TrainingSample
        The images that show instruments.
    empty : list of Path
        The images without instruments (the empty tables).
    names : list of str
        Class names from ``compose.json`` (``class_names``) or ``annotations.json`` (``categories``)
        when present, else ``inst_XX`` for ids 1..max.

    Raises
    ------
    InputError
        No ``.png`` images, an image without its label image, no empty table where required, or
        class names that are not strings covering every id found.
    """
    root, images = _label_images(folder)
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
