"""The ``classical`` per-view instrument detector: cloth colour model, instances, linear classifier.

The MVVS paper feeds its voting with the masks and classes of a Mask R-CNN per view (sec. 2.1); this
backend is its CPU-trainable counterpart with the same output
(:class:`~surgvision.detection.instances.Instances`), learnt from single-instrument photos and empty
tables. Why each step is as it is, and the experiments that decided it: ``docs/design/classical-detector.md``.

1. **Cloth model.** A pixel is foreground where its Lab distance to the local cloth colour (the
   median of a ~120-pixel window, wider than any instrument) exceeds the 99.9th percentile of that
   distance on the empty tables: lighting, vignetting and folds differ between images, so one global
   cloth colour does not fit. Near-black pixels (the depth-invalid holes of the published images)
   join an adjacent foreground.
2. **Instances** are the connected components of the foreground with at least ``min_area`` pixels
   (instruments on a scrub-nurse table rarely touch; touching ones merge, a known limit). The output
   mask of each is narrowed to its pixels beyond :data:`MASK_FACTOR` times the threshold and the
   weak pixels farther than :data:`HALO` from those, without the halo of blur and shadow but with
   thin parts that are weak all along; the classifier reads the whole component.
3. **Features** of the instance turned so that its long axis is horizontal and cut to :data:`CROP`,
   the axis taken from the minimal-area rectangle or the principal axis (:data:`ALIGNMENTS`, step 6):
   FHOG (the project's) of the masked crop, the downsampled mask, the length, width and area (the
   camera's height over the table is nearly fixed, so size is a cue), the number of holes (finger
   rings) and the Lab mean and spread of the instrument's pixels.
4. **Classifier**: multinomial logistic regression (scikit-learn) over standardised features with a
   background class (components of the empty tables, stray regions of the training photos), trained
   on the four symmetric versions of each crop (the crop does not say which end is which), whose
   class probabilities are averaged at prediction. The scores are those probabilities, calibrated
   on the training set by construction of the loss.
5. **Two heads.** A component that touches the image frame is classified by the border head, trained
   on whole instances and on each one cut by the frame at :data:`TRUNCATIONS` random lines
   (:func:`truncations`); a whole one by the normalised geometric mean of the border head and the
   interior head, trained on whole instances only. Many instruments of a view are cut by its frame
   (the top row of a tray is often half out of view), and one model for both kinds names fewer of
   the whole ones right.
6. **Two alignments.** Each head exists once per alignment, and the two are combined by normalised
   geometric mean: where the rectangle lies across the instrument (ring handles) the crops differ.
7. **Border ensemble.** The border head is :data:`BORDER_MEMBERS` heads, each trained on its own
   draw of frame cuts, whose probabilities are averaged: a single head's accuracy depends on its
   draw. The interior head sees no cuts and is trained once.
8. **Coarse copies.** Every training image is also learnt :data:`COARSE_COPIES` times at a coarser
   resolution (:func:`coarsened`: reduced by a factor drawn from :data:`COARSE`, then brought back to
   its size, as ``table detect --px-per-mm`` brings a robot's view to the photos' scale), with its own
   frame cuts. The photos are sharper than the views a robot takes from its working height (the
   A0 capture: about 0.9 px/mm against the photos' 1.7), where a tweezer's tip is a few pixels.

:meth:`ClassicalDetector.predict` matches a view's components and classes one to one
(:func:`unique_scores`) and gives up to three ranked guesses per component.
"""

from __future__ import annotations

import hashlib
import time
import zlib
from pathlib import Path

import cv2
import numpy as np
from scipy.optimize import linear_sum_assignment
from sklearn.linear_model import LogisticRegression

from surgvision.detection.datasets import TrainingSample
from surgvision.detection.instances import Instances
from surgvision.detection.rescale import resized
from surgvision.errors import InputError
from surgvision.features.fhog import fhog
from surgvision.io.atomic import atomic_path, ensure_dir, write_json
from surgvision.io.fields import check_keys, integer, number
from surgvision.io.images import is_black, read_mask, read_rgb
from surgvision.io.modelfile import model_paths, read_class_names, read_meta, read_npz, write_npz
from surgvision.log import logger
from surgvision.log import progress as progress_

FORMAT = "surgvision-classical-detector"
VERSION = 3  # 2: a second head for instances cut by the image frame, two alignments; 3: border ensemble
CROP = (48, 160)
META_KEYS = ("format", "version", "backend", "class_names", "min_area", "threshold", "border_members", "crop",
             "training")
MEDIAN_KERNEL = 31  # cells of the 4x-reduced image: ~120 px
# step 5: a head for instances inside the view and one for instances cut by its frame; step 7: the
# border head is an ensemble. A model's head axis is [interior, border member 1, ..., member K].
BORDER_MEMBERS = 5
ALIGNMENTS = ("rectangle", "principal axis")  # step 3: how an instance's crop is turned
TRUNCATIONS = 6  # cut-by-the-frame versions of each training instance (step 5)
EDGE = 2  # an instance with a pixel this close to the image frame is cut by it
MASK_FACTOR = 1.5  # an instance's output mask: its pixels beyond this times the foreground threshold
# ... and its weaker pixels farther than this from those (px): the halo of blur, shadow and closing hugs
# the strong core, a ring handle or thin shaft resampled to the detector's scale is weak all along
HALO = 3
SPECK = 9  # foreground specks of fewer pixels are noise (step 1); a 3 x 3 opening also erased thin shafts
# step 8: each training photo is also learnt at a coarser resolution, as a robot's view reaches the
# detector: taken at about 0.9 px/mm (the A0 capture: views resampled x 1.8 by table detect
# --px-per-mm 1.7) and resampled up to the photos' scale. The factor is drawn from this range per copy
COARSE = (1.5, 2.1)
COARSE_COPIES = 1
COARSE_STREAM = 1000  # random streams of the coarse copies' factors, apart from those of their cuts



def _lab(image) -> np.ndarray:
    return cv2.cvtColor(cv2.GaussianBlur(image, (3, 3), 0), cv2.COLOR_RGB2LAB)


def cloth_distance(image, kernel: int = MEDIAN_KERNEL) -> np.ndarray:
    """Per-pixel Lab distance to the local cloth colour (step 1).

    The cloth colour is the median of a ``kernel``-cell window on the image reduced 4 times (about 120
    pixels: wider than any instrument, so the median is cloth); lightness is weighted 0.7.

    Parameters
    ----------
    image : (H, W, 3) uint8 ndarray
        RGB view.
    kernel : int
        Size of the median window, in pixels of the image reduced 4 times; odd, at least 3.

    Returns
    -------
    (H, W) float32 ndarray
        Distance in OpenCV's 8-bit Lab units.
    """
    lab = _lab(image).astype(np.float32)
    small = cv2.resize(lab, None, fx=0.25, fy=0.25, interpolation=cv2.INTER_AREA)
    bg = np.stack([cv2.medianBlur(np.ascontiguousarray(small[..., c]).astype(np.uint8), kernel)
                   for c in range(3)], axis=-1).astype(np.float32)
    bg = cv2.resize(bg, (image.shape[1], image.shape[0]), interpolation=cv2.INTER_LINEAR)
    d = lab - bg
    d[..., 0] *= 0.7
    return np.sqrt((d * d).sum(axis=-1))


def fit_threshold(backgrounds, quantile: float = 99.9, floor: float = 12.0, min_area: int = 150) -> float:
    """Foreground threshold of the cloth model (step 1) from the empty tables.

    The threshold is what the cloth's own folds and texture reach: an "empty" table photo that also
    shows the table's edge or an object at its frame (a fifth of the published ones do) must not
    raise it, or every instrument of the detector's views loses its thinner parts (on the published
    empty tables 52-65 the percentile rose from below 10 to 21.9 and mask AP50 on the validation
    images fell by half). So pixels of :func:`non_cloth` regions, and a margin round them, are left
    out of the percentile.

    Parameters
    ----------
    backgrounds : sequence of (H, W, 3) uint8 ndarray
        RGB images of empty tables.
    quantile : float
        Percentile (0-100) of :func:`cloth_distance` over each image's cloth pixels.
    floor : float
        Smallest threshold returned; also the distance beyond which a region can be :func:`non_cloth`.
    min_area : int
        Smallest region, in pixels, that is an object rather than the cloth's texture.

    Returns
    -------
    float
        The median over the images of that percentile, at least ``floor``.

    Raises
    ------
    InputError
        No background images.
    """
    vals = []
    for im in backgrounds:
        d = cloth_distance(im)
        valid = ~is_black(im)
        cloth = valid & ~non_cloth(d > floor, min_area)
        vals.append(np.percentile(d[cloth if cloth.any() else valid], quantile))
    if not vals:
        raise InputError("no background images", field="backgrounds")
    return float(max(floor, np.median(vals)))


def non_cloth(away, min_area: int = 150, margin: int = 15) -> np.ndarray:
    """Regions of an empty-table image that are not cloth: components of ``away`` (pixels far from
    the cloth colour) of at least ``min_area`` pixels or touching the image frame (the table's edge,
    an object half in view), grown by ``margin`` pixels to take their blurred rim too.

    Parameters
    ----------
    away : (H, W) bool ndarray
        Pixels whose :func:`cloth_distance` exceeds the smallest foreground threshold.
    min_area : int
        Smallest component that is an object rather than a speck of the cloth.
    margin : int
        Pixels added round each such component.

    Returns
    -------
    (H, W) bool ndarray
    """
    _, lab, st, _ = cv2.connectedComponentsWithStats(away.astype(np.uint8), connectivity=8)
    h, w = away.shape
    x, y, bw, bh, area = (st[:, i] for i in range(5))
    big = (area >= min_area) | (x == 0) | (y == 0) | (x + bw == w) | (y + bh == h)
    big[0] = False  # the label of everything not away
    if not big[1:].any():
        return np.zeros_like(away, dtype=bool)
    k = 2 * margin + 1
    return cv2.dilate(big[lab].astype(np.uint8), np.ones((k, k), np.uint8)) > 0


def foreground(image, threshold: float, distance=None) -> np.ndarray:
    """Pixels away from the local cloth colour (step 1).

    Near-black pixels (depth holes) within 4 pixels of the foreground join it; then specks of fewer than
    :data:`SPECK` pixels are dropped and a 7 x 7 closing joins what is left. Dropping specks by their
    area rather than by a 3 x 3 opening keeps structures 1-2 pixels wide: a mirror's shaft or a ring
    handle in a view resampled to the detector's scale (``docs/design/classical-detector.md``).

    Parameters
    ----------
    image : (H, W, 3) uint8 ndarray
        RGB view.
    threshold : float
        Foreground threshold (:func:`fit_threshold`).
    distance : (H, W) float ndarray, optional
        :func:`cloth_distance` of ``image``, where the caller has it.

    Returns
    -------
    (H, W) bool ndarray
        The foreground map.
    """
    black = is_black(image)
    d = cloth_distance(image) if distance is None else distance
    fg = ((d > threshold) & ~black).astype(np.uint8)
    near = cv2.dilate(fg, np.ones((9, 9), np.uint8)).astype(bool)
    fg[black & near] = 1
    _, lab, stats, _ = cv2.connectedComponentsWithStats(fg, connectivity=8)
    keep = stats[:, cv2.CC_STAT_AREA] >= SPECK
    keep[0] = False  # the label of the cloth
    fg = keep[lab].astype(np.uint8)
    fg = cv2.morphologyEx(fg, cv2.MORPH_CLOSE, np.ones((7, 7), np.uint8))
    return fg.astype(bool)


def components(fg, min_area: int = 150) -> list[np.ndarray]:
    """Connected components (8-connected) of a foreground map (step 2).

    Parameters
    ----------
    fg : (H, W) bool ndarray
        Foreground map (:func:`foreground`).
    min_area : int
        Smallest component kept, in pixels; smaller ones are noise.

    Returns
    -------
    list of (H, W) bool ndarray
        One mask per component, in OpenCV's label order.
    """
    n, lab, stats, _ = cv2.connectedComponentsWithStats(fg.astype(np.uint8), connectivity=8)
    return [lab == k for k in range(1, n) if stats[k, cv2.CC_STAT_AREA] >= min_area]


def instance_masks(image, threshold: float, min_area: int = 150) -> list[tuple[np.ndarray, np.ndarray]]:
    """The instances of a view (step 2): each component of the foreground and its output mask.

    The output mask is the component narrowed to its strong pixels, those beyond :data:`MASK_FACTOR`
    times ``threshold`` (and its depth holes), and its weak pixels farther than :data:`HALO` pixels from
    any strong one, closed 3 x 3 (hysteresis): the low threshold keeps an instrument in one piece, the
    high one drops the halo (blur, shadow, the 7 x 7 closing of :func:`foreground`) that makes the
    component wider than the instrument. A halo hugs its strong core; a thin part that is weak all
    along (a ring handle, a mirror's shaft) is instrument, and without it the mask's minimal-area
    rectangle, which the map lifts, is too short or too narrow. "Farther" is in the chessboard metric
    (a square dilation). Known limits: a halo wider than :data:`HALO` keeps its outer part, a thin part
    is cut from its core by a gap of :data:`HALO` pixels, and a weak body with strong highlights has a
    hole round each of them (the rectangle is that of all its pixels, so the gap and the holes do not
    change it). The classifier reads the component, on which it names more instruments right
    (``docs/design/classical-detector.md``).

    Parameters
    ----------
    image : (H, W, 3) uint8 ndarray
        RGB view.
    threshold : float
        Foreground threshold (:func:`fit_threshold`).
    min_area : int
        Smallest instance, in pixels. A component whose narrowed mask is smaller keeps itself as mask.

    Returns
    -------
    list of tuple of two (H, W) bool ndarray
        ``(component, mask)`` per instance, in the order of :func:`components`; ``mask`` lies within
        ``component``.
    """
    d = cloth_distance(image)
    strong = (d > MASK_FACTOR * threshold) | is_black(image)
    side = 2 * HALO + 1
    keep = strong | ~cv2.dilate(strong.astype(np.uint8), np.ones((side, side), np.uint8)).astype(bool)
    out = []
    for c in components(foreground(image, threshold, d), min_area):
        m = cv2.morphologyEx((c & keep).astype(np.uint8), cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8)).astype(bool) & c
        out.append((c, m if m.sum() >= min_area else c))
    return out


def _principal_frame(pts):
    """Centre, extent along and across, and angle (degrees) of the principal axis of ``pts``."""
    c = pts.mean(axis=0)
    d = pts - c
    _, vec = np.linalg.eigh(d.T @ d)
    u, v = vec[:, 1], vec[:, 0]
    pu, pv = d @ u, d @ v
    cx, cy = c + u * (pu.max() + pu.min()) / 2 + v * (pv.max() + pv.min()) / 2
    return (float(cx), float(cy)), (pu.max() - pu.min(), pv.max() - pv.min()), float(np.degrees(np.arctan2(u[1], u[0])))


def _canonical(image, mask, align: int = 0):
    """The instance turned so that its long axis is horizontal, cut to CROP; returns crop, mask
    crop, (long, short). The axis is that of the minimal-area rectangle (``align`` 0) or the
    principal axis of the mask's pixels (1); see step 3."""
    ys, xs = np.nonzero(mask)
    pts = np.stack([xs, ys], axis=1).astype(np.float32)
    if ALIGNMENTS[align] == "rectangle":
        (cx, cy), (w, h), ang = cv2.minAreaRect(pts)
        if w < h:
            w, h, ang = h, w, ang + 90.0
    else:
        (cx, cy), (w, h), ang = _principal_frame(pts.astype(np.float64))
    long_, short = max(w, 1.0), max(h, 1.0)
    Hc, Wc = CROP
    s = min(Wc / (long_ * 1.1), Hc / (short * 1.2))
    M = cv2.getRotationMatrix2D((cx, cy), ang, s)
    M[0, 2] += Wc / 2.0 - cx
    M[1, 2] += Hc / 2.0 - cy
    crop = cv2.warpAffine(image, M, (Wc, Hc), flags=cv2.INTER_LINEAR, borderValue=0)
    mcrop = cv2.warpAffine(mask.astype(np.uint8), M, (Wc, Hc), flags=cv2.INTER_NEAREST, borderValue=0)
    return crop, mcrop, (long_, short)


def _variants(crop, mcrop):
    return [(crop, mcrop), (crop[::-1, ::-1], mcrop[::-1, ::-1]), (crop[::-1], mcrop[::-1]),
            (crop[:, ::-1], mcrop[:, ::-1])]


def instance_features(image, mask) -> np.ndarray:
    """Feature vectors of one instance (step 3), per symmetric version of its crop and per alignment.

    The versions are the crop as is, turned 180 degrees, mirrored top-bottom and mirrored left-right;
    the alignments those of :data:`ALIGNMENTS`. Computed on the mask's bounding box plus 4 pixels: every
    feature reads only masked pixels and their 3 x 3 neighbourhoods (blur, bilinear warp), so the result
    is that of the whole image up to OpenCV's fixed-point warp coordinates (1/32 px, which depend on the
    offset and can move a boundary pixel of the nearest-neighbour mask warp), at a fraction of the cost.

    Parameters
    ----------
    image : (H, W, 3) uint8 ndarray
        RGB view.
    mask : (H, W) bool ndarray
        The instance: a component of :func:`instance_masks`, or an annotated mask in training.

    Returns
    -------
    (4, A, D) float64 ndarray
        ``A = len(ALIGNMENTS)``; ``D`` features: FHOG of the masked crop, the mask reduced to 12 x 40,
        log length, log width, log area, area over that of the aligned rectangle, holes (at most 4) and
        the Lab mean and standard deviation of the masked pixels (divided by 255).
    """
    m8 = np.asarray(mask).astype(np.uint8)
    x, y, w, h = cv2.boundingRect(m8)
    H, W = m8.shape
    x0, y0, x1, y1 = max(x - 4, 0), max(y - 4, 0), min(x + w + 4, W), min(y + h + 4, H)
    im, m = np.ascontiguousarray(image[y0:y1, x0:x1]), m8[y0:y1, x0:x1].astype(bool)
    return np.stack([_instance_features(im, m, a) for a in range(len(ALIGNMENTS))], axis=1)


def _instance_features(image, mask, align) -> np.ndarray:
    crop, mcrop, (long_, short) = _canonical(image, mask, align)
    area = float(mask.sum())
    contours, hier = cv2.findContours(mask.astype(np.uint8), cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    holes = 0
    if hier is not None:
        holes = sum(1 for k in range(len(contours)) if hier[0][k][3] >= 0 and cv2.contourArea(contours[k]) >= 20)
    lab = _lab(image)[mask.astype(bool)].astype(np.float64)
    shape = np.array([np.log(long_), np.log(short), np.log(area), area / (long_ * short), min(holes, 4),
                      *(lab.mean(axis=0) / 255.0), *(lab.std(axis=0) / 255.0)])
    out = []
    for c, m in _variants(crop, mcrop):
        masked = np.ascontiguousarray(c * m[..., None])
        # one thread: a crop is too small to share, and a parallel call waits for threads that a
        # busy machine has not scheduled (beside two busy processes a view took 2-5 times as long,
        # its worst case 6 times; on a quiet machine both paths take the same time:
        # docs/benchmarks.md, "Per-view instrument detector")
        h = fhog(masked, 8, reduced=False, parallel=False)
        small = cv2.resize(np.ascontiguousarray(m).astype(np.float32), (40, 12), interpolation=cv2.INTER_AREA)
        out.append(np.concatenate([h.ravel(), small.ravel(), shape]))
    return np.stack(out)


def touches_border(mask, margin: int = EDGE) -> bool:
    """Whether an instance reaches the image frame; it is then classified by the border head (step 5).

    Parameters
    ----------
    mask : (H, W) bool ndarray
        The instance.
    margin : int
        Width, in pixels, of the band along the frame that counts as reaching it.

    Returns
    -------
    bool
        True where a pixel of ``mask`` lies within ``margin`` pixels of the frame.
    """
    m = np.asarray(mask, bool)
    return bool(m[:margin].any() or m[-margin:].any() or m[:, :margin].any() or m[:, -margin:].any())


def truncations(image, mask, rng, n: int = TRUNCATIONS, min_area: int = 150, keep=(0.25, 0.9)):
    """Versions of an instance cut by the frame of a smaller view, to train the border heads (step 5).

    ``n`` times, one side of the image, drawn at random, is moved in across the instance so that a
    fraction drawn uniformly from ``keep`` of its extent along that axis stays in view.

    Parameters
    ----------
    image : (H, W, 3) ndarray
        RGB view.
    mask : (H, W) bool ndarray
        The instance.
    rng : numpy.random.Generator
        Draws the sides and fractions.
    n : int
        Number of cuts.
    min_area : int
        Cuts that leave fewer pixels of the instance are dropped.
    keep : tuple of float
        ``(low, high)`` range of the fraction of the instance's extent that stays in view.

    Returns
    -------
    list of tuple of ndarray
        ``(image, mask)`` crops, ``(h, w, 3)`` and ``(h, w)`` bool: views of the inputs, not copies. At
        most ``n``.
    """
    m = np.asarray(mask, bool)
    ys, xs = np.nonzero(m)
    out = []
    for _ in range(n):
        side = int(rng.integers(4))
        f = 1.0 - rng.uniform(*keep)
        lo, hi = (ys.min(), ys.max()) if side < 2 else (xs.min(), xs.max())
        cut = int(round(lo + f * (hi - lo))) if side % 2 == 0 else int(round(hi - f * (hi - lo))) + 1
        sl = (slice(cut, None) if side % 2 == 0 else slice(None, cut))
        idx = (sl, slice(None)) if side < 2 else (slice(None), sl)
        mc = m[idx]
        if mc.sum() >= min_area:
            out.append((image[idx], mc))
    return out


def coarsened(image, factor: float) -> np.ndarray:
    """The image as a camera ``factor`` times coarser sees it, brought back to its size (step 8).

    Reduced and enlarged by :func:`~surgvision.detection.rescale.resized`, the resampling with which
    :func:`~surgvision.detection.rescale.predict_at_scale` brings a view of a coarser scale to the
    detector's.

    Parameters
    ----------
    image : (H, W, 3) uint8 ndarray
    factor : float
        At least 1.

    Returns
    -------
    (H, W, 3) uint8 ndarray
    """
    if not factor >= 1.0:
        raise InputError(f"expected a factor of at least 1, got {factor!r}", field="factor")
    H, W = image.shape[:2]
    return resized(resized(image, (max(1, round(W / factor)), max(1, round(H / factor)))), (W, H))


def _sample_rng(name, seed: int = 0, stream: int = 0) -> np.random.Generator:
    """The cuts of a training image depend on ``seed`` and on the image's file name and folder
    only (not on how the dataset's path is spelled), so a resumed or reordered training draws the
    same ones; ``stream`` > 0: the draws of its coarse copy ``stream`` (step 8)."""
    p = Path(str(name))
    key = [int(seed), zlib.crc32(f"{p.parent.name}/{p.name}".encode())]
    return np.random.default_rng(key + [int(stream)] if stream else key)


def _match(comps, gt_mask):
    """Index of the component with the largest IoU with ``gt_mask``, and the IoUs."""
    ious = np.array([(c & gt_mask).sum() / max((c | gt_mask).sum(), 1) for c in comps])
    return (int(np.argmax(ious)) if len(ious) else -1), ious


class _FeatureCache:
    """Per-sample features in a folder, keyed by the files' names, sizes and times, the crop, the
    smallest instance and the foreground threshold (a changed image or cloth model is recomputed)."""

    def __init__(self, folder, threshold: float, min_area: int, seed: int = 0, members: int = BORDER_MEMBERS,
                 coarse: int = COARSE_COPIES):
        self.folder = Path(folder)
        ensure_dir(self.folder)
        self.key = (f"{VERSION}|{seed}|{members}|{CROP}|{min_area}|{threshold!r}|{TRUNCATIONS}|{EDGE}|{ALIGNMENTS}"
                    f"|{coarse}|{COARSE}")

    def _path(self, smp) -> Path:
        h = hashlib.sha256(self.key.encode())
        for f in smp.files:
            st = Path(f).stat()
            h.update(f"|{Path(f).resolve()}|{st.st_size}|{st.st_mtime_ns}".encode())
        return self.folder / f"{h.hexdigest()[:24]}.npz"

    def get(self, smp):
        p = self._path(smp)
        if not p.is_file():
            return None
        try:
            with np.load(p, allow_pickle=False) as z:
                return z["X"], z["y"], z["border"].astype(bool), z["member"], int(z["missed"])
        except (OSError, ValueError, KeyError, EOFError):
            return None  # a damaged cache entry is recomputed

    def put(self, smp, got) -> None:
        with atomic_path(self._path(smp)) as tmp:
            with open(tmp, "wb") as f:
                np.savez(f, X=got[0], y=got[1], border=got[2], member=got[3], missed=np.int64(got[4]))


class ClassicalDetector:
    """Cloth model, connected components and logistic-regression heads (module docstring, steps 1-7).

    The CPU-trainable counterpart of the MVVS paper's per-view Mask R-CNN (sec. 2.1). Untrained until
    :meth:`fit`, :meth:`fit_samples` or :func:`load_classical`.

    Parameters
    ----------
    class_names : list of str
        Names of classes 1..n (0 is the background).
    min_area : int
        Smallest instance, in pixels.
    border_members : int
        Border heads, each trained on its own draw of frame cuts (module docstring, step 7).
    coarse_copies : int
        Copies of each training image learnt at a coarser resolution (module docstring, step 8); 0:
        the images as they are only.

    Attributes
    ----------
    threshold : float or None
        Foreground threshold of the cloth model (:func:`fit_threshold`).
    mean, scale : (A, H, D) float ndarray or None
        Feature standardisation per alignment (``A = len(ALIGNMENTS)``) and head
        (``H = 1 + border_members``: the interior head, then the border members).
    coef : (A, H, n + 1, D) float ndarray or None
        Logistic-regression coefficients; class 0 is the background.
    intercept : (A, H, n + 1) float ndarray or None
        Intercepts; -1000 for classes a head never saw in training, so they never win.
    stats : dict
        Training counts and time (set by training or loading).

    Raises
    ------
    InputError
        ``border_members`` below 1, or ``coarse_copies`` below 0.
    """

    backend = "classical"

    def __init__(self, class_names, min_area: int = 150, border_members: int = BORDER_MEMBERS,
                 coarse_copies: int = COARSE_COPIES):
        self.class_names = list(class_names)
        self.min_area = int(min_area)
        if int(border_members) < 1:
            raise InputError(f"must be at least 1, got {border_members!r}", field="border_members")
        if isinstance(coarse_copies, bool) or not isinstance(coarse_copies, (int, np.integer)) or coarse_copies < 0:
            raise InputError(f"expected a whole number of at least 0, got {coarse_copies!r}", field="coarse_copies")
        self.border_members = int(border_members)
        self.coarse_copies = int(coarse_copies)
        self.threshold = None
        # per alignment (A = len(ALIGNMENTS)) and head (H = 1 + border_members: the interior head,
        # then the border members): mean, scale (A, H, D), coef (A, H, n + 1, D), intercept (A, H, n + 1)
        self.mean = self.scale = self.coef = self.intercept = None

    # -- learning ---------------------------------------------------------------------------
    def fit(self, views, backgrounds, C: float = 0.05, seed: int = 0, show_progress: bool | None = None, cache=None):
        """Learn from single-instrument photos: each photo is a sample with one instrument.

        Parameters
        ----------
        views : list of SingleView
            Photos, masks and class ids (:func:`surgvision.detection.datasets.list_singles`).
        backgrounds : list of str or Path
            Empty-table images.
        C : float
            Inverse regularisation strength of the logistic regressions.
        seed : int
            Seeds the frame cuts and the solver: the same seed gives the same model.
        show_progress : bool, optional
            Progress bar on stderr: None (default) when stderr is a terminal, True always, False never.
        cache : str or Path, optional
            Feature cache folder; see :meth:`fit_samples`.

        Returns
        -------
        ClassicalDetector
            This detector, trained.

        Raises
        ------
        InputError
            A photo whose mask is empty, or no background images.
        """
        def load(v):
            im = read_rgb(v.image)
            gt = read_mask(v.mask, im.shape).astype(bool)
            if not gt.any():
                raise InputError("empty mask", source=v.mask)
            return im, [(gt, v.class_id)]

        samples = [TrainingSample(v.image, (v.image, v.mask), lambda v=v: load(v)) for v in views]
        return self.fit_samples(samples, backgrounds, C, seed, show_progress, cache)

    def fit_samples(self, samples, backgrounds, C: float = 0.05, seed: int = 0, show_progress: bool | None = None,
                    cache=None):
        """Learn from annotated images and empty tables.

        Every sample is segmented like a test view; the component that overlaps an annotated instrument
        best (IoU >= 0.5) is a positive of its class (an instrument no component finds teaches its class
        from its annotated mask), components with IoU < 0.1 with every instrument and every component of the
        empty tables are background. Each positive is also cut by the frame :data:`TRUNCATIONS` times per
        border member (:func:`truncations`; member ``m`` draws with seed ``seed * border_members + m`` and
        the sample's name). The interior head learns from the positives that do not touch the frame, each
        border member from all of them and its own cuts; all heads from all background (module docstring,
        steps 5, 7). Every sample is learnt once as it is and once per coarse copy (:func:`coarsened`,
        step 8).

        Parameters
        ----------
        samples : list of TrainingSample
            Annotated images (:func:`surgvision.detection.datasets.labelled_samples`).
        backgrounds : list of str or Path
            Empty-table images: the cloth model's threshold and background examples.
        C : float
            Inverse regularisation strength of the logistic regressions.
        seed : int
            Seeds the frame cuts and the solver: the same seed gives the same model.
        show_progress : bool, optional
            Progress bar on stderr: None (default) when stderr is a terminal, True always, False never.
        cache : str or Path, optional
            A folder for each sample's features, so that an interrupted training resumes where it stopped
            (the features are most of the time); removed by the caller when done.

        Returns
        -------
        ClassicalDetector
            This detector, trained; its ``stats`` count views, examples and seconds.

        Raises
        ------
        InputError
            No background images, or an unreadable image.
        """
        t0 = time.perf_counter()
        bg_images = [read_rgb(p) for p in backgrounds]
        self.threshold = fit_threshold(bg_images, min_area=self.min_area)
        K = self.border_members
        store = (_FeatureCache(cache, self.threshold, self.min_area, seed, K, self.coarse_copies)
                 if cache is not None else None)
        X, y, border, member = [], [], [], []
        missed = 0
        for smp in progress_(samples, "training images", enabled=show_progress):
            got = store.get(smp) if store is not None else None
            if got is None:
                got = self._sample_copies(smp, seed)
                if store is not None:
                    store.put(smp, got)
            for part, v in zip((X, y, border, member), got):
                part.append(v)
            missed += got[4]
        for im in bg_images:
            for c in components(foreground(im, self.threshold), self.min_area):
                X.append(instance_features(im, c).astype(np.float32))
                y.append(np.zeros(4, np.int64))
                border.append(np.full(4, touches_border(c)))
                member.append(np.full(4, -1, np.int64))
        X = np.concatenate([x for x in X if len(x)])  # an image with nothing found adds no rows
        y, border, member = np.concatenate(y), np.concatenate(border), np.concatenate(member)
        common = member < 0
        inner = common & ((y == 0) | ~border)
        fits = []  # fits[a][h] = (mean, scale, coef, intercept)
        for a in range(len(ALIGNMENTS)):
            per = [self._fit_head(X[inner, a], y[inner], C, seed)]
            for m in range(K):
                rows = common | (member == m)
                per.append(self._fit_head(X[rows, a], y[rows], C, seed, start=per[1] if m else None))
            fits.append(per)
        self.mean, self.scale, self.coef, self.intercept = (
            np.array([[head[k] for head in per] for per in fits]) for k in range(4))
        self.stats = {"views": len(samples), "views_not_segmented": missed, "examples": int(common.sum()) // 4,
                      "background_examples": int((y == 0).sum()) // 4,
                      "cut_by_the_frame": int(((y > 0) & border & common).sum()) // 4,
                      "truncations_per_instance": TRUNCATIONS, "border_members": K,
                      "coarse_copies": self.coarse_copies, "coarse_factors": list(COARSE),
                      "seconds": round(time.perf_counter() - t0, 1)}
        logger.info("classical detector: %s", self.stats)
        return self

    def _fit_head(self, X, y, C, seed, start=None):
        """One head's standardisation and multinomial logistic regression (steps 4, 5 and 7).

        Fitted in float32 by Newton-CG, several times faster than L-BFGS for the same coefficients
        (``docs/design/classical-detector.md``). ``start``: a fitted head on the same classes to start from
        (the border members, step 7). Returns ``(mean, scale, coef, intercept)`` over all classes.
        """
        mean = X.mean(axis=0, dtype=np.float64)
        scale = X.std(axis=0, dtype=np.float64) + 1e-6
        coef = np.zeros((len(self.class_names) + 1, X.shape[1]))
        icpt = np.full(len(self.class_names) + 1, -1e3)  # classes never seen in training never win
        if len(np.unique(y)) == 1:  # one class and no background seen: every instance is that class
            icpt[int(y[0])] = 0.0
            return mean, scale, coef, icpt
        clf = LogisticRegression(C=C, solver="newton-cg", max_iter=3000, random_state=seed)
        binary = len(np.unique(y)) == 2  # scikit-learn then fits one logit, not one per class
        if start is not None and not binary and np.array_equal(np.flatnonzero(start[3] > -1e3), np.unique(y)):
            known = start[3] > -1e3
            clf.set_params(warm_start=True)
            clf.coef_, clf.intercept_ = start[2][known].astype(np.float32), start[3][known].astype(np.float32)
        clf.fit(((X - mean) / scale).astype(np.float32), y)
        if binary:  # sigmoid(z) is the softmax of the logits (-z / 2, z / 2)
            coef[clf.classes_] = np.stack([-clf.coef_[0], clf.coef_[0]]) / 2
            icpt[clf.classes_] = np.array([-clf.intercept_[0], clf.intercept_[0]]) / 2
        else:
            coef[clf.classes_] = clf.coef_
            icpt[clf.classes_] = clf.intercept_
        return mean, scale, coef, icpt

    def _sample_copies(self, smp, seed):
        """:meth:`_sample_features` of a training sample as it is and of its coarse copies (step 8),
        joined; each copy draws its factor and its cuts from its own stream of the sample's seed. The
        count of instruments not segmented is the sample's as it is (a copy's are learnt from their
        masks too)."""
        im, instruments = smp.load()
        K = self.border_members
        parts = [self._sample_features(im, instruments, [_sample_rng(smp.name, seed * K + m) for m in range(K)])]
        for c in range(1, self.coarse_copies + 1):
            factor = float(_sample_rng(smp.name, seed, stream=COARSE_STREAM + c).uniform(*COARSE))
            rngs = [_sample_rng(smp.name, seed * K + m, stream=c) for m in range(K)]
            parts.append(self._sample_features(coarsened(im, factor), instruments, rngs))
        X = [p[0] for p in parts if len(p[0])]
        return ((np.concatenate(X) if X else parts[0][0]), *(np.concatenate([p[k] for p in parts]) for k in (1, 2, 3)),
                parts[0][4])

    def _sample_features(self, im, instruments, rngs):
        """Features, labels, border flags and border members (one row per symmetric version) of
        one annotated image and of its positives cut by the frame, one draw of cuts per generator
        of ``rngs``; returns ``(X, y, border, member, instruments not segmented)``, ``member``
        -1 for the rows every head learns from and ``m`` for the cuts of border member ``m``.
        Stored as float32: the cut versions make the training set 31 times larger."""
        comps = components(foreground(im, self.threshold), self.min_area)
        X, y, border, member, missed = [], [], [], [], 0
        best = np.zeros(len(comps))
        used = set()

        def add(image, mask, cid, m=-1):
            X.append(instance_features(image, mask).astype(np.float32))
            y.extend([cid] * 4)
            border.extend([touches_border(mask)] * 4)
            member.extend([m] * 4)

        for gt, cid in instruments:
            k, ious = _match(comps, gt)
            if len(ious):
                best = np.maximum(best, ious)
            if k < 0 or ious[k] < 0.5 or k in used:
                missed += 1
                m = gt  # the annotated mask still teaches the class
            else:
                used.add(k)
                m = comps[k]
            add(im, m, cid)
            for k, rng in enumerate(rngs):
                for cim, cm in truncations(im, m, rng, min_area=self.min_area):
                    add(cim, cm, cid, k)
        for i, c in enumerate(comps):
            if i not in used and best[i] < 0.1:
                add(im, c, 0)
        return ((np.concatenate(X) if X else np.zeros((0, len(ALIGNMENTS), 0), np.float32)), np.asarray(y, np.int64),
                np.asarray(border, bool), np.asarray(member, np.int64), missed)

    # -- prediction -------------------------------------------------------------------------
    def head_probabilities(self, feats, head: int, align: int = 0) -> np.ndarray:
        """One head's softmax probabilities, averaged over the four symmetric versions.

        Parameters
        ----------
        feats : (4, A, D) ndarray
            Features of one instance (:func:`instance_features`).
        head : int
            0 for the interior head, 1..K for border member 1..K.
        align : int
            Index into :data:`ALIGNMENTS`.

        Returns
        -------
        (n_classes + 1,) float64 ndarray
            Class probabilities; index 0 is the background.
        """
        a, h = align, head
        z = ((feats[:, a] - self.mean[a, h]) / self.scale[a, h]) @ self.coef[a, h].T + self.intercept[a, h]
        z -= z.max(axis=1, keepdims=True)
        p = np.exp(z)
        p /= p.sum(axis=1, keepdims=True)
        return p.mean(axis=0)

    def class_probabilities(self, feats, border: bool = False) -> np.ndarray:
        """Class probabilities of an instance from all heads and both alignments (steps 5-7).

        Per alignment, the border head's probabilities are the mean of its members'. An instance cut by the
        frame takes the border head's; a whole one the geometric mean of the border head and the interior
        head (both learnt whole instruments). The result is the normalised geometric mean of these over the
        alignments.

        Parameters
        ----------
        feats : (4, A, D) ndarray
            Features of one instance (:func:`instance_features`).
        border : bool
            Whether the instance touches the image frame (:func:`touches_border`).

        Returns
        -------
        (n_classes + 1,) float64 ndarray
            Probabilities summing to 1; index 0 is the background.
        """
        logp = 0.0
        for a in range(len(ALIGNMENTS)):
            cut = np.mean([self.head_probabilities(feats, h, a) for h in range(1, self.coef.shape[1])], axis=0)
            parts = [cut] if border else [self.head_probabilities(feats, 0, a), cut]
            logp = logp + sum(np.log(q + 1e-12) for q in parts) / (len(ALIGNMENTS) * len(parts))
        p = np.exp(logp - logp.max())
        return p / p.sum()

    def predict(self, image, top: int = 3, min_score: float = 0.02, unique: bool = True) -> Instances:
        """Instances of one RGB view, as the MVVS voting reads per-view Mask R-CNN output (sec. 2.1).

        Each component gives its ``top`` likeliest instrument classes as separate predictions with the
        component's output mask: COCO evaluation rewards ranked further guesses at lower scores.

        Parameters
        ----------
        image : (H, W, 3) uint8 ndarray
            RGB view.
        top : int
            Guesses per component, at most.
        min_score : float
            Guesses whose class probability is below this are dropped.
        unique : bool
            A scrub-nurse set holds each instrument once, so the view's components and classes are matched
            one to one (:func:`unique_scores`) and every other guess is scored lower.

        Returns
        -------
        Instances
            One instance per guess; scores are class probabilities (demoted by :func:`unique_scores` off
            the matching); ``class_scores`` the component's class distribution given that it is an
            instrument (the probabilities of the instrument classes, normalised).

        Raises
        ------
        InputError
            The detector is not trained, or ``image`` is not an ``H x W x 3`` uint8 array.
        """
        if self.coef is None:
            raise InputError("the detector is not trained", field="model")
        im = np.asarray(image)
        if im.ndim != 3 or im.shape[2] != 3 or im.dtype != np.uint8:
            raise InputError(f"expected an H x W x 3 uint8 RGB image, got {im.dtype} {im.shape}", field="image")
        found = instance_masks(im, self.threshold, self.min_area)
        P = np.array([self.class_probabilities(instance_features(im, c), touches_border(c))[1:]
                      for c, _ in found]).reshape(len(found), len(self.class_names))
        first = one_to_one(P) if unique else {}
        S = unique_scores(P, matching=first) if unique else P
        masks, cls, scores, dists = [], [], [], []
        for i, ((_, c), p, sc) in enumerate(zip(found, P, S)):
            dist = p / max(p.sum(), 1e-12)  # given that it is an instrument: the soft voting's evidence
            # the matched class is the first guess even where a demoted one scores higher: a view's
            # first guesses name each class once (a multi-view map reads only those)
            order = np.argsort(-sc)
            if i in first:
                order = np.r_[first[i], order[order != first[i]]]
            for k in order[:top]:
                if p[k] >= min_score:
                    masks.append(c)
                    cls.append(int(k) + 1)
                    scores.append(float(sc[k]))
                    dists.append(dist)
        H, W = im.shape[:2]
        return Instances(np.array(masks, bool).reshape(-1, H, W), np.array(cls, np.int64), np.array(scores),
                         np.array(dists).reshape(-1, len(self.class_names)))

    # -- files ------------------------------------------------------------------------------
    def save(self, path) -> tuple[Path, Path]:
        """Write the model: ``path.npz`` (arrays) and ``path.json`` (versioned metadata), both atomically.

        Parameters
        ----------
        path : str or Path
            Base path; a suffix is replaced. Missing folders are made.

        Returns
        -------
        tuple of Path
            ``(npz, json)`` paths written.
        """
        npz, jsn = model_paths(path, ".npz", ".json")
        ensure_dir(npz.parent)
        with atomic_path(npz) as tmp:
            write_npz(tmp, {"mean": self.mean, "scale": self.scale,
                            "coef": self.coef, "intercept": self.intercept})
        write_json(jsn, {"format": FORMAT, "version": VERSION, "backend": "classical",
                                               "class_names": self.class_names, "min_area": self.min_area,
                                               "threshold": self.threshold, "border_members": self.border_members,
                                               "crop": list(CROP),
                                               "training": {k: v for k, v in getattr(self, "stats", {}).items()
                                                            if k != "seconds"}})
        return npz, jsn


def unique_scores(P, demote: float = 0.5, matching: dict | None = None) -> np.ndarray:
    """Scores of one view's instances when each class appears at most once.

    Instances and classes are matched one to one by the most likely joint labelling (the assignment
    maximising the sum of log probabilities, scipy's Hungarian solver); a matched pair keeps its
    probability and every other pair is multiplied by ``demote``, so it stays a ranked guess but below
    the matched ones. Instances beyond the number of classes are left unmatched.

    Parameters
    ----------
    P : (N, K) array_like
        Instrument probabilities of N instances over K classes.
    demote : float
        Factor applied to every pair off the matching.
    matching : dict, optional
        :func:`one_to_one` of ``P``, where the caller has it.

    Returns
    -------
    (N, K) float64 ndarray
        The scores.
    """
    P = np.asarray(P, np.float64)
    S = P * demote
    for r, k in (one_to_one(P) if matching is None else matching).items():
        S[r, k] = P[r, k]
    return S


def one_to_one(P) -> dict:
    """The most likely joint labelling of one view's instances when each class appears at most once:
    instance -> class, maximising the sum of log probabilities (scipy's Hungarian solver); instances
    beyond the number of classes stay out.

    Parameters
    ----------
    P : (N, K) array_like
        Instrument probabilities of N instances over K classes.

    Returns
    -------
    dict
        Row index -> column index of each matched instance.

    Examples
    --------
    >>> one_to_one([[0.8, 0.2], [0.9, 0.1]])  # the second takes class 0, the first class 1
    {0: 1, 1: 0}
    """
    P = np.asarray(P, np.float64)
    if not P.size:
        return {}
    r, k = linear_sum_assignment(-np.log(P + 1e-12))
    return {int(i): int(j) for i, j in zip(r, k)}


def load_classical(path) -> ClassicalDetector:
    """Read and validate a model written by :meth:`ClassicalDetector.save`.

    Parameters
    ----------
    path : str or Path
        Base path of the model (a suffix is replaced): ``path.json`` and ``path.npz`` are read.

    Returns
    -------
    ClassicalDetector
        The trained detector.

    Raises
    ------
    InputError
        A missing or unreadable file, another format or version, a field out of range, a crop size
        other than :data:`CROP`, a missing or non-finite array, or arrays whose shapes do not fit the
        class names, alignments and border members.
    """
    jpath, npath = model_paths(path, ".json", ".npz")
    meta = read_meta(jpath, FORMAT, VERSION, "detector")
    check_keys(meta, META_KEYS, jpath)
    names = read_class_names(meta, jpath)
    area = integer(meta.get("min_area"), jpath, "min_area", 1, 10**7)
    if meta.get("crop") != list(CROP):
        raise InputError(f"crop {meta.get('crop')!r}; this surgvision uses {list(CROP)}", jpath, "crop")
    arrays = read_npz(npath, "detector")
    thr = number(meta.get("threshold"), jpath, "threshold", 0.0, 1000.0, lo_open=True)
    for key in ("mean", "scale", "coef", "intercept"):
        if key not in arrays:
            raise InputError("missing array", npath, key)
        if arrays[key].dtype.kind not in "iuf":
            raise InputError(f"expected numbers, got dtype {arrays[key].dtype}", npath, key)
        if not np.all(np.isfinite(arrays[key])):
            raise InputError("non-finite values", npath, key)
    members = integer(meta.get("border_members"), jpath, "border_members", 1, 100)
    n, a, k = len(names) + 1, len(ALIGNMENTS), 1 + members
    co, ic = arrays["coef"].shape, arrays["intercept"].shape
    if len(co) == 4 and len(ic) == 3 and co[2] == ic[2] != n:  # the metadata and the arrays disagree
        raise InputError(f"{len(names)} class names, but the arrays ({npath.name}) hold {co[2] - 1} classes", jpath,
                         "class_names")
    d = arrays["mean"].shape
    if (len(d) != 3 or d[:2] != (a, k) or arrays["scale"].shape != d or arrays["coef"].shape != (a, k, n, d[2])
            or arrays["intercept"].shape != (a, k, n) or (arrays["scale"] <= 0).any()):
        raise InputError(f"array shapes do not fit together (mean/scale ({a}, {k}, D), coef ({a}, {k}, n+1, D), "
                         f"intercept ({a}, {k}, n+1): alignments {ALIGNMENTS} x the interior head and "
                         f"{members} border members)", source=npath)
    training = meta.get("training", {})
    if not isinstance(training, dict):
        raise InputError("expected an object", jpath, "training")
    # models trained before step 8 learnt no coarse copies
    copies = integer(training.get("coarse_copies", 0), jpath, "training.coarse_copies", 0, 100)
    det = ClassicalDetector(names, area, members, copies)
    det.threshold = float(thr)
    det.mean, det.scale, det.coef, det.intercept = (arrays[k].astype(np.float64)
                                                    for k in ("mean", "scale", "coef", "intercept"))
    det.stats = training
    return det
