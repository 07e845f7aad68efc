"""Negative examples from images without tools (paper sec. 4.2, 5.2 "Negative examples").

The paper mines hard negatives on a generic set of outdoor scenes (INRIA person's negatives) so
that the negative weights are not biased to one surgical sequence. Here: a user-given folder, or
by default the natural images bundled with scikit-image (no download), in the same spirit. Every
image is used as given and mirrored; images larger than ``max_side`` pixels are shrunk.

Round 0 uses random windows (a random linked end-effector/shaft pair, random level, random
window and sub-part); later rounds run the current model's detector on every image and keep the
candidates that violate the margin (``<beta, x> > -1``): their end-effector window and, as the
shaft feature, the best-scoring sub-part on the detected shaft segment.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from surgvision.errors import InputError
from surgvision.features.pyramid import feature_pyramid
from surgvision.io.images import read_rgb
from surgvision.log import logger
from surgvision.pose.detect import detect
from surgvision.pose.pooling import raster_line

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm"}


def default_negative_folder() -> Path:
    """scikit-image's bundled sample images (astronaut, coffee, rocket, ...).

    Returns
    -------
    Path
        The ``data`` folder of the installed scikit-image.

    Raises
    ------
    InputError
        When scikit-image is not installed.
    """
    try:
        import skimage
    except ImportError:  # pragma: no cover - a declared dependency
        raise InputError("no negative images: install scikit-image or give a folder of tool-free images",
                         field="negatives") from None
    return Path(skimage.__file__).parent / "data"


def negative_images(folder=None, max_side: int = 640) -> list[tuple[str, np.ndarray]]:
    """``[(name, RGB uint8)]`` of every image in ``folder`` (default: scikit-image's), mirrored too.

    An empty folder or one without readable images is an :class:`InputError`; unreadable files in
    an otherwise good folder are skipped and said.

    Parameters
    ----------
    folder : str or Path, optional
        Folder of tool-free images (png, jpg, bmp, tif, ppm, pgm; not searched recursively). None:
        :func:`default_negative_folder`, of which only the png and jpg files are read.
    max_side : int
        Images whose longer side exceeds this many pixels are shrunk to it (area interpolation).

    Returns
    -------
    list of (str, (H, W, 3) uint8 ndarray)
        Each image by file name, followed by its mirror image named ``NAME#mirrored``.

    Raises
    ------
    InputError
        When the folder does not exist or holds no readable image.
    """
    default = folder is None
    folder = default_negative_folder() if default else Path(folder)
    if not folder.is_dir():
        raise InputError("negative image folder not found", source=folder, field="negatives")
    # scikit-image's folder also holds multi-page and 64-bit TIFFs that OpenCV cannot read
    suffixes = {".png", ".jpg"} if default else IMAGE_SUFFIXES
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in suffixes)
    out = []
    for p in files:
        try:
            im = read_rgb(p)
        except InputError as e:
            logger.warning("negative image skipped: %s", e)
            continue
        s = max_side / max(im.shape[:2])
        if s < 1:
            im = cv2.resize(im, (int(round(im.shape[1] * s)), int(round(im.shape[0] * s))),
                            interpolation=cv2.INTER_AREA)
        out.append((p.name, im))
        out.append((p.name + "#mirrored", np.ascontiguousarray(im[:, ::-1])))
    if not out:
        raise InputError("no readable images (png, jpg, ...) in the negative folder", source=folder,
                         field="negatives")
    return out


def random_negatives(images, n_total: int, cells: int, shaft_cells: int, pairs, sbin: int, n_levels: int,
                     seed: int = 0):
    """``n_total`` random windows spread over the images: the negatives of mining round 0.

    Each window is a random linked pair ``(i, j)``, a random pyramid level (of those that hold the
    window), a random end-effector window and an independent random sub-part window on that level.

    Parameters
    ----------
    images : list of (str, ndarray)
        Tool-free images (:func:`negative_images`).
    n_total : int
        Windows in all, spread evenly over the images.
    cells : int
        End-effector window side ``T`` in cells.
    shaft_cells : int
        Sub-part window side ``w_s`` in cells.
    pairs : (P, 2) int ndarray
        The linked ``(i, j)`` types to draw from.
    sbin : int
        FHOG cell size.
    n_levels : int
        Pyramid levels (unpadded, down to half size).
    seed : int
        Seeds the draws.

    Returns
    -------
    xe : (n, T*T*c) float32 ndarray
        End-effector windows (unscaled features).
    xs : (n, w_s*w_s*c) float32 ndarray
        Sub-part windows (unscaled).
    comp : (n,) int ndarray
        End-effector type ``i`` of each window.
    shaft : (n,) int ndarray
        Shaft type ``j``.

    ``n`` is below ``n_total`` when some images are smaller than the window at every level.

    Raises
    ------
    InputError
        When every image is smaller than the window.
    """
    rng = np.random.default_rng(seed)
    per = np.full(len(images), n_total // len(images))
    per[: n_total - per.sum()] += 1
    xe, xs, ci, sj = [], [], [], []
    for (_, im), k in zip(images, per):
        if k == 0:
            continue
        pyr = feature_pyramid(im, sbin, n_levels)
        levels = [lev for lev, F in enumerate(pyr.levels) if F.shape[0] >= cells and F.shape[1] >= cells]
        if not levels:
            continue
        for _ in range(int(k)):
            F = pyr.levels[levels[rng.integers(len(levels))]]
            y, x = rng.integers(F.shape[0] - cells + 1), rng.integers(F.shape[1] - cells + 1)
            sy, sx = rng.integers(F.shape[0] - shaft_cells + 1), rng.integers(F.shape[1] - shaft_cells + 1)
            p = pairs[rng.integers(len(pairs))]
            xe.append(F[y:y + cells, x:x + cells].ravel())
            xs.append(F[sy:sy + shaft_cells, sx:sx + shaft_cells].ravel())
            ci.append(p[0])
            sj.append(p[1])
    if not xe:
        raise InputError(f"every negative image is smaller than the {cells}-cell window", field="negatives")
    return (np.stack(xe).astype(np.float32), np.stack(xs).astype(np.float32), np.array(ci, int),
            np.array(sj, int))


def hard_negatives(model, image, shaft_weights, cells: int, shaft_cells: int, max_per_level: int = 20,
                   overlap: float = 0.5, margin: float = -1.0):
    """Candidates of ``model`` on a tool-free image that score above ``margin`` (paper: -1): the hard
    negatives of one mining round (sec. 4.2).

    Parameters
    ----------
    model : RPMModel
        The current model (:func:`surgvision.pose.train.assemble_model`).
    image : (H, W, 3) ndarray
        A tool-free image.
    shaft_weights : (n_S, w_s*w_s*c) ndarray
        The shaft templates as the detector applies them, used to pick the best sub-part on each
        detected segment.
    cells : int
        End-effector window side ``T`` in cells.
    shaft_cells : int
        Sub-part window side ``w_s`` in cells.
    max_per_level : int
        Candidates kept per pyramid level before NMS.
    overlap : float
        NMS IoU threshold among the candidates.
    margin : float
        Candidates scoring at least this are kept (the SVM margin ``<beta, x> = -1``).

    Returns
    -------
    tuple or None
        ``(xe, xs, comp, shaft)`` like :func:`random_negatives`: the detected window (cut from the
        detector's own pyramid) and the best-scoring sub-part on its shaft segment; None when no
        candidate has a full window and a shaft.
    """
    pyr = feature_pyramid(image, model.sbin, model.n_levels, pad=tuple(model.pad))
    dets, _ = detect(model, image, threshold=margin, overlap=overlap, max_per_level=max_per_level, pyramid=pyr)
    if not dets:
        return None
    xe, xs, ci, sj = [], [], [], []
    for d in dets:
        F = pyr.levels[d.level]
        y, x = d.cell
        win = F[y:y + cells, x:x + cells]
        if win.shape[:2] != (cells, cells) or d.shaft_cells is None:
            continue
        (ey, ex), (by, bx) = d.shaft_cells
        j = d.shaft_type
        line = raster_line(ey, ex, by, bx)
        best, best_s = None, -np.inf
        for cy, cx in line:
            sub = F[cy:cy + shaft_cells, cx:cx + shaft_cells]
            if sub.shape[:2] != (shaft_cells, shaft_cells):
                continue
            v = float(sub.ravel() @ shaft_weights[j])
            if v > best_s:
                best, best_s = sub, v
        if best is None:
            continue
        xe.append(win.ravel())
        xs.append(best.ravel())
        ci.append(d.component)
        sj.append(j)
    if not xe:
        return None
    return (np.stack(xe).astype(np.float32), np.stack(xs).astype(np.float32), np.array(ci, int),
            np.array(sj, int))
