"""Ground truth of a capture: a location map, or COCO annotations of the home view lifted the same
way as the predictions (the paper annotates the home-view images)."""

from __future__ import annotations

import numpy as np

from surgvision.errors import InputError
from surgvision.io.coco import annotation_mask, read_instances
from surgvision.io.geojson import read_instruments
from surgvision.mapping.capture import Capture
from surgvision.mapping.locmap import view_map


def ground_truth(cap: Capture, path=None, kind: str | None = None):
    """``(class_ids, polygons)`` of the capture's ground truth.

    ``path`` overrides the capture's ``ground_truth`` entry; ``kind`` is ``"location_map"`` or
    ``"coco"`` (guessed from the file's ``.geojson`` suffix otherwise). COCO annotations of the
    home view (the paper annotates the home-view images, section "Preparation and generation of
    the data", Fig. 5a) are lifted like predictions (:func:`~surgvision.mapping.locmap.view_map`,
    Eq. 1 and the projection onto the table plane); their categories are matched to the capture's
    classes by name.

    Parameters
    ----------
    cap : Capture
        The capture.
    path : str or Path, optional
        Ground-truth file: a GeoJSON location map or COCO instances of the home view.
    kind : {"location_map", "coco"}, optional
        Kind of ``path`` (guessed from its suffix when omitted). Without ``path``, the capture's
        entry of this kind; a capture without one is refused, never evaluated against its other
        kind. Without either, the capture's own choice: a location map when it has one, else COCO.

    Returns
    -------
    class_ids : list of int
        0-based class ids of the instruments.
    polygons : list of (4, 2) ndarray
        Their polygons on the table plane (plane 2D frame, mm).

    Raises
    ------
    InputError
        No ground truth (of the kind asked for), an unreadable or invalid file, a COCO category that is not a class of the
        capture, no annotated home view, a home image of another size than the camera's, an empty
        annotation mask, or an annotation that cannot be lifted.
    """
    if kind not in (None, "location_map", "coco"):
        raise InputError(f"unknown ground-truth kind {kind!r}; location_map or coco", field="ground_truth")
    if path is None:
        if not cap.ground_truth:
            raise InputError("capture has no ground truth: give a ground-truth file", source=cap.source, field="ground_truth")
        if kind is not None and kind not in cap.ground_truth:  # never evaluate against another kind than asked
            raise InputError(f"capture has no {kind} ground truth (it has {', '.join(sorted(cap.ground_truth))})",
                             source=cap.source, field=f"ground_truth.{kind}")
        kind = kind or ("location_map" if "location_map" in cap.ground_truth else "coco")
        path = cap.ground_truth[kind]
    elif kind is None:
        kind = "location_map" if str(path).endswith((".geojson", ".geo.json")) else "coco"
    if kind == "location_map":
        return read_instruments(path, cap.classes)
    return _lift_coco(cap, path)


def _lift_coco(cap: Capture, path):
    data = read_instances(path)
    cats = {c["id"]: c["name"] for c in data["categories"]}
    index = {c: i for i, c in enumerate(cap.classes)}
    for cid, name in cats.items():
        if name not in index:
            raise InputError(f"category {name!r} is not a class of the capture", path, f"categories (id {cid})")
    home = cap.home
    images = [im for im in data["images"] if im["id"] == home.id]
    if not images:
        raise InputError(f"no image with id {home.id} (the home view)", path, "images")
    im = images[0]
    if (im["width"], im["height"]) != (cap.camera.width, cap.camera.height):
        raise InputError(f"image is {im['width']}x{im['height']}, camera is {cap.camera.width}x{cap.camera.height}",
                         path, "images")
    masks, cls = [], []
    for i, a in enumerate(data["annotations"]):
        if a["image_id"] != home.id:
            continue
        m = annotation_mask(a, im["height"], im["width"], path, f"annotations[{i}].segmentation")
        if not m.any():
            raise InputError("annotation mask has zero area", path, f"annotations[{i}].segmentation")
        masks.append(m)
        cls.append(index[cats[a["category_id"]]])
    vm = view_map(home.id, masks, cls, np.ones(len(cls)), cap.camera, home.ee2base, cap.cam2ee, cap.plane(),
                  cap.load_cloud(home))
    if vm.rejected:
        raise InputError(f"{len(vm.rejected)} ground-truth instances could not be lifted", path, "annotations")
    return list(vm.class_ids), list(vm.corners)
