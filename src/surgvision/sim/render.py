"""Rendered scrub-nurse tables: cut-outs laid on a cloth in millimetres, seen through the camera.

A :class:`TableScene` is a texture of the table plane (cloth with instruments pasted at random
positions and in-plane rotations, without overlap) at ``px_per_mm``, with an instance label image of
the same size. A view is the exact plane homography of that texture seen from
``ee2base @ cam2ee`` (:func:`plane_homography`), followed by what a real colour stream adds:
exposure and white-balance changes, vignetting, a specular highlight on the metal, blur and sensor
noise (:func:`photometric`). Instruments are flat (the depth image raises them by
``THICKNESS_MM``).

An instrument's appearance may change from view to view (:func:`view_scene`): each view draws it from
another photo of the same instrument, registered onto the footprint it has in the scene (the photo's
outline on the footprint by their area moments, with the turn and flip that overlap it best), as real views
differ in highlights, shading and visible outline. The footprint, and so the ground-truth map, stays
the scene's.

Texture coordinates: pixel ``(x, y)`` has its centre at plane coordinates
``(u0 + (x + 0.5) / s, v1 - (y + 0.5) / s)``. The v axis is flipped so that a cut-out photographed
from above is not mirrored when the camera looks down at the table (the image's x, y, z frame is
right-handed with z into the table, the plane's e1, e2, n with n out of it).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np
import shapely
from shapely import affinity

from surgvision.errors import InputError
from surgvision.geometry.poses import invert
from surgvision.sim.cutouts import CutoutSet, whole_photos
from surgvision.sim.scene import Rig

MARGIN_MM = 250.0


@dataclass
class TableScene:
    """The table texture and where each instrument lies on it."""

    texture: np.ndarray   # (Ht, Wt, 3) uint8
    labels: np.ndarray    # (Ht, Wt) uint8: 0 cloth, i + 1 instrument i
    u0: float
    v1: float
    px_per_mm: float
    class_ids: list       # 1-based class of instrument i
    outlines: list        # (n, 2) plane coordinates of instrument i's outer contour (mm)
    cloth: np.ndarray | None = None  # the texture before any instrument was pasted

    def texture_to_plane(self) -> np.ndarray:
        """``3 x 3`` map from texture pixels to plane coordinates (mm)."""
        s = self.px_per_mm
        return np.array([[1 / s, 0, self.u0 + 0.5 / s], [0, -1 / s, self.v1 - 0.5 / s], [0, 0, 1]])

    def rectangles(self) -> list:
        """Minimal-area rectangle of each instrument's footprint (plane coordinates, mm): the ideal
        polygon of the location map."""
        out = []
        for i in range(len(self.class_ids)):
            ys, xs = np.nonzero(self.labels == i + 1)
            uv = (self.texture_to_plane() @ np.stack([xs, ys, np.ones_like(xs)]).astype(float))[:2].T
            out.append(cv2.boxPoints(cv2.minAreaRect(uv.astype(np.float32))).astype(float))
        return out


def plane_homography(rig: Rig, ee2base, plane_from_px=None) -> np.ndarray:
    """``3 x 3`` homography from plane coordinates (or, composed with ``plane_from_px``, texture
    pixels) to image pixels: ``K [R | t]`` applied to ``origin + u e1 + v e2``."""
    base2cam = invert(rig.cam2base(ee2base))
    b = rig.plane.basis
    M = np.zeros((4, 3))
    M[:3, 0], M[:3, 1], M[:3, 2], M[3, 2] = b[0], b[1], rig.plane.origin, 1.0
    H = rig.camera.K @ base2cam[:3] @ M
    return H if plane_from_px is None else H @ plane_from_px


def _cloth_texture(cloth, scale: float, shape) -> np.ndarray:
    """A cloth photo resized by ``scale`` and mirror-tiled to ``shape``."""
    H, W = shape
    c = cv2.resize(cloth, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
    reps = (int(np.ceil(H / c.shape[0])) + 1, int(np.ceil(W / c.shape[1])) + 1)
    tiles = [[c[::(-1) ** i, ::(-1) ** j] for j in range(reps[1])] for i in range(reps[0])]
    big = np.concatenate([np.concatenate(row, axis=1) for row in tiles], axis=0)
    return np.ascontiguousarray(big[:H, :W])


def _placement_region(rig: Rig, home_ee2base, margin_mm: float):
    return shapely.Polygon(rig.view_footprint(home_ee2base)).buffer(-margin_mm)


def compose_table(cutset: CutoutSet, rig: Rig, home_ee2base, rng, class_ids=None, px_per_mm: float = 1.0,
                  margin_mm: float = 20.0, gap_mm=4.0, spread_deg: float = 25.0,
                  max_tries: int = 2000, layouts: int = 10) -> TableScene:
    """Lay one cut-out of each class in ``class_ids`` (default: every class) on a cloth, at random
    positions inside the home view, ``gap_mm`` apart (outer contours; a ``(lo, hi)`` pair draws each
    instrument's clearance from that range), roughly parallel: a random common direction, each
    turned by up to ``spread_deg`` from it and end for end at random.

    Raises :class:`~surgvision.errors.InputError` when ``layouts`` random layouts all fail."""
    region = _placement_region(rig, home_ee2base, margin_mm)
    view = rig.view_footprint(home_ee2base)
    u0, v0 = view.min(axis=0) - MARGIN_MM
    u1, v1 = view.max(axis=0) + MARGIN_MM
    s = px_per_mm
    shape = (int(np.ceil((v1 - v0) * s)), int(np.ceil((u1 - u0) * s)))
    cloth = cutset.cloths[int(rng.integers(len(cutset.cloths)))]
    tex = _cloth_texture(cloth, s / cutset.cloth_px_per_mm, shape)
    labels = np.zeros(shape, np.uint8)
    ids = list(range(1, len(cutset.names) + 1)) if class_ids is None else [int(c) for c in class_ids]
    # big instruments first: they are the hard ones to fit
    photos = [whole_photos(cutset.cutouts[c - 1]) for c in ids]
    cuts = [ph[int(rng.integers(len(ph)))] for ph in photos]
    order = np.argsort([-c.mask.sum() / c.px_per_mm ** 2 for c in cuts], kind="stable")
    for _ in range(layouts):
        layout = _lay_out(cuts, order, region, rng, gap_mm, spread_deg, max_tries)
        if layout is not None:
            break
    else:
        raise InputError(f"could not lay {len(ids)} instruments without overlap in the home view "
                         f"({layouts} tries); ask for fewer", field="instruments")
    outlines, classes = [], []
    cloth_only = tex.copy()
    for idx, (poly, c, a) in zip(order, layout):
        outlines.append(np.asarray(poly.exterior.coords)[:-1])
        classes.append(cuts[idx].class_id)
        _paste(tex, labels, cuts[idx], len(classes), c, a, u0, v1, s)
    return TableScene(tex, labels, float(u0), float(v1), s, classes, outlines, cloth_only)


def _plane_hull(cut) -> shapely.Polygon:
    """The cut-out's outline in plane coordinates about its crop centre (texture y down = plane v up);
    of a self-touching contour, mended in parts, its largest part."""
    hull = shapely.Polygon(cut.outline_mm() * [1, -1]).buffer(0)
    return max(hull.geoms, key=lambda g: g.area) if hull.geom_type == "MultiPolygon" else hull


def _axis_pose(points) -> tuple[np.ndarray, float]:
    """Centroid and principal-axis angle (degrees) of the polygon ``points``, from its area moments.

    Unlike the minimal rectangle, whose angle can jump between near-equal minima for a shape with
    ring handles, the moments of the same outline turned or turned over are the same, turned."""
    p = np.asarray(points, float)
    o = p.mean(axis=0)  # moments about a nearby point: better conditioned in float32
    m = cv2.moments((p - o).astype(np.float32))
    centre = np.array([m["m10"] / m["m00"], m["m01"] / m["m00"]]) + o
    return centre, float(np.degrees(0.5 * np.arctan2(2 * m["mu11"], m["mu20"] - m["mu02"])))


def _mirrored(cut):
    return replace(cut, rgb=np.ascontiguousarray(cut.rgb[:, ::-1]), mask=np.ascontiguousarray(cut.mask[:, ::-1]),
                   source=f"{cut.source} (mirrored)")


def register_photo(cut, outline) -> tuple:
    """Place another photo of an instrument onto its footprint in the scene.

    The photo's outline is put on the footprint (centroids together, principal axes parallel: the
    axes of the outlines' area moments, which are stable where a minimal rectangle's angle is not)
    and of the two turns (0, 180 degrees) and the photo or its mirror image (an instrument turned
    over), the placement whose outline overlaps the footprint most is kept.

    Parameters
    ----------
    cut : Cutout
        The other photo.
    outline : (n, 2) array_like
        The instrument's outline in the scene (plane coordinates, mm).

    Returns
    -------
    (Cutout, (2,) ndarray, float, float)
        The photo (mirrored where that fits better), the plane point its crop centre goes to, its
        turn in degrees (as :func:`compose_table` places a cut-out) and the IoU with the footprint.
    """
    target = shapely.Polygon(outline).buffer(0)
    c_t, a_t = _axis_pose(np.asarray(outline))
    best = None
    for cand in (cut, _mirrored(cut)):
        hull = _plane_hull(cand)
        c_h, a_h = _axis_pose(np.asarray(hull.exterior.coords)[:-1])
        for turn in (0.0, 180.0):
            a = a_t - a_h + turn
            r = np.deg2rad(a)
            rot = np.array([[np.cos(r), -np.sin(r)], [np.sin(r), np.cos(r)]])
            centre = c_t - rot @ c_h
            poly = affinity.translate(affinity.rotate(hull, a, origin=(0, 0)), *centre)
            iou = poly.intersection(target).area / max(poly.union(target).area, 1e-9)
            if best is None or iou > best[3]:
                best = (cand, centre, a, iou)
    return best


def view_scene(scene: TableScene, cutset: CutoutSet, rng) -> TableScene:
    """The scene as one view sees it: every instrument drawn from a photo of it picked at random.

    Parameters
    ----------
    scene : TableScene
        The arrangement (:func:`compose_table`); its footprints are kept.
    cutset : CutoutSet
        The photos; an instrument with one photo looks the same in every view.
    rng : numpy.random.Generator

    Returns
    -------
    TableScene
        A texture and labels of this view's photos, with the scene's outlines and classes.

    Raises
    ------
    InputError
        The scene was not made by :func:`compose_table` (it has no cloth of its own).
    """
    if scene.cloth is None:
        raise InputError("the scene has no cloth texture to paste other photos on", field="scene")
    tex, labels = scene.cloth.copy(), np.zeros_like(scene.labels)
    for i, (k, outline) in enumerate(zip(scene.class_ids, scene.outlines)):
        photos = whole_photos(cutset.cutouts[k - 1])
        cut, centre, angle, _ = register_photo(photos[int(rng.integers(len(photos)))], outline)
        _paste(tex, labels, cut, i + 1, centre, angle, scene.u0, scene.v1, scene.px_per_mm)
    return replace(scene, texture=tex, labels=labels)


def _lay_out(cuts, order, region, rng, gap_mm, spread_deg, max_tries):
    """Random sequential placement; ``[(outline polygon, centre, angle)]`` in ``order``, or None
    when one instrument finds no place."""
    placed, out = [], []  # buffered by the gap: one intersects() test per placed instrument
    gaps = (gap_mm, gap_mm) if np.isscalar(gap_mm) else tuple(gap_mm)
    minx, miny, maxx, maxy = region.bounds
    # instruments on a tray lie roughly parallel (the authors' views): a common direction, +-spread
    theta = rng.uniform(-180.0, 180.0)
    for idx in order:
        cut = cuts[idx]
        hull = _plane_hull(cut)
        # the cut-out's own long axis, so that "parallel" means parallel instruments
        rect = cv2.minAreaRect(cut.outline_mm().astype(np.float32))
        own = rect[2] + (90.0 if rect[1][1] > rect[1][0] else 0.0)
        for _ in range(max_tries):
            a = theta + own + rng.uniform(-spread_deg, spread_deg) + 180.0 * rng.integers(2)
            c = rng.uniform([minx, miny], [maxx, maxy])
            poly = affinity.translate(affinity.rotate(hull, a, origin=(0, 0)), *c)
            if region.contains(poly) and not any(p.intersects(poly) for p in placed):
                break
        else:
            return None
        grown = poly.buffer(float(rng.uniform(*gaps)) if gaps[1] > gaps[0] else float(gaps[0]))
        shapely.prepare(grown)
        placed.append(grown)
        out.append((poly, c, a))
    return out


def _paste(tex, labels, cut, label: int, centre_uv, angle_deg: float, u0: float, v1: float, s: float) -> None:
    """Paste ``cut`` into the texture, centred at plane point ``centre_uv`` and turned by
    ``angle_deg`` counter-clockwise in the plane (clockwise in the texture, whose y points down)."""
    k = s / cut.px_per_mm
    h, w = cut.mask.shape
    cx, cy = (centre_uv[0] - u0) * s - 0.5, (v1 - centre_uv[1]) * s - 0.5
    M = cv2.getRotationMatrix2D(((w - 1) / 2, (h - 1) / 2), angle_deg, k)
    M[0, 2] += cx - (w - 1) / 2
    M[1, 2] += cy - (h - 1) / 2
    src = cut.rgb
    if k < 0.8:  # low-pass before shrinking
        src = cv2.GaussianBlur(src, (0, 0), 0.45 / k)
    inside = cut.mask.astype(np.float32)
    weight = halo_alpha(cut.mask, cut.halo_px) if cut.halo_px > 0 else inside
    H, W = labels.shape
    # warp into the bounding box of the pasted crop only (the same pixels as a full-texture warp)
    box = M @ np.array([[0, 0, 1], [w - 1, 0, 1], [0, h - 1, 1], [w - 1, h - 1, 1]], float).T
    x0, y0 = (max(int(np.floor(box[i].min())) - 1, 0) for i in (0, 1))
    x1, y1 = min(int(np.ceil(box[0].max())) + 2, W), min(int(np.ceil(box[1].max())) + 2, H)
    if x1 <= x0 or y1 <= y0:
        return
    M[:, 2] -= (x0, y0)
    size = (x1 - x0, y1 - y0)
    rgb = cv2.warpAffine(src, M, size, flags=cv2.INTER_LINEAR, borderValue=0)
    alpha = cv2.warpAffine(weight, M, size, flags=cv2.INTER_LINEAR, borderValue=0)
    own = alpha if weight is inside else cv2.warpAffine(inside, M, size, flags=cv2.INTER_LINEAR, borderValue=0)
    t, lab = tex[y0:y1, x0:x1], labels[y0:y1, x0:x1]
    sel = alpha > 0
    a = alpha[sel][:, None]
    t[sel] = np.clip(rgb[sel] * a + t[sel] * (1 - a) + 0.5, 0, 255).astype(np.uint8)
    lab[own >= 0.5] = label


def halo_alpha(mask, halo_px: float) -> np.ndarray:
    """Paste weights of a photo's instrument with ``halo_px`` pixels of its surroundings: 1 on the
    mask, falling smoothly to 0 about ``halo_px`` beyond it (the mask grown by ``halo_px`` and
    blurred by half that), so that its shadow and rim come along without a visible seam."""
    k = 2 * int(np.ceil(halo_px)) + 1
    grown = cv2.dilate(mask.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    soft = cv2.GaussianBlur(grown.astype(np.float32), (0, 0), halo_px / 2)
    return np.maximum(np.clip(soft, 0.0, 1.0), mask.astype(np.float32))


def render_geometry(scene: TableScene, rig: Rig, ee2base) -> tuple[np.ndarray, np.ndarray]:
    """The view's exact RGB and instance labels (no photometric effects)."""
    H = plane_homography(rig, ee2base, scene.texture_to_plane())
    size = (rig.camera.width, rig.camera.height)
    rgb = cv2.warpPerspective(scene.texture, H, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    lab = cv2.warpPerspective(scene.labels, H, size, flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                              borderValue=0)
    return rgb, lab


def photometric(rgb, instruments, rng, strength: float = 1.0) -> np.ndarray:
    """What a colour stream adds to the ideal view: exposure (lognormal gain), white balance,
    vignetting, one specular highlight on the metal, Gaussian blur and sensor noise."""
    H, W = instruments.shape
    img = rgb.astype(np.float32)
    gain = np.exp(rng.normal(0.0, 0.12 * strength)) * rng.normal(1.0, 0.03 * strength, 3)
    yy, xx = np.mgrid[:H, :W].astype(np.float32)
    r2 = ((xx - W / 2) ** 2 + (yy - H / 2) ** 2) / ((W / 2) ** 2 + (H / 2) ** 2)
    vign = 1.0 - rng.uniform(0.0, 0.25 * strength) * r2
    img = img * gain[None, None] * vign[..., None]
    cx, cy, sig = rng.uniform(0, W), rng.uniform(0, H), rng.uniform(40, 90)
    spot = rng.uniform(0, 70 * strength) * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * sig ** 2))
    img += (spot * np.where(instruments, 1.0, 0.15))[..., None]
    blur = rng.uniform(0.0, 1.0 * strength)
    if blur > 0.2:
        img = cv2.GaussianBlur(img, (0, 0), blur)
    img += rng.normal(0, rng.uniform(1.5, 4.0) * strength, img.shape).astype(np.float32)
    return np.clip(img + 0.5, 0, 255).astype(np.uint8)
