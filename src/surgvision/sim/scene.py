"""A simulated scrub-nurse table: 18 instruments on a cloth, an eye-in-hand D435-like camera.

Instruments are flat footprints on the table plane: a tapered outline (rings or handle at one end,
a narrow working end at the other), 100-180 mm long and 5-70 mm wide, like the wisdom-teeth set of
the MVVS paper (Fig. 2b). They are placed at random positions and orientations without overlap on
the part of the cloth that the home view sees whole, as the paper's home pose sees every instrument.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import shapely

from surgvision.errors import InputError
from surgvision.geometry.camera import PinholeCamera
from surgvision.geometry.plane import Plane
from surgvision.geometry.poses import invert, matrix_from_xyzabc, transform_points

CLASSES = [f"C{i:02d}" for i in range(18)]

# (length mm, max width mm, width at the working end as a fraction, handle fraction of length)
INSTRUMENTS = [
    (165, 62, 0.15, 0.40),  # C00 retractor with ring
    (150, 40, 0.20, 0.35),  # C01 needle holder
    (145, 38, 0.18, 0.35),  # C02 mosquito forceps (look-alike of C01)
    (120, 10, 0.50, 0.60),  # C03 dissecting forceps
    (125, 11, 0.45, 0.60),  # C04 tissue forceps (look-alike of C03)
    (175, 12, 0.30, 0.50),  # C05 elevator
    (170, 11, 0.35, 0.50),  # C06 elevator (look-alike of C05)
    (160, 8, 0.40, 0.55),   # C07 probe
    (150, 6, 0.60, 0.50),   # C08 mirror handle
    (130, 70, 0.12, 0.45),  # C09 bone rongeur
    (140, 36, 0.20, 0.35),  # C10 scissors
    (135, 34, 0.20, 0.35),  # C11 scissors (look-alike of C10)
    (155, 14, 0.25, 0.55),  # C12 scalpel handle
    (110, 22, 0.35, 0.55),  # C13 curette
    (180, 55, 0.15, 0.40),  # C14 retractor (look-alike of C00)
    (130, 9, 0.40, 0.55),   # C15 periosteal
    (115, 25, 0.30, 0.50),  # C16 luxator (look-alike of C13)
    (100, 5, 0.80, 0.50),   # C17 fine probe
]

# look-alike partner of each class (the confusions of the detector models, Fig. 1a)
LOOKALIKE = {0: 14, 14: 0, 1: 2, 2: 1, 3: 4, 4: 3, 5: 6, 6: 5, 10: 11, 11: 10, 13: 16, 16: 13,
             7: 15, 15: 7, 8: 17, 17: 8, 9: 1, 12: 5}


def footprint(k: int) -> np.ndarray:
    """Outline of instrument class ``k`` in its own frame (mm), long axis along x, centred."""
    L, W, tip, handle = INSTRUMENTS[k]
    xh = -L / 2 + handle * L
    pts = [(-L / 2, -W / 2), (xh, -W / 2), (L / 2, -tip * W / 2), (L / 2, tip * W / 2), (xh, W / 2), (-L / 2, W / 2)]
    return np.array(pts, dtype=float)


@dataclass
class Rig:
    """Camera, hand-eye and table of the simulated robotic scrub nurse."""

    camera: PinholeCamera
    cam2ee: np.ndarray
    plane: Plane

    @classmethod
    def default(cls) -> "Rig":
        """A D435 colour stream (640x480, fx = fy = 614, cx = 317, cy = 249) and a robot whose
        reported pose is a tool-centre point (TCP) 450 mm in front of the camera, 60 mm off its
        axis, with the camera rotated 90 degrees about the axis and tilted 1.5 degrees.

        Why a TCP ahead of the camera: the authors' A0 views, sampled by Eq. 3 with tilts up to
        about 25 degrees, still see nearly the whole arrangement (a 21-degree tilt shifts view 18 by
        about a quarter image), so the pivot of the sampled rotations lies a few hundred mm in front
        of the camera, as with a TCP set at the camera's working point. The table lies 750 mm below
        the camera at the home pose (Z0 = 650 mm), at z = 350 mm in the base frame; the home view
        covers about 780 x 590 mm of it, the instruments lie on a 580 x 430 mm cloth in the middle.
        """
        cam = PinholeCamera(614.0, 614.0, 317.0, 249.0, 640, 480)
        cam2ee = matrix_from_xyzabc([-60.0, 8.0, -450.0, np.pi / 2, np.radians(1.5), np.radians(-1.0)])
        return cls(cam, cam2ee, Plane.horizontal(350.0))

    @classmethod
    def a0(cls) -> "Rig":
        """The authors' A0 rig as its own views calibrate it: intrinsics, hand-eye and table plane
        estimated from the 14 published views by :func:`surgvision.mapping.selfcal.self_calibrate`
        (``surgvision table selfcal DATA/rsn-mvvs-A0 --intrinsics-guess 583,583,317,249
        --refine-intrinsics``: residual 0.8 px, fx 615.0 +- 0.7 px, hand-eye translation
        +- 0.4/0.3/0.7 mm, plane offset +- 0.9 mm), rounded to 0.1 mm and 0.01 degree.

        The camera sits 38 mm ahead of the reported pose and 91 mm off its axis, looking 6.5 degrees
        off it: at the home pose (Eq. 3's X0, Y0, Z0, A0, B0, C0) it is 640 mm above the table and
        sees about 705 x 520 mm of it (0.96 px/mm); the published views see the table from
        495-800 mm, tilted by 2-21 degrees, with a share of the set cut by the frame.
        """
        cam = PinholeCamera(615.0, 615.0, 329.9, 240.9, 640, 480)
        cam2ee = matrix_from_xyzabc([-84.9, 33.5, 38.4, np.radians(-90.86), np.radians(-0.17), np.radians(-6.48)])
        return cls(cam, cam2ee, Plane((-0.0127, -0.0042, 0.9999), -35.4))

    def cam2base(self, ee2base) -> np.ndarray:
        return np.asarray(ee2base) @ self.cam2ee

    def project_table(self, ee2base, uv) -> tuple[np.ndarray, np.ndarray]:
        """Pixels of table points ``uv`` (plane 2D) and whether each is in front of the camera."""
        base2cam = invert(self.cam2base(ee2base))
        pc = transform_points(base2cam, self.plane.to_3d(uv))
        front = pc[..., 2] > 1.0
        return self.camera.project(np.where(front[..., None], pc, np.nan)), front

    def view_footprint(self, ee2base) -> np.ndarray:
        """The image rectangle as seen on the table: ``(4, 2)`` plane coordinates (NaN if a corner
        looks above the horizon)."""
        c = self.camera
        px = np.array([[-0.5, -0.5], [c.width - 0.5, -0.5], [c.width - 0.5, c.height - 0.5], [-0.5, c.height - 0.5]])
        T = self.cam2base(ee2base)
        rays = c.rays(px) @ T[:3, :3].T
        return self.plane.to_2d(self.plane.intersect_rays(T[:3, 3], rays))


@dataclass
class Arrangement:
    """Instruments on the table: class, centre (plane 2D, mm) and orientation (rad) of each."""

    classes: np.ndarray
    centres: np.ndarray
    angles: np.ndarray

    def polygon(self, i: int) -> np.ndarray:
        """Footprint of instrument ``i`` on the table plane (plane 2D, mm)."""
        c, s = np.cos(self.angles[i]), np.sin(self.angles[i])
        R = np.array([[c, -s], [s, c]])
        return footprint(int(self.classes[i])) @ R.T + self.centres[i]

    def partial_polygon(self, i: int, frac: float) -> np.ndarray:
        """The part of instrument ``i`` from its handle end to ``frac`` of its length (plane 2D)."""
        k = int(self.classes[i])
        L, W = INSTRUMENTS[k][:2]
        part = shapely.Polygon(footprint(k)).intersection(shapely.box(-L / 2, -W, -L / 2 + frac * L, W))
        local = np.asarray(part.exterior.coords)[:-1]
        c, s = np.cos(self.angles[i]), np.sin(self.angles[i])
        return local @ np.array([[c, -s], [s, c]]).T + self.centres[i]

    def rectangle(self, i: int) -> np.ndarray:
        """The minimal-area rectangle of instrument ``i``'s footprint: the ideal polygon."""
        return cv2.boxPoints(cv2.minAreaRect(self.polygon(i).astype(np.float32))).astype(float)

    def __len__(self) -> int:
        return len(self.classes)


CLOTH_MM = (580.0, 430.0)


def random_arrangement(rig: Rig, home_ee2base, rng: np.random.Generator, n: int = 18,
                       margin_mm: float = 15.0, gap_mm: float = 8.0, max_tries: int = 20000) -> Arrangement:
    """Place ``n`` instruments (classes 0..n-1) without overlap on the cloth (``CLOTH_MM``, centred
    in the home view) and inside the home view's table area."""
    view = rig.view_footprint(home_ee2base)
    cx, cy = view.mean(axis=0)
    w, h = CLOTH_MM
    region = shapely.Polygon(view).buffer(-margin_mm).intersection(
        shapely.box(cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2))
    minx, miny, maxx, maxy = region.bounds
    order = np.argsort([-INSTRUMENTS[k][0] * INSTRUMENTS[k][1] for k in range(n)], kind="stable")
    placed, centres, angles = [], np.zeros((n, 2)), np.zeros(n)
    for k in order:
        for _ in range(max_tries):
            c = rng.uniform([minx, miny], [maxx, maxy])
            a = rng.uniform(-np.pi, np.pi)
            R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
            poly = shapely.Polygon(footprint(k) @ R.T + c)
            if region.contains(poly) and all(poly.distance(p) > gap_mm for p in placed):
                placed.append(poly)
                centres[k], angles[k] = c, a
                break
        else:
            raise InputError(f"could not place {n} instruments without overlap; enlarge the table or place fewer",
                             field="instruments")
    return Arrangement(np.arange(n), centres, angles)
