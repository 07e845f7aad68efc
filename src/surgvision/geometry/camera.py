"""Pinhole camera and organized point clouds.

Pixel coordinates are ``(x, y)`` = (column, row), origin at the centre of the top-left pixel.
Camera frame: x right, y down, z forward along the optical axis (OpenCV), millimetres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from surgvision.errors import InputError
from surgvision.io.fields import check_keys, integer, mapping, number

#: points further than this from the camera (mm, 100 m) are not depth a real rig measures: invalid
MAX_RANGE_MM = 1e5
#: plausible focal lengths in pixels (a phone camera to a long telephoto on a large sensor)
FOCAL_RANGE_PX = (10.0, 100_000.0)
#: the largest image side accepted, pixels
MAX_SIDE_PX = 100_000
INTRINSICS_KEYS = ("fx", "fy", "cx", "cy", "width", "height")


@dataclass(frozen=True)
class PinholeCamera:
    """Pinhole intrinsics without distortion (the D435 colour stream is rectified).

    Attributes
    ----------
    fx, fy, cx, cy : float
        Focal lengths and principal point in pixels.
    width, height : int
        Image size in pixels.

    Raises
    ------
    InputError
        A focal length is not positive, an intrinsic is not finite, or the image size is not positive.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self):
        vals = [self.fx, self.fy, self.cx, self.cy]
        if not all(np.isfinite(v) for v in vals) or self.fx <= 0 or self.fy <= 0:
            raise InputError(f"invalid intrinsics fx={self.fx} fy={self.fy} cx={self.cx} cy={self.cy}",
                             field="intrinsics")
        if int(self.width) <= 0 or int(self.height) <= 0:
            raise InputError(f"invalid image size {self.width}x{self.height}", field="intrinsics")

    @property
    def K(self) -> np.ndarray:
        """The 3x3 intrinsic matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @classmethod
    def from_dict(cls, d: dict, source=None, field: str = "intrinsics") -> "PinholeCamera":
        """Build from ``{"fx", "fy", "cx", "cy", "width", "height"}``, validating each field.

        Parameters
        ----------
        d : dict
            Focal lengths and principal point in pixels; ``width`` and ``height`` whole numbers.
        source : str or Path, optional
            The file ``d`` came from, named in errors.
        field : str
            The field of ``source`` holding ``d``, named in errors.

        Returns
        -------
        PinholeCamera

        Raises
        ------
        InputError
            ``d`` is not an object, a key is missing, a value is not a number (booleans and strings
            are refused), ``width`` or ``height`` is not an integer in ``[1, 100000]``, ``fx`` or
            ``fy`` is outside ``[10, 100000]`` px, ``cx`` outside ``[-width, 2 width]`` or ``cy``
            outside ``[-height, 2 height]``. An unknown key is warned about (refused under
            ``--strict``).
        """
        mapping(d, source, field, "an object with fx, fy, cx, cy, width, height")
        check_keys(d, INTRINSICS_KEYS, source, field)
        for key in INTRINSICS_KEYS:
            if key not in d:
                raise InputError("missing", source, f"{field}.{key}")
        vals = {k: integer(d[k], source, f"{field}.{k}", 1, MAX_SIDE_PX, integral_float=True)
                for k in ("width", "height")}
        for key in ("fx", "fy"):
            vals[key] = number(d[key], source, f"{field}.{key}", *FOCAL_RANGE_PX)
        # the principal point lies on the image or near it (within one image size of its edges)
        vals["cx"] = number(d["cx"], source, f"{field}.cx", -vals["width"], 2 * vals["width"])
        vals["cy"] = number(d["cy"], source, f"{field}.cy", -vals["height"], 2 * vals["height"])
        return cls(**vals)

    def to_dict(self) -> dict:
        """The JSON description read by :meth:`from_dict`.

        Returns
        -------
        dict
            ``{"fx", "fy", "cx", "cy", "width", "height"}``.
        """
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy,
                "width": self.width, "height": self.height}

    def project(self, points_cam) -> np.ndarray:
        """Project ``(..., 3)`` camera-frame points to ``(..., 2)`` pixels (z must be > 0).

        Parameters
        ----------
        points_cam : (..., 3) array_like
            Points in the camera frame (mm). ``z`` is not checked: ``z = 0`` gives inf or NaN and
            ``z < 0`` a mirrored pixel.

        Returns
        -------
        (..., 2) float ndarray
            Pixel ``(x, y)``: ``x = fx X / Z + cx``, ``y = fy Y / Z + cy``.
        """
        p = np.asarray(points_cam, dtype=float)
        z = p[..., 2]
        return np.stack([self.fx * p[..., 0] / z + self.cx, self.fy * p[..., 1] / z + self.cy], axis=-1)

    def rays(self, pixels) -> np.ndarray:
        """Unit-depth rays ``(x', y', 1)`` through ``(..., 2)`` pixels, camera frame.

        Parameters
        ----------
        pixels : (..., 2) array_like
            Pixel ``(x, y)``.

        Returns
        -------
        (..., 3) float ndarray
            ``((x - cx) / fx, (y - cy) / fy, 1)``: the camera-frame point at depth 1 mm on each
            pixel's ray (not unit length); the inverse of :meth:`project`.
        """
        px = np.asarray(pixels, dtype=float)
        return np.stack([(px[..., 0] - self.cx) / self.fx, (px[..., 1] - self.cy) / self.fy,
                         np.ones(px.shape[:-1])], axis=-1)

    def cloud_from_depth(self, depth_mm) -> np.ndarray:
        """Organized ``H x W x 3`` cloud (camera frame, mm) from a depth image; 0 stays invalid (NaN).

        Parameters
        ----------
        depth_mm : (H, W) array_like
            Depth along the optical axis (z) in mm, already scaled by the capture's
            ``depth_scale_mm``; ``(H, W)`` must be the camera's image size.

        Returns
        -------
        (H, W, 3) float32 ndarray
            Camera-frame point of every pixel; all three coordinates are NaN where the depth is not
            positive (0, negative or NaN).

        Raises
        ------
        InputError
            The depth image's shape differs from the camera's image size.
        """
        d = np.asarray(depth_mm, dtype=np.float32)
        if d.shape != (self.height, self.width):
            raise InputError(f"depth shape {d.shape} differs from the image {self.height}x{self.width}",
                             field="depth")
        u, v = np.meshgrid(np.arange(self.width, dtype=np.float32), np.arange(self.height, dtype=np.float32))
        z = np.where(d > 0, d, np.nan).astype(np.float32)
        return np.stack([(u - self.cx) / self.fx * z, (v - self.cy) / self.fy * z, z], axis=-1)


def check_cloud(cloud, camera: PinholeCamera, source=None, field: str = "xyz") -> np.ndarray:
    """Validate an organized point cloud ``H x W x 3`` of the camera's image size.

    NaN, inf and points at z <= 0 are allowed (they are invalid depth and are looked around, see
    :func:`lookup_points`); a shape that differs from the image is an error.

    Parameters
    ----------
    cloud : (H, W, 3) array_like
        Camera-frame points (mm), one per pixel.
    camera : PinholeCamera
        The camera whose image the cloud belongs to.
    source : str or Path, optional
        The file the cloud came from, named in errors.
    field : str
        The field or array name of the cloud in ``source``, named in errors.

    Returns
    -------
    (H, W, 3) float ndarray
        ``cloud`` itself when it is floating point, else a float32 copy.

    Raises
    ------
    InputError
        ``cloud`` is not an array of numbers, is not ``H x W x 3``, or its ``(H, W)`` differs from
        the camera's image size.
    """
    c = np.asarray(cloud)
    if c.dtype.kind not in "iuf":  # strings, objects, booleans, complex numbers: not coordinates
        raise InputError(f"expected a point cloud of numbers, got an array of dtype {c.dtype}", source, field)
    if c.ndim != 3 or c.shape[2] != 3:
        raise InputError(f"expected an organized H x W x 3 point cloud, got shape {c.shape}", source, field)
    if c.shape[:2] != (camera.height, camera.width):
        raise InputError(f"point cloud is {c.shape[1]}x{c.shape[0]} but the image is "
                         f"{camera.width}x{camera.height}", source, field)
    if not np.issubdtype(c.dtype, np.floating):
        c = c.astype(np.float32)
    return c


def valid_depth(cloud) -> np.ndarray:
    """Boolean ``H x W`` mask of usable points: all finite, z > 0 and within :data:`MAX_RANGE_MM`.

    Parameters
    ----------
    cloud : (H, W, 3) array_like
        Organized camera-frame cloud (mm).

    Returns
    -------
    (H, W) bool ndarray
        True where all three coordinates are finite, ``z > 0`` and no coordinate exceeds 100 m in
        magnitude (such points are not depth a real rig measures, and lifting them would overflow).
    """
    c = np.asarray(cloud)
    x, y, z = c[..., 0], c[..., 1], c[..., 2]
    # channel by channel: np.all over an axis of 3 took 6.8 ms of a 640 x 480 view, this 0.9 ms
    with np.errstate(invalid="ignore"):  # NaN compares False: invalid, as meant
        ok = np.abs(x) <= MAX_RANGE_MM
        ok &= np.abs(y) <= MAX_RANGE_MM
        ok &= z > 0
        ok &= z <= MAX_RANGE_MM
        return ok


def lookup_points(cloud, valid, pixels, radius: int = 4):
    """Look up camera-frame points at pixels of an organized cloud.

    Where the depth at the (rounded) pixel is invalid, the nearest valid point within ``radius``
    pixels (Chebyshev window, Euclidean nearest) is taken instead; outside the image or without a
    valid neighbour the point is NaN and the caller falls back (e.g. to the table plane).

    Parameters
    ----------
    cloud : (H, W, 3) ndarray
        Organized camera-frame cloud (mm).
    valid : (H, W) bool ndarray
        From :func:`valid_depth`.
    pixels : (N, 2) array_like
        ``(x, y)`` pixel coordinates; they are rounded to the nearest pixel. NaN or infinite
        pixels count as outside the image.
    radius : int
        Half-width in pixels of the square searched for a valid neighbour.

    Returns
    -------
    points : (N, 3) ndarray
        NaN rows where no valid point was found.
    how : (N,) ndarray of str
        ``"cloud"``, ``"neighbour"`` or ``"none"``.
    """
    H, W = valid.shape
    px = np.asarray(pixels, dtype=float).reshape(-1, 2)
    # a NaN or far-away pixel is outside the image: cast it to a sentinel before the integer cast
    px = np.where(np.all(np.abs(px) < 1e9, axis=1, keepdims=True), np.rint(px), -1.0).astype(int)
    out = np.full((len(px), 3), np.nan)
    how = np.full(len(px), "none", dtype=object)
    offs = [(dx, dy) for dy in range(-radius, radius + 1) for dx in range(-radius, radius + 1)]
    offs.sort(key=lambda o: o[0] ** 2 + o[1] ** 2)
    for i, (x, y) in enumerate(px):
        if not (0 <= x < W and 0 <= y < H):
            continue
        if valid[y, x]:
            out[i] = cloud[y, x]
            how[i] = "cloud"
            continue
        for dx, dy in offs[1:]:
            xx, yy = x + dx, y + dy
            if 0 <= xx < W and 0 <= yy < H and valid[yy, xx]:
                out[i] = cloud[yy, xx]
                how[i] = "neighbour"
                break
    return out, how
