"""The RPMM detector: Steps 1-3 on every pyramid level, candidates, NMS, pose transfer (sec. 4.1).

Coordinates: a response cell ``(y, x)`` of a template of ``h x w`` cells is the template's
top-left cell in the padded feature level; its pixel position in the original image is
:meth:`surgvision.features.pyramid.FeaturePyramid.cell_to_pixel`. Shaft tables are indexed the
same way by the sub-part window; a shaft ending or entry point is reported at its window's centre.
The border stripe is the rim of the image region in the shaft table's grid (the positions whose
sub-part window centre lies inside the image), or of a given field-of-view mask.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.ndimage import maximum_filter
from threadpoolctl import ThreadpoolController

from surgvision.errors import InputError
from surgvision.features.conv import convolve, convolve_same_size
from surgvision.features.pyramid import feature_pyramid
from surgvision.geometry.rays import frame_box, ray_exit
from surgvision.pose.dp import compose, links_table
from surgvision.pose.nms import nms_oriented
from surgvision.pose.pooling import border_stripe, pool_shafts

MODES = ("full", "end_effector", "shaft")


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
        The shaft ending: the centre of the anchored sub-part window.
    shaft_begin : (2,) float ndarray or None
        Where the shaft's ray from ``shaft_end`` crosses the frame's edge (or the field of view's
        box), as annotations mark the entry point.
    angle : float or None
        Shaft orientation in radians, from the ending towards the entry point, ``atan2(dy, dx)`` in
        image axes.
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


_CONTROLLER = None


def _one_blas_thread():
    """A context with BLAS limited to one thread: OpenBLAS's idle threads spin after each matrix
    product and take the cores from the numba kernels that follow (pooling, DP, FHOG). Measurements in
    ``docs/design/pose-learning.md``; ``surgvision bench pose`` prints the time with BLAS threads free."""
    global _CONTROLLER
    if _CONTROLLER is None:
        _CONTROLLER = ThreadpoolController()
    return _CONTROLLER.limit(limits=1, user_api="blas")


def detect(model, image, threshold: float = -np.inf, overlap: float = 0.1, mode: str = "full",
           max_per_level: int = 30, fov_mask=None, pooling: dict | None = None, pyramid=None):
    """Detect tools in one image (BLAS on one thread meanwhile, see :func:`_one_blas_thread`).

    On every pyramid level: Step 1 (end-effector and shaft responses), Step 2 (shaft pooling,
    Algorithm 1, :func:`surgvision.pose.pooling.pool_shafts`) and Step 3 (the composition of Eq. 4-5,
    :func:`surgvision.pose.dp.compose`) of sec. 4.1; the local maxima of each level's score map are
    the candidates, suppressed by oriented-box NMS (:func:`surgvision.pose.nms.nms_oriented`).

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
        (hard-negative mining cuts its windows from the same pyramid).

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
        ``pyramid`` built with other ``sbin``, levels or padding than the model's, or bad pooling
        settings.
    """
    with _one_blas_thread():
        return _detect(model, image, threshold, overlap, mode, max_per_level, fov_mask, pooling, pyramid)


def _detect(model, image, threshold: float = -np.inf, overlap: float = 0.1, mode: str = "full",
            max_per_level: int = 30, fov_mask=None, pooling: dict | None = None, pyramid=None):
    """:func:`detect` without the BLAS thread limit (the benchmark's baseline)."""
    if mode not in MODES:
        raise InputError(f"mode must be one of {MODES}, got {mode!r}", field="mode")
    if mode != "end_effector" and not model.shafts:
        raise InputError("the model has no shaft components; use mode='end_effector'", field="mode")
    pool = dict(model.pooling, **(pooling or {}))
    t = {"features": 0.0, "convolution": 0.0, "pooling": 0.0, "dp": 0.0, "nms": 0.0}
    t0 = time.perf_counter()
    if pyramid is not None:
        if (pyramid.sbin, len(pyramid.levels), tuple(pyramid.pad)) != (model.sbin, model.n_levels, tuple(model.pad)):
            raise InputError("the pyramid was built with other sbin, levels or padding than the model's", field="pyramid")
        pyr = pyramid
    else:
        pyr = feature_pyramid(image, model.sbin, model.n_levels, pad=tuple(model.pad))
    t["features"] += time.perf_counter() - t0
    box = frame_box(pyr.image_shape)  # where shafts enter: the frame's edge, or the field of view's box
    if fov_mask is not None and np.any(fov_mask):
        ys, xs = np.nonzero(fov_mask)
        box = (float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max()))
    ee_t = [e.template for e in model.end_effectors]
    sh_t = [s.template for s in model.shafts]
    one_size = len({t.shape for t in ee_t}) == 1
    ee_stack = np.stack(ee_t) if one_size else None
    angles = np.array([s.angle for s in model.shafts])
    anchors = [e.anchors for e in model.end_effectors]
    links = links_table(anchors, model.bias) if mode == "full" else None
    cands = []
    for lev, F in enumerate(pyr.levels):
        t0 = time.perf_counter()
        if one_size:  # the common case: one matrix product, responses already stacked
            E = convolve_same_size(F, ee_stack)
            S = convolve(F, sh_t)
        else:
            resp = convolve(F, ee_t + sh_t)
            E, S = resp[:len(ee_t)], resp[len(ee_t):]
        t["convolution"] += time.perf_counter() - t0
        if any(r.size == 0 for r in E if mode != "shaft"):
            continue
        Y = X = None
        win = None
        if mode != "end_effector":
            hs = min(s.shape[0] for s in S)
            ws = min(s.shape[1] for s in S)
            if hs <= 0 or ws <= 0:
                continue
            tables = np.stack([s[:hs, :ws] for s in S])
            win = sh_t[0].shape[:2]
            t0 = time.perf_counter()
            mask = _fov_cells(F.shape[:2], model.pad, win, fov_mask, pyr, lev)
            stripe = border_stripe(mask.shape, int(model.stripe.get("width", 1)), fov=mask)
            ma = pool.get("max_angle_deg")
            Y, X = pool_shafts(tables, stripe, angles, pool["n_best"], pool["n_star"], pool["rule"],
                               max_angle=np.radians(ma) if ma else None)
            t["pooling"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        if mode == "full":
            res = compose(E, Y, anchors, model.bias, links)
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
                cands.append(_candidate(model, pyr, lev, float(score[y, x]), y, x, i, a, j, X, win, box))
        t["dp"] += time.perf_counter() - t0
    t0 = time.perf_counter()
    if not cands:
        t["nms"] += time.perf_counter() - t0
        return [], t
    keep = nms_oriented(np.stack([c.box for c in cands]), [c.score for c in cands], overlap)
    t["nms"] += time.perf_counter() - t0
    return [cands[k] for k in keep], t


def _candidate(model, pyr, lev, score, y, x, i, a, j, X, win, box):
    # pixel = (cell - pad + 1) * s, as FeaturePyramid.cell_to_pixel; written out with scalars
    # because a frame has hundreds of candidates (1/7 of a REMI-size frame went here)
    s = model.sbin / float(pyr.scales[lev])
    oy, ox = 1 - pyr.pad[0], 1 - pyr.pad[1]
    K = len(model.keypoint_names)
    kp = np.full((K, 2), np.nan)
    skel = []
    pts = []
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
                         shaft_cells, int(j))


def _box(points, min_width):
    (cx, cy), (w, h), ang = cv2.minAreaRect(np.asarray(points, np.float32))
    return cv2.boxPoints(((cx, cy), (max(w, min_width), max(h, min_width)), ang)).astype(float)
