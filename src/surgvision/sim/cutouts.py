"""Instrument cut-outs and cloth images: the raw material of rendered tables and composed images.

Two sources:

* :func:`singles_cutouts`: real cut-outs from a folder in the ``rsn-instruments-2022/singles``
  layout (:func:`surgvision.detection.datasets.list_singles`), each photo cropped to its mask, and
  the empty-table photos as cloth.
* :func:`procedural_cutouts`: 18 drawn instruments (:func:`procedural_mask`: clamps, scissors,
  tweezers, retractors, a rongeur, elevators, probes, a mirror, curettes, at the sizes of
  :data:`surgvision.sim.scene.INSTRUMENTS`) in shaded steel, and a drawn teal drape, so that
  everything runs with no data at all.

Scale: a cut-out carries its pixels per millimetre. The authors' single-instrument photos show the
instruments larger than their table views do (median minimal-rectangle length 267 px against 222 px
on ``val/``, measured on the masks), i.e. they were taken closer; :data:`SINGLES_PX_PER_MM` = 1.0
makes the default rig's home view (0.82 px/mm at 750 mm) show them at the size of the real views.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from surgvision.detection.datasets import list_singles
from surgvision.errors import InputError
from surgvision.io.images import BLACK, is_black, read_mask, read_rgb
from surgvision.sim.scene import CLASSES, INSTRUMENTS

SINGLES_PX_PER_MM = 1.0
# A photo's instrument is pasted with this many pixels of its surroundings, feathered: its shadow
# and the blurred rim that real views show round an instrument and that the detector's foreground
# (and its training photos) include. Pasted by the mask alone, the held-out photos' instruments in
# rendered home views of the A0 geometry were named right 51 % of the time, with 4 px 69 % and
# with 8 px 68 % (10 layouts, 180 instruments), against 73 % on the real validation images at the
# same pixel scale (docs/benchmarks.md, "the twin calibrated against reality").
SINGLES_HALO_PX = 4.0
PROCEDURAL_PX_PER_MM = 2.0

# classes of scene.INSTRUMENTS drawn with a dark resin handle
_DARK_HANDLE = {5, 6, 12, 13, 16}


@dataclass
class Cutout:
    """One instrument photo cropped to its mask: ``rgb`` (h, w, 3) uint8, ``mask`` (h, w) bool."""

    rgb: np.ndarray
    mask: np.ndarray
    class_id: int  # 1-based, as in COCO
    px_per_mm: float
    source: str = ""
    whole: bool = True  # False: the instrument was cut by the photo's frame
    halo_px: float = 0.0  # how far round the mask the photo's own surroundings are pasted too

    def outline_mm(self) -> np.ndarray:
        """Outer contour of the mask's largest part (simplified to 1.5 px), centred on the crop
        centre, in mm (x right, y down). Not the convex hull: ring handles and open jaws would
        keep other instruments far away."""
        cs, _ = cv2.findContours(self.mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        c = cv2.approxPolyDP(max(cs, key=cv2.contourArea), 1.5, True)[:, 0].astype(float)
        if len(c) < 3:
            c = cv2.boxPoints(cv2.minAreaRect(c.astype(np.float32))).astype(float)
        h, w = self.mask.shape
        return (c - [(w - 1) / 2, (h - 1) / 2]) / self.px_per_mm


@dataclass
class CutoutSet:
    """Cut-outs per class (``cutouts[c]`` for class id ``c + 1``) and cloth images."""

    names: list
    cutouts: list
    cloths: list
    cloth_px_per_mm: float
    source: str = "procedural"
    notes: dict = field(default_factory=dict)


def crop_cutout(image, mask, class_id: int, px_per_mm: float, source: str = "", pad: int = 2,
                edge: int = 2, halo_px: float = 0.0) -> Cutout:
    """The bounding box of ``mask`` (plus ``pad`` pixels, at least enough for ``halo_px``) cut out
    of ``image``; not ``whole`` when the mask comes within ``edge`` pixels of the photo's frame (the
    instrument is cut by it)."""
    pad = max(pad, int(np.ceil(2 * halo_px)) + 2)
    m = np.asarray(mask, bool)
    if not m.any():
        raise InputError("empty mask", source=source or None)
    ys, xs = np.nonzero(m)
    H, W = m.shape
    whole = bool(ys.min() >= edge and xs.min() >= edge and ys.max() < H - edge and xs.max() < W - edge)
    y0, y1 = max(ys.min() - pad, 0), min(ys.max() + pad + 1, m.shape[0])
    x0, x1 = max(xs.min() - pad, 0), min(xs.max() + pad + 1, m.shape[1])
    return Cutout(np.ascontiguousarray(image[y0:y1, x0:x1]), m[y0:y1, x0:x1].copy(), int(class_id),
                  float(px_per_mm), source, whole, float(halo_px))


def whole_photos(cuts: list) -> list:
    """The cut-outs of one instrument that show it whole, or all of them where none does.

    A photo whose frame cuts the instrument pasted onto a table would lie there with a straight
    edge no real instrument has (a quarter of the published singles photos are such), so the
    renderer draws only whole ones."""
    whole = [c for c in cuts if c.whole]
    return whole or list(cuts)


def singles_cutouts(folder, px_per_mm: float = SINGLES_PX_PER_MM, photos=None, backgrounds=None) -> CutoutSet:
    """Real cut-outs and cloth photos from a singles folder (validated as in ``table train``).

    ``photos`` and ``backgrounds``: the photo numbers to use (``inst_XX_K.png``, ``bg_K.png``),
    e.g. those a detector was not trained on; None: all."""
    views, backgrounds, names = list_singles(folder, photos, backgrounds)
    cut = [[] for _ in names]
    for v in views:
        im = read_rgb(v.image)
        m = read_mask(v.mask, im.shape).astype(bool)
        if not m.any():
            raise InputError("empty mask", source=v.mask)
        cut[v.class_id - 1].append(crop_cutout(im, m, v.class_id, px_per_mm, str(v.image), halo_px=SINGLES_HALO_PX))
    cloths = [fill_depth_holes(read_rgb(p)) for p in backgrounds]
    return CutoutSet(names, cut, cloths, px_per_mm, str(folder),
                     {"photos": sorted(f"{v.image.parent.name}/{v.image.name}" for v in views),
                      "backgrounds": sorted(p.name for p in backgrounds)})


def fill_depth_holes(cloth, black: int | None = None) -> np.ndarray:
    """A cloth photo with its near-black pixels (the published images black out pixels without
    depth: a row of dots along the top edge) filled from their surroundings (OpenCV's Telea
    inpainting). Used as a texture of the table plane, such an edge would otherwise be drawn as a
    dotted line across the rendered views and be segmented as an instrument; the renderer makes
    its own depth holes on the instruments."""
    im = np.ascontiguousarray(cloth, np.uint8)
    # by default the detector's notion of "no colour information"
    holes = is_black(im, BLACK if black is None else black).astype(np.uint8)
    if not holes.any():
        return im
    return cv2.inpaint(im, cv2.dilate(holes, np.ones((3, 3), np.uint8)), 3, cv2.INPAINT_TELEA)


# ------------------------------------------------------------------ procedural instruments

# how each drawn class is built: family and its proportions (lengths as fractions of L)
_FAMILY = {0: "retractor", 14: "retractor", 1: "ringed", 2: "ringed", 10: "ringed", 11: "ringed",
           3: "tweezers", 4: "tweezers", 9: "rongeur", 8: "mirror", 13: "spoon", 16: "spoon"}


def procedural_mask(k: int, px_per_mm: float = PROCEDURAL_PX_PER_MM) -> np.ndarray:
    """Binary mask of drawn instrument ``k`` (long axis along x, handle on the left), built from
    its family: ring-handled clamps and scissors (two finger rings, shanks, jaws), tweezers (two
    arms joined at the back), a ring retractor, a rongeur (two curved handles, a head), a mirror, a
    spoon or a plain handle-shaft-tip instrument. Length and width are those of
    :data:`surgvision.sim.scene.INSTRUMENTS`, so the classes differ in shape and size."""
    L, W, tip, handle = INSTRUMENTS[k]
    s = px_per_mm
    w, h = int(np.ceil(L * s)) + 8, int(np.ceil(W * s)) + 8
    m = np.zeros((h, w), np.uint8)
    x0, cy = 4.0, (h - 1) / 2

    def P(x, y):  # mm from the handle end (x) and the axis (y) -> 1/4-pixel integer point
        return (int(round((x0 + x * s) * 4)), int(round((cy + y * s) * 4)))

    def line(a, b, t):
        cv2.line(m, P(*a), P(*b), 1, max(1, int(round(t * s))), cv2.LINE_8, shift=2)

    def ring(c, r, t):
        cv2.circle(m, P(*c), int(round(r * s * 4)), 1, max(1, int(round(t * s))), cv2.LINE_8, shift=2)

    def disc(c, rx, ry):
        cv2.ellipse(m, P(*c), (int(round(rx * s * 4)), int(round(ry * s * 4))), 0, 0, 360, 1, -1, cv2.LINE_8, shift=2)

    fam = _FAMILY.get(k, "plain")
    if fam == "ringed":
        r = 0.2 * W
        joint = handle * L + 0.1 * L
        for sg in (-1, 1):
            c = (r + 1.5, sg * (W / 2 - r - 1))
            ring(c, r, 2.2)
            line((c[0] + r * 0.8, c[1] * 0.8), (joint, 0), 3.0)
            jaw = W * (0.12 if k in (10, 11) else 0.05)
            line((joint, 0), (L - 1, sg * jaw), 2.5 + 2 * tip)
        disc((joint, 0), 3.0, 3.0)
    elif fam == "tweezers":
        for sg in (-1, 1):
            line((1, 0), (L - 1, sg * W * 0.35), 2.5)
        line((1, 0), (0.25 * L, 0), 5.0)
    elif fam == "retractor":
        ring((0.5 * handle * L, 0), 0.45 * W, 3.5)
        line((0.5 * handle * L + 0.45 * W - 1, 0), (0.92 * L, 0), 5.0)
        line((0.92 * L, 0), (L - 1, 0.25 * W), 6.0)
    elif fam == "rongeur":
        for sg in (-1, 1):
            pts = [(x, sg * (0.45 * W * (1 - x / (0.75 * L)) ** 1.5 + 2)) for x in np.linspace(1, 0.75 * L, 12)]
            cv2.polylines(m, [np.array([P(*q) for q in pts], np.int32)], False, 1, int(round(4 * s)), cv2.LINE_8, shift=2)
        disc((0.86 * L, 0), 0.13 * L, 0.12 * W + 3)
    else:
        line((2, 0), (handle * L, 0), W * 0.9)  # handle
        line((handle * L, 0), (L - 6, 0), max(2.0, W * 0.18))  # shaft
        if fam == "mirror":
            disc((L - 9, 0), 8, 8)
        elif fam == "spoon":
            disc((L - 8, 0), 7, 0.3 * W)
        else:
            line((L - 8, 0), (L - 1, W * tip * 0.5), max(2.0, W * tip * 0.6))  # working tip
    return m.astype(bool)


def _steel(mask, k, rng, px_per_mm) -> np.ndarray:
    """Shade a mask as brushed steel: a cylinder-like profile across the long axis, a specular
    streak, grain along the axis, and a dark resin handle for some classes."""
    h, w = mask.shape
    yy, xx = np.mgrid[:h, :w].astype(np.float32)
    across = (yy - (h - 1) / 2) / max(h / 2, 1)
    base = rng.uniform(135, 185)
    prof = base * (0.75 + 0.25 * np.cos(np.clip(across, -1, 1) * np.pi / 2))
    streak = 70 * np.exp(-((across - rng.uniform(-0.4, 0.4)) / 0.12) ** 2)
    grain = cv2.GaussianBlur(rng.normal(0, 10, (h, w)).astype(np.float32), (0, 0), sigmaX=6 * px_per_mm, sigmaY=0.4)
    v = prof + streak + grain
    rgb = np.stack([v * 0.98, v * 1.0, v * 1.04], -1)
    if k in _DARK_HANDLE:
        hx = INSTRUMENTS[k][3] * w
        rgb[xx < hx] = rgb[xx < hx] * 0.28 + np.array([20, 30, 45])
    rgb[~mask] = 0
    return np.clip(rgb, 0, 255).astype(np.uint8)


def procedural_cloth(shape, rng) -> np.ndarray:
    """A teal surgical drape: low-frequency lighting, soft folds and a fine weave."""
    H, W = shape
    light = cv2.resize(rng.normal(0, 1, (4, 5)).astype(np.float32), (W, H), interpolation=cv2.INTER_CUBIC)
    folds = cv2.GaussianBlur(rng.normal(0, 1, (H, W)).astype(np.float32), (0, 0), sigmaX=25, sigmaY=4)
    folds = folds / (folds.std() + 1e-6)
    weave = rng.normal(0, 1, (H, W)).astype(np.float32)
    base = np.array([55.0, 125.0, 130.0]) * rng.uniform(0.9, 1.1, 3)
    g = 1.0 + 0.08 * light + 0.05 * folds
    img = base * g[..., None] + 3.0 * weave[..., None]
    return np.clip(img, 0, 255).astype(np.uint8)


def procedural_cutouts(seed: int = 0, variants: int = 3, px_per_mm: float = PROCEDURAL_PX_PER_MM,
                       cloths: int = 3) -> CutoutSet:
    """The 18 drawn instruments, ``variants`` shadings each, and ``cloths`` drawn drapes."""
    rng = np.random.default_rng(seed)
    cut = []
    for k in range(len(INSTRUMENTS)):
        m = procedural_mask(k, px_per_mm)
        cut.append([Cutout(_steel(m, k, rng, px_per_mm), m, k + 1, px_per_mm, f"procedural {CLASSES[k]}")
                    for _ in range(variants)])
    drapes = [procedural_cloth((480, 640), rng) for _ in range(cloths)]
    # named like the singles layout (inst_XX), so that a detector trained on procedural singles
    # (:func:`surgvision.sim.rendered_capture.write_rendered_singles`) reads procedural captures
    names = [f"inst_{k:02d}" for k in range(len(INSTRUMENTS))]
    return CutoutSet(names, cut, drapes, 0.82, "procedural")
