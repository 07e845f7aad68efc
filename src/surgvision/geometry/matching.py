"""Local features matched across views and chained into tracks (for calibration from the scene).

The instrument table is a plane: every pair of views is related by a homography, so matches are
verified by RANSAC on one (:func:`match_pair`), and once a calibration is known, the homography it
predicts restricts each feature's candidates to a small disc (:func:`guided_match`), which finds
several times more matches on the weakly textured cloth than ratio-tested nearest neighbours.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import cKDTree

#: SIFT's contrast threshold: OpenCV's default (0.04) finds ~200 features on a surgical cloth
#: (A0 views); 0.01 finds ~550 (RANSAC keeps ~55 per A0 pair) that are better localised on rendered views
#: than the ~2500 of 0.005 (cam2ee 0.6 mm against 2 mm off on a rendered capture)
CONTRAST = 0.01


@dataclass
class Features:
    """Keypoints of one view.

    Attributes
    ----------
    xy : (N, 2) float ndarray
        Pixel ``(x, y)``.
    desc : (N, D) float32 ndarray
        Descriptors (SIFT: D = 128, RootSIFT-normalised).
    """

    xy: np.ndarray
    desc: np.ndarray


def detect_features(gray: np.ndarray, max_features: int = 3000, contrast: float = CONTRAST,
                    mask: np.ndarray | None = None) -> Features:
    """SIFT keypoints and RootSIFT descriptors of a grey image.

    Parameters
    ----------
    gray : (H, W) uint8 ndarray
        The image.
    max_features : int
        Strongest keypoints kept.
    contrast : float
        SIFT contrast threshold (low: the cloth has little texture).
    mask : (H, W) bool ndarray, optional
        Where keypoints may lie (e.g. not on the black pixels of invalid depth).

    Returns
    -------
    Features
    """
    sift = cv2.SIFT_create(nfeatures=max_features, contrastThreshold=contrast)
    m = None if mask is None else mask.astype(np.uint8) * 255
    kps, desc = sift.detectAndCompute(gray, m)
    if desc is None or not kps:
        return Features(np.zeros((0, 2)), np.zeros((0, 128), np.float32))
    desc = desc / np.maximum(desc.sum(axis=1, keepdims=True), 1e-9)  # RootSIFT (Arandjelovic 2012)
    return Features(np.array([k.pt for k in kps], float), np.sqrt(desc).astype(np.float32))


def match_pair(a: Features, b: Features, ratio: float = 0.8, threshold_px: float = 4.0,
               min_inliers: int = 12) -> np.ndarray:
    """Ratio-tested mutual nearest neighbours, verified by a RANSAC homography.

    Parameters
    ----------
    a, b : Features
        Two views' features.
    ratio : float
        Lowe's ratio test.
    threshold_px : float
        RANSAC reprojection threshold.
    min_inliers : int
        Fewer inliers than this: no matches at all (a chance homography).

    Returns
    -------
    (M, 2) int ndarray
        Index pairs ``(i in a, j in b)``.
    """
    if len(a.xy) < 4 or len(b.xy) < 4:
        return np.zeros((0, 2), int)
    flann = cv2.FlannBasedMatcher({"algorithm": 1, "trees": 4}, {"checks": 64})
    knn = flann.knnMatch(a.desc, b.desc, k=2)
    pairs = np.array([(m[0].queryIdx, m[0].trainIdx) for m in knn
                      if len(m) == 2 and m[0].distance < ratio * m[1].distance], int).reshape(-1, 2)
    if len(pairs) < min_inliers:
        return np.zeros((0, 2), int)
    H, inl = cv2.findHomography(a.xy[pairs[:, 0]], b.xy[pairs[:, 1]], cv2.RANSAC, threshold_px, maxIters=2000,
                                confidence=0.999)
    if H is None or inl is None or inl.sum() < min_inliers:
        return np.zeros((0, 2), int)
    return _unique(pairs[inl.ravel() > 0])


def guided_match(a: Features, b: Features, H: np.ndarray, radius_px: float = 12.0, ratio: float = 0.9,
                 shape=None) -> np.ndarray:
    """Matches of ``a`` in ``b`` searched only near where the homography ``H`` sends them.

    Parameters
    ----------
    a, b : Features
        Two views' features.
    H : (3, 3) ndarray
        Predicted map from pixels of ``a`` to pixels of ``b`` (the plane homography of the current
        calibration).
    radius_px : float
        Search radius around the prediction.
    ratio : float
        Ratio test among the candidates in the disc (looser than :func:`match_pair`'s: the disc
        already rules out most look-alikes).
    shape : (H, W), optional
        Image size of ``b``: predictions outside it are skipped.

    Returns
    -------
    (M, 2) int ndarray
        Index pairs ``(i in a, j in b)``, mutually unique, best descriptor distance first.
    """
    if len(a.xy) == 0 or len(b.xy) < 2:
        return np.zeros((0, 2), int)
    ph = np.c_[a.xy, np.ones(len(a.xy))] @ np.asarray(H, float).T
    with np.errstate(divide="ignore", invalid="ignore"):
        pred = ph[:, :2] / ph[:, 2:]
    ok = np.isfinite(pred).all(axis=1) & (ph[:, 2] > 0)
    if shape is not None:
        ok &= (pred[:, 0] > -radius_px) & (pred[:, 1] > -radius_px)
        ok &= (pred[:, 0] < shape[1] + radius_px) & (pred[:, 1] < shape[0] + radius_px)
    idx = np.flatnonzero(ok)
    cands = cKDTree(b.xy).query_ball_point(pred[idx], radius_px)
    ia = np.repeat(idx, [len(c) for c in cands])
    if len(ia) == 0:
        return np.zeros((0, 2), int)
    ib = np.concatenate([np.asarray(c, int) for c in cands])
    d = np.linalg.norm(a.desc[ia] - b.desc[ib], axis=1)
    # best and second-best candidate per feature of a: sort by (ia, d)
    o = np.lexsort((d, ia))
    ia, ib, d = ia[o], ib[o], d[o]
    first = np.r_[True, ia[1:] != ia[:-1]]
    starts = np.flatnonzero(first)
    best_d = d[starts]
    has_second = np.r_[starts[1:], len(ia)] - starts > 1
    second_d = np.where(has_second, d[np.minimum(starts + 1, len(d) - 1)], np.inf)
    keep = best_d < ratio * second_d
    pairs = np.c_[ia[starts][keep], ib[starts][keep]]
    return _unique(pairs[np.argsort(best_d[keep], kind="stable")])


def _unique(pairs: np.ndarray) -> np.ndarray:
    """Keep the first pair of each index on either side (one-to-one matches)."""
    _, ia = np.unique(pairs[:, 0], return_index=True)
    pairs = pairs[np.sort(ia)]
    _, ib = np.unique(pairs[:, 1], return_index=True)
    return pairs[np.sort(ib)]


def build_tracks(n_features: list, matches: dict, min_views: int = 2) -> list:
    """Chain pairwise matches into tracks (union-find); tracks that see one view twice are dropped.

    Parameters
    ----------
    n_features : list of int
        Number of features of each view.
    matches : dict
        ``(view a, view b) -> (M, 2)`` index pairs, views as positions in ``n_features``.
    min_views : int
        Shortest track kept.

    Returns
    -------
    list of (K, 2) int ndarray
        Each track's ``(view, feature)`` rows, one per view it is seen in. A track that reaches two
        features of one view (a wrong match somewhere in its chain) loses both observations of that
        view, not its others.

    Examples
    --------
    >>> t = build_tracks([3, 3, 3], {(0, 1): np.array([[0, 2]]), (1, 2): np.array([[2, 1]])})
    >>> t[0].tolist()
    [[0, 0], [1, 2], [2, 1]]
    """
    offs = np.r_[0, np.cumsum(n_features)]
    parent = np.arange(offs[-1])

    def find(x):
        root = x
        while parent[root] != root:
            root = parent[root]
        while parent[x] != root:
            parent[x], x = root, parent[x]
        return root

    for (va, vb), m in matches.items():
        for i, j in m:
            ra, rb = find(offs[va] + i), find(offs[vb] + j)
            if ra != rb:
                parent[max(ra, rb)] = min(ra, rb)
    used = np.unique(np.concatenate([np.r_[offs[va] + m[:, 0], offs[vb] + m[:, 1]]
                                     for (va, vb), m in matches.items() if len(m)] or [np.zeros(0, int)]))
    if len(used) == 0:
        return []
    roots = np.array([find(int(x)) for x in used])
    view = np.searchsorted(offs, used, side="right") - 1
    feat = used - offs[view]
    order = np.lexsort((view, roots))
    roots, view, feat = roots[order], view[order], feat[order]
    tracks = []
    for grp in np.split(np.arange(len(roots)), np.flatnonzero(np.diff(roots)) + 1):
        v = view[grp]
        u, cnt = np.unique(v, return_counts=True)
        once = np.isin(v, u[cnt == 1])
        if once.sum() >= min_views:
            tracks.append(np.c_[v[once], feat[grp][once]])
    return tracks


def align_patches(ref: np.ndarray, img: np.ndarray, H: np.ndarray, ref_xy: np.ndarray, guess_xy: np.ndarray,
                  half: int = 15, mask: np.ndarray | None = None, max_shift_px: float = 2.0,
                  min_ecc: float = 0.8, ref_mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Where points of ``ref`` appear in ``img``, by aligning each one's neighbourhood under ``H``.

    A keypoint detector locates the same physical point differently in different views: SIFT
    finds blobs, and a projected blob's centre is not the projection of the blob's centre once the
    view is oblique, so its error follows the view's tilt, which is what the hand-eye depth along
    the tool axis is estimated from. Here the patch around ``ref_xy`` in ``ref`` is warped into
    ``img`` by the plane homography ``H`` and aligned there by a translation (OpenCV's ECC,
    invariant to gain and offset of the brightness: views differ in lighting), so every view
    locates the point ``ref_xy`` itself (the refinement step of pixel-perfect SfM, Lindenberger
    et al., ICCV 2021, on a plane).

    Parameters
    ----------
    ref, img : (H, W) uint8 ndarray
        Grey images of the reference view and of the view searched.
    H : (3, 3) ndarray
        Homography from pixels of ``ref`` to pixels of ``img`` (the plane's, of the current estimate).
    ref_xy : (N, 2) ndarray
        Points in ``ref``.
    guess_xy : (N, 2) ndarray
        Where they were matched in ``img`` (kept where the alignment fails).
    half : int
        Patch half-size in pixels.
    mask : (H, W) bool ndarray, optional
        Valid pixels of ``img``; a patch that touches invalid ones is not aligned (the edge of a
        hole in the depth is not on the table).
    max_shift_px : float
        An alignment further than this from ``H``'s prediction is refused.
    min_ecc : float
        Lowest correlation accepted.
    ref_mask : (H, W) bool ndarray, optional
        Valid pixels of ``ref``: a template that samples invalid ones is not used either.

    Returns
    -------
    xy : (N, 2) ndarray
        Aligned positions, ``guess_xy`` where refused.
    ok : (N,) bool ndarray
        Which were aligned.
    """
    ref_xy = np.asarray(ref_xy, float).reshape(-1, 2)
    out = np.asarray(guess_xy, float).reshape(-1, 2).copy()
    ok = np.zeros(len(out), bool)
    Hinv = np.linalg.inv(np.asarray(H, float))
    ph = np.c_[ref_xy, np.ones(len(ref_xy))] @ np.asarray(H, float).T
    with np.errstate(divide="ignore", invalid="ignore"):
        pred = ph[:, :2] / ph[:, 2:]
    g = np.arange(-half, half + 1, dtype=np.float32)
    gx, gy = np.meshgrid(g, g)
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 1e-3)
    big = half + int(np.ceil(max_shift_px)) + 2
    hgt, wid = img.shape
    img_f = img.astype(np.float32)
    ref_mask_u8 = None if ref_mask is None else np.asarray(ref_mask, bool).astype(np.uint8)
    for i in range(len(out)):
        p = pred[i]
        if not np.all(np.isfinite(p)) or np.linalg.norm(p - out[i]) > 4 * max_shift_px:
            continue
        c = np.round(p).astype(int)
        if c[0] - big < 0 or c[1] - big < 0 or c[0] + big >= wid or c[1] + big >= hgt:
            continue
        if mask is not None and not mask[c[1] - big:c[1] + big + 1, c[0] - big:c[0] + big + 1].all():
            continue
        # the template: ref resampled at the pixels of img around the prediction, through H^-1
        X, Y = gx + np.float32(c[0]), gy + np.float32(c[1])
        q = np.stack([X, Y, np.ones_like(X)], -1) @ Hinv.T.astype(np.float32)
        mx, my = q[..., 0] / q[..., 2], q[..., 1] / q[..., 2]
        mx, my = mx.astype(np.float32), my.astype(np.float32)
        if mx.min() < 0 or my.min() < 0 or mx.max() > ref.shape[1] - 1 or my.max() > ref.shape[0] - 1:
            continue  # the patch would leave the reference view
        if ref_mask is not None and not cv2.remap(ref_mask_u8, mx, my, cv2.INTER_NEAREST,
                                                  borderMode=cv2.BORDER_CONSTANT, borderValue=0).all():
            continue
        tmpl = cv2.remap(ref, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float32)
        if tmpl.std() < 2.0:  # flat: nothing to align on
            continue
        win = img_f[c[1] - big:c[1] + big + 1, c[0] - big:c[0] + big + 1]
        warp = np.array([[1, 0, big - half], [0, 1, big - half]], np.float32)
        try:
            cc, warp = cv2.findTransformECC(tmpl, win, warp, cv2.MOTION_TRANSLATION, crit, None, 1)
        except cv2.error:  # did not converge
            continue
        shift = warp[:, 2] - (big - half)
        if cc < min_ecc or np.linalg.norm(shift) > max_shift_px:
            continue
        # template pixel (half, half) is img pixel c; the template shows ref's neighbourhood of
        # H^-1(c), so ref_xy sits in the template at pred - c + half, and in img at that plus the shift
        out[i] = p + shift
        ok[i] = True
    return out, ok
