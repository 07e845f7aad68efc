"""Keypoint-annotated training frames read from COCO keypoints (paper sec. 4.2, 5.2 "Positive examples").

Each annotated tool becomes a :class:`ToolAnnotation`: the tool centre (required), the shaft
direction (the annotation's ``shaft_angle``, else the direction from the centre to a labelled
``shaft_begin``), the end-effector keypoints that are labelled (tips, head) and a radius ``d``:
the longer forcep (the longest distance of an end-effector keypoint to the centre, the head
included, as the paper defines it for robotic tools), or, where no tip is labelled, the
annotation's ``scale`` (LAPA). Keypoint names are read from the category, so any order works.

Tracks, for the IIR smoothing of radii along a sequence: ``track_id`` where the annotation has one,
else the tool's rank within its frame (the LAPA files keep the tools in one order); frames are
ordered by image id within a ``sequence`` (the image's ``sequence`` field, else one sequence).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from surgvision.errors import InputError
from surgvision.io.fields import array, document, integer, is_id, mapping, number, path_inside, string
from surgvision.io.jsonfile import read_json

EE_NAMES = ("left_tip", "right_tip", "head")


@dataclass
class ToolAnnotation:
    """One annotated tool in one frame, in pixels ``(x, y)`` (paper sec. 5.2 "Positive examples").

    Attributes
    ----------
    image : Path
        The frame's image file.
    image_id : int
        COCO image id.
    ann_id : int
        COCO annotation id (the annotation's index where it has none).
    center : (2,) float ndarray
        The tool centre ``(x, y)``, where the jaws meet the shaft (the shaft ending ``l_A``).
    angle : float
        Shaft direction in radians, image axes (x right, y down): from the centre towards where the
        shaft enters the image, ``atan2(dy, dx)``.
    radius : float
        The window radius ``d`` of the paper in pixels, before the IIR smoothing: the longest
        distance of a labelled tip or head to the centre, else the annotation's ``scale``.
    points : dict of str to (2,) float ndarray
        The labelled end-effector keypoints (``left_tip``, ``right_tip``, ``head``) by name.
    shaft_begin : (2,) float ndarray or None
        The labelled entry point of the shaft, if any.
    sequence : str
        The image's ``sequence`` field ("" when it has none).
    track : int
        ``track_id`` of the annotation, else the tool's rank within its frame.
    """

    image: Path
    image_id: int
    ann_id: int
    center: np.ndarray
    angle: float                       # shaft direction, centre -> entry point, rad, image axes
    radius: float                      # d of the paper, before smoothing
    points: dict = field(default_factory=dict)   # labelled end-effector keypoints by name
    shaft_begin: np.ndarray | None = None
    sequence: str = ""
    track: int = 0


def _num(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def read_training_annotations(coco_path, images_dir) -> list[ToolAnnotation]:
    """Validated :class:`ToolAnnotation` list, ordered by sequence, track and image id.

    Parameters
    ----------
    coco_path : str or Path
        COCO keypoints file; keypoint names are read from its first category (any order, ``center``
        required), so the tools need not use :data:`surgvision.pose.model.KEYPOINTS` order.
    images_dir : str or Path
        Folder that holds the files named by the images' ``file_name``.

    Returns
    -------
    list of ToolAnnotation
        One per annotation, sorted by ``(sequence, track, image_id)`` so that the IIR filter
        (:func:`surgvision.pose.labels.iir_smooth`) runs along each track.

    Raises
    ------
    InputError
        Naming the file and field, for a file that is not a COCO object with images and
        annotations, a category without ``center``, an annotation whose image is missing, whose
        keypoints are not ``3 K`` finite numbers or lie outside the image, which has no labelled
        centre, no shaft direction (neither ``shaft_angle`` nor a labelled ``shaft_begin``) or
        nothing to size its window (no tip, head or positive ``scale``), or for a file without
        annotated tools; for a mistyped or out-of-range field (ids, ``width``, ``height``,
        ``track_id``, keypoints within ±1e6 px, ``shaft_angle`` within ±7 rad, ``scale`` in
        ``[0, 1e5]`` px), two images with one id, or a ``file_name`` that leads outside
        ``images_dir``.
    """
    coco_path, images_dir = Path(coco_path), Path(images_dir)
    doc = read_json(coco_path, "COCO keypoints")
    document(doc, ("images", "annotations"), coco_path, "COCO keypoints")
    cats = doc.get("categories") or [{}]
    names = cats[0].get("keypoints") if isinstance(cats[0], dict) else None
    if not isinstance(names, list) or "center" not in names:
        raise InputError("the category must list keypoint names including 'center'", coco_path,
                         "categories[0].keypoints")
    images = {}
    for n, im in enumerate(doc["images"]):
        if not isinstance(im, dict) or not isinstance(im.get("id"), int) or not isinstance(im.get("file_name"), str):
            raise InputError("expected {id: int, file_name: str, width, height}", coco_path, f"images[{n}]")
        iid = integer(im["id"], coco_path, f"images[{n}].id")
        if iid in images:
            raise InputError(f"duplicate image id {iid}", coco_path, f"images[{n}].id")
        for key in ("width", "height"):
            if im.get(key) is not None:
                integer(im[key], coco_path, f"images[{n}].{key}", 1, 100_000)
        if im.get("sequence") is not None:
            string(im["sequence"], coco_path, f"images[{n}].sequence", empty=True)
        # the frames must lie below --images: an annotation file must not make us read elsewhere
        im = dict(im, _path=path_inside(images_dir, im["file_name"], coco_path, f"images[{n}].file_name"))
        images[iid] = im
    out, rank = [], {}
    for n, a in enumerate(doc["annotations"]):
        f = f"annotations[{n}]"
        mapping(a, coco_path, f)
        if not is_id(a.get("image_id"), images):
            raise InputError(f"image_id {a.get('image_id')!r} is not in images", coco_path, f"{f}.image_id")
        ann_id = integer(a["id"], coco_path, f"{f}.id") if "id" in a else n
        if a.get("track_id") is not None:
            integer(a["track_id"], coco_path, f"{f}.track_id", 0)
        im = images[a["image_id"]]
        path = im["_path"]
        if not path.is_file():
            raise InputError(f"annotation {a.get('id', n)} refers to a missing image {im['file_name']!r}",
                             coco_path, f"{f}.image_id")
        k = a.get("keypoints")
        if not isinstance(k, list) or len(k) != 3 * len(names) or not all(_num(v) for v in k):
            raise InputError(f"expected {3 * len(names)} keypoint numbers", coco_path, f"{f}.keypoints")
        kp = array(k, (len(k),), coco_path, f"{f}.keypoints", -1e6, 1e6).reshape(-1, 3)
        W, H = im.get("width"), im.get("height")
        lab = {nm: kp[i, :2] for i, nm in enumerate(names) if kp[i, 2] > 0}
        if _num(W) and _num(H):
            for nm, p in lab.items():
                if not (-0.5 <= p[0] <= W - 0.5 and -0.5 <= p[1] <= H - 0.5):
                    raise InputError(f"keypoint {nm} at ({p[0]:g}, {p[1]:g}) lies outside the {W}x{H} image",
                                     coco_path, f"{f}.keypoints")
        if "center" not in lab:
            raise InputError("the tool centre is not labelled", coco_path, f"{f}.keypoints")
        c = lab["center"]
        if a.get("shaft_angle") is not None:
            angle = number(a["shaft_angle"], coco_path, f"{f}.shaft_angle", -7.0, 7.0)
        elif "shaft_begin" in lab and np.hypot(*(lab["shaft_begin"] - c)) > 0:
            d = lab["shaft_begin"] - c
            angle = float(np.arctan2(d[1], d[0]))
        else:
            raise InputError("no shaft direction: neither shaft_angle nor a labelled shaft_begin", coco_path, f)
        pts = {nm: lab[nm] for nm in EE_NAMES if nm in lab}
        if pts:
            radius = max(float(np.hypot(*(p - c))) for p in pts.values())
        elif a.get("scale") is not None and number(a["scale"], coco_path, f"{f}.scale", 0.0, 1e5) > 0:
            radius = float(a["scale"])
        else:
            raise InputError("no tip, head or scale to size the end-effector window", coco_path, f)
        if not radius > 0:
            raise InputError("the end-effector keypoints coincide with the centre", coco_path, f"{f}.keypoints")
        r = rank.get(a["image_id"], 0)
        rank[a["image_id"]] = r + 1
        track = a["track_id"] if a.get("track_id") is not None else r
        seq = im.get("sequence", "")
        out.append(ToolAnnotation(path, a["image_id"], ann_id, c.copy(), angle, radius, pts,
                                  lab.get("shaft_begin"), str(seq), int(track)))
    if not out:
        raise InputError("no annotated tools", source=coco_path)
    out.sort(key=lambda t: (t.sequence, t.track, t.image_id))
    return out
