"""Positive training examples: windows from keypoints, warped to the canonical window (paper sec. 5.2
"Positive examples").

Geometry of one example (annotation, rotation ``theta``, optional flip): the frame is (flipped,
then) rotated about the tool centre by ``theta`` (image axes, so a direction ``phi`` becomes
``phi + theta``) and scaled by ``s`` about it; the end-effector window is the square of
``T x T`` cells centred on the tool centre. ``s = r_c / d`` brings the smoothed radius ``d`` to the
canonical radius ``r_c`` (the mean of the two extreme radii) where ``d > r_c``; an example with
``d < r_c`` is not enlarged but cut at its own resolution with the canonical window (``s = 1``),
since the detector's pyramid never enlarges a frame either; with multiresolution on it becomes a
resolution-1 example ("their window sizes are set to the canonical window size"), off it joins the
resolution-0 types.
Down-scaling uses area interpolation like the detector's pyramid.

Cells: the FHOG of a crop of ``(T + 2) sbin`` pixels has ``T x T`` cells; a canonical pixel ``p``
(crop coordinates) lies at cell ``p / sbin - 1`` from the window's top-left corner, the convention
of :meth:`surgvision.features.pyramid.FeaturePyramid.cell_to_pixel`.

One shaft sub-part per example ("selected randomly from the set of shaft sub-parts in each
training image"): a ``w_s x w_s``-cell window centred at a random distance along the shaft between
just beyond the tool centre and the entry point (the labelled ``shaft_begin``, else the image
border along the shaft ray).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from surgvision.features.fhog import fhog_checked
from surgvision.geometry.rays import frame_box, ray_exit
from surgvision.io.images import read_rgb
from surgvision.pose.annotations import ToolAnnotation
from surgvision.pose.labels import end_effector_key

KP_NAMES = ("center", "left_tip", "right_tip", "head", "shaft_begin")


@dataclass
class Canonical:
    """The canonical window every positive example is warped to (sec. 5.2 "Positive examples").

    Attributes
    ----------
    cells : int
        ``T``, cells per side of the square end-effector window.
    sbin : int
        FHOG cell size in pixels.
    radius : float
        The canonical radius ``r_c`` in pixels.
    shaft_cells : int
        ``w_s``, cells per side of the square shaft sub-part window.
    """

    cells: int
    sbin: int
    radius: float
    shaft_cells: int = 3


def canonical_window(radii, sbin: int = 8, cells: int | None = None, shaft_cells: int = 3) -> Canonical:
    """The canonical radius ``(min d + max d) / 2`` ("the mean of both extreme window radii", sec. 5.2)
    and, unless given, a window side of ``2 r_c / sbin`` cells (at least 4).

    Parameters
    ----------
    radii : (n,) array_like
        The smoothed window radii ``d`` in pixels (:func:`surgvision.pose.labels.iir_smooth`).
    sbin : int
        FHOG cell size in pixels.
    cells : int, optional
        Window side ``T`` in cells; None (or 0) derives it from ``r_c``.
    shaft_cells : int
        Side of the shaft sub-part window in cells.

    Returns
    -------
    Canonical
    """
    r = np.asarray(radii, float)
    rc = float((r.min() + r.max()) / 2)
    t = int(cells) if cells else max(4, int(round(2 * rc / sbin)))
    return Canonical(t, int(sbin), rc, int(shaft_cells))


def rotation(theta: float) -> np.ndarray:
    """2 x 2 rotation in image axes (``phi -> phi + theta``; positive ``theta`` turns clockwise on
    screen, since y points down).

    Parameters
    ----------
    theta : float
        Angle in radians.

    Returns
    -------
    (2, 2) float ndarray
        ``[[cos, -sin], [sin, cos]]``, acting on column vectors ``(x, y)``.
    """
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def flip_annotation(t: ToolAnnotation, width: int) -> ToolAnnotation:
    """The annotation of the horizontally mirrored frame (left and right tips swap).

    Parameters
    ----------
    t : ToolAnnotation
        An annotation of a frame ``width`` pixels wide.
    width : int
        Frame width in pixels.

    Returns
    -------
    ToolAnnotation
        Every point at ``x -> width - 1 - x``, the shaft direction ``angle -> pi - angle``, the tips'
        names swapped; radius, ids, sequence and track unchanged.
    """
    def fx(p):
        return None if p is None else np.array([width - 1 - p[0], p[1]])

    pts = {}
    for k, v in t.points.items():
        pts[{"left_tip": "right_tip", "right_tip": "left_tip"}.get(k, k)] = fx(v)
    return ToolAnnotation(t.image, t.image_id, t.ann_id, fx(t.center), float(np.pi - t.angle), t.radius, pts,
                          fx(t.shaft_begin), t.sequence, t.track)


def scaled_frame(image: np.ndarray, s: float) -> np.ndarray:
    """The frame down-scaled by ``s`` with area interpolation, like the detector's pyramid.

    Parameters
    ----------
    image : (H, W[, C]) ndarray
        The frame.
    s : float
        Scale factor; ``s >= 1`` returns the frame unchanged (never enlarged).

    Returns
    -------
    (round(s H), round(s W)[, C]) ndarray
        The scaled frame (at least 1 x 1), or ``image`` itself.
    """
    if s >= 1.0:
        return image
    H, W = image.shape[:2]
    return cv2.resize(image, (max(1, int(round(W * s))), max(1, int(round(H * s)))), interpolation=cv2.INTER_AREA)


def warp_patch(scaled: np.ndarray, s: float, centre, theta: float, side: int) -> np.ndarray:
    """The ``side x side`` crop of a frame (already scaled by ``s``) rotated by ``theta`` about
    ``centre`` (original pixels), centred on it; reflected beyond the frame.

    Parameters
    ----------
    scaled : (h, w[, C]) ndarray
        The frame as :func:`scaled_frame` returns it for ``s``.
    s : float
        The example's scale: ``min(s, 1)`` is the scale :func:`scaled_frame` applied to ``scaled``
        (it places ``centre`` there); where ``s > 1`` the crop is enlarged by ``s`` (bilinear), so
        that a tool smaller than the canonical one reaches the canonical radius when
        multiresolution is off (paper sec. 5.2).
    centre : (2,) array_like
        ``(x, y)`` in original pixels.
    theta : float
        Rotation in radians (image axes, ``phi -> phi + theta``).
    side : int
        Crop side in pixels.

    Returns
    -------
    (side, side[, C]) ndarray
        Bilinear interpolation; the centre lands on the crop's centre ``(side - 1) / 2``.
    """
    c = (np.asarray(centre, float) + 0.5) * min(s, 1.0) - 0.5  # pixel centres under cv2.resize
    # the frame is never enlarged (scaled_frame); where s > 1 the crop is, by the warp itself
    A = rotation(theta) * max(s, 1.0)
    m = np.zeros((2, 3))
    m[:, :2] = A
    m[:, 2] = (side - 1) / 2.0 - A @ c
    return cv2.warpAffine(scaled, m, (side, side), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT_101)


def to_canonical(p, centre, theta: float, s: float, side: int) -> np.ndarray:
    """Original pixel ``p`` -> crop pixel: rotated by ``theta`` about ``centre``, scaled by ``s`` and
    centred in the ``side x side`` crop.

    This is the transform of :func:`warp_patch` for every ``s`` (down-scaling by
    :func:`scaled_frame`, enlarging by the warp).

    Parameters
    ----------
    p : (2,) array_like
        ``(x, y)`` in original pixels.
    centre : (2,) array_like
        The rotation centre ``(x, y)``, original pixels.
    theta : float
        Rotation in radians (image axes).
    s : float
        Scale factor.
    side : int
        Crop side in pixels.

    Returns
    -------
    (2,) float ndarray
        ``(x, y)`` in crop pixels.
    """
    return s * (rotation(theta) @ (np.asarray(p, float) - np.asarray(centre, float))) + (side - 1) / 2.0


def entry_distance(t: ToolAnnotation, shape) -> float:
    """Pixels from the tool centre to where the shaft enters: the labelled ``shaft_begin``, else the
    border of the frame along the shaft ray.

    Parameters
    ----------
    t : ToolAnnotation
        The annotation (after any flip).
    shape : tuple of int
        ``(H, W[, C])`` of the frame.

    Returns
    -------
    float
        The distance in original pixels.
    """
    if t.shaft_begin is not None:
        return float(np.hypot(*(np.asarray(t.shaft_begin) - t.center)))
    return float(np.hypot(*(ray_exit(t.center, t.angle, frame_box(shape)) - t.center)))


def example_mask(can: Canonical, kp_cells: dict, angle: float, radius_px: float) -> np.ndarray:
    """The dilated exemplar skeleton in the window's cells, one term of the regularisation mask's
    binary sum (Eq. 9, Fig. 4; :func:`surgvision.pose.regularise.type_masks`).

    Skeleton: centre -> each labelled tip and head, and the shaft from the centre to the window's
    edge, drawn one cell thick. Without tips (LAPA) the annotated tool region instead: a disc of
    half the radius over the jaws (ahead of the centre, away from the shaft) and the shaft band.

    Parameters
    ----------
    can : Canonical
        The canonical window.
    kp_cells : dict of str to (2,) array_like
        Keypoints ``(x, y)`` in cells from the window's top-left corner; ``center`` required.
    angle : float
        Shaft direction after augmentation, radians (image axes, centre -> entry point).
    radius_px : float
        The example's window radius in canonical pixels (``d s``).

    Returns
    -------
    (T, T) bool ndarray
        The cells the drawing touches.
    """
    sb = can.sbin
    side = can.cells * sb
    canvas = np.zeros((side, side), np.uint8)

    def px(p):  # cells from the window's corner -> canvas pixels
        return tuple(int(v) for v in np.rint(np.asarray(p) * sb))

    c = kp_cells["center"]
    u = np.array([np.cos(angle), np.sin(angle)])
    far = c + u * 2 * can.cells
    cv2.line(canvas, px(c), px(far), 1, max(1, sb))
    ends = [kp_cells[k] for k in ("left_tip", "right_tip", "head") if k in kp_cells]
    if ends:
        for e in ends:
            cv2.line(canvas, px(c), px(e), 1, max(1, sb))
    else:
        r = radius_px / sb
        cv2.circle(canvas, px(c - u * r / 2), int(round(r / 2 * sb)), 1, -1)
        cv2.line(canvas, px(c), px(far), 1, max(1, int(round(r / 2 * sb))))
    return canvas.reshape(can.cells, sb, can.cells, sb).max(axis=(1, 3)).astype(bool)


def _f32(im):
    im = np.ascontiguousarray(im, dtype=np.float32)
    return im if im.ndim == 3 else im[..., None]


@dataclass
class Positives:
    """Positive examples before labelling (row ``n`` is one augmented annotation).

    Attributes
    ----------
    xe : (n, T, T, c) float32 ndarray
        Reduced FHOG of the end-effector windows (sec. 5.2: 9 orientations + 1 truncation channel).
    xs : (n, w_s, w_s, c) float32 ndarray
        Reduced FHOG of each example's shaft sub-part.
    keys : list of tuple
        End-effector articulation keys (:func:`surgvision.pose.labels.end_effector_key`).
    resolution : (n,) int ndarray
        Resolution type: 1 for a multiresolution example cut at its own scale (``d < r_c``), else 0.
    angle : (n,) float ndarray
        Shaft direction after augmentation, radians in ``(-pi, pi]``.
    keypoints : (n, 5, 2) float ndarray
        ``(x, y)`` in cells from the window's top-left corner, in :data:`KP_NAMES` order; NaN where
        absent.
    masks : (n, T, T) bool ndarray
        Exemplar masks (:func:`example_mask`).
    source : (n,) int ndarray
        Index of the annotation each row comes from.
    """

    xe: np.ndarray          # (n, T, T, c) float32
    xs: np.ndarray          # (n, ws, ws, c) float32
    keys: list              # end-effector articulation keys
    resolution: np.ndarray  # (n,) int
    angle: np.ndarray       # (n,) shaft direction after augmentation
    keypoints: np.ndarray   # (n, 5, 2) cells from the window corner, NaN where absent (KP_NAMES)
    masks: np.ndarray       # (n, T, T) bool
    source: np.ndarray      # (n,) index of the annotation


def extract_positives(anns, radii, can: Canonical, rotations=(0.0,), flips=(False,), multiresolution=True,
                      forceps_deg: float = 10.0, head_deg: float = 45.0, seed: int = 0, progress_bar=None) -> Positives:
    """Cut every annotation under every rotation (radians) and flip (paper sec. 5.2).

    Parameters
    ----------
    anns : list of ToolAnnotation
        The annotations (:func:`surgvision.pose.annotations.read_training_annotations`).
    radii : (n,) array_like
        The smoothed radii (:func:`surgvision.pose.labels.iir_smooth`), one per annotation.
    can : Canonical
        The canonical window (:func:`canonical_window`).
    rotations : sequence of float
        Rotations ``theta`` in radians (image axes, ``phi -> phi + theta``).
    flips : sequence of bool
        ``(False,)``, or ``(False, True)`` to add the mirrored frames.
    multiresolution : bool
        Examples with ``d < r_c`` (cut at their own scale either way: the frame is never enlarged)
        are resolution type 1 instead of joining the resolution-0 types.
    forceps_deg, head_deg : float
        Polar-bin widths of the articulation keys for the tips and the head (paper: 10 and 45 degrees).
    seed : int
        Seeds the position of each example's shaft sub-part along the shaft.
    progress_bar : optional
        An object whose ``update(1)`` is called after each frame.

    Returns
    -------
    Positives
        ``len(anns) * len(flips) * len(rotations)`` rows, grouped by frame.

    Raises
    ------
    InputError
        For a frame that cannot be read.
    """
    rng = np.random.default_rng(seed)
    T, sb, ws = can.cells, can.sbin, can.shaft_cells
    side, sside = (T + 2) * sb, (ws + 2) * sb
    xe, xs, keys, res, ang, kps, masks, src = [], [], [], [], [], [], [], []
    by_image = {}
    for n, t in enumerate(anns):
        by_image.setdefault(t.image, []).append(n)
    for path, idx in by_image.items():
        frame = read_rgb(path)
        for n in idx:
            t0 = anns[n]
            d = float(radii[n])
            low = multiresolution and d < can.radius
            # never enlarged: the detector's pyramid only shrinks the frame (scales 1 to 0.5), so an
            # example enlarged to the canonical radius would be a template no level of a frame
            # matches (docs/design/pose-learning.md, section 3); with multiresolution off a small
            # tool is cut at its own scale like a resolution-1 example but joins the resolution-0 types
            s = min(1.0, can.radius / d)
            for flip in flips:
                img = frame[:, ::-1] if flip else frame
                t = flip_annotation(t0, frame.shape[1]) if flip else t0
                scaled = scaled_frame(np.ascontiguousarray(img), s)
                L = entry_distance(t, img.shape)
                for theta in rotations:
                    win = warp_patch(scaled, s, t.center, theta, side)
                    f = fhog_checked(_f32(win), sb, True)
                    cells = {}
                    for name in KP_NAMES:
                        p = t.center if name == "center" else (t.shaft_begin if name == "shaft_begin"
                                                               else t.points.get(name))
                        if p is not None:
                            cells[name] = to_canonical(p, t.center, theta, s, side) / sb - 1
                    phi = t.angle + theta
                    pts_rot = {k: v for k, v in cells.items() if k in ("left_tip", "right_tip", "head")}
                    keys.append(end_effector_key(cells["center"], phi, pts_rot, forceps_deg, head_deg))
                    # the shaft sub-part, at a random distance along the shaft (canonical pixels)
                    lo = (ws / 2 + 1) * sb
                    hi = max(lo, L * s - ws / 2 * sb)
                    dist = rng.uniform(lo, hi)
                    q = t.center + np.array([np.cos(t.angle), np.sin(t.angle)]) * dist / s
                    sub = warp_patch(scaled, s, q, theta, sside)
                    xe.append(f)
                    xs.append(fhog_checked(_f32(sub), sb, True))
                    res.append(1 if low else 0)
                    ang.append(np.arctan2(np.sin(phi), np.cos(phi)))
                    kps.append([cells.get(k, (np.nan, np.nan)) for k in KP_NAMES])
                    masks.append(example_mask(can, cells, phi, d * s))
                    src.append(n)
            if progress_bar is not None:
                progress_bar.update(1)
    return Positives(np.stack(xe).astype(np.float32), np.stack(xs).astype(np.float32), keys, np.array(res, int),
                     np.array(ang), np.array(kps, float), np.stack(masks), np.array(src, int))
