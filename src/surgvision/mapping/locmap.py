"""Per-view location maps (MVVS paper, sections "Localization" and "Projection onto a common plane").

Each predicted mask → its minimal-area rectangle (``cv2.minAreaRect``, ``cv2.boxPoints``) → the
four corners lifted to the robot base frame with Eq. 1, ``p_base = ee2base @ X^-1 @ p_cam``
(``X^-1 = cam2ee``) → projected orthogonally onto the table plane → a polygon with class and score.

Lifting a corner: the organized point cloud at the corner pixel; where its depth is invalid (0, NaN,
inf) the nearest valid point within ``radius`` pixels; otherwise the pixel ray intersected with the
table plane; where neither works the instance is rejected with a reason (never dropped silently).
Corners of a rotated rectangle may fall outside the image; they take the plane fallback.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from numba import njit

from surgvision.errors import InputError
from surgvision.geometry.camera import PinholeCamera, lookup_points, valid_depth
from surgvision.geometry.plane import Plane
from surgvision.geometry.polygons import areas, orient_ccw
from surgvision.geometry.poses import transform_points


@dataclass
class ViewMap:
    """The location map of one view: convex polygons on the table plane (plane 2D frame, mm).

    Section "Projection onto a common plane": the projected minimal bounding boxes ("polygons")
    of one view with the class of each (Fig. 3c).

    Attributes
    ----------
    view_id : int
        The view's id (its ``image_id`` in the COCO results).
    corners : (N, 4, 2) ndarray
        Counter-clockwise polygons; any ``(N*4*2)``-sized array_like is reshaped and reoriented.
    class_ids : (N,) int ndarray
        0-based class index.
    scores : (N,) ndarray
        Detection score of each polygon.
    det_index : (N,) int ndarray
        Index of the prediction in the view's prediction list (for traceability); defaults to
        ``0 .. N-1``.
    rejected : list of dict
        Instances that could not be mapped, with ``det_index``, ``class_id`` and ``reason``.
    lifted_by : list of tuple of str
        Per polygon, how each corner was lifted (``cloud``, ``neighbour``, ``plane``); tuples of
        strings, which the garbage collector stops tracking (a long-running service holds
        thousands, and a full collection's pause grows with what it tracks).
    class_scores : (N, K) ndarray or None
        The detector's class distribution of each polygon where it gave one (a row of NaN where a
        prediction has none); read by soft voting only.
    footprint : (4, 2) ndarray or None
        The image rectangle seen on the table plane (plane 2D frame, mm), None where a corner's
        ray misses the plane: where the view could have seen an instrument (soft voting's
        evidence of a miss).

    Raises
    ------
    InputError
        ``corners``, ``class_ids``, ``scores``, ``det_index`` and ``class_scores`` differ in length.
    """

    view_id: int
    corners: np.ndarray
    class_ids: np.ndarray
    scores: np.ndarray
    det_index: np.ndarray = None
    rejected: list = field(default_factory=list)
    lifted_by: list = field(default_factory=list)
    class_scores: np.ndarray | None = None
    footprint: np.ndarray | None = None

    def __post_init__(self):
        self.corners = orient_ccw(np.asarray(self.corners, dtype=float).reshape(-1, 4, 2))
        self.class_ids = np.asarray(self.class_ids, dtype=np.int64).reshape(-1)
        self.scores = np.asarray(self.scores, dtype=float).reshape(-1)
        if self.det_index is None:
            self.det_index = np.arange(len(self.corners))
        self.det_index = np.asarray(self.det_index, dtype=np.int64).reshape(-1)
        n = len(self.corners)
        if self.class_scores is not None:
            self.class_scores = np.asarray(self.class_scores, dtype=float)
            if self.class_scores.ndim != 2 or len(self.class_scores) != n:
                raise InputError(f"class_scores must be ({n}, K), got {self.class_scores.shape}", field="view map")
        if not (len(self.class_ids) == len(self.scores) == len(self.det_index) == n):
            raise InputError("corners, class_ids, scores and det_index must have the same length", field="view map")


def mask_rectangle(mask) -> np.ndarray:
    """Corners ``(4, 2)`` (x, y pixels) of the minimal-area rectangle enclosing a binary mask.

    Step (2) of section "Projection onto a common plane": the minimal bounding box of a predicted
    segmentation mask. Pixel centres of the mask are enclosed, widened by half a pixel on each side
    so that a one-pixel wide mask still has an area. Only the first and last pixel of each column
    are handed to ``cv2.minAreaRect``: they span the same convex hull as all the pixels, so the
    rectangle is the same, found in time of the columns rather than of the pixels.

    Parameters
    ----------
    mask : (H, W) array_like
        Binary instance mask; nonzero is inside.

    Returns
    -------
    (4, 2) ndarray
        Rectangle corners ``(x, y)`` in pixels, in ``cv2.boxPoints`` order; they may lie outside
        the image.

    Raises
    ------
    InputError
        The mask is empty.
    """
    m = np.asarray(mask) != 0
    if m.ndim != 2:
        raise InputError(f"expected an (H, W) mask, got shape {m.shape}", field="mask")
    cols = np.flatnonzero(m.any(axis=0))
    ymin = np.full(m.shape[1], -1, np.int64)
    ymax = np.full(m.shape[1], -1, np.int64)
    ymin[cols] = np.argmax(m[:, cols], axis=0)
    ymax[cols] = m.shape[0] - 1 - np.argmax(m[::-1, cols], axis=0)
    return extents_rectangle(ymin, ymax)


def extents_rectangle(ymin, ymax, field: str = "mask") -> np.ndarray:
    """The minimal-area rectangle of a mask given by the first and last row of each column.

    What :func:`mask_rectangle` computes, from the column extents of a mask (e.g. read off its RLE
    by :func:`~surgvision.io.coco.rle_column_extents` without decoding it).

    Parameters
    ----------
    ymin, ymax : (W,) int array_like
        Per column, its first and last row inside the mask; -1 where the column is empty.
    field : str
        Named in the error of an empty mask.

    Returns
    -------
    (4, 2) ndarray
        Rectangle corners ``(x, y)`` in pixels, in ``cv2.boxPoints`` order.

    Raises
    ------
    InputError
        No column holds a mask pixel.
    """
    ymin = np.ascontiguousarray(ymin, dtype=np.int64)
    ymax = np.ascontiguousarray(ymax, dtype=np.int64)
    if ymin.ndim != 1 or ymin.shape != ymax.shape:
        raise InputError(f"column extents must be two (W,) arrays, got {ymin.shape} and {ymax.shape}", field=field)
    pts = _extent_points(ymin, ymax)
    if not len(pts):
        raise InputError("empty mask", field=field)
    (cx, cy), (w, h), ang = cv2.minAreaRect(pts)
    return cv2.boxPoints(((cx, cy), (w + 1.0, h + 1.0), ang)).astype(float)


@njit(cache=True)
def _extent_points(ymin, ymax):
    """``(2n, 2)`` int32 points ``(x, ymin[x])`` then ``(x, ymax[x])`` of the n non-empty columns.

    One pass and no NumPy temporaries: every mask of every view the service gets comes through here.
    """
    n = 0
    for x in range(len(ymin)):
        if ymin[x] >= 0:
            n += 1
    pts = np.empty((2 * n, 2), np.int32)
    k = 0
    for x in range(len(ymin)):
        if ymin[x] >= 0:
            pts[k, 0], pts[k, 1] = x, ymin[x]
            pts[n + k, 0], pts[n + k, 1] = x, ymax[x]
            k += 1
    return pts


def lift_pixels(pixels, camera: PinholeCamera, ee2base, cam2ee, plane: Plane,
                cloud=None, valid=None, radius: int = 4):
    """Lift pixels to base-frame points (Eq. 1), with the fallbacks of the module docstring.

    ``p_base = ee2base @ cam2ee @ p_cam``, where the paper's ``X^-1`` is ``cam2ee``.

    Parameters
    ----------
    pixels : (N, 2) array_like
        ``(x, y)`` pixel coordinates.
    camera : PinholeCamera
        Intrinsics, for the rays of the plane fallback.
    ee2base : (4, 4) array_like
        Robot pose of the view (the paper's ``0T_EE``).
    cam2ee : (4, 4) array_like
        Hand-eye transform, the paper's ``X^-1``.
    plane : Plane
        The table plane (base frame), hit by the pixel rays where the cloud has no valid point.
    cloud : (H, W, 3) ndarray, optional
        Organized point cloud in the camera frame (mm); without one every pixel takes the plane
        fallback.
    valid : (H, W) bool ndarray, optional
        Valid-depth mask of ``cloud`` (:func:`~surgvision.geometry.camera.valid_depth`), computed
        when omitted.
    radius : int
        Neighbourhood (pixels) searched for a valid point where the depth is invalid.

    Returns
    -------
    points : (N, 3) ndarray
        NaN rows where no lift was possible.
    how : (N,) ndarray of str
        ``cloud``, ``neighbour``, ``plane`` or ``none``.
    """
    px = np.asarray(pixels, dtype=float).reshape(-1, 2)
    cam2base = np.asarray(ee2base, dtype=float) @ np.asarray(cam2ee, dtype=float)
    if cloud is None:  # every pixel by its ray
        p_base = _ray_hits(px, camera, cam2base, plane)
        return p_base, np.where(np.all(np.isfinite(p_base), axis=1), "plane", "none").astype(object)
    if valid is None:
        valid = valid_depth(cloud)
    p_cam, how = lookup_points(cloud, valid, px, radius)
    p_base = transform_points(cam2base, p_cam)
    miss = how == "none"
    if miss.any():
        hit = _ray_hits(px[miss], camera, cam2base, plane)
        p_base[miss] = hit
        how[miss] = np.where(np.all(np.isfinite(hit), axis=1), "plane", "none")
    return p_base, how


def _ray_hits(px, camera: PinholeCamera, cam2base, plane: Plane) -> np.ndarray:
    """Where the rays through pixels ``(N, 2)`` meet the table plane (base frame); NaN rows where they miss."""
    return plane.intersect_rays(cam2base[:3, 3], camera.rays(px) @ cam2base[:3, :3].T)


def view_map(view_id: int, masks, class_ids, scores, camera: PinholeCamera, ee2base, cam2ee,
             plane: Plane, cloud=None, radius: int = 4, min_area_mm2: float = 1.0,
             class_scores=None) -> ViewMap:
    """Build the location map of one view from its predicted masks.

    The three steps of section "Projection onto a common plane" (Fig. 3c): minimal rectangle of
    each mask (:func:`mask_rectangle`), its corners lifted with Eq. 1 (:func:`lift_pixels`), then
    projected orthogonally onto the table plane (:func:`rectangles_view_map`).

    Parameters
    ----------
    view_id : int
        The view's id, kept in the map.
    masks : sequence of (H, W) ndarray
        Binary instance masks.
    class_ids, scores : sequence
        Per mask, 0-based class index and detection score.
    camera : PinholeCamera
        Intrinsics of the view's camera.
    ee2base, cam2ee : (4, 4) ndarray
        Robot pose of the view and hand-eye (``X^-1``).
    plane : Plane
        The table plane (base frame).
    cloud : (H, W, 3) ndarray, optional
        Organized point cloud in the camera frame (mm); without one every corner is lifted by the
        plane fallback.
    radius : int
        Neighbourhood searched for a valid point where the depth is invalid.
    min_area_mm2 : float
        Polygons smaller than this on the table are rejected as degenerate.
    class_scores : (N, K) array_like, optional
        Per mask, the detector's class distribution (rows of NaN where it gave none); kept for the
        mapped polygons.

    Returns
    -------
    ViewMap
        The polygons that could be mapped, and in ``rejected`` every instance that could not, with
        its reason; ``det_index`` is the mask's position in ``masks``.

    Raises
    ------
    InputError
        A mask is empty.
    """
    rects = [mask_rectangle(m) for m in masks]
    return rectangles_view_map(view_id, rects, class_ids, scores, camera, ee2base, cam2ee, plane, cloud, radius,
                               min_area_mm2, class_scores)


def rectangles_view_map(view_id: int, rects, class_ids, scores, camera: PinholeCamera, ee2base, cam2ee,
                        plane: Plane, cloud=None, radius: int = 4, min_area_mm2: float = 1.0,
                        class_scores=None) -> ViewMap:
    """The location map of one view from the minimal rectangles of its masks (steps 3-4 of Fig. 3c).

    The corners of all rectangles are lifted with Eq. 1 (:func:`lift_pixels`) in one call and
    projected orthogonally onto the table plane; an instance with a corner that cannot be lifted,
    or whose polygon is degenerate, is rejected with its reason.

    Parameters
    ----------
    view_id : int
        The view's id, kept in the map.
    rects : sequence of (4, 2) array_like
        Per instance, its rectangle's corners ``(x, y)`` in pixels (:func:`mask_rectangle`).
    class_ids, scores : sequence
        Per instance, 0-based class index and detection score.
    camera, ee2base, cam2ee, plane, cloud, radius, min_area_mm2, class_scores
        As for :func:`view_map`.

    Returns
    -------
    ViewMap
        As for :func:`view_map`; ``det_index`` is the instance's position in ``rects``.
    """
    px = np.asarray(rects, dtype=float).reshape(-1, 2)
    n = len(px) // 4
    class_ids = np.asarray(class_ids, np.int64).reshape(-1)
    scores = np.asarray(scores, float).reshape(-1)
    if len(class_ids) != n or len(scores) != n:
        raise InputError(f"{n} rectangles but {len(class_ids)} class ids and {len(scores)} scores", field="view map")
    if n:
        p_all, how_all = lift_pixels(px, camera, ee2base, cam2ee, plane, cloud, None, radius)
        uv = plane.to_2d(p_all).reshape(n, 4, 2)
        how = how_all.reshape(n, 4)
        liftable = ~(how == "none").any(axis=1)
        # the lifted rectangle is normally a convex quadrilateral already: only the others need a hull
        quads = uv.copy()
        ok = liftable & _strictly_convex(uv)
        for i in np.flatnonzero(liftable & ~ok):
            q = _convex_quad(uv[i])
            if q is not None:
                quads[i], ok[i] = q, True
        ok &= areas(quads) >= min_area_mm2
        how = how.tolist()
    kept, rejected = [], []
    for idx in range(n):
        if not ok[idx]:
            rejected.append({"det_index": idx, "class_id": int(class_ids[idx]), "score": float(scores[idx]),
                             "reason": ("degenerate polygon on the table plane" if liftable[idx] else
                                        "corner not liftable: no valid depth nearby and its ray misses the table "
                                        "plane")})
        else:
            kept.append(idx)
    kept = np.array(kept, np.int64)
    dist = None if class_scores is None else np.asarray(class_scores, float).reshape(n, -1)[kept]
    # ViewMap orients every polygon counter-clockwise
    return ViewMap(view_id, quads[kept] if n else np.zeros((0, 4, 2)), class_ids[kept], scores[kept], kept, rejected,
                   [tuple(how[i]) for i in kept], dist, view_footprint(camera, ee2base, cam2ee, plane))


def _strictly_convex(uv) -> np.ndarray:
    """Per ``(N, 4, 2)`` quadrilateral: its corners turn the same way at every vertex (convex, simple).

    Four turns of one sign are a convex quadrilateral (a self-intersecting one turns both ways);
    NaN corners give False.
    """
    e = np.concatenate([uv[:, 1:], uv[:, :1]], axis=1) - uv          # edge i: corner i to corner i + 1
    en = np.concatenate([e[:, 1:], e[:, :1]], axis=1)
    turn = e[:, :, 0] * en[:, :, 1] - e[:, :, 1] * en[:, :, 0]
    return np.all(turn > 0, axis=1) | np.all(turn < 0, axis=1)


def view_footprint(camera: PinholeCamera, ee2base, cam2ee, plane: Plane) -> np.ndarray | None:
    """The image rectangle as seen on the table plane: its corners lifted by their rays (Eq. 1).

    Parameters
    ----------
    camera : PinholeCamera
    ee2base, cam2ee : (4, 4) array_like
        Robot pose of the view and hand-eye (``X^-1``).
    plane : Plane
        The table plane (base frame).

    Returns
    -------
    (4, 2) ndarray or None
        Counter-clockwise corners in the plane's 2D frame (mm); None when a corner looks past
        the plane.
    """
    w, h = camera.width, camera.height
    corners = np.array([[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]])
    p_base, how = lift_pixels(corners, camera, ee2base, cam2ee, plane)
    if np.any(how == "none"):
        return None
    return orient_ccw(plane.to_2d(p_base)[None])[0]


def _area(poly) -> float:
    x, y = np.asarray(poly, dtype=float).T.tolist()
    n = len(x)
    return abs(0.5 * sum(x[i] * y[(i + 1) % n] - x[(i + 1) % n] * y[i] for i in range(n)))


def _convex_quad(uv) -> np.ndarray | None:
    """The four lifted corners as a convex quadrilateral (either orientation).

    Depth noise can make the lifted quadrilateral non-convex or self-intersecting; then its convex
    hull is used (a triangle repeats a vertex), which keeps matching exact for convex polygons.
    """
    uv = np.asarray(uv, float)
    hull = cv2.convexHull(uv.astype(np.float32)).reshape(-1, 2).astype(float)
    if len(hull) < 3:
        return None
    if len(hull) == 4 and _area(hull) > 0:
        # keep the original (more precise float64) vertices in hull order
        order = np.argmin(((uv[None, :, :] - hull[:, None, :]) ** 2).sum(axis=2), axis=1)
        if len(set(order.tolist())) == 4:
            hull = uv[order]
    if len(hull) == 3:
        hull = np.vstack([hull, hull[-1:]])
    return hull
