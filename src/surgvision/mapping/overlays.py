"""The final location map projected back into every view, beside the view's own predictions.

A person looking at a real capture has no ground truth: whether the calibration, the lifting and
the voting fit the images is seen by drawing the map's polygons (table plane, base frame) back
into each view through the same Eq. 1 (``p_cam = (ee2base @ cam2ee)^-1 p_base``), next to what the
detector predicted there. The same projection measures how well one instrument's lifted polygons
agree between views (:func:`cross_view_iou`).
"""

from __future__ import annotations

import cv2
import numpy as np

from surgvision.geometry.camera import PinholeCamera
from surgvision.geometry.plane import Plane
from surgvision.geometry.polygons import pairwise_iou
from surgvision.geometry.poses import invert, transform_points


def project_polygon(uv, plane: Plane, camera: PinholeCamera, ee2base, cam2ee) -> np.ndarray:
    """Pixels of a polygon on the table plane seen from one view (inverse of the plane lifting).

    Parameters
    ----------
    uv : (N, 2) array_like
        Polygon in the plane's 2D frame, mm (as in the location maps).
    plane : Plane
        The table plane (base frame).
    camera : PinholeCamera
        Intrinsics.
    ee2base, cam2ee : (4, 4) array_like
        The view's robot pose and the hand-eye transform (Eq. 1).

    Returns
    -------
    (N, 2) float ndarray
        Pixel ``(x, y)``; NaN rows for points behind the camera.
    """
    p_cam = transform_points(invert(np.asarray(ee2base) @ np.asarray(cam2ee)), plane.to_3d(np.asarray(uv, float)))
    px = camera.project(p_cam)
    px[p_cam[:, 2] <= 0] = np.nan
    return px


def cross_view_iou(final_map) -> dict:
    """How well the lifted polygons of one instrument agree between views.

    For every assigned candidate of a final map, the IoU of each pair of its member polygons that
    come from different views.

    Parameters
    ----------
    final_map : FinalMap
        The fused map (:class:`~surgvision.mapping.voting.FinalMap`).

    Returns
    -------
    dict
        ``median`` over all such pairs, ``per_instrument`` (class id -> median of its pairs) and
        ``pairs`` (count); ``median`` is None without any pair.
    """
    allv, per = [], {}
    for c in final_map.assigned:
        m = np.asarray(c.members)
        if len(m) < 2:
            continue
        full = np.zeros((len(m), len(m)))
        pi, pj, iou = pairwise_iou(final_map.corners[m])  # pairs that do not intersect are left out: IoU 0
        full[pi, pj] = iou
        full = np.maximum(full, full.T)
        views = final_map.view_ids[m]
        i, j = np.triu_indices(len(m), 1)
        sel = views[i] != views[j]
        vals = full[i[sel], j[sel]]
        if len(vals):
            per[int(c.class_id)] = float(np.median(vals))
            allv.append(vals)
    vals = np.concatenate(allv) if allv else np.zeros(0)
    return {"median": float(np.median(vals)) if len(vals) else None, "per_instrument": per, "pairs": int(len(vals))}


def _colour(k: int, n: int) -> tuple:
    hue = int(180 * (k % max(n, 1)) / max(n, 1))
    return tuple(int(v) for v in cv2.cvtColor(np.uint8([[[hue, 220, 255]]]), cv2.COLOR_HSV2RGB)[0, 0])


def _label(img, text, xy, colour) -> None:
    x, y = int(np.clip(xy[0], 2, img.shape[1] - 60)), int(np.clip(xy[1], 12, img.shape[0] - 4))
    cv2.putText(img, text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(img, text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, 1, cv2.LINE_AA)


def overlay_view(rgb, masks, mask_classes, map_pixels, map_classes, classes, title: str = "") -> np.ndarray:
    """One view's predictions (left) beside the final map projected into it (right).

    Parameters
    ----------
    rgb : (H, W, 3) uint8 ndarray
        The view.
    masks : sequence of (H, W) bool ndarray
        The view's predicted instance masks.
    mask_classes : sequence of int
        Their classes (0-based).
    map_pixels : sequence of (N, 2) ndarray
        The final map's polygons in this view's pixels (:func:`project_polygon`).
    map_classes : sequence of int
        Their classes.
    classes : list of str
        Class names.
    title : str
        Written above the left panel.

    Returns
    -------
    (H, 2W, 3) uint8 ndarray
        Outlines and class names in one colour per class on both panels.
    """
    n = len(classes)
    left, right = rgb.copy(), rgb.copy()
    for m, k in zip(masks, mask_classes):
        cs, _ = cv2.findContours(np.asarray(m, np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(left, cs, -1, _colour(int(k), n), 2)
        ys, xs = np.nonzero(m)
        if len(xs):
            _label(left, classes[int(k)], (xs.mean(), ys.mean()), _colour(int(k), n))
    for px, k in zip(map_pixels, map_classes):
        ok = np.isfinite(px).all(axis=1)
        if ok.sum() < 3:
            continue
        pts = np.round(px[ok]).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(right, [pts], True, _colour(int(k), n), 2, cv2.LINE_AA)
        _label(right, classes[int(k)], px[ok].mean(axis=0), _colour(int(k), n))
    _label(left, title or "predictions", (8, 16), (255, 255, 255))
    _label(right, "final map projected", (8, 16), (255, 255, 255))
    return np.hstack([left, right])
