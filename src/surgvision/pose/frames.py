"""Frames from image files, folders of frames and video files (OpenCV), as RGB arrays."""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from surgvision.errors import InputError
from surgvision.io.images import read_rgb
from surgvision.io.native import native_stderr

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".mpg", ".mpeg", ".m4v")


def list_inputs(paths) -> list[tuple[Path, int | None]]:
    """Expand paths into ``(file, frame_index or None)`` items; folders give their sorted images.

    Video files are expanded frame by frame later (:func:`iter_frames`), here they stay one item.

    Parameters
    ----------
    paths : iterable of str or Path
        Image files, video files and folders of images (not searched recursively).

    Returns
    -------
    list of (Path, None)
        One item per image file and per video file, in the order given (folders sorted by name).

    Raises
    ------
    InputError
        For a path that does not exist, a file that is neither an image nor a video (by suffix), or
        a folder without images.
    """
    items = []
    for p in map(Path, paths):
        if p.is_dir():
            files = sorted(q for q in p.iterdir() if q.suffix.lower() in IMAGE_SUFFIXES)
            if not files:
                raise InputError("folder holds no images", source=p)
            items += [(f, None) for f in files]
        elif p.is_file():
            if p.suffix.lower() not in IMAGE_SUFFIXES + VIDEO_SUFFIXES:
                raise InputError(f"not an image or video file (suffix {p.suffix!r})", source=p)
            items.append((p, None))
        else:
            raise InputError("no such file or folder", source=p)
    return items


def iter_frames(paths) -> Iterator[tuple[str, np.ndarray]]:
    """Yield ``(name, RGB frame)``: images by file name, video frames as ``file#index``.

    Parameters
    ----------
    paths : iterable of str or Path
        As :func:`list_inputs`.

    Yields
    ------
    name : str
        The image's file name, or ``NAME#k`` for frame ``k`` (0-based) of video ``NAME``.
    frame : (H, W, 3) uint8 ndarray
        The frame, RGB.

    Raises
    ------
    InputError
        As :func:`list_inputs`, and for an unreadable image or a video that cannot be opened or has
        no readable frames.
    """
    for path, _ in list_inputs(paths):
        if path.suffix.lower() in VIDEO_SUFFIXES:
            # ffmpeg prints its complaints about a corrupt file itself: they go into our message instead
            with native_stderr() as native:
                cap = cv2.VideoCapture(str(path))
            if not cap.isOpened():
                why = native.first_line()
                raise InputError("cannot open video" + (f" ({why})" if why else ""), source=path)
            k = 0
            try:
                while True:
                    with native_stderr() as native:
                        ok, frame = cap.read()
                    if not ok:
                        break
                    yield f"{path.name}#{k}", cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
                    k += 1
            finally:
                cap.release()
            if k == 0:
                why = native.first_line()
                raise InputError("video has no readable frames (corrupt or unsupported codec"
                                 + (f": {why})" if why else ")"), source=path)
        else:
            yield path.name, read_rgb(path)
