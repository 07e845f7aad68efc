"""Viewpoint planning: the home pose and the random poses of the MVVS paper's Eq. 3.

``X = X0 + Ta u, Y = Y0 + 3 Ta u, Z = Z0 + 2 Ta u, A = A0 + 2 Oa u, B = B0 + Oa u, C = C0 + Oa u``
with ``u ~ U(-1, 1)``. The paper writes one symbol u; the authors' A0 poses show independent draws
per coordinate (view 2: u_X = 0.50, u_Y = 0.25, u_Z = 0.31), which we follow. Constants: X0 = 500 mm,
Y0 = 0, Z0 = 650 mm, Ta = 100 mm, A0 = -pi, B0 = 0, C0 = pi, Oa = pi/8.

Noticed, not changed: the 28 published A0 poses stay within |Y| <= 169 mm and |A - A0| <= 0.33 rad,
far inside Eq. 3's +-300 mm and +-0.79 rad (28 uniform draws would exceed 250 mm and 0.6 rad almost
surely), so the authors' robot probably sampled narrower ranges than printed. We follow the paper
as printed by default; :meth:`PoseSampler.like_a0` has the amplitudes the A0 poses show.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from surgvision.geometry.poses import matrix_from_xyzabc, wrap_angle


@dataclass(frozen=True)
class PoseSampler:
    """Eq. 3 of the paper, with its constants as defaults (mm, rad).

    ``X = X0 + Ta u, Y = Y0 + 3 Ta u, Z = Z0 + 2 Ta u, A = A0 + 2 Oa u, B = B0 + Oa u,
    C = C0 + Oa u`` (Eq. 3a, 3b), ``u ~ U(-1, 1)`` drawn independently per coordinate.

    Parameters
    ----------
    x0, y0, z0 : float
        Home position ``X0, Y0, Z0``, mm (paper: 500, 0, 650).
    a0, b0, c0 : float
        Home orientation ``A0, B0, C0``, rad (paper: -pi, 0, pi; the tool axis points down).
    ta : float
        Translation amplitude ``Ta``, mm (paper: 100).
    oa : float
        Orientation amplitude ``Oa``, rad (paper: pi/8).
    amplitudes : tuple of 6 float, optional
        The six half-ranges of ``X, Y, Z`` (mm) and ``A, B, C`` (rad) themselves, in place of
        ``(Ta, 3 Ta, 2 Ta, 2 Oa, Oa, Oa)``.
    """

    x0: float = 500.0
    y0: float = 0.0
    z0: float = 650.0
    a0: float = -np.pi
    b0: float = 0.0
    c0: float = np.pi
    ta: float = 100.0
    oa: float = np.pi / 8
    amplitudes: tuple | None = None

    @classmethod
    def like_a0(cls) -> "PoseSampler":
        """Eq. 3 with the amplitudes of the authors' 28 published A0 poses: for each coordinate the
        half-range of a uniform draw with the poses' standard deviation about the home pose
        (method of moments): X, Y, Z +-73, +-125, +-109 mm and A, B, C +-17.2, +-15.3, +-15.3
        degrees, against Eq. 3's +-100, +-300, +-200 mm and +-45, +-22.5, +-22.5 degrees. From A0's
        poses a view sees 14 of the 18 instruments of a rendered A0 layout (median), from Eq. 3's
        9; the published views show about 16 each.

        Returns
        -------
        PoseSampler
        """
        return cls(amplitudes=(73.0, 124.7, 109.3, 0.300, 0.268, 0.267))

    @property
    def scale(self) -> np.ndarray:
        """The six half-ranges of Eq. 3: ``(Ta, 3 Ta, 2 Ta, 2 Oa, Oa, Oa)`` or :attr:`amplitudes`."""
        if self.amplitudes is not None:
            return np.asarray(self.amplitudes, float)
        return np.array([self.ta, 3 * self.ta, 2 * self.ta, 2 * self.oa, self.oa, self.oa])

    @property
    def home(self) -> np.ndarray:
        """The home pose ``(X0, Y0, Z0, A0, B0, C0)``."""
        return np.array([self.x0, self.y0, self.z0, self.a0, self.b0, self.c0])

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``(n, 6)`` random poses by Eq. 3, angles wrapped into (-pi, pi].

        Parameters
        ----------
        n : int
            Number of poses.
        rng : numpy.random.Generator
            Source of the six independent ``u ~ U(-1, 1)`` per pose.

        Returns
        -------
        (n, 6) float ndarray
            ``(X, Y, Z, A, B, C)`` rows, mm and radians.
        """
        u = rng.uniform(-1.0, 1.0, size=(n, 6))
        p = self.home + u * self.scale
        p[:, 3:] = wrap_angle(p[:, 3:])
        return p

    def plan(self, n_views: int, seed: int) -> np.ndarray:
        """Home pose followed by ``n_views - 1`` Eq. 3 poses.

        The paper's capture routine: the home pose, from which all instruments are visible, then
        random poses facing the table (Sect. "Preparation and generation of the data").

        Parameters
        ----------
        n_views : int
            Total number of poses, at least 1 (the paper takes 15).
        seed : int
            Seed of :func:`numpy.random.default_rng`; a seed gives the same plan every time.

        Returns
        -------
        (n_views, 6) float ndarray
            ``(X, Y, Z, A, B, C)`` rows, mm and radians wrapped into ``(-pi, pi]``; row 0 is the home
            pose.
        """
        rng = np.random.default_rng(seed)
        home = self.home.copy()
        home[3:] = wrap_angle(home[3:])
        return np.vstack([home[None], self.sample(n_views - 1, rng)])


def plan_to_dict(poses: np.ndarray, sampler: PoseSampler, seed: int) -> dict:
    """JSON for a robot controller: each pose in mm/rad, in degrees, and as a 4x4 ``ee2base``.

    Parameters
    ----------
    poses : (N, 6) ndarray
        ``(X, Y, Z, A, B, C)`` rows, e.g. from :meth:`PoseSampler.plan`; row 0 is marked as home.
    sampler : PoseSampler
        The sampler's constants are recorded so the plan can be reproduced.
    seed : int
        The seed the plan was drawn with, recorded.

    Returns
    -------
    dict
        ``format`` ``surgvision.view_plan``, ``version`` 1, ``pose_convention``
        ``xyzabc_zyx_mm_rad``, ``seed``, ``sampler`` and ``views`` (each with ``index``, ``home``,
        ``xyz_mm``, ``abc_rad``, ``abc_deg`` and ``ee2base``), readable by
        :func:`~surgvision.geometry.handeye.read_poses`.
    """
    views = []
    for i, p in enumerate(poses):
        views.append({"index": i, "home": i == 0, "xyz_mm": [round(float(v), 6) for v in p[:3]],
                      "abc_rad": [round(float(v), 9) for v in p[3:]],
                      "abc_deg": [round(float(np.degrees(v)), 6) for v in p[3:]],
                      "ee2base": np.round(matrix_from_xyzabc(p), 9).tolist()})
    return {"format": "surgvision.view_plan", "version": 1, "pose_convention": "xyzabc_zyx_mm_rad",
            "seed": seed, "sampler": {**{k: float(getattr(sampler, k)) for k in
                                         ("x0", "y0", "z0", "a0", "b0", "c0", "ta", "oa")},
                                      **({"amplitudes": [float(v) for v in sampler.amplitudes]}
                                         if sampler.amplitudes is not None else {})},
            "views": views}
