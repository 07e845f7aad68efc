"""Calibration from the scene: hand-eye, table plane and intrinsics from images and robot poses alone.

The MVVS rig (Eq. 1: ``p_base = ee2base @ cam2ee @ p_cam``) looks at a plane, the instrument table,
from known robot poses. Every feature seen in several views is one point on that plane, so the
pixels of all views are explained by 6 (``cam2ee``) + 3 (plane) + optionally 3 (focal scale,
principal point) global unknowns and 2 per track. The robot's translations fix the scale and its
rotations make the hand-eye translation observable; when the rotations are missing or all share
one axis the translation along it is not (the classical hand-eye degeneracy), and that is refused.

Method (measured on rendered captures and on A0, see docs/cli.md):

1. SIFT features matched across all view pairs, verified by a RANSAC homography (the table is a
   plane), chained into tracks (:mod:`surgvision.geometry.matching`).
2. Several starts (camera looking down along the tool axis, rolled by multiples of 90 degrees,
   a few offsets along the axis and table distances); each start fits the global unknowns alone
   to the pairwise transfer error (a pixel lifted onto the plane through one view and projected
   into the other); the best start wins.
3. Guided matching: every pair's plane homography predicted by that estimate restricts the search
   (several times more matches on the weakly textured cloth), tracks rebuilt.
3b. With the images given: each track's observations re-located by aligning the patch of its
   first view, warped by the plane homography, in the others (ECC, a translation), so that every
   view sees the same physical point and not the detector's view-dependent guess of it; bundle
   adjustment, twice (on rendered and board views the residual falls from ~0.4-0.6 px to
   0.01-0.14 px and the hand-eye error by 2-20x, ``surgvision bench selfcal``).
4. Robust bundle adjustment (``scipy.optimize.least_squares``, soft-L1) over the globals and the
   tracks' plane coordinates; observations beyond 3 robust sigmas dropped; refit.
5. Standard deviations of the globals from the Gauss-Newton covariance ``sigma^2 (J^T J)^-1``, the
   tracks eliminated by their Schur complement.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import lil_matrix
from scipy.spatial.transform import Rotation

from surgvision.errors import CalibrationError, InputError
from surgvision.geometry.camera import PinholeCamera
from surgvision.geometry.matching import align_patches, build_tracks, guided_match, match_pair
from surgvision.geometry.plane import Plane
from surgvision.geometry.poses import rotation_angle
from surgvision.log import logger

#: less rotation than this between every two views leaves the hand-eye translation unobservable, rad
MIN_ROTATION_RAD = np.radians(2.0)
#: rotations whose axes span less than this (second singular value over first) share one axis
MIN_AXIS_SPREAD = 0.05
#: starts: roll of the camera about the tool axis (deg), camera offset along it (mm), table distance (mm)
START_ROLLS_DEG = (0.0, 90.0, 180.0, 270.0)
START_OFFSETS_MM = (50.0, -200.0, -450.0)
START_DISTANCES_MM = (400.0, 800.0)
#: soft-L1 scale of the pixel residuals
F_SCALE_PX = 2.0


@dataclass
class SelfCalResult:
    """What :func:`self_calibrate` found.

    Attributes
    ----------
    cam2ee : (4, 4) ndarray
        Hand-eye transform (the paper's ``X^-1``).
    plane : Plane
        Table plane in the base frame.
    camera : PinholeCamera
        Intrinsics (refined when asked, else those given).
    std : dict
        Standard deviations: ``cam2ee_translation_mm`` (3, ee frame), ``cam2ee_rotation_deg`` (3,
        rotation vector of the error, ee frame), ``plane_normal_deg`` (tilt of the normal, 2),
        ``plane_offset_mm``, and with refined intrinsics ``fx``, ``fy``, ``cx``, ``cy`` (px).
    residual_px : float
        Median over tracks of a track's RMS reprojection error (inlier observations).
    stats : dict
        Tracks, observations, inliers, matched pairs, starts, the robust sigma.
    """

    cam2ee: np.ndarray
    plane: Plane
    camera: PinholeCamera
    std: dict
    residual_px: float
    stats: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        """The ``selfcal`` object of ``capture.json`` (docs/formats.md)."""
        return {"residual_px": self.residual_px, "std": self.std, "stats": self.stats}


def check_rotations(ee2base, source=None, fld: str = "views[].pose") -> None:
    """Refuse poses whose rotations cannot make the hand-eye translation observable.

    Parameters
    ----------
    ee2base : sequence of (4, 4) ndarray
        Robot poses, at least 3.
    source : str or Path, optional
        The capture file, named in errors.
    fld : str
        The field of the poses, named in errors.

    Raises
    ------
    InputError
        Fewer than 3 views, every relative rotation below 2 degrees ("poses without rotation
        between them"), or all rotations about one axis (the translation along it is unobservable).
    """
    if len(ee2base) < 3:
        raise InputError(f"self-calibration needs at least 3 views, got {len(ee2base)}", source, "views")
    R0 = np.asarray(ee2base[0])[:3, :3]
    vecs = np.array([Rotation.from_matrix(R0.T @ np.asarray(T)[:3, :3]).as_rotvec() for T in ee2base[1:]])
    worst = max(rotation_angle(np.asarray(a)[:3, :3].T @ np.asarray(b)[:3, :3])
                for a, b in itertools.combinations(ee2base, 2))
    if worst < MIN_ROTATION_RAD:
        raise InputError(f"poses without rotation between them (at most {np.degrees(worst):.2f} deg, need "
                         f"{np.degrees(MIN_ROTATION_RAD):.0f}): the camera's offset from the end effector is "
                         "not observable; add views that tilt the camera", source, fld)
    s = np.linalg.svd(vecs, compute_uv=False)
    if len(s) < 2 or s[1] < MIN_AXIS_SPREAD * s[0]:
        axis = vecs[np.argmax(np.linalg.norm(vecs, axis=1))]
        axis = np.round(axis / np.linalg.norm(axis), 3).tolist()
        raise InputError(f"all rotations between views are about one axis ({axis} in the end-effector frame): "
                         "the camera's offset along it is not observable; add views tilted about another axis",
                         source, fld)


# --- the model: globals g = [rotvec(3), t(3), plane tilt (2), offset, (focal scale, cx, cy)] -------------


@dataclass
class _Model:
    ee2base: np.ndarray   # (V, 4, 4)
    R0: np.ndarray        # cam2ee rotation the rotation vector perturbs
    n0: np.ndarray        # plane normal the tilt perturbs
    camera: PinholeCamera
    refine: bool

    @property
    def n_globals(self) -> int:
        return 12 if self.refine else 9

    def unpack(self, g):
        R = Rotation.from_rotvec(g[:3]).as_matrix() @ self.R0
        t = g[3:6]
        u1, u2 = _tangents(self.n0)
        n = self.n0 + g[6] * u1 + g[7] * u2
        n = n / np.linalg.norm(n)
        c = self.camera
        s = g[9] if self.refine else 1.0
        cx, cy = (g[10], g[11]) if self.refine else (c.cx, c.cy)
        K = np.array([[c.fx * s, 0, cx], [0, c.fy * s, cy], [0, 0, 1.0]])
        Rc = self.ee2base[:, :3, :3] @ R                        # camera to base rotations (V, 3, 3)
        cc = self.ee2base[:, :3, :3] @ t + self.ee2base[:, :3, 3]  # camera centres in base (V, 3)
        return R, t, n, g[8], K, Rc, cc

    def bounds(self, n_extra: int = 0):
        """Bounds of the globals (and ``n_extra`` free unknowns after them): the focal scale within
        [0.5, 2] and the principal point inside the image, which also rules out the mirror solution
        of a negative focal length."""
        lo, hi = np.full(self.n_globals + n_extra, -np.inf), np.full(self.n_globals + n_extra, np.inf)
        if self.refine:
            c = self.camera
            lo[9:12] = 0.5, 0.0, 0.0
            hi[9:12] = 2.0, c.width - 1.0, c.height - 1.0
        return lo, hi

    def start(self, R, t, d) -> np.ndarray:
        self.R0 = R
        g = np.zeros(self.n_globals)
        g[3:6], g[8] = t, d
        if self.refine:
            g[9:12] = 1.0, self.camera.cx, self.camera.cy
        return g


def _inside(x, lo, hi):
    """``x`` moved strictly inside finite bounds (least_squares starts inside them)."""
    fin = np.isfinite(lo) & np.isfinite(hi)
    eps = 1e-6 * np.where(fin, hi - lo, 0.0)
    return np.where(fin, np.clip(x, np.where(fin, lo, 0) + eps, np.where(fin, hi, 0) - eps), x)


def _tangents(n):
    a = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
    u1 = a - (a @ n) * n
    u1 /= np.linalg.norm(u1)
    return u1, np.cross(n, u1)


def _plane_basis(n):
    """In-plane axes continuous in ``n`` (as :attr:`Plane.basis`)."""
    e1 = np.array([1.0, 0, 0]) - n[0] * n
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(n, e1)


def _project(K, Rc, cc, P):
    """Pixels of base points ``P`` (N, 3) in cameras ``Rc``, ``cc`` (N, 3, 3), (N, 3)."""
    q = np.einsum("nji,nj->ni", Rc, P - cc)
    z = np.where(q[:, 2] > 1e-6, q[:, 2], 1e-6)
    return np.c_[K[0, 0] * q[:, 0] / z + K[0, 2], K[1, 1] * q[:, 1] / z + K[1, 2]], q[:, 2] > 1e-6


def _lift(K, Rc, cc, n, d, xy):
    """Base points where the rays through pixels ``xy`` of cameras ``Rc``, ``cc`` meet the plane."""
    rays = np.c_[(xy[:, 0] - K[0, 2]) / K[0, 0], (xy[:, 1] - K[1, 2]) / K[1, 1], np.ones(len(xy))]
    dirs = np.einsum("nij,nj->ni", Rc, rays)
    den = dirs @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (d - cc @ n) / den
    ok = np.isfinite(s) & (s > 0)
    return cc + np.where(ok, s, 1.0)[:, None] * dirs, ok


def plane_homography(K, cam2base_a, cam2base_b, plane: Plane) -> np.ndarray:
    """The homography from pixels of camera ``a`` to pixels of camera ``b`` induced by ``plane``.

    Parameters
    ----------
    K : (3, 3) ndarray
        Intrinsics of both views.
    cam2base_a, cam2base_b : (4, 4) ndarray
        Camera poses in the base frame (``ee2base @ cam2ee``).
    plane : Plane
        ``n . p = d`` in the base frame.

    Returns
    -------
    (3, 3) ndarray
        ``K (R_ab + t_ab n_a^T / d_a) K^-1`` with ``q_b = R_ab q_a + t_ab`` and the plane
        ``n_a . q_a = d_a`` in camera a's frame.
    """
    Ra, ca = cam2base_a[:3, :3], cam2base_a[:3, 3]
    Rb, cb = cam2base_b[:3, :3], cam2base_b[:3, 3]
    n = np.asarray(plane.normal)
    na, da = Ra.T @ n, plane.offset - n @ ca
    Rab, tab = Rb.T @ Ra, Rb.T @ (ca - cb)
    return K @ (Rab + np.outer(tab, na) / da) @ np.linalg.inv(K)


# --- step 2: multi-start on the pairwise transfer error ------------------------------------------------------


def _transfer_residuals(g, model: _Model, va, xa, vb, xb):
    _, _, n, d, K, Rc, cc = model.unpack(g)
    P, ok = _lift(K, Rc[va], cc[va], n, d, xa)
    px, front = _project(K, Rc[vb], cc[vb], P)
    r = px - xb
    r[~(ok & front)] = 100.0  # a ray that misses the plane: a large, constant residual
    return r.ravel()


def _fit_transfer(model: _Model, g0, pairs, max_nfev):
    va, xa, vb, xb = pairs
    lo, hi = model.bounds()
    g0 = _inside(g0, lo, hi)
    res = least_squares(_transfer_residuals, g0, args=(model, va, xa, vb, xb), loss="soft_l1", bounds=(lo, hi),
                        f_scale=F_SCALE_PX, x_scale="jac", max_nfev=max_nfev, method="trf")
    return res.x, float(res.cost)


def _multi_start(model: _Model, pairs, keep: int = 3):
    """Fit the globals from every start briefly, finish the best ``keep``; the best one wins."""
    Rz = [Rotation.from_euler("z", a, degrees=True).as_matrix() for a in START_ROLLS_DEG]
    fits = []
    for R in Rz:
        for tz in START_OFFSETS_MM:
            model.R0 = R
            cc = model.ee2base[:, :3, :3] @ np.array([0, 0, tz]) + model.ee2base[:, :3, 3]
            axis = (model.ee2base[:, :3, :3] @ R)[:, :, 2].mean(axis=0)
            model.n0 = -axis / np.linalg.norm(axis)
            for h in START_DISTANCES_MM:
                g0 = model.start(R, np.array([0, 0, tz]), float(model.n0 @ cc[0] - h))
                g, cost = _fit_transfer(model, g0, pairs, 40)
                fits.append((cost, R, model.n0.copy(), g))
    fits.sort(key=lambda f: f[0])
    best = None
    for cost, R, n0, g in fits[:keep]:
        model.R0, model.n0 = R, n0
        g, cost = _fit_transfer(model, g, pairs, 300)
        if best is None or cost < best[0]:
            best = (cost, R, n0, g)
    model.R0, model.n0 = best[1], best[2]
    return best[3], len(fits)


def _pairs_of(tracks, feats):
    """All (view a, pixel a, view b, pixel b) of the tracks' observation pairs."""
    va, xa, vb, xb = [], [], [], []
    for tr in tracks:
        for (a, ia), (b, ib) in itertools.combinations(tr.tolist(), 2):
            va.append(a)
            xa.append(feats[a].xy[ia])
            vb.append(b)
            xb.append(feats[b].xy[ib])
    return np.array(va), np.array(xa), np.array(vb), np.array(xb)


# --- step 4: bundle adjustment -------------------------------------------------------------------------------


def _observations(tracks, feats):
    ti = np.concatenate([np.full(len(t), k) for k, t in enumerate(tracks)])
    vi = np.concatenate([t[:, 0] for t in tracks])
    xy = np.concatenate([np.array([feats[v].xy[f] for v, f in t]) for t in tracks])
    return ti, vi, xy


def _ba_residuals(x, model: _Model, ti, vi, xy):
    k = model.n_globals
    _, _, n, d, K, Rc, cc = model.unpack(x[:k])
    e1, e2 = _plane_basis(n)
    uv = x[k:].reshape(-1, 2)[ti]
    P = d * n + uv[:, :1] * e1 + uv[:, 1:] * e2
    px, front = _project(K, Rc[vi], cc[vi], P)
    r = px - xy
    r[~front] = 100.0
    return r.ravel()


def _init_tracks(g, model: _Model, ti, vi, xy, n_tracks):
    _, _, n, d, K, Rc, cc = model.unpack(g)
    P, ok = _lift(K, Rc[vi], cc[vi], n, d, xy)
    e1, e2 = _plane_basis(n)
    uv = np.c_[P @ e1, P @ e2]
    w = ok.astype(float)
    s = np.zeros((n_tracks, 2))
    np.add.at(s, ti, uv * w[:, None])
    cnt = np.bincount(ti, w, minlength=n_tracks)
    return (s / np.maximum(cnt, 1)[:, None]).ravel()


def _bundle_adjust(model: _Model, g, ti, vi, xy, n_tracks, loss="soft_l1", f_scale=F_SCALE_PX):
    k = model.n_globals
    x0 = np.r_[g, _init_tracks(g, model, ti, vi, xy, n_tracks)]
    m = 2 * len(ti)
    A = lil_matrix((m, len(x0)), dtype=np.int8)
    rows = np.arange(m)
    A[:, :k] = 1
    A[rows, k + 2 * np.repeat(ti, 2)] = 1
    A[rows, k + 2 * np.repeat(ti, 2) + 1] = 1
    lo, hi = model.bounds(len(x0) - k)
    x0 = _inside(x0, lo, hi)
    res = least_squares(_ba_residuals, x0, args=(model, ti, vi, xy), jac_sparsity=A.tocsr(), loss=loss,
                        bounds=(lo, hi), f_scale=f_scale, x_scale="jac", method="trf", tr_solver="lsmr", max_nfev=100,
                        xtol=1e-10, ftol=1e-10)
    return res


def _global_covariance(jac, k, ti, n_tracks, sigma2):
    """``sigma^2 S^-1`` with S the Schur complement of the tracks' 2x2 blocks in ``J^T J``."""
    J = jac.tocsr()
    Jg = J[:, :k].toarray()
    rows = np.arange(J.shape[0])
    t = np.repeat(ti, 2)
    a = np.asarray(J[rows, k + 2 * t]).ravel()
    b = np.asarray(J[rows, k + 2 * t + 1]).ravel()
    V = np.zeros((n_tracks, 2, 2))
    np.add.at(V, (t, 0, 0), a * a)
    np.add.at(V, (t, 0, 1), a * b)
    np.add.at(V, (t, 1, 1), b * b)
    V[:, 1, 0] = V[:, 0, 1]
    W = np.zeros((n_tracks, k, 2))
    np.add.at(W, t, np.stack([Jg * a[:, None], Jg * b[:, None]], axis=2))
    Vinv = np.linalg.inv(V + 1e-12 * np.eye(2))
    S = Jg.T @ Jg - np.einsum("tki,tij,tlj->kl", W, Vinv, W)
    return sigma2 * np.linalg.pinv(S, rcond=1e-12)


def _refine_observations(images, masks, model: _Model, g, ti, vi, xy):
    """Each track's observations re-located by aligning its first view's patch (step 3b).

    Returns the observations (refined where the alignment succeeded) and how many were refined.
    """
    _, _, n, d, K, Rc, cc = model.unpack(g)
    plane = Plane(tuple(n), float(d))
    T = np.tile(np.eye(4), (len(Rc), 1, 1))
    T[:, :3, :3], T[:, :3, 3] = Rc, cc
    first = np.r_[True, ti[1:] != ti[:-1]]  # observations are grouped by track, first view first
    ref_row = np.flatnonzero(first)[np.cumsum(first) - 1]
    out, n_ok = xy.copy(), 0
    todo = ~first
    for a, b in {(int(vi[ref_row[i]]), int(vi[i])) for i in np.flatnonzero(todo)}:
        rows = np.flatnonzero(todo & (vi == b) & (vi[ref_row] == a))
        H = plane_homography(K, T[a], T[b], plane)
        out[rows], ok = align_patches(images[a], images[b], H, xy[ref_row[rows]], xy[rows],
                                      mask=None if masks is None else masks[b],
                                      ref_mask=None if masks is None else masks[a])
        n_ok += int(ok.sum())
    return out, n_ok


def self_calibrate(features: list, ee2base, camera: PinholeCamera, refine_intrinsics: bool = False,
                   shape=None, min_track_views: int = 2, max_start_pairs: int = 1500,
                   seed: int = 0, images=None, masks=None) -> SelfCalResult:
    """Estimate ``cam2ee``, the table plane and optionally the focal length and principal point.

    Parameters
    ----------
    features : list of Features
        Each view's features (:func:`~surgvision.geometry.matching.detect_features`).
    ee2base : sequence of (4, 4) ndarray
        The views' robot poses (MVVS Eq. 1's ``0T_EE``).
    camera : PinholeCamera
        Intrinsics, known or a guess (then ``refine_intrinsics``).
    refine_intrinsics : bool
        Also estimate a common scale of ``fx, fy`` and ``cx, cy``.
    shape : (H, W), optional
        Image size (default the camera's).
    min_track_views : int
        Shortest track kept.
    max_start_pairs : int
        Observation pairs drawn at random for the starts (step 2).
    seed : int
        Seed of that draw.
    images : list of (H, W) uint8 ndarray, optional
        The grey views the features come from: each track's observations are then re-located by
        aligning the patch of its first view under the plane homography (step 3b,
        :func:`~surgvision.geometry.matching.align_patches`), which removes the detector's
        view-dependent error (on board views it set the hand-eye depth off by up to 2.6 mm).
    masks : list of (H, W) bool ndarray, optional
        Valid pixels of ``images`` (patches touching others are left as detected).

    Returns
    -------
    SelfCalResult

    Raises
    ------
    InputError
        Degenerate poses (:func:`check_rotations`).
    CalibrationError
        Too few matches to calibrate from.
    """
    E = np.asarray(ee2base, float)
    check_rotations(list(E))
    V = len(features)
    shape = shape or (camera.height, camera.width)
    model = _Model(E, np.eye(3), np.array([0, 0, 1.0]), camera, refine_intrinsics)
    nfeat = [len(f.xy) for f in features]
    matches = {}
    for a, b in itertools.combinations(range(V), 2):
        m = match_pair(features[a], features[b])
        if len(m):
            matches[(a, b)] = m
    tracks = build_tracks(nfeat, matches, min_track_views)
    if len(tracks) < 20:
        raise CalibrationError(f"only {len(tracks)} feature tracks across {V} views: too little texture or "
                               "overlap to calibrate from the scene")
    pairs = _pairs_of(tracks, features)
    if len(pairs[0]) > max_start_pairs:  # the starts need the globals roughly: a sample of pairs will do
        pick = np.sort(np.random.default_rng(seed).choice(len(pairs[0]), max_start_pairs, replace=False))
        pairs = tuple(p[pick] for p in pairs)
    g, n_starts = _multi_start(model, pairs)
    first_pairs = len(matches)
    # step 3: guided matching with the estimate's plane homographies, in both directions of every pair
    for radius in (12.0, 6.0):
        _, _, n, d, K, Rc, cc = model.unpack(g)
        plane = Plane(tuple(n), float(d))
        T = np.tile(np.eye(4), (V, 1, 1))
        T[:, :3, :3], T[:, :3, 3] = Rc, cc
        matches = {}
        for a, b in itertools.combinations(range(V), 2):
            H = plane_homography(K, T[a], T[b], plane)
            m = guided_match(features[a], features[b], H, radius, shape=shape)
            if len(m) >= 8:
                matches[(a, b)] = m
        tracks = build_tracks(nfeat, matches, min_track_views)
        ti, vi, xy = _observations(tracks, features)
        res = _bundle_adjust(model, g, ti, vi, xy, len(tracks))
        g = res.x[:model.n_globals]
    # step 3b: observations re-located photometrically, with the homographies of the estimate so far
    n_refined = 0
    if images is not None:
        for _ in range(2):  # the second round with the homographies the first one sharpened
            xy_r, n_refined = _refine_observations(images, masks, model, g, ti, vi, xy)
            res = _bundle_adjust(model, g, ti, vi, xy_r, len(tracks))
            g = res.x[:model.n_globals]
        xy = xy_r
    # step 4: drop observations beyond 3 robust sigmas and refit, twice (each refit sharpens sigma)
    n_obs_all = len(ti)
    n_tracks = len(tracks)
    for _ in range(2):
        r = np.linalg.norm(res.fun.reshape(-1, 2), axis=1)
        sigma = 1.4826 * float(np.median(r))
        keep = r < max(3.0 * sigma, 1.0)
        kept_tracks = np.bincount(ti[keep], minlength=n_tracks) >= 2
        keep &= kept_tracks[ti]
        remap = np.cumsum(kept_tracks) - 1
        ti, vi, xy = remap[ti[keep]], vi[keep], xy[keep]
        n_tracks = int(kept_tracks.sum())
        res = _bundle_adjust(model, res.x[:model.n_globals], ti, vi, xy, n_tracks, f_scale=max(sigma, 0.5))
    k = model.n_globals
    g = res.x[:k]
    r = np.linalg.norm(res.fun.reshape(-1, 2), axis=1)
    per_track = np.sqrt(np.bincount(ti, r ** 2, minlength=n_tracks) / np.bincount(ti, minlength=n_tracks))
    dof = max(len(res.fun) - len(res.x), 1)
    cov = _global_covariance(res.jac, k, ti, n_tracks, float(np.sum(res.fun ** 2) / dof))
    R, t, n, d, K, _, _ = model.unpack(g)
    cam2ee = np.eye(4)
    cam2ee[:3, :3], cam2ee[:3, 3] = R, t
    plane = Plane(tuple(n), float(d))
    sd = np.sqrt(np.clip(np.diag(cov), 0, None))
    std = {"cam2ee_translation_mm": sd[3:6].tolist(), "cam2ee_rotation_deg": np.degrees(sd[:3]).tolist(),
           "plane_normal_deg": np.degrees(sd[6:8]).tolist(), "plane_offset_mm": float(sd[8])}
    cam = camera
    if refine_intrinsics:
        cam = PinholeCamera(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), camera.width,
                            camera.height)
        std.update({"fx": float(sd[9] * camera.fx), "fy": float(sd[9] * camera.fy), "cx": float(sd[10]),
                    "cy": float(sd[11])})
    stats = {"views": V, "pairs_matched_unguided": first_pairs, "pairs_matched_guided": len(matches),
             "tracks": n_tracks, "observations": int(len(ti)), "observations_matched": int(n_obs_all),
             "inlier_fraction": float(len(ti) / max(n_obs_all, 1)), "starts": n_starts,
             "observations_refined": n_refined,
             "robust_sigma_px": float(sigma), "rms_px": float(np.sqrt(np.mean(r ** 2))),
             "median_track_views": float(np.median(np.bincount(ti))), "ba_evaluations": int(res.nfev),
             "ba_status": int(res.status)}
    if max(std["cam2ee_translation_mm"]) > 50 or max(std["cam2ee_rotation_deg"]) > 5:
        logger.warning("self-calibration is poorly constrained (std %s mm, %s deg)",
                       np.round(std["cam2ee_translation_mm"], 1), np.round(std["cam2ee_rotation_deg"], 2))
    return SelfCalResult(cam2ee, plane, cam, std, float(np.median(per_track)), stats)

