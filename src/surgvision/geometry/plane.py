"""The table plane: fitting (RANSAC), ray intersection and the plane's 2D frame.

Location maps live in the plane's 2D frame: its origin is the base origin projected onto the
plane and its axes are the base x and y axes projected onto the plane (orthonormalised). For the
usual horizontal table this is simply the base frame's (x, y) in mm.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from surgvision.errors import InputError
from surgvision.io.fields import check_keys, mapping, number, numbers

#: the farthest a table may be from the robot base, mm (100 m): larger offsets are mistakes
MAX_OFFSET_MM = 1e5


@dataclass(frozen=True)
class Plane:
    """A plane ``n . p = d`` in the robot base frame (mm), with a unit normal pointing up (+z).

    The normal given is normalised and, if it points down, flipped together with the offset, so
    equal planes compare equal. The table plane is what the MVVS location maps are drawn in (the
    paper's "common plane", Sect. "Projection onto a common plane").

    Parameters
    ----------
    normal : (3,) sequence of float
        Plane normal in the base frame, of any non-zero length; the plane must not be vertical
        (``|nz|`` at least 1e-3 of the normal's length).
    offset : float
        ``d`` in ``n . p = d``, mm, for the normal as given.

    Attributes
    ----------
    normal : tuple of 3 float
        Unit normal with ``nz > 0``.
    offset : float
        Signed distance of the plane from the base origin along ``normal``, mm.

    Raises
    ------
    InputError
        The normal is not 3 finite values or has zero length, the offset is not finite, or the
        plane is vertical in the base frame.
    """

    normal: tuple[float, float, float]
    offset: float

    def __post_init__(self):
        n = np.asarray(self.normal, dtype=float)
        if n.shape != (3,) or not np.all(np.isfinite(n)) or not np.isfinite(self.offset):
            raise InputError(f"invalid plane normal={self.normal} offset={self.offset}", field="table_plane")
        norm = np.linalg.norm(n)
        if norm < 1e-9:
            raise InputError("plane normal has zero length", field="table_plane.normal")
        if abs(n[2]) / norm < 1e-3:
            raise InputError("plane is vertical in the base frame; a table must not be", field="table_plane.normal")
        sign = 1.0 if n[2] > 0 else -1.0
        object.__setattr__(self, "normal", tuple(float(v) for v in sign * n / norm))
        object.__setattr__(self, "offset", float(sign * self.offset / norm))

    @classmethod
    def horizontal(cls, z: float) -> "Plane":
        """The plane ``z = const`` of the base frame.

        Parameters
        ----------
        z : float
            Height of the table in the base frame, mm.

        Returns
        -------
        Plane
            Normal ``(0, 0, 1)``, offset ``z``.
        """
        return cls((0.0, 0.0, 1.0), float(z))

    @classmethod
    def from_dict(cls, d, source=None, field="table_plane") -> "Plane":
        """Build a plane from ``{"normal": [nx, ny, nz], "offset": d}`` (``n . p = d``, mm).

        Parameters
        ----------
        d : dict
            The JSON description, e.g. a capture's or location map's ``table_plane``.
        source : str or Path, optional
            The file ``d`` came from, named in errors.
        field : str
            The field of ``source`` holding ``d``, named in errors.

        Returns
        -------
        Plane
            Normalised, normal pointing up.

        Raises
        ------
        InputError
            A key is missing, a value is not a number (strings such as ``"350"`` and booleans are
            refused, not converted), the normal is not 3 numbers within ``±1e6``, the offset is
            outside ``±1e5`` mm (100 m), or the plane is invalid (see :class:`Plane`). An unknown
            key is warned about (refused under ``--strict``).
        """
        mapping(d, source, field, "an object {\"normal\": [nx, ny, nz], \"offset\": d} (n . p = d, mm)")
        check_keys(d, ("normal", "offset"), source, field)
        for key in ("normal", "offset"):
            if key not in d:
                raise InputError("missing", source, f"{field}.{key}")
        n = numbers(d["normal"], 3, source, f"{field}.normal", -1e6, 1e6)
        off = number(d["offset"], source, f"{field}.offset", -MAX_OFFSET_MM, MAX_OFFSET_MM)
        try:
            return cls(tuple(n), off)
        except InputError as e:
            raise InputError(e.reason, source, field) from None

    def to_dict(self) -> dict:
        """The JSON description read by :meth:`from_dict`.

        Returns
        -------
        dict
            ``{"normal": [nx, ny, nz], "offset": d}`` with the unit, upward normal.
        """
        return {"normal": list(self.normal), "offset": self.offset}

    # cached: every corner of every view lifted onto the table is projected through them
    @cached_property
    def basis(self) -> np.ndarray:
        """``(3, 3)`` rows: in-plane axes e1, e2 and the normal (read-only)."""
        b = _basis(np.asarray(self.normal))
        b.flags.writeable = False
        return b

    @cached_property
    def origin(self) -> np.ndarray:
        """The base origin projected onto the plane (read-only)."""
        o = np.asarray(self.normal) * self.offset
        o.flags.writeable = False
        return o

    def to_2d(self, points) -> np.ndarray:
        """Orthogonal projection of ``(..., 3)`` base-frame points into plane coordinates ``(..., 2)``.

        Parameters
        ----------
        points : (..., 3) array_like
            Base-frame points, mm.

        Returns
        -------
        (..., 2) float ndarray
            Coordinates along the in-plane axes e1, e2 (:attr:`basis`) from :attr:`origin`, mm; for a
            horizontal table these are base ``(x, y)``.
        """
        return (np.asarray(points, dtype=float) - self.origin) @ self.basis[:2].T

    def to_3d(self, uv) -> np.ndarray:
        """Plane coordinates ``(..., 2)`` back to base-frame points on the plane.

        Parameters
        ----------
        uv : (..., 2) array_like
            Plane coordinates, mm (as from :meth:`to_2d`).

        Returns
        -------
        (..., 3) float ndarray
            Base-frame points on the plane, mm.
        """
        b = self.basis
        return self.origin + np.asarray(uv, dtype=float) @ b[:2]

    def distance(self, points) -> np.ndarray:
        """Signed distance of base-frame points from the plane (positive above).

        Parameters
        ----------
        points : (..., 3) array_like
            Base-frame points, mm.

        Returns
        -------
        (...) float ndarray
            ``n . p - d``, mm.
        """
        return np.asarray(points, dtype=float) @ np.asarray(self.normal) - self.offset

    def intersect_rays(self, origin, directions) -> np.ndarray:
        """Intersect rays ``origin + t d`` (base frame) with the plane; NaN where t <= 0 or parallel.

        Used to lift a pixel without valid depth onto the table: the ray through the pixel, taken
        to the base frame by Eq. 1 of the MVVS paper, meets the table plane.

        Parameters
        ----------
        origin : (3,) or (..., 3) array_like
            Ray origin(s) in the base frame, mm (e.g. the camera centre).
        directions : (..., 3) array_like
            Ray directions in the base frame; need not be unit length.

        Returns
        -------
        (..., 3) float ndarray
            Intersection points, mm; rows are NaN where the ray is parallel to the plane or meets
            it behind the origin (``t <= 0``).
        """
        n = np.asarray(self.normal)
        d = np.asarray(directions, dtype=float)
        o = np.asarray(origin, dtype=float)
        denom = d @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (self.offset - o @ n) / denom
        ok = np.isfinite(t) & (t > 0) & (np.abs(denom) > 1e-12)
        out = o + t[..., None] * d
        out[~ok] = np.nan
        return out


def _basis(n: np.ndarray) -> np.ndarray:
    """Rows e1, e2, n: e1 the base x axis projected onto the plane (y where x is the normal)."""
    e1 = np.array([1.0, 0.0, 0.0]) - n[0] * n
    if np.linalg.norm(e1) < 1e-6:
        e1 = np.array([0.0, 1.0, 0.0]) - n[1] * n
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(n, e1), n])


def fit_plane_ransac(points, threshold: float = 3.0, iterations: int = 200, seed: int = 0,
                     min_inliers: int = 100) -> tuple[Plane, np.ndarray]:
    """Fit a plane to base-frame points by RANSAC and a least-squares refit on the inliers.

    Parameters
    ----------
    points : (N, 3) array_like
        Base-frame points in mm; non-finite rows are ignored.
    threshold : float
        Inlier distance in mm.
    iterations : int
        Number of random 3-point hypotheses.
    seed : int
        Seed of the hypothesis sampler.
    min_inliers : int
        Fewer inliers than this is an error.

    Returns
    -------
    plane : Plane
        The least-squares plane of the best hypothesis' inliers, normal pointing up.
    inliers : (N,) bool ndarray
        Points within ``threshold`` of ``plane`` (False for non-finite rows).

    Raises
    ------
    InputError
        Fewer than ``min_inliers`` finite points, no non-degenerate hypothesis, fewer than
        ``min_inliers`` inliers, or a fitted plane that is vertical in the base frame.

    References
    ----------
    .. [1] M. A. Fischler and R. C. Bolles, "Random sample consensus", Commun. ACM 24(6), 1981.
           https://doi.org/10.1145/358669.358692
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    ok = np.all(np.isfinite(pts), axis=1)
    P = pts[ok]
    if len(P) < max(3, min_inliers):
        raise InputError(f"only {len(P)} valid points to fit the table plane (need {min_inliers})",
                         field="table_plane")
    rng = np.random.default_rng(seed)
    best, best_count = None, -1
    for _ in range(iterations):
        a, b, c = P[rng.choice(len(P), 3, replace=False)]
        n = np.cross(b - a, c - a)
        norm = np.linalg.norm(n)
        if norm < 1e-9:
            continue
        n /= norm
        count = int(np.count_nonzero(np.abs(P @ n - n @ a) < threshold))
        if count > best_count:
            best, best_count = (n, n @ a), count
    if best is None:
        raise InputError("degenerate point set: no plane hypothesis", field="table_plane")
    n, d = best
    inl = np.abs(P @ n - d) < threshold
    if inl.sum() < min_inliers:
        raise InputError(f"table plane has only {int(inl.sum())} inliers", field="table_plane")
    Q = P[inl]
    centroid = Q.mean(axis=0)
    _, _, vt = np.linalg.svd(Q - centroid, full_matrices=False)
    n = vt[2]
    plane = Plane(tuple(n), float(n @ centroid))
    mask = np.zeros(len(pts), dtype=bool)
    mask[np.flatnonzero(ok)] = np.abs(plane.distance(P)) < threshold
    return plane, mask
