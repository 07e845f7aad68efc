"""The README's figure (``docs/images/demo.png``): the table part's map of its first capture beside a tool
detected by the video part, so that the picture on the project's front page is remade by
``surgvision demo`` rather than by hand."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from surgvision.errors import InputError
from surgvision.io.atomic import write_bytes
from surgvision.io.images import read_rgb

GAP = 16  # white pixels between the panels


def side_by_side(left, right, out, right_share: float = 0.8) -> Path:
    """Write ``left`` and ``right`` (PNG files) next to each other into ``out`` (atomically).

    The right image is scaled to ``right_share`` of the left one's height and centred vertically on
    white: the map carries titles and axes, the video frame none.

    Parameters
    ----------
    left, right : str or Path
        The two images.
    out : str or Path
        The PNG to write.
    right_share : float
        Height of the right panel as a share of the left one's, in (0, 1].

    Returns
    -------
    Path
        ``out``.

    Raises
    ------
    InputError
        A missing or unreadable image (named with its file), or ``right_share`` outside (0, 1].
    """
    if not 0 < right_share <= 1:
        raise InputError(f"expected a share in (0, 1], got {right_share!r}", field="right_share")
    a, b = read_rgb(left), read_rgb(right)
    h = a.shape[0]
    hb = max(1, round(h * right_share))
    b = cv2.resize(b, (max(1, round(b.shape[1] * hb / b.shape[0])), hb), interpolation=cv2.INTER_AREA)
    panel = np.full((h, b.shape[1], 3), 255, np.uint8)
    top = (h - hb) // 2
    panel[top:top + hb] = b
    img = np.concatenate([a, np.full((h, GAP, 3), 255, np.uint8), panel], axis=1)
    ok, buf = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9])
    if not ok:  # cv2 refuses only impossible sizes, which the shapes above rule out
        raise RuntimeError(f"could not encode {out}")
    write_bytes(out, buf.tobytes())
    return Path(out)


def demo_figure(out) -> Path:
    """``out/demo.png`` from a full demo run in ``out``: ``map_arr_00/location_map.png`` of the table
    part (all 15 views, then the final map) and the first overlay frame of the video part.

    Parameters
    ----------
    out : str or Path
        The folder of ``surgvision demo`` (all parts).

    Returns
    -------
    Path
        ``out/demo.png``.

    Raises
    ------
    InputError
        One of the two images is missing (the part that makes it did not run).
    """
    out = Path(out)
    frames = sorted((out / "video" / "overlays").glob("frame_*.png"))
    right = frames[0] if frames else out / "video" / "overlays" / "frame_000000.png"
    return side_by_side(out / "map_arr_00" / "location_map.png", right, out / "demo.png")
