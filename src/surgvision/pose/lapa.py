"""The LAPA annotations (Sznitman et al., MICCAI 2012) as COCO keypoints (module named after the paper).

Each ``<frame>`` has ``<PositionIndex>`` (the file number, ``NNNNNN.png``) and one ``<tool>`` per
instrument with four numbers: **row, column, scale, angle** (row first, verified by drawing them on
the frames, see ``../shared/README.md``). ``(x, y) = (column, row)`` is the tool centre, where the
jaws meet the shaft; ``(cos angle, sin angle)`` in image axes points from the centre along the shaft
towards where the tool enters the image; ``scale`` is a length of the order of the head size.

COCO output: keypoints in :data:`surgvision.pose.model.KEYPOINTS` order; ``center`` labelled
(v = 2), ``shaft_begin`` derived (v = 1, and ``"shaft_begin_derived": true``) where the shaft ray
leaves the field of view (the frame minus its black border), the tips and head unlabelled (v = 0).
The shaft direction and the scale are kept as ``shaft_angle`` and ``scale``; the box is the
``scale``-sided square around the centre. How learning and evaluation use this reading:
``docs/design/pose-learning.md``.
"""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from surgvision.errors import InputError
from surgvision.geometry.rays import ray_exit  # noqa: F401  (also this module's public helper)
from surgvision.io.images import read_rgb
from surgvision.log import logger
from surgvision.pose.model import KEYPOINTS


def read_lapa_xml(path) -> list[tuple[int, list]]:
    """``[(position_index, [(row, col, scale, angle), ...]), ...]`` from a LAPA XML file.

    The published files need two repairs, both logged as warnings: an empty ``<frame>`` opened
    directly before another (``train.xml`` has two that are never closed) is dropped, and of a frame
    annotated twice (``test.xml``: 7 of 307, ``train.xml``: 2 of 402) the first annotation is kept.

    Parameters
    ----------
    path : str or Path
        The XML file.

    Returns
    -------
    list of (int, list of (float, float, float, float))
        Per frame, in file order: its ``PositionIndex`` and its tools as **row, column, scale, angle**
        (row first; see the module docstring).

    Raises
    ------
    InputError
        For a missing, corrupt or truncated file, a ``PositionIndex`` that is not an integer, a tool
        that is not four finite numbers, or a file without frames.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except FileNotFoundError:
        raise InputError("annotation file not found", source=path) from None
    # the published train.xml opens two empty <frame>s that are never closed (lines 132 and one
    # more); an opening tag directly followed by another is dropped, and said
    text, n_stray = re.subn(r"<frame>\s*(?=<frame>)", "", text)
    if n_stray:
        logger.warning("%s: %d empty, unclosed <frame> tag(s) ignored", path, n_stray)
    try:
        root = ET.fromstring(text)
    except ET.ParseError as e:
        raise InputError(f"corrupt or truncated XML: {e}", source=path) from None
    frames = []
    for i, fr in enumerate(root.iter("frame")):
        idx = fr.findtext("PositionIndex")
        if idx is None or not idx.strip().isdigit():
            raise InputError(f"PositionIndex must be an integer, got {idx!r}", path, f"frame[{i}].PositionIndex")
        tools = []
        for t, tool in enumerate(fr.iter("tool")):
            vals = (tool.text or "").split()
            try:
                nums = [float(v) for v in vals]
            except ValueError:
                nums = []
            if len(nums) != 4 or not np.all(np.isfinite(nums)):
                raise InputError(f"expected 4 numbers row col scale angle, got {tool.text!r}", path,
                                 f"frame[{i}].tool[{t}]")
            tools.append(tuple(nums))
        frames.append((int(idx), tools))
    if not frames:
        raise InputError("no <frame> elements", source=path)
    # the published files repeat some frames with slightly different numbers (test.xml: 7 of 307,
    # train.xml: 2 of 402); the first annotation of a frame is kept, and the repeats are reported
    seen, unique, repeats = set(), [], []
    for idx, tools in frames:
        if idx in seen:
            repeats.append(idx)
            continue
        seen.add(idx)
        unique.append((idx, tools))
    if repeats:
        logger.warning("%s: frames annotated twice, first kept: %s", path, ", ".join(map(str, repeats)))
    return unique


def field_of_view(image) -> tuple[int, int, int, int]:
    """``(x0, y0, x1, y1)`` of the frame inside its dark border.

    The border of the LAPA frames is not black but dark grey (about 27 of 255 after compression):
    rows and columns count as inside when their mean lies above the midpoint between the border's
    level (the outermost three rows and columns) and the centre's level. A frame without a darker
    border (centre not more than 10 grey levels above the rim) keeps its whole extent.

    Parameters
    ----------
    image : (H, W[, C]) array_like
        The frame; colour channels are averaged.

    Returns
    -------
    tuple of int
        ``(x0, y0, x1, y1)``, inclusive pixel bounds; ``(0, 0, W - 1, H - 1)`` without a border.
    """
    g = np.asarray(image, float).mean(axis=2) if np.ndim(image) == 3 else np.asarray(image, float)
    H, W = g.shape
    rim = np.concatenate([g[:3].ravel(), g[-3:].ravel(), g[:, :3].ravel(), g[:, -3:].ravel()])
    centre = g[H // 4:3 * H // 4, W // 4:3 * W // 4]
    b, c = np.median(rim), np.median(centre)
    if not c > b + 10:
        return 0, 0, W - 1, H - 1
    thr = (b + c) / 2
    cols = np.flatnonzero(g.mean(axis=0) > thr)
    rows = np.flatnonzero(g.mean(axis=1) > thr)
    if len(cols) == 0 or len(rows) == 0:
        return 0, 0, W - 1, H - 1
    return int(cols[0]), int(rows[0]), int(cols[-1]), int(rows[-1])


def lapa_to_coco(xml_path, images_dir) -> dict:
    """COCO keypoints of a LAPA annotation file and its frames (see the module docstring).

    Parameters
    ----------
    xml_path : str or Path
        The LAPA XML file (:func:`read_lapa_xml`).
    images_dir : str or Path
        Folder of the frames ``NNNNNN.png`` (the ``PositionIndex``, six digits).

    Returns
    -------
    dict
        COCO keypoints: ``images`` (id = position index, with ``width``, ``height`` and ``fov``, the
        :func:`field_of_view` box), ``annotations`` (one per tool, with ``shaft_angle``, ``scale`` and
        ``shaft_begin_derived``), ``categories`` (one ``tool`` with :data:`KEYPOINTS`) and ``info``.

    Raises
    ------
    InputError
        As :func:`read_lapa_xml`, and for a frame without its image or an unreadable image.
    """
    images_dir = Path(images_dir)
    images, anns = [], []
    K = len(KEYPOINTS)
    for idx, tools in read_lapa_xml(xml_path):
        f = images_dir / f"{idx:06d}.png"
        if not f.is_file():
            raise InputError(f"frame {idx} has no image {f.name}", source=images_dir)
        img = read_rgb(f)
        h, w = img.shape[:2]
        fov = field_of_view(img)
        images.append({"id": idx, "file_name": f.name, "width": w, "height": h, "fov": list(fov)})
        for row, col, scale, angle in tools:
            kp = np.zeros((K, 3))
            kp[KEYPOINTS.index("center")] = [col, row, 2]
            bx, by = ray_exit((col, row), angle, fov)
            kp[KEYPOINTS.index("shaft_begin")] = [round(bx, 2), round(by, 2), 1]
            anns.append({"id": len(anns) + 1, "image_id": idx, "category_id": 1,
                         "keypoints": [float(v) if i % 3 < 2 else int(v) for i, v in enumerate(kp.ravel())],
                         "num_keypoints": 2, "bbox": [col - scale / 2, row - scale / 2, scale, scale],
                         "area": float(scale * scale), "iscrowd": 0, "scale": scale, "shaft_angle": angle,
                         "shaft_begin_derived": True})
    return {"images": images, "annotations": anns,
            "categories": [{"id": 1, "name": "tool", "supercategory": "instrument", "keypoints": list(KEYPOINTS),
                            "skeleton": [[1, 2], [2, 3], [2, 4]]}],
            "info": {"description": "LAPA (Sznitman et al., MICCAI 2012) converted by surgvision; "
                                    "shaft_begin derived where the shaft ray leaves the field of view"}}
