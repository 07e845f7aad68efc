"""The RPMM detector: Steps 1-3 on every pyramid level, candidates, NMS, pose transfer (sec. 4.1).

Coordinates: a response cell ``(y, x)`` of a template of ``h x w`` cells is the template's
top-left cell in the padded feature level; its pixel position in the original image is
:meth:`surgvision.features.pyramid.FeaturePyramid.cell_to_pixel`. Shaft tables are indexed the
same way by the sub-part window; a shaft ending or entry point is reported at its window's centre.
The border stripe is the rim of the image region in the shaft table's grid (the positions whose
sub-part window centre lies inside the image), or of a given field-of-view mask.
"""

from __future__ import annotations

import copy
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.ndimage import maximum_filter
from threadpoolctl import ThreadpoolController

from surgvision.errors import InputError
from surgvision.features.conv import check_templates, convolve, convolve_same_size
from surgvision.features.pyramid import feature_pyramid
from surgvision.geometry.rays import frame_box, ray_exit
from surgvision.pose.dp import compose, links_table
from surgvision.pose.nms import nms_oriented
from surgvision.pose.pooling import border_stripe, pool_shafts
from surgvision.pose.shaft import shaft_orientation

MODES = ("full", "end_effector", "shaft")
#: "box": the paper's NMS of the tools' boxes; "tool": a box is suppressed only where its end-effector
#: window overlaps the kept one's as well or its shaft shares the kept one's orientation
#: (:func:`surgvision.pose.nms.nms_oriented` ``parts`` and ``angles``)
NMS_RULES = ("box", "tool")


@dataclass
class ToolDetection:
    """One detected tool, in original-image pixels ``(x, y)``: the end-effector component's keypoints
    and skeleton transferred to its window, and the shaft backtracked through Eq. 5 (sec. 4.1).

    Attributes
    ----------
    score : float
        ``S(I, l_ES, i)`` of Eq. 4 (``mode="full"``), the end-effector response alone
        (``"end_effector"``) or the best pooled shaft score (``"shaft"``).
    level : int
        Pyramid level of the detection.
    scale : float
        That level's scale (1 = the original image).
    component : int
        End-effector component ``i`` (-1 in ``"shaft"`` mode).
    keypoints : (K, 2) float ndarray
        ``(x, y)`` of each model keypoint (``model.keypoint_names`` order); NaN where the component has
        none. ``shaft_begin`` is the shaft's entry point when a shaft was found.
    shaft_end : (2,) float ndarray or None
        The shaft ending: the component's ``center`` keypoint (the shaft ends at the tool centre,
        sec. 5.3), or without one the centre of the anchored sub-part window.
    shaft_begin : (2,) float ndarray or None
        Where the shaft's ray from ``shaft_end`` crosses the frame's edge (or the field of view's
        box), as annotations mark the entry point.
    angle : float or None
        Shaft orientation in radians, from the ending towards the centre of the entry sub-part's
        window, ``atan2(dy, dx)`` in image axes.
    box : (4, 2) float ndarray
        Corners ``(x, y)`` of the smallest oriented box around the end-effector window and the shaft's
        two ends, at least one cell wide (the box NMS compares).
    skeleton : list of (P, 2) float ndarray
        The component's skeleton polylines ``(x, y)``, transferred like the keypoints.
    cell : tuple of int or None
        ``(y, x)`` of the window's top-left cell in the padded level (hard-negative mining cuts the
        window there).
    shaft_cells : tuple or None
        ``((y, x) ending, (y, x) entry)`` of the shaft in the level's shaft table.
    shaft_type : int
        Shaft component ``j`` (-1 without a shaft).
    head_box : (4, 2) float ndarray or None
        Corners ``(x, y)`` of the end-effector window (None without one, ``mode="shaft"``): the part
        the ``"tool"`` NMS compares besides ``box``.
    """

    score: float
    level: int
    scale: float
    component: int
    keypoints: np.ndarray          # (K, 2), NaN where the component has none
    shaft_end: np.ndarray | None   # (2,)
    shaft_begin: np.ndarray | None  # (2,) entry point at the border
    angle: float | None            # shaft orientation, ending -> entry, rad
    box: np.ndarray                # (4, 2) oriented box around window and shaft
    skeleton: list = field(default_factory=list)
    cell: tuple | None = None          # (y, x) window top-left in the padded level (mining needs it)
    shaft_cells: tuple | None = None   # ((y, x) ending, (y, x) entry) in the level's shaft table
    shaft_type: int = -1
    head_box: np.ndarray | None = None


def _fov_cells(level_shape, pad, win, fov_mask=None, pyr=None, level=0):
    """Boolean map (shaft-table grid) of positions whose window centre lies inside the image."""
    H, W = level_shape
    hh, ww = win
    py, px = pad
    ys = np.arange(H - hh + 1) + hh / 2.0
    xs = np.arange(W - ww + 1) + ww / 2.0
    inside_y = (ys >= py) & (ys < H - py)
    inside_x = (xs >= px) & (xs < W - px)
    m = inside_y[:, None] & inside_x[None, :]
    if fov_mask is not None:
        gx, gy = pyr.cell_to_pixel(level, ys[:, None] * np.ones_like(xs), xs[None, :] * np.ones_like(ys)[:, None])
        ix = np.clip(np.rint(gx).astype(int), 0, fov_mask.shape[1] - 1)
        iy = np.clip(np.rint(gy).astype(int), 0, fov_mask.shape[0] - 1)
        m &= fov_mask[iy, ix]
    return m


_STRIPES: dict = {}  # (level shape, pad, window, width) -> stripe, without a field-of-view mask


def _stripe(level_shape, pad, win, width, fov_mask, pyr, level):
    """The border stripe of one level's shaft table (:func:`surgvision.pose.pooling.border_stripe`
    of :func:`_fov_cells`); without a mask it depends on the sizes only and is made once."""
    key = (tuple(level_shape), pad, win, width)
    if fov_mask is None and key in _STRIPES:
        return _STRIPES[key]
    mask = _fov_cells(level_shape, pad, win, fov_mask, pyr, level)
    stripe = border_stripe(mask.shape, width, fov=mask)
    if fov_mask is None:
        if len(_STRIPES) > 256:
            _STRIPES.clear()
        stripe.setflags(write=False)  # shared between searches
        _STRIPES[key] = stripe
    return stripe


_CONTROLLER = None
_LIMITED = threading.local()  # how deep this thread is inside one_blas_thread()


@contextmanager
def one_blas_thread():
    """A context with BLAS limited to one thread: OpenBLAS's idle threads spin after each matrix
    product and take the cores from the numba kernels that follow (pooling, DP, FHOG). Measurements in
    ``docs/design/pose-learning.md``; ``surgvision bench pose`` prints the time with BLAS threads free.
    Nested uses cost nothing (a tracker holds it around a frame's many small searches: setting the
    limit costs more than a window search)."""
    global _CONTROLLER
    if getattr(_LIMITED, "depth", 0):
        yield
        return
    if _CONTROLLER is None:
        _CONTROLLER = ThreadpoolController()
    with _CONTROLLER.limit(limits=1, user_api="blas"):
        _LIMITED.depth = 1
        try:
            yield
        finally:
            _LIMITED.depth = 0


@dataclass
class Window:
    """Where a windowed search looks (tracking by detection): the tool centre inside ``box``, on
    the pyramid ``levels`` given, with the shaft types ``shaft_types`` and shaft orientations within
    ``direction``. Everything inside is scored exactly as the full-frame search scores it.

    Attributes
    ----------
    box : (float, float, float, float)
        ``(x0, y0, x1, y1)`` in original pixels: the window of the tool centre keypoint. Window
        positions of every component whose centre keypoint can fall inside are searched.
    levels : tuple of int
        Pyramid levels searched.
    shaft_types : (n_S,) bool ndarray, optional
        Shaft components pooled (None: all).
    direction : (float, float), optional
        ``(angle, half_width)`` in radians: shaft segments whose orientation (ending -> entry point)
        is farther than ``half_width`` from ``angle`` are not pooled (None: all).
    """

    box: tuple
    levels: tuple
    shaft_types: np.ndarray | None = None
    direction: tuple | None = None
    # search_region's answers per (model, image size, level): the tracker's feature crop and each
    # level's search ask for the same ones (a window is not changed after it is made)
    _regions: dict = field(default_factory=dict, init=False, repr=False, compare=False)


def detect(model, image, threshold: float = -np.inf, overlap: float = 0.1, mode: str = "full",
           max_per_level: int = 30, fov_mask=None, pooling: dict | None = None, pyramid=None,
           window: Window | None = None, refine_deg: float | None = None, nms: str = "box"):
    """Detect tools in one image (BLAS on one thread meanwhile, see :func:`one_blas_thread`).

    On every pyramid level: Step 1 (end-effector and shaft responses), Step 2 (shaft pooling,
    Algorithm 1, :func:`surgvision.pose.pooling.pool_shafts`) and Step 3 (the composition of Eq. 4-5,
    :func:`surgvision.pose.dp.compose`) of sec. 4.1; the local maxima of each level's score map are
    the candidates, suppressed by oriented-box NMS (:func:`surgvision.pose.nms.nms_oriented`).
    With ``window`` the same steps run on part of the search space only (a tracker's window search,
    paper sec. 6.2: "reducing the location search space based on ... tracking").

    Parameters
    ----------
    model : RPMModel
        The model; its ``sbin``, ``n_levels``, ``pad``, ``pooling`` and ``stripe["width"]`` are used.
    image : (H, W[, 3]) array_like
        A frame, RGB or grey.
    threshold : float
        Candidates scoring below are dropped before NMS.
    overlap : float
        NMS IoU threshold (paper: 0.1; the LAPA benchmark uses 0.2, see
        ``docs/design/pose-learning.md``).
    mode : {"full", "end_effector", "shaft"}
        The full model, the end-effector-only baseline (0 sub-parts), or the shaft-only detector
        (sec. 5.4.2 scenario ii).
    max_per_level : int
        Best candidates (local maxima of the score map) kept per level before NMS.
    fov_mask : (H, W) bool ndarray, optional
        The field of view (e.g. inside a black laparoscope frame); the stripe follows its rim.
    pooling : dict, optional
        Overrides the model's pooling rule settings.
    pyramid : FeaturePyramid, optional
        The image's features, already computed with the model's ``sbin``, ``n_levels`` and ``pad``
        (hard-negative mining cuts its windows from the same pyramid; a tracker computes only the
        levels its windows search, ``feature_pyramid(..., only=levels)``).
    window : Window, optional
        Search only there (``mode="full"`` only); candidates are those of the full search whose
        window position, level, shaft type and orientation the window admits.
    refine_deg : float, optional
        After NMS, each detection's shaft orientation is re-estimated from the image, as the axis
        of a band along the pooled shaft, where that axis lies within this many degrees of the
        pooled orientation (:func:`surgvision.pose.shaft.shaft_orientation`); None: the pooled
        orientation.
    nms : {"box", "tool"}
        ``"box"``: the paper's NMS of the tools' oriented boxes (sec. 4.1); ``"tool"``: a box is
        suppressed only where the end-effector windows overlap by more than ``overlap`` too, or the
        shafts' orientations lie within 30 degrees (a false head along the kept tool's shaft), so
        that two tools whose shafts cross stay two (:func:`surgvision.pose.nms.nms_oriented`).

    Returns
    -------
    detections : list of ToolDetection
        Best first.
    timings : dict
        Seconds spent in features, convolution, pooling, DP and NMS.

    Raises
    ------
    InputError
        For an unknown ``mode``, a model without shaft components in a mode that needs them, a
        ``pyramid`` built with other ``sbin``, levels or padding than the model's or lacking a level
        searched, a ``window`` with another mode or a level outside the model's, bad pooling
        settings, a ``refine_deg`` that is not a positive number of at most 90, or an unknown ``nms``.
    """
    with one_blas_thread():
        return _detect(model, image, threshold, overlap, mode, max_per_level, fov_mask, pooling, pyramid, window,
                       refine_deg, nms)


def _detect(model, image, threshold: float = -np.inf, overlap: float = 0.1, mode: str = "full",
            max_per_level: int = 30, fov_mask=None, pooling: dict | None = None, pyramid=None,
            window: Window | None = None, refine_deg: float | None = None, nms: str = "box"):
    """:func:`detect` without the BLAS thread limit (the benchmark's baseline)."""
    if mode not in MODES:
        raise InputError(f"mode must be one of {MODES}, got {mode!r}", field="mode")
    if nms not in NMS_RULES:
        raise InputError(f"nms must be one of {NMS_RULES}, got {nms!r}", field="nms")
    if mode != "end_effector" and not model.shafts:
        raise InputError("the model has no shaft components; use mode='end_effector'", field="mode")
    if window is not None and mode != "full":
        raise InputError(f"a window search needs mode='full', got {mode!r}", field="window")
    if refine_deg is not None and (isinstance(refine_deg, bool) or not isinstance(refine_deg, (int, float))
                                   or not 0 < refine_deg <= 90):
        raise InputError(f"must be a number in (0, 90] degrees, got {refine_deg!r}", field="refine_deg")
    t = {"features": 0.0, "convolution": 0.0, "pooling": 0.0, "dp": 0.0, "nms": 0.0}
    t0 = time.perf_counter()
    levels = range(model.n_levels) if window is None else sorted(set(int(k) for k in window.levels))
    if any(not 0 <= k < model.n_levels for k in levels):
        raise InputError(f"window levels must be in 0..{model.n_levels - 1}, got {list(levels)}", field="window")
    if pyramid is not None:
        if (pyramid.sbin, len(pyramid.levels), tuple(pyramid.pad)) != (model.sbin, model.n_levels, tuple(model.pad)):
            raise InputError("the pyramid was built with other sbin, levels or padding than the model's", field="pyramid")
        if any(pyramid.levels[k] is None for k in levels):
            raise InputError("the pyramid lacks a level searched", field="pyramid")
        pyr = pyramid
    else:
        pyr = feature_pyramid(image, model.sbin, model.n_levels, pad=tuple(model.pad),
                              only=None if window is None else levels)
    t["features"] += time.perf_counter() - t0
    ctx = _Context(model, pyr, mode, dict(model.pooling, **(pooling or {})), fov_mask)
    cands = []
    for lev in levels:
        cands += _level_candidates(ctx, lev, threshold, max_per_level, window, t)
    t0 = time.perf_counter()
    if not cands:
        t["nms"] += time.perf_counter() - t0
        return [], t
    parts = angles = None
    if nms == "tool":  # a candidate without an end-effector (shaft mode) is its own part
        parts = np.stack([c.box if c.head_box is None else c.head_box for c in cands])
        angles = [np.nan if c.angle is None else c.angle for c in cands]
    keep = nms_oriented(np.stack([c.box for c in cands]), [c.score for c in cands], overlap, parts=parts,
                        angles=angles)
    t["nms"] += time.perf_counter() - t0
    dets = [cands[k] for k in keep]
    if refine_deg is not None and mode != "end_effector":
        t0 = time.perf_counter()
        img = np.asarray(image)
        dets = [_refined(model, img, d, ctx.box, np.radians(refine_deg)) for d in dets]
        t["refine"] = time.perf_counter() - t0
    return dets, t


def _refined(model, image, det, box, max_change):
    """``det`` with its shaft orientation and entry point re-estimated from the image
    (:func:`surgvision.pose.shaft.shaft_orientation`); its box stays the pooled shaft's."""
    if det.angle is None or det.shaft_end is None:
        return det
    angle = shaft_orientation(image, det.shaft_end, det.angle, max_change)
    if angle == det.angle:
        return det
    out = copy.copy(det)
    out.angle = angle
    out.shaft_begin = ray_exit(det.shaft_end, angle, box)
    if "shaft_begin" in model.keypoint_names:
        out.keypoints = det.keypoints.copy()
        out.keypoints[list(model.keypoint_names).index("shaft_begin")] = out.shaft_begin
    return out


class _Context:
    """What every level of one image's search shares: the model's templates and link tables, the
    pooling settings and where shafts enter (the frame's edge, or the field of view's box)."""

    def __init__(self, model, pyr, mode, pool, fov_mask):
        self.model, self.pyr, self.mode, self.pool, self.fov_mask = model, pyr, mode, pool, fov_mask
        self.box = frame_box(pyr.image_shape)
        if fov_mask is not None and np.any(fov_mask):
            ys, xs = np.nonzero(fov_mask)
            self.box = (float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max()))
        parts = _model_parts(model)
        self.ee_t, self.sh_t, self.one_size, self.ee_stack, self.angles, self.anchors = parts[:6]
        self.links = parts[6] if mode == "full" else None


_PARTS: dict = {}  # id(model) -> (model, parts): a tracker runs a few small searches per frame


def _model_parts(model):
    """What :class:`_Context` takes from the model alone (templates, stacked end-effector templates,
    shaft angles, anchors, the DP's link table), made once per model: a window search is too small
    to rebuild them each time (a model is not changed after it is made; training makes a new one
    per round)."""
    hit = _PARTS.get(id(model))
    if hit is not None and hit[0] is model:
        return hit[1]
    ee_t = [e.template for e in model.end_effectors]
    sh_t = [s.template for s in model.shafts]
    one_size = len({t.shape for t in ee_t}) == 1
    ee_stack = check_templates(np.stack(ee_t)) if one_size else None
    angles = np.array([s.angle for s in model.shafts])
    anchors = [e.anchors for e in model.end_effectors]
    links = links_table(anchors, model.bias)
    res = (ee_t, sh_t, one_size, ee_stack, angles, anchors, links)
    if len(_PARTS) > 16:
        _PARTS.clear()
    _PARTS[id(model)] = (model, res)
    return res


def _ee_region(model, px, box, shape):
    """``(y0, y1, x0, x1)``: the window positions (top-left cells, ``y1``/``x1`` exclusive, within
    the response grid ``shape``) whose component's centre keypoint can fall inside the pixel box, on
    a level of ``px`` pixels per cell."""
    oy, ox = 1 - model.pad[0], 1 - model.pad[1]
    lo_x, hi_x, lo_y, hi_y = _centre_offsets(model)
    x0, y0, x1, y1 = box
    ry0 = int(np.floor(y0 / px - oy - hi_y))
    ry1 = int(np.ceil(y1 / px - oy - lo_y)) + 1
    rx0 = int(np.floor(x0 / px - ox - hi_x))
    rx1 = int(np.ceil(x1 / px - ox - lo_x)) + 1
    return max(ry0, 0), min(ry1, shape[0]), max(rx0, 0), min(rx1, shape[1])


_OFFSETS: dict = {}  # id(model) -> (model, offsets): a tracker asks for them a few dozen times a frame


def _centre_offsets(model):
    """``(min x, max x, min y, max y)`` over the end-effector components of the centre keypoint, in
    cells from the window's corner (a component without one: its window's centre)."""
    hit = _OFFSETS.get(id(model))
    if hit is not None and hit[0] is model:
        return hit[1]
    ci = _CENTRE[tuple(model.keypoint_names)]
    off = []
    for e in model.end_effectors:
        c = e.keypoints[ci] if ci is not None else np.array([np.nan, np.nan])
        off.append(c if np.all(np.isfinite(c)) else np.array(e.template.shape[1::-1], float) / 2)
    off = np.array(off)  # (n_E, 2) centre keypoint (x, y)
    res = (float(off[:, 0].min()), float(off[:, 0].max()), float(off[:, 1].min()), float(off[:, 1].max()))
    if len(_OFFSETS) > 16:
        _OFFSETS.clear()
    _OFFSETS[id(model)] = (model, res)
    return res


def _level_scale(model, level: int) -> float:
    """Image scale of a pyramid level (:func:`surgvision.features.pyramid.feature_pyramid`)."""
    return 0.5 ** (level / (model.n_levels - 1)) if model.n_levels > 1 else 1.0


def level_shape(model, image_shape, level: int) -> tuple[int, int]:
    """``(rows, cols)`` of the padded feature map of one pyramid level of an image, without computing
    it (:func:`surgvision.features.pyramid.feature_pyramid`'s sizes).

    Parameters
    ----------
    model : RPMModel
        Its ``sbin``, ``n_levels`` and ``pad``.
    image_shape : (int, int)
        ``(H, W)`` of the image.
    level : int
        The level.

    Returns
    -------
    (int, int)
    """
    H, W = image_shape[:2]
    s = _level_scale(model, level)
    hs, ws = (H, W) if s == 1.0 else (max(1, int(round(H * s))), max(1, int(round(W * s))))
    bh, bw = int(np.floor(hs / model.sbin + 0.5)), int(np.floor(ws / model.sbin + 0.5))
    return max(bh - 2, 0) + 2 * model.pad[0], max(bw - 2, 0) + 2 * model.pad[1]


def search_region(model, image_shape, window: Window, level: int):
    """The feature cells ``(y0, y1, x0, x1)`` (padded coordinates, ends exclusive) a window search
    reads on one level: the end-effector windows whose centre can lie in the window's box, and the
    shaft sub-parts between those windows' shaft endings and the border in the window's shaft
    directions (the cone of directions from the endings' box, to the edge of the shaft table). A
    tracker computes features only there (``feature_pyramid(..., regions=...)``).

    Parameters
    ----------
    model : RPMModel
        The model.
    image_shape : (int, int)
        ``(H, W)`` of the image.
    window : Window
        The search.
    level : int
        One of the window's levels.

    Returns
    -------
    (int, int, int, int) or None
        None where the window holds no end-effector position on this level.
    """
    key = (id(model), tuple(image_shape[:2]), int(level))
    memo = window._regions
    if key in memo and memo[key][0] is model:
        return memo[key][1]
    region = _search_region(model, image_shape, window, level)
    memo[key] = (model, region)
    return region


def _search_region(model, image_shape, window: Window, level: int):
    """:func:`search_region`, not memoised."""
    F = level_shape(model, image_shape, level)
    ee_h = max(e.template.shape[0] for e in model.end_effectors)
    ee_w = max(e.template.shape[1] for e in model.end_effectors)
    px = model.sbin / _level_scale(model, level)
    y0, y1, x0, x1 = _ee_region(model, px, window.box, (F[0] - ee_h + 1, F[1] - ee_w + 1))
    if y1 <= y0 or x1 <= x0:
        return None
    ry0, ry1, rx0, rx1 = y0, y1 + ee_h - 1, x0, x1 + ee_w - 1
    if model.shafts:
        wh, ww = model.shafts[0].template.shape[:2]
        hs, ws = F[0] - wh + 1, F[1] - ww + 1
        A = np.concatenate([np.asarray(e.anchors).reshape(-1, 2) for e in model.end_effectors])
        ey0, ey1 = y0 + A[:, 0].min(), y1 - 1 + A[:, 0].max()
        ex0, ex1 = x0 + A[:, 1].min(), x1 - 1 + A[:, 1].max()
        if window.direction is None:
            ty0, ty1, tx0, tx1 = 0, hs - 1, 0, ws - 1
        else:
            th, half = window.direction
            dirs = [th - half, th + half] + [a for a in np.arange(-2, 3) * np.pi / 2
                                              if abs((a - th + np.pi) % (2 * np.pi) - np.pi) <= half]
            pts = [(ex0, ey0), (ex1, ey0), (ex0, ey1), (ex1, ey1)]
            tbox = (0.0, 0.0, ws - 1.0, hs - 1.0)
            far = [ray_exit(np.clip(p, (0, 0), (ws - 1, hs - 1)), d, tbox) for p in pts for d in dirs]
            xs = [p[0] for p in pts] + [f[0] for f in far]
            ys = [p[1] for p in pts] + [f[1] for f in far]
            tx0, tx1 = int(np.floor(min(xs))) - 1, int(np.ceil(max(xs))) + 1
            ty0, ty1 = int(np.floor(min(ys))) - 1, int(np.ceil(max(ys))) + 1
        ry0, ry1 = min(ry0, ty0), max(ry1, ty1 + wh)
        rx0, rx1 = min(rx0, tx0), max(rx1, tx1 + ww)
    return max(ry0, 0), min(ry1, F[0]), max(rx0, 0), min(rx1, F[1])


def _shaft_tables(ctx, F, region):
    """Shaft sub-part responses over the level, or (a window search) only over the ``region`` of
    :func:`search_region`, 0 elsewhere: a window's shafts read no table outside it."""
    if region is None:
        return convolve(F, ctx.sh_t)
    wh, ww = ctx.sh_t[0].shape[:2]
    y0, y1, x0, x1 = region
    part = convolve(F[y0:y1, x0:x1], ctx.sh_t)
    out = []
    for r in part:
        full = np.zeros((F.shape[0] - wh + 1, F.shape[1] - ww + 1), np.float32)
        full[y0:y0 + r.shape[0], x0:x0 + r.shape[1]] = r
        out.append(full)
    return out


def _level_candidates(ctx, lev, threshold, max_per_level, window, t) -> list:
    """Steps 1-3 on one level and its candidates: the one scoring function of the full-frame and the
    windowed search (``window`` None: the whole level)."""
    model, pyr, mode, pool = ctx.model, ctx.pyr, ctx.mode, ctx.pool
    F = pyr.levels[lev]
    ee_h = max(e.shape[0] for e in ctx.ee_t)
    ee_w = max(e.shape[1] for e in ctx.ee_t)
    y0 = x0 = 0
    Fe = F
    region = None
    if window is not None:  # the end-effector only where its centre can lie
        y0, y1, x0, x1 = _ee_region(model, model.sbin / float(pyr.scales[lev]), window.box,
                                    (F.shape[0] - ee_h + 1, F.shape[1] - ee_w + 1))
        region = search_region(model, pyr.image_shape, window, lev)
        if y1 <= y0 or x1 <= x0 or region is None:
            return []
        Fe = F[y0:y1 + ee_h - 1, x0:x1 + ee_w - 1]
    allowed = None if window is None or window.shaft_types is None else np.asarray(window.shaft_types, bool)
    t0 = time.perf_counter()
    S = [] if mode == "end_effector" or not ctx.sh_t else _shaft_tables(ctx, F, region)
    E = convolve_same_size(Fe, ctx.ee_stack, checked=True) if ctx.one_size else convolve(Fe, ctx.ee_t)
    t["convolution"] += time.perf_counter() - t0
    if mode != "shaft" and (E.size == 0 if isinstance(E, np.ndarray) else any(r.size == 0 for r in E)):
        return []
    Y = X = None
    win = None
    if mode != "end_effector":
        hs = min(r.shape[0] for r in S)
        ws = min(r.shape[1] for r in S)
        if hs <= 0 or ws <= 0:
            return []
        tables = np.stack([r[:hs, :ws] for r in S])
        win = ctx.sh_t[0].shape[:2]
        t0 = time.perf_counter()
        stripe = _stripe(F.shape[:2], tuple(model.pad), tuple(win), int(model.stripe.get("width", 1)), ctx.fov_mask,
                         pyr, lev)
        ma = pool.get("max_angle_deg")
        entries = None
        if region is not None:  # only the entry points whose shafts can reach the window
            ry0, ry1, rx0, rx1 = region
            inside = ((stripe[:, 0] >= ry0) & (stripe[:, 0] <= ry1 - win[0]) & (stripe[:, 1] >= rx0)
                      & (stripe[:, 1] <= rx1 - win[1]))
            entries = np.flatnonzero(inside)
        Y, X = pool_shafts(tables, stripe, ctx.angles, pool["n_best"], pool["n_star"], pool["rule"],
                           max_angle=np.radians(ma) if ma else None, allowed=allowed,
                           direction=None if window is None else window.direction, parallel=window is None,
                           entries=entries)
        t["pooling"] += time.perf_counter() - t0
    t0 = time.perf_counter()
    if mode == "full":
        A, n_a, B, links, n_l = ctx.links
        # anchors are offsets from the window position; a region's position (0, 0) is (y0, x0)
        res = compose(E, Y, ctx.anchors, model.bias, (A + np.array([y0, x0]), n_a, B, links, n_l),
                      parallel=window is None)
        score = res.score
    elif mode == "end_effector":
        H = max(r.shape[0] for r in E)
        W = max(r.shape[1] for r in E)
        score = np.full((H, W), -np.inf)
        comp = np.full((H, W), -1)
        for i, r in enumerate(E):
            reg = score[:r.shape[0], :r.shape[1]]
            better = r > reg
            reg[better] = r[better]
            comp[:r.shape[0], :r.shape[1]][better] = i
        res = None
    else:
        score = Y.max(axis=0)
        res = None
    # candidates: local maxima of the level's score map (3 x 3 cells), best first
    cands = []
    finite = np.isfinite(score)
    peak = finite & (score >= threshold) & (score == maximum_filter(np.where(finite, score, -np.inf), size=3))
    flat = np.flatnonzero(peak)
    if flat.size:
        top = flat[np.argsort(-score.ravel()[flat], kind="stable")[:max_per_level]]
        for f in top:
            y, x = np.unravel_index(f, score.shape)
            if mode == "full":
                i, a, j = int(res.component[y, x]), int(res.anchor[y, x]), int(res.shaft[y, x])
            elif mode == "end_effector":
                i, a, j = int(comp[y, x]), -1, -1
            else:
                i, a, j = -1, -1, int(np.argmax(Y[:, y, x]))
            cands.append(_candidate(model, pyr, lev, float(score[y, x]), int(y) + y0, int(x) + x0, i, a, j, X, win,
                                    ctx.box))
    t["dp"] += time.perf_counter() - t0
    return cands


class _CentreIndex(dict):
    """Keypoint names -> row of ``center`` (None without one), memoised: candidates are many."""

    def __missing__(self, names):
        self[names] = names.index("center") if "center" in names else None
        return self[names]


_CENTRE = _CentreIndex()


def _candidate(model, pyr, lev, score, y, x, i, a, j, X, win, box):
    # pixel = (cell - pad + 1) * s, as FeaturePyramid.cell_to_pixel; written out with scalars
    # because a frame has hundreds of candidates (1/7 of a REMI-size frame went here)
    s = model.sbin / float(pyr.scales[lev])
    oy, ox = 1 - pyr.pad[0], 1 - pyr.pad[1]
    K = len(model.keypoint_names)
    kp = np.full((K, 2), np.nan)
    skel = []
    pts = []
    head = None
    if i >= 0:
        e = model.end_effectors[i]
        h, w = e.template.shape[:2]
        kp = np.empty((len(e.keypoints), 2))
        kp[:, 0] = (x + e.keypoints[:, 0] + ox) * s
        kp[:, 1] = (y + e.keypoints[:, 1] + oy) * s
        for poly in e.skeleton:
            skel.append(np.stack([(x + poly[:, 0] + ox) * s, (y + poly[:, 1] + oy) * s], axis=1))
        x0, y0, x1, y1 = (x + ox) * s, (y + oy) * s, (x + w + ox) * s, (y + h + oy) * s
        pts += [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
        head = np.array(pts, float)
    end = begin = None
    angle = None
    shaft_cells = None
    if j >= 0:
        if i >= 0:
            ey, ex = y + int(model.end_effectors[i].anchors[a, 0]), x + int(model.end_effectors[i].anchors[a, 1])
        else:
            ey, ex = y, x
        by, bx = int(X[j, ey, ex, 0]), int(X[j, ey, ex, 1])
        shaft_cells = ((int(ey), int(ex)), (by, bx))
        end = np.array([(ex + win[1] / 2.0 + ox) * s, (ey + win[0] / 2.0 + oy) * s])
        begin = np.array([(bx + win[1] / 2.0 + ox) * s, (by + win[0] / 2.0 + oy) * s])
        ci = _CENTRE[tuple(model.keypoint_names)]
        if i >= 0 and ci is not None and np.all(np.isfinite(kp[ci])):
            # the shaft ends at the tool centre (sec. 5.3, K+); the anchor is that centre rounded to
            # the shaft table's cells, up to half a cell off (always the same way for a window of
            # even side), which turned every shaft by several degrees (docs/design/pose-learning.md)
            end = kp[ci].copy()
        d = begin - end
        angle = float(np.arctan2(d[1], d[0]))
        # the entry sub-part's window centre lies up to half a window inside the frame: report where
        # the shaft's ray crosses the frame's edge, as annotations mark it
        if d[0] or d[1]:
            begin = ray_exit(end, angle, box)
        pts += [tuple(end), tuple(begin)]
        if "shaft_begin" in model.keypoint_names:
            kp[list(model.keypoint_names).index("shaft_begin")] = begin
    box = _box(pts, s)
    return ToolDetection(score, lev, float(pyr.scales[lev]), i, kp, end, begin, angle, box, skel, (int(y), int(x)),
                         shaft_cells, int(j), head)


def _box(points, min_width):
    (cx, cy), (w, h), ang = cv2.minAreaRect(np.asarray(points, np.float32))
    return cv2.boxPoints(((cx, cy), (max(w, min_width), max(h, min_width)), ang)).astype(float)
