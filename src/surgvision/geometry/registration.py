"""Bringing a recorded camera into the capture's model: lens undistortion and depth-to-colour alignment.

A capture has pinhole intrinsics without distortion and one depth image per colour image, pixel for
pixel (MVVS paper, section "Preparation and generation of the data": an organized point cloud per
view, lifted by Eq. 1). Recorded streams need not be so: a colour camera may report lens distortion,
and a RealSense depth stream is recorded in the depth imager's own frame and resolution. These
functions resample them: :func:`undistort_maps` / :func:`remap` keep the intrinsics ``K`` and remove
the distortion; :func:`align_depth` reprojects every depth pixel into the colour camera (the
RealSense SDK's ``align`` to colour does the same), keeping the nearest surface where several land.
"""

from __future__ import annotations

import cv2
import numpy as np

from surgvision.errors import InputError

# distortion models of ROS (image_geometry) and of the RealSense SDK, by what OpenCV computes for them
PINHOLE_MODELS = ("plumb_bob", "rational_polynomial", "Brown Conrady")
FISHEYE_MODELS = ("equidistant", "Kannala Brandt4")


def has_distortion(D) -> bool:
    """Whether distortion coefficients do anything (any non-zero).

    Parameters
    ----------
    D : array_like
        Coefficients, any length (none: no distortion).

    Returns
    -------
    bool
    """
    D = np.asarray(D, dtype=float).ravel()
    return bool(D.size and np.any(np.abs(D) > 1e-12))


def undistort_maps(K, D, model: str, size: tuple, source=None, field: str = "distortion_model"):
    """Pixel maps that undistort an image onto the pinhole camera with the same ``K``.

    Parameters
    ----------
    K : (3, 3) array_like
        Intrinsics of the distorted image; the undistorted image keeps them.
    D : array_like
        Coefficients: ``k1, k2, p1, p2[, k3[, k4, k5, k6]]`` for ``plumb_bob``,
        ``rational_polynomial`` and RealSense's ``Brown Conrady`` (OpenCV's model);
        ``k1..k4`` for ``equidistant`` and ``Kannala Brandt4`` (OpenCV's fisheye).
    model : str
        The distortion model's name.
    size : (W, H)
        Image size.
    source : str or Path, optional
        Named in errors.
    field : str
        Named in errors.

    Returns
    -------
    (map_x, map_y) : two (H, W) float32 ndarrays
        For :func:`remap`: the distorted-image position of each undistorted pixel.

    Raises
    ------
    InputError
        A model this function does not know (e.g. RealSense's ``Inverse Brown Conrady``) with
        non-zero coefficients, or the wrong number of coefficients.
    """
    K = np.asarray(K, dtype=np.float64)
    D = np.asarray(D, dtype=np.float64).ravel()
    if model in PINHOLE_MODELS:
        if D.size not in (4, 5, 8, 12, 14):
            raise InputError(f"{model} needs 4, 5, 8, 12 or 14 coefficients, got {D.size}", source, field)
        return cv2.initUndistortRectifyMap(K, D, None, K, tuple(size), cv2.CV_32FC1)
    if model in FISHEYE_MODELS:
        if D.size < 4 or np.any(np.abs(D[4:]) > 1e-12):
            raise InputError(f"{model} needs 4 coefficients, got {D.size}", source, field)
        return cv2.fisheye.initUndistortRectifyMap(K, D[:4], np.eye(3), K, tuple(size), cv2.CV_32FC1)
    raise InputError(f"distortion model {model!r} with non-zero coefficients is not supported (known: "
                     f"{', '.join(PINHOLE_MODELS + FISHEYE_MODELS)}); record rectified images", source, field)


def remap(image: np.ndarray, maps, nearest: bool = False) -> np.ndarray:
    """Resample an image through :func:`undistort_maps`' maps; outside the source it is 0.

    Parameters
    ----------
    image : (H, W[, C]) ndarray
        Colour (bilinear) or depth (``nearest=True``: no value is invented between surfaces).
    maps : (map_x, map_y)
        From :func:`undistort_maps`.
    nearest : bool
        Nearest-neighbour instead of bilinear interpolation.

    Returns
    -------
    ndarray
        Same shape and dtype as ``image``.
    """
    interp = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
    return cv2.remap(image, maps[0], maps[1], interp, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def align_depth(depth_mm, K_depth, depth2color, K_color, color_size) -> np.ndarray:
    """Reproject a depth image into the colour camera: depth aligned to colour, pixel for pixel.

    Each valid depth pixel is lifted to a point (``z K_depth^-1 [u, v, 1]``), moved into the colour
    camera by ``depth2color`` and projected with ``K_color``; it covers as many colour pixels as
    one depth pixel spans there (``ceil(fx_color / fx_depth)`` square), and where several points
    land the nearest wins (a z-buffer), so foreground does not leak through.

    Parameters
    ----------
    depth_mm : (H_d, W_d) array_like
        Depth in mm; 0, NaN and inf are invalid.
    K_depth : (3, 3) array_like
        Pinhole intrinsics of the (undistorted) depth image.
    depth2color : (4, 4) array_like
        Rigid transform from the depth camera's frame to the colour camera's (mm).
    K_color : (3, 3) array_like
        Pinhole intrinsics of the colour image.
    color_size : (W, H)
        Colour image size.

    Returns
    -------
    (H, W) float32 ndarray
        Depth along the colour camera's axis, mm; NaN where no depth point lands.

    Examples
    --------
    A flat wall 1 m in front of both cameras stays 1 m deep, whatever the intrinsics:

    >>> K = np.array([[100.0, 0, 31.5], [0, 100.0, 23.5], [0, 0, 1]])
    >>> out = align_depth(np.full((48, 64), 1000.0), K, np.eye(4), K / 2 + np.diag([0, 0, 0.5]), (32, 24))
    >>> float(np.nanmin(out)), float(np.nanmax(out))
    (1000.0, 1000.0)
    """
    d = np.asarray(depth_mm, dtype=np.float64)
    Kd = np.asarray(K_depth, dtype=np.float64)
    Kc = np.asarray(K_color, dtype=np.float64)
    T = np.asarray(depth2color, dtype=np.float64)
    W, H = int(color_size[0]), int(color_size[1])
    v, u = np.nonzero(np.isfinite(d) & (d > 0))
    z = d[v, u]
    p = np.stack([(u - Kd[0, 2]) / Kd[0, 0] * z, (v - Kd[1, 2]) / Kd[1, 1] * z, z], axis=1)
    q = p @ T[:3, :3].T + T[:3, 3]
    front = q[:, 2] > 0
    q = q[front]
    zc = q[:, 2]
    uc = Kc[0, 0] * q[:, 0] / zc + Kc[0, 2]
    vc = Kc[1, 1] * q[:, 1] / zc + Kc[1, 2]
    k = max(1, int(np.ceil(max(Kc[0, 0] / Kd[0, 0], Kc[1, 1] / Kd[1, 1]) - 1e-9)))
    u0 = np.rint(uc - (k - 1) / 2.0).astype(np.int64)
    v0 = np.rint(vc - (k - 1) / 2.0).astype(np.int64)
    zbuf = np.full(H * W, np.inf)
    for dv in range(k):
        for du in range(k):
            uu, vv = u0 + du, v0 + dv
            inside = (uu >= 0) & (uu < W) & (vv >= 0) & (vv < H)
            np.minimum.at(zbuf, vv[inside] * W + uu[inside], zc[inside])
    out = zbuf.reshape(H, W).astype(np.float32)
    out[~np.isfinite(out)] = np.nan
    return out
