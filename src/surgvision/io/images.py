"""Image files at the I/O edge: colour images, masks and label images, depth images.

Inside the library an image is ``(H, W, 3)`` uint8 RGB; OpenCV reads BGR, so the conversion happens
here, once. Every reader raises :class:`~surgvision.errors.InputError` naming the file when it is
missing, corrupt or of the wrong shape.
"""

from __future__ import annotations

import glob
from pathlib import Path

import cv2
import numpy as np

from surgvision.errors import InputError
from surgvision.io.native import native_stderr

#: suffixes of the image files a folder is searched for
SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")

#: ``max(R, G, B)`` below this: a pixel without colour information. The MVVS authors' published
#: views are black where the depth was invalid (``rsn-mvvs-A0/bg``), so such pixels are depth holes.
BLACK = 25


def _imread(path, flags: int, what: str) -> np.ndarray:
    """OpenCV's ``imread``, with a missing or undecodable file as :class:`InputError`.

    What libpng or OpenCV print while decoding is captured (:func:`~surgvision.io.native.native_stderr`)
    and, when the file cannot be read, becomes part of the message: the user sees one line.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{what} not found" if not p.exists() else f"{what}: not a file", source=path)
    with native_stderr() as native:
        img = cv2.imread(str(p), flags)
    if img is None:
        why = native.first_line()
        raise InputError(f"unreadable or corrupt {what}" + (f" ({why})" if why else ""), source=path)
    return img


def read_rgb(path: str | Path) -> np.ndarray:
    """Read an image file as RGB.

    Parameters
    ----------
    path : str or Path
        PNG, JPEG or any format OpenCV decodes; grey images are expanded to three channels.

    Returns
    -------
    (H, W, 3) uint8 ndarray
        The image in RGB channel order.

    Raises
    ------
    InputError
        The file is missing, unreadable or corrupt.
    """
    return cv2.cvtColor(_imread(path, cv2.IMREAD_COLOR, "image"), cv2.COLOR_BGR2RGB)


def read_mask(path: str | Path, shape: tuple | None = None, binary: bool = True) -> np.ndarray:
    """Read a binary mask or a label image (pixel value = class id).

    Parameters
    ----------
    path : str or Path
        An 8-bit image; of a colour file the first channel is read.
    shape : tuple, optional
        The shape of the image the mask belongs to; ``(H, W)`` must agree.
    binary : bool
        Return 0/1 (non-zero is foreground) instead of the stored values.

    Returns
    -------
    (H, W) uint8 ndarray
        0/1 when ``binary``, else the stored values (class ids).

    Raises
    ------
    InputError
        The file is unreadable, its size differs from ``shape``, or (``binary=False``) a 16-bit
        label image holds a value above 255, which 8 bits cannot keep.
    """
    m = _imread(path, cv2.IMREAD_UNCHANGED, "mask")
    if m.ndim == 3:
        m = m[..., 0]
    if shape is not None and m.shape != tuple(shape[:2]):
        raise InputError(f"mask is {m.shape[1]}x{m.shape[0]}, its image is {shape[1]}x{shape[0]}", source=path)
    if binary:
        return (m > 0).astype(np.uint8)
    if m.dtype != np.uint8:  # a 16-bit (or float) label image: its values must fit 8 bits, not wrap
        if m.dtype.kind not in "ui" or m.min() < 0 or m.max() > 255:
            raise InputError(f"label image of dtype {m.dtype} with values up to {m.max()}: class ids must be "
                             "whole numbers 0..255 (an 8-bit image)", source=path)
    return m.astype(np.uint8)


def read_image_size(path: str | Path) -> tuple[int, int]:
    """Height and width of an image file, ``(H, W)``; a corrupt file raises :class:`InputError`.

    Parameters
    ----------
    path : str or Path
        Any image OpenCV decodes (colour, grey, 16-bit depth).

    Returns
    -------
    H, W : int
        Rows and columns of the image.

    Raises
    ------
    InputError
        The file is missing, unreadable or corrupt.
    """
    img = _imread(path, cv2.IMREAD_UNCHANGED, "image")
    return int(img.shape[0]), int(img.shape[1])


def read_depth(path: str | Path, shape: tuple[int, int] | None = None, field: str = "depth") -> np.ndarray:
    """Read a one-channel depth image (e.g. 16-bit PNG, values in the capture's depth units).

    Parameters
    ----------
    path : str or Path
        The depth image: 16-bit unsigned (PNG) or 32-bit float (TIFF); 8-bit is refused.
    shape : (H, W), optional
        The colour image's size, which the depth image must have.
    field : str
        Named in the error when the size differs.

    Returns
    -------
    (H, W) ndarray
        The stored values, not yet scaled to millimetres.

    Raises
    ------
    InputError
        The file is unreadable, has several channels, is not 16-bit unsigned or 32-bit float, or has
        the wrong size.
    """
    d = _imread(path, cv2.IMREAD_UNCHANGED, "depth image")
    if d.ndim != 2:
        raise InputError(f"depth image must have one channel, got shape {d.shape}", source=path)
    if d.dtype not in (np.uint16, np.float32):
        # 8 bits hold 256 depths: a depth PNG saved as 8-bit has lost its depth, every corner would be wrong
        raise InputError(f"depth image is {d.dtype} ({8 * d.dtype.itemsize}-bit); expected 16-bit unsigned "
                         "(or 32-bit float) depth", source=path, field=field)
    if shape is not None and d.shape != tuple(shape):
        raise InputError(f"depth image is {d.shape[1]}x{d.shape[0]} but the image is "
                         f"{shape[1]}x{shape[0]}", source=path, field=field)
    return d


def is_black(image: np.ndarray, level: int = BLACK) -> np.ndarray:
    """Pixels without colour information, ``max(R, G, B) < level``.

    Parameters
    ----------
    image : (H, W, 3) ndarray
        RGB (or any three-channel) image.
    level : int
        By default :data:`BLACK`.

    Returns
    -------
    (H, W) bool ndarray
        True where all three channels are below ``level``.

    Notes
    -----
    Computed channel by channel with ``np.maximum``, which is about ten times faster than numpy's
    ``max(axis=2)`` over a uint8 image (0.6 ms instead of 7 ms per 640 x 480 view).

    Examples
    --------
    >>> import numpy as np
    >>> is_black(np.array([[[0, 10, 24], [0, 0, 30]]], np.uint8)).tolist()
    [[True, False]]
    """
    im = np.asarray(image)
    return np.maximum(np.maximum(im[..., 0], im[..., 1]), im[..., 2]) < level


def list_images(patterns) -> list[str]:
    """Image files named by folders, glob patterns or file names, in the order given.

    Parameters
    ----------
    patterns : iterable of str
        A folder gives its images (:data:`SUFFIXES`) sorted by name; anything else is a glob
        pattern (a plain file name matches itself), its matches sorted.

    Returns
    -------
    list of str
        Possibly empty; the caller decides whether that is an error.
    """
    images = []
    for pattern in patterns:
        p = Path(pattern)
        if p.is_dir():
            images += sorted(str(q) for q in p.iterdir() if q.suffix.lower() in SUFFIXES)
        else:
            images += sorted(glob.glob(str(pattern)))
    return images
