"""COCO instance predictions and annotations, masks as compressed RLE (pycocotools).

Predictions follow the COCO results format: a list of
``{"image_id", "category_id", "segmentation": {"size": [H, W], "counts": str}, "score"}``.
Annotations follow the COCO instances format (``images``, ``annotations``, ``categories``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numba import njit
from pycocotools import mask as mask_utils

from surgvision.errors import InputError
from surgvision.io.fields import document, integer, is_id, mapping, string
from surgvision.io.jsonfile import read_json

#: the largest image side a mask may have, px (as the capture's intrinsics)
MAX_SIDE_PX = 100_000


def encode_mask(mask) -> dict:
    """Compressed RLE of a binary ``(H, W)`` mask, ``counts`` as str (JSON-ready).

    Parameters
    ----------
    mask : (H, W) array_like
        Binary mask; it is cast to uint8, so pass 0/1 (or bool) values.

    Returns
    -------
    dict
        ``{"size": [H, W], "counts": str}``, the segmentation of a COCO result record.
    """
    rle = mask_utils.encode(np.asfortranarray(np.asarray(mask, dtype=np.uint8)))
    return {"size": [int(rle["size"][0]), int(rle["size"][1])], "counts": rle["counts"].decode("ascii")}


def _rle_size(rle, source, field) -> list:
    """``[H, W]`` of an RLE object, checked."""
    if not isinstance(rle, dict) or "size" not in rle or "counts" not in rle:
        raise InputError("expected an RLE object with size and counts (polygons are not accepted "
                         "for predictions)", source, field)
    size = rle["size"]
    if (not isinstance(size, list) or len(size) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) and 0 < v <= MAX_SIDE_PX for v in size)):
        raise InputError(f"size must be [height, width] positive integers, got {size!r}", source, f"{field}.size")
    return size


def decode_mask(rle: dict, source=None, field="segmentation") -> np.ndarray:
    """Decode a COCO RLE (compressed or uncompressed) into a ``(H, W)`` uint8 mask.

    Parameters
    ----------
    rle : dict
        ``{"size": [H, W], "counts": ...}`` with ``counts`` a compressed RLE string or an
        uncompressed list of run lengths that add up to ``H * W``. Polygons are refused: predictions
        must be RLE.
    source : str or Path, optional
        The file the RLE came from, named in errors.
    field : str
        The field of ``source`` holding the RLE, named in errors.

    Returns
    -------
    (H, W) uint8 ndarray
        The mask, 0/1.

    Raises
    ------
    InputError
        ``rle`` is not an RLE object, ``size`` is not two positive integers, or ``counts`` is corrupt
        or does not decode to ``size``.
    """
    size = _rle_size(rle, source, field)
    counts = rle["counts"]
    try:
        if isinstance(counts, list):
            if (not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in counts)
                    or sum(counts) != size[0] * size[1]):
                raise ValueError("uncompressed counts do not add up to height*width")
            obj = mask_utils.frPyObjects({"size": size, "counts": counts}, size[0], size[1])
        elif isinstance(counts, str):
            obj = {"size": size, "counts": counts.encode("ascii")}
        else:
            raise ValueError(f"counts must be a string or a list, got {type(counts).__name__}")
        m = mask_utils.decode(obj)
    except (ValueError, UnicodeEncodeError, TypeError) as e:
        raise InputError(f"corrupt RLE: {e}", source, f"{field}.counts") from None
    if m.shape != (size[0], size[1]):
        raise InputError(f"corrupt RLE: decoded to {m.shape}, expected {tuple(size)}", source, f"{field}.counts")
    return m


@njit(cache=True)
def _counts_from_string(s):
    """Run lengths of a compressed COCO RLE string (pycocotools' ``rleFrString``); -1 marks it corrupt."""
    out = np.empty(len(s), np.int64)
    m, p = 0, 0
    while p < len(s):
        x, k, more = 0, 0, True
        while more:
            if p >= len(s):
                return out[:0], -1
            c = np.int64(s[p]) - 48
            if c < 0 or c > 63:
                return out[:0], -1
            x |= (c & 0x1F) << (5 * k)
            more = (c & 0x20) != 0
            p += 1
            k += 1
            if not more and (c & 0x10) != 0:
                x |= np.int64(-1) << (5 * k)
        if m > 2:
            x += out[m - 2]
        out[m] = x
        m += 1
    return out[:m], 0


@njit(cache=True)
def _column_extents(counts, h, w, ymin, ymax):
    """Fill the first and last row of each column covered by the runs; 0 ok, -1 bad counts."""
    pos, val = 0, 0
    for x in counts:
        if x < 0:
            return -1
        if val == 1 and x > 0:
            end = pos + x - 1
            if end >= h * w:
                return -1
            x0, y0, x1, y1 = pos // h, pos % h, end // h, end % h
            for col in range(x0, x1 + 1):
                lo = y0 if col == x0 else 0
                hi = y1 if col == x1 else h - 1
                if ymin[col] < 0 or lo < ymin[col]:
                    ymin[col] = lo
                if hi > ymax[col]:
                    ymax[col] = hi
        pos += x
        val ^= 1
    return 0 if pos == h * w else -1


def rle_column_extents(rle: dict, source=None, field="segmentation"):
    """First and last row of every column of an RLE mask, without decoding the mask.

    The extreme pixels of each column span the mask's convex hull, which is all that its
    minimal-area rectangle needs (MVVS paper, section "Projection onto a common plane"); reading
    them off the runs costs time in the runs, not in the pixels.

    Parameters
    ----------
    rle : dict
        ``{"size": [H, W], "counts": ...}``, compressed (str) or uncompressed (list) counts, as for
        :func:`decode_mask`.
    source : str or Path, optional
        The file (or request) the RLE came from, named in errors.
    field : str
        The field of ``source`` holding the RLE, named in errors.

    Returns
    -------
    ymin, ymax : (W,) int64 ndarray
        Per column, its first and last row inside the mask; -1 for columns without mask pixels.

    Raises
    ------
    InputError
        As :func:`decode_mask`: not an RLE object, a bad ``size``, or corrupt ``counts``.

    Examples
    --------
    >>> m = np.zeros((4, 3), np.uint8); m[1:3, 1] = 1; m[0, 2] = 1
    >>> lo, hi = rle_column_extents(encode_mask(m))
    >>> lo.tolist(), hi.tolist()
    ([-1, 1, 0], [-1, 2, 0])
    """
    size = _rle_size(rle, source, field)
    h, w = size
    counts = rle["counts"]
    if isinstance(counts, str):
        try:
            raw = np.frombuffer(counts.encode("ascii"), np.uint8)
        except UnicodeEncodeError:
            raise InputError("corrupt RLE: counts are not ASCII", source, f"{field}.counts") from None
        runs, status = _counts_from_string(raw)
    elif isinstance(counts, list) and all(isinstance(v, int) and not isinstance(v, bool) for v in counts):
        runs, status = np.asarray(counts, np.int64), 0
    else:
        raise InputError("corrupt RLE: counts must be a string or a list of integers", source, f"{field}.counts")
    ymin = np.full(w, -1, np.int64)
    ymax = np.full(w, -1, np.int64)
    if status != 0 or _column_extents(runs, h, w, ymin, ymax) != 0:
        raise InputError(f"corrupt RLE: counts do not decode to {h}x{w}", source, f"{field}.counts")
    return ymin, ymax


def _num(x):
    return isinstance(x, (int, float)) and not isinstance(x, bool) and np.isfinite(x)


#: how far from 1 a prediction's class_scores may sum (rounding in the writer)
SUM_TOLERANCE = 0.01


def check_class_scores(value, n_classes: int, source=None, field: str = "class_scores") -> list:
    """Validate a prediction's ``class_scores``: ``n_classes`` finite probabilities summing to 1.

    Parameters
    ----------
    value : object
        The field as read from JSON.
    n_classes : int
        Number of categories of the capture (ids ``1 .. n_classes``).
    source : str or Path, optional
        The file named in errors.
    field : str
        The field named in errors.

    Returns
    -------
    list of float
        ``value``, unchanged.

    Raises
    ------
    InputError
        Not a list of ``n_classes`` numbers, a value that is negative, NaN or infinite, or a sum
        further than :data:`SUM_TOLERANCE` from 1.
    """
    if not isinstance(value, list) or len(value) != n_classes:
        got = f"{len(value)} values" if isinstance(value, list) else type(value).__name__
        raise InputError(f"expected one probability per category ({n_classes}), got {got}", source, field)
    if not all(_num(v) for v in value):
        raise InputError("probabilities must be finite numbers", source, field)
    if min(value) < 0:
        raise InputError(f"probabilities must not be negative, got {min(value)!r}", source, field)
    if abs(sum(value) - 1.0) > SUM_TOLERANCE:
        raise InputError(f"probabilities must sum to 1, they sum to {sum(value):.4f}", source, field)
    return value


def read_results(path: str | Path, category_ids, image_ids=None) -> list[dict]:
    """Read and validate a COCO results file of instance predictions.

    Parameters
    ----------
    path : str or Path
        The results JSON, a list of ``{"image_id", "category_id", "segmentation", "score"}``.
    category_ids : collection of int
        Accepted category ids (1-based, ``category_id = class_id + 1``).
    image_ids : collection of int, optional
        Accepted image ids (the capture's view ids); any integer when omitted.

    Returns
    -------
    list of dict
        The records as read, each with an added ``"_index"`` (position in the file). Only the shape
        of ``segmentation`` (an RLE object with ``size`` and ``counts``) is checked here; it is
        decoded later by :func:`decode_mask`.

    Raises
    ------
    InputError
        The file is missing or corrupt, is not a list, or a record lacks a key, has a non-integer or
        unknown view id or category id, a non-finite score, or ``class_scores`` that are not a
        probability per category (:func:`check_class_scores`).
    """
    data = read_json(path, "predictions")
    if not isinstance(data, list):
        raise InputError("expected a COCO results list of predictions", source=path)
    cats = set(int(c) for c in category_ids)
    known = f"known: {min(cats)}..{max(cats)}" if cats else "no categories are known"
    imgs = None if image_ids is None else set(int(i) for i in image_ids)
    out = []
    for i, rec in enumerate(data):
        f = f"[{i}]"
        if not isinstance(rec, dict):
            raise InputError("expected an object", path, f)
        for key in ("image_id", "category_id", "segmentation", "score"):
            if key not in rec:
                raise InputError("missing", path, f"{f}.{key}")
        iid, cid, sc = rec["image_id"], rec["category_id"], rec["score"]
        if not isinstance(iid, int) or isinstance(iid, bool):
            raise InputError(f"expected an integer view id, got {iid!r}", path, f"{f}.image_id")
        if imgs is not None and iid not in imgs:
            raise InputError(f"view id {iid} is not in the capture (views: {sorted(imgs)})", path, f"{f}.image_id")
        if not isinstance(cid, int) or isinstance(cid, bool) or cid not in cats:
            raise InputError(f"unknown category id {cid!r} ({known})", path, f"{f}.category_id")
        if not _num(sc):
            raise InputError(f"score must be a finite number, got {sc!r}", path, f"{f}.score")
        seg = rec["segmentation"]
        if not isinstance(seg, dict) or "size" not in seg or "counts" not in seg:
            raise InputError("expected an RLE object with size and counts", path, f"{f}.segmentation")
        if "class_scores" in rec:
            check_class_scores(rec["class_scores"], len(cats), path, f"{f}.class_scores")
        r = dict(rec)
        r["_index"] = i
        out.append(r)
    return out


def read_instances(path: str | Path) -> dict:
    """Read and validate a COCO instances annotation file (images, annotations, categories).

    Parameters
    ----------
    path : str or Path
        A COCO instances JSON file.

    Returns
    -------
    dict
        The parsed file. Every category has a unique integer ``id`` (not a boolean) and a string
        ``name``, every image a unique integer ``id`` and ``width`` and ``height`` in
        ``[1, 100000]``, and every annotation refers to a known image and category and has a
        ``segmentation`` (decoded later by :func:`annotation_mask`).

    Raises
    ------
    InputError
        The file is missing or corrupt, or one of the checks above fails (the field is named).
    """
    data = document(read_json(path, "COCO annotations"), ("images", "annotations", "categories"), path, "COCO")
    cat_ids = set()
    for i, c in enumerate(data["categories"]):
        f = f"categories[{i}]"
        mapping(c, path, f)
        if "id" not in c or "name" not in c:
            raise InputError("each category needs an integer id and a name", path, f)
        cid = integer(c["id"], path, f"{f}.id")
        string(c["name"], path, f"{f}.name")
        if cid in cat_ids:
            raise InputError(f"duplicate category id {cid}", path, f"{f}.id")
        cat_ids.add(cid)
    img_ids = set()
    for i, im in enumerate(data["images"]):
        f = f"images[{i}]"
        mapping(im, path, f)
        if "id" not in im:
            raise InputError("each image needs an integer id", path, f)
        iid = integer(im["id"], path, f"{f}.id")
        for k in ("width", "height"):
            integer(im.get(k), path, f"{f}.{k}", 1, MAX_SIDE_PX)
        if iid in img_ids:
            raise InputError(f"duplicate image id {iid}", path, f"{f}.id")
        img_ids.add(iid)
    for i, a in enumerate(data["annotations"]):
        f = f"annotations[{i}]"
        mapping(a, path, f)
        iid, cid = a.get("image_id"), a.get("category_id")
        if not is_id(iid, img_ids):
            raise InputError(f"image_id {iid!r} is not in images", path, f"{f}.image_id")
        if not is_id(cid, cat_ids):
            raise InputError(f"unknown category id {cid!r}", path, f"{f}.category_id")
        if "segmentation" not in a:
            raise InputError("missing", path, f"{f}.segmentation")
    return data


def annotation_mask(ann: dict, height: int, width: int, source=None, field="segmentation") -> np.ndarray:
    """Decode an annotation's segmentation (polygons or RLE) to a ``(H, W)`` mask.

    Parameters
    ----------
    ann : dict
        A COCO annotation with a ``segmentation``: a list of polygons ``[x1, y1, x2, y2, ...]`` in
        pixels, or an RLE object (see :func:`decode_mask`).
    height, width : int
        Size of the annotated image.
    source : str or Path, optional
        The annotation file, named in errors.
    field : str
        The field of ``source`` holding the segmentation, named in errors.

    Returns
    -------
    (H, W) uint8 ndarray
        The mask, 0/1; several polygons are merged into one mask.

    Raises
    ------
    InputError
        The polygons are malformed, the RLE is corrupt, or the RLE's size differs from the image.
    """
    seg = ann["segmentation"]
    if isinstance(seg, list):
        for k, poly in enumerate(seg):
            if (not isinstance(poly, list) or len(poly) < 6 or len(poly) % 2
                    or not all(_num(v) and abs(v) <= 4 * MAX_SIDE_PX for v in poly)):
                raise InputError("a polygon is a list of at least 3 (x, y) pairs of finite pixel "
                                 "coordinates", source, f"{field}[{k}]")
        try:
            rles = mask_utils.frPyObjects(seg, height, width)
            return mask_utils.decode(mask_utils.merge(rles))
        except (TypeError, ValueError, IndexError) as e:
            raise InputError(f"bad polygon segmentation: {e}", source, field) from None
    m = decode_mask(seg, source, field)
    if m.shape != (height, width):
        raise InputError(f"mask is {m.shape[1]}x{m.shape[0]}, image is {width}x{height}", source, field)
    return m
