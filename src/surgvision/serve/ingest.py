"""From a validated view request to the view's location map (MVVS Eq. 1 and the plane projection).

The robot sends its pose and either the view's COCO predictions or its image (which the server's
per-view detector turns into predictions), optionally with depth. Each mask's minimal rectangle is
read off its RLE without decoding it (:func:`~surgvision.io.coco.rle_column_extents`), the same
rectangle ``table map`` gets from the decoded mask, and the corners are lifted exactly as
``table map`` lifts them (:func:`~surgvision.mapping.locmap.rectangles_view_map`). Every check
that needs the session (image size, class set) is here; errors name the request's field.
"""

from __future__ import annotations

import base64
import binascii
import io
import struct

import cv2
import numpy as np

from surgvision.errors import InputError
from surgvision.geometry.camera import check_cloud
from surgvision.geometry.poses import matrix_from_xyzabc
from surgvision.io.coco import SUM_TOLERANCE, check_class_scores, rle_column_extents
from surgvision.mapping.capture import check_pose, check_rigid
from surgvision.mapping.locmap import extents_rectangle, mask_rectangle, rectangles_view_map
from surgvision.serve.session import SessionConfig


def _b64(text: str, field: str) -> bytes:
    try:
        return base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError):
        raise InputError("not base64", field=field) from None


def header_size(data: bytes, field: str) -> tuple[int, int]:
    """``(H, W)`` of a PNG or JPEG from its header, before anything is decoded.

    Checking the size first keeps a small file that declares a huge image from being decoded.

    Parameters
    ----------
    data : bytes
        The file's bytes.
    field : str
        Named in errors.

    Returns
    -------
    H, W : int

    Raises
    ------
    InputError
        Neither a PNG nor a JPEG, or a header that cannot be read.
    """
    if data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) >= 24 and data[12:16] == b"IHDR":
        w, h = struct.unpack(">II", data[16:24])
        return h, w
    if data[:2] == b"\xff\xd8":
        p = 2
        while p + 9 <= len(data):
            if data[p] != 0xFF:
                break
            marker = data[p + 1]
            seg = struct.unpack(">H", data[p + 2:p + 4])[0]
            if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
                h, w = struct.unpack(">HH", data[p + 5:p + 9])
                return h, w
            p += 2 + seg
        raise InputError("a JPEG without a readable frame header", field=field)
    raise InputError("expected a PNG or JPEG file (base64)", field=field)


def _decode_image(text: str, shape: tuple[int, int], field: str, flags: int) -> np.ndarray:
    data = _b64(text, field)
    hw = header_size(data, field)
    if hw != shape:
        raise InputError(f"image is {hw[1]}x{hw[0]} but the camera's is {shape[1]}x{shape[0]}", field=field)
    img = cv2.imdecode(np.frombuffer(data, np.uint8), flags)
    if img is None or img.shape[:2] != shape:
        raise InputError("corrupt image", field=field)
    return img


def request_cloud(req, cfg: SessionConfig) -> np.ndarray | None:
    """The organized cloud (camera frame, mm) of a view request's ``depth`` or ``xyz``, or None.

    Parameters
    ----------
    req : surgvision.serve.schema.ViewCreate
    cfg : SessionConfig

    Returns
    -------
    (H, W, 3) ndarray or None

    Raises
    ------
    InputError
        Not base64, not a one-channel 16-bit PNG (``depth``) or a ``.npy`` H x W x 3 array
        (``xyz``, read with ``allow_pickle=False``), or another size than the camera's.
    """
    cam = cfg.camera
    if req.depth is not None:
        d = _decode_image(req.depth, (cam.height, cam.width), "depth", cv2.IMREAD_UNCHANGED)
        if d.ndim != 2 or d.dtype != np.uint16:
            raise InputError(f"expected a one-channel 16-bit PNG, got {d.dtype} with shape {d.shape}", field="depth")
        return cam.cloud_from_depth(d.astype(np.float32) * cfg.depth_scale_mm)
    if req.xyz is not None:
        try:
            arr = np.load(io.BytesIO(_b64(req.xyz, "xyz")), allow_pickle=False)
        except (ValueError, OSError, EOFError) as e:
            raise InputError(f"not a .npy array: {e}", field="xyz") from None
        if not isinstance(arr, np.ndarray) or not np.issubdtype(arr.dtype, np.number):
            raise InputError("expected a numeric H x W x 3 array", field="xyz")
        return check_cloud(arr, cam, field="xyz")
    return None


def _rectangles(req, cfg: SessionConfig):
    H, W = cfg.camera.height, cfg.camera.width
    n = len(cfg.classes)
    rects, cls, sc = [], [], []
    dist = np.full((len(req.predictions), n), np.nan)  # a row of NaN: no class_scores (docs/formats.md)
    for i, p in enumerate(req.predictions):
        f = f"predictions[{i}]"
        if p.image_id is not None and p.image_id != req.view_id:
            raise InputError(f"image_id {p.image_id} is not the view's id {req.view_id}", field=f"{f}.image_id")
        if p.category_id > n:
            raise InputError(f"unknown category id {p.category_id} (known: 1..{n})", field=f"{f}.category_id")
        if p.segmentation.size != [H, W]:
            h, w = p.segmentation.size
            raise InputError(f"mask is {w}x{h} but the image is {W}x{H}", field=f"{f}.segmentation.size")
        ymin, ymax = rle_column_extents(p.segmentation.model_dump(), field=f"{f}.segmentation")
        try:
            rect = extents_rectangle(ymin, ymax)
        except InputError:  # its one error for two (W,) extents: no column holds a pixel
            raise InputError("mask has zero area", field=f"{f}.segmentation") from None
        if p.class_scores is not None:
            # pydantic has checked every value (finite, in [0, 1]); only the length and the sum are
            # left, and the full check runs only to word the error of a row that fails them
            row = p.class_scores
            if len(row) != n or abs(sum(row) - 1.0) > SUM_TOLERANCE:
                check_class_scores(row, n, None, f"{f}.class_scores")
            dist[i] = row
        rects.append(rect)
        cls.append(p.category_id - 1)
        sc.append(p.score)
    dist = dist if np.isfinite(dist).any() else None
    return rects, cls, sc, dist, [p.model_dump(exclude_none=True) for p in req.predictions]


def _detect(req, cfg: SessionConfig, detector):
    if detector is None:
        raise InputError("this server has no per-view detector (start it with --model M), so a view needs "
                         "predictions", field="image")
    if list(detector.class_names) != list(cfg.classes):
        raise InputError(f"the detector's classes {detector.class_names[:3]}... are not the session's "
                         f"{list(cfg.classes[:3])}... (same names, same order)", field="image")
    bgr = _decode_image(req.image, (cfg.camera.height, cfg.camera.width), "image", cv2.IMREAD_COLOR)
    inst = detector.predict(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), top=1)
    rects = [mask_rectangle(m) for m in inst.masks]
    return rects, (inst.class_ids - 1).tolist(), inst.scores.tolist(), None, inst.to_coco(req.view_id)


def view_from_request(req, cfg: SessionConfig, cloud, detector=None):
    """The location map of one view request, and the predictions it was made from.

    Parameters
    ----------
    req : surgvision.serve.schema.ViewCreate
        The validated request.
    cfg : SessionConfig
        The session's camera, hand-eye, classes, plane and lifting radius.
    cloud : (H, W, 3) ndarray or None
        The request's cloud, decoded by :func:`request_cloud` (the caller decodes it outside its
        compute lock: decoding releases the GIL).
    detector : surgvision.detection.Detector, optional
        The server's per-view detector, for views sent as images.

    Returns
    -------
    vm : ViewMap
        Its polygons and rejected instances (``det_index`` = position in the predictions), the
        predictions' ``class_scores`` where given and the view's footprint (soft voting).
    predictions : list of dict
        COCO result records, as sent or as the detector made them.
    ee2base : (4, 4) ndarray
        The robot pose.

    Raises
    ------
    InputError
        A pose that is not a rigid transform or is out of range (as in ``capture.json``), a
        prediction of another image size, ``class_scores`` that are not a probability per class,
        an unknown category, a corrupt or empty RLE, an image without a detector (a bad depth or
        cloud: :func:`request_cloud`).
    """
    # the ranges of capture.json (positions within 100 m, angles within 7 rad): a pose in degrees or
    # of 1e300 mm is refused here, not turned into overflow warnings and a junk map
    if req.pose is not None:
        ee2base = matrix_from_xyzabc(check_pose(list(req.pose), None, "pose"), field="pose")
    else:
        ee2base = check_rigid(req.ee2base, None, "ee2base")
    if req.predictions is not None:
        rects, cls, sc, dist, preds = _rectangles(req, cfg)
    else:
        rects, cls, sc, dist, preds = _detect(req, cfg, detector)
    vm = rectangles_view_map(req.view_id, rects, np.asarray(cls, np.int64), np.asarray(sc, float), cfg.camera,
                             ee2base, cfg.cam2ee, cfg.plane, cloud, cfg.radius, class_scores=dist)
    return vm, preds, ee2base

