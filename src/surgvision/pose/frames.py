"""Frames from image files, folders of frames and video files (OpenCV), as RGB arrays; for tracking
also from any OpenCV capture (a camera index, a stream URL), read on a background thread."""

from __future__ import annotations

import queue
import threading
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


MAX_BAD_READS = 25  # consecutive unreadable frames after which a video is taken to have ended


def is_capture(spec) -> bool:
    """Whether an input names an OpenCV capture rather than files: a camera index (``0``) that is not
    an existing path, or a stream URL (``rtsp://...``).

    Parameters
    ----------
    spec : str or Path
        One input.

    Returns
    -------
    bool
    """
    text = str(spec)
    return (text.isdigit() and not Path(text).exists()) or "://" in text


def _capture_frames(cap, name, source) -> Iterator[tuple[str, np.ndarray | InputError]]:
    """The frames of an opened capture; an unreadable frame before the reported end (a corrupt
    frame in the middle of a file) is yielded as an :class:`InputError` and reading goes on."""
    total = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
    k = good = bad = 0
    try:
        while True:
            ok, frame = cap.read()
            if ok and frame is not None:
                bad = 0
                good += 1
                yield f"{name}#{k}", cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
            else:
                bad += 1
                if k >= total - 1 or bad > MAX_BAD_READS:
                    break
                yield f"{name}#{k}", InputError(f"frame {k} is unreadable (corrupt?)", source=source, field="frame")
            k += 1
    finally:
        cap.release()
    if good == 0:
        raise InputError("no readable frames (corrupt or unsupported codec, or a camera that sends none)",
                         source=source)


def frame_source(inputs) -> Iterator[tuple[str, np.ndarray | InputError]]:
    """Yield ``(name, RGB frame)`` from image files, folders, video files or one OpenCV capture.

    Unlike :func:`iter_frames` a frame that cannot be read does not end the stream: its
    :class:`InputError` is yielded in its place, so that a tracker skips it and goes on.

    Parameters
    ----------
    inputs : sequence of str or Path
        As :func:`list_inputs`, or a single camera index (``"0"``) or stream URL (:func:`is_capture`).

    Yields
    ------
    name : str
        The image's file name, ``NAME#k`` for frame ``k`` of video ``NAME``, ``camera0#k`` or
        ``URL#k``.
    frame : (H, W, 3) uint8 ndarray or InputError
        The frame, RGB, or why it could not be read.

    Raises
    ------
    InputError
        As :func:`list_inputs`; for a capture mixed with other inputs; for a video, camera or stream
        that cannot be opened or gives no readable frame.
    """
    inputs = list(inputs)
    captures = [s for s in inputs if is_capture(s)]
    if captures:
        if len(inputs) != 1:
            raise InputError("a camera or stream must be the only input", source=str(captures[0]))
        spec = str(captures[0])
        with native_stderr() as native:  # OpenCV and ffmpeg complain on descriptor 2: into our message
            cap = cv2.VideoCapture(int(spec) if spec.isdigit() else spec)
        if not cap.isOpened():
            why = native.first_line()
            raise InputError("cannot open the camera or stream" + (f" ({why})" if why else ""), source=spec)
        yield from _capture_frames(cap, f"camera{spec}" if spec.isdigit() else spec, spec)
        return
    for path, _ in list_inputs(inputs):
        if path.suffix.lower() in VIDEO_SUFFIXES:
            with native_stderr() as native:
                cap = cv2.VideoCapture(str(path))
            if not cap.isOpened():
                why = native.first_line()
                raise InputError("cannot open video" + (f" ({why})" if why else ""), source=path)
            yield from _capture_frames(cap, path.name, path)
        else:
            try:
                yield path.name, read_rgb(path)
            except InputError as e:
                yield path.name, e


_END = object()


class _Raised:
    """An exception of the reading thread, carried to the consumer."""

    def __init__(self, error: BaseException):
        self.error = error


class BackgroundFrames:
    """Iterate a frame iterator on a background thread, up to ``depth`` frames ahead, so that decoding
    (OpenCV releases the GIL) overlaps detection. An exception of the iterator is raised where it
    happened in the sequence; :meth:`close` (or leaving the ``with`` block) stops the thread.

    Parameters
    ----------
    frames : iterable
        E.g. :func:`frame_source`.
    depth : int
        Frames read ahead at most.
    """

    def __init__(self, frames, depth: int = 8):
        self._q: queue.Queue = queue.Queue(maxsize=max(1, int(depth)))
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(frames,), daemon=True, name="surgvision-frames")
        self._thread.start()

    def _put(self, item) -> bool:
        while not self._stop.is_set():
            try:
                self._q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _run(self, frames):
        try:
            for item in frames:
                if not self._put(item):
                    return
        except BaseException as e:  # handed to the consumer, raised there
            self._put(_Raised(e))
        self._put(_END)

    def __iter__(self):
        while True:
            item = self._q.get()
            if item is _END:
                return
            if isinstance(item, _Raised):
                raise item.error
            yield item

    def close(self) -> None:
        """Stop reading ahead and wait for the thread."""
        self._stop.set()
        self._thread.join(timeout=5)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
