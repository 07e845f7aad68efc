"""ROS messages as numpy values in surgvision's units: the edge where ROS's conventions end.

Images become ``H x W x 3 uint8`` RGB; depth keeps its values with their millimetres per unit
(REP 118: ``16UC1`` in mm, ``32FC1`` in m); ``CameraInfo`` becomes :class:`CameraInfo`; a
``geometry_msgs/Transform`` becomes a translation in **mm** (ROS uses metres) and a unit
quaternion ``(x, y, z, w)`` (ROS order). Every decoder takes the message as rosbags decodes it (ROS 1
or ROS 2 field names) and raises :class:`~surgvision.errors.InputError` naming the bag and topic.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import cv2
import numpy as np

from surgvision.errors import InputError
from surgvision.io.rosbag import stamp_ns

QUATERNION_TOL = 1e-3


def _rows(msg, channels: int, dtype, source, field) -> np.ndarray:
    """The pixels of a ``sensor_msgs/Image`` as ``(H, W, C)``, honouring ``step`` and endianness."""
    H, W = int(msg.height), int(msg.width)
    dt = np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<")
    row = W * channels * dt.itemsize
    step = int(msg.step)
    buf = np.asarray(msg.data, dtype=np.uint8)
    if H == 0 or W == 0 or step < row or buf.size < step * (H - 1) + row:
        raise InputError(f"image data of {buf.size} bytes does not hold {W}x{H} pixels of {msg.encoding} "
                         f"(step {step})", source, field)
    if buf.size < step * H:  # the last row may come without its padding
        buf = np.concatenate([buf, np.zeros(step * H - buf.size, np.uint8)])
    rows = buf[:step * H].reshape(H, step)[:, :row]
    return np.ascontiguousarray(rows).view(dt).reshape(H, W, channels).astype(dt.newbyteorder("="))


COLOUR_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8", "8UC1", "yuv422", "uyvy", "yuv422_yuy2", "yuyv", "YUYV")
DEPTH_ENCODINGS = ("16UC1", "mono16", "32FC1")


def decode_image(msg, source=None, field: str = "image") -> np.ndarray:
    """The RGB pixels of a ``sensor_msgs/Image`` or ``sensor_msgs/CompressedImage``.

    Parameters
    ----------
    msg : Image or CompressedImage
        A decoded message. Image encodings: ``rgb8, bgr8, rgba8, bgra8, mono8 (8UC1)``,
        ``yuv422`` (``uyvy``, ROS's name for UYVY) and ``yuv422_yuy2`` (``yuyv``, the RealSense SDK's
        ``YUYV``). Compressed: whatever OpenCV decodes (JPEG, PNG).
    source : str or Path, optional
        The bag, named in errors.
    field : str
        The topic, named in errors.

    Returns
    -------
    (H, W, 3) uint8 ndarray
        RGB.

    Raises
    ------
    InputError
        An encoding this reader does not know, or data that does not fit the size.
    """
    if hasattr(msg, "format"):  # CompressedImage
        if "compresseddepth" in msg.format.lower():
            raise InputError(f"a compressedDepth image ({msg.format!r}) is depth, not colour", source, field)
        bgr = cv2.imdecode(np.asarray(msg.data, dtype=np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            raise InputError(f"cannot decode the compressed image (format {msg.format!r})", source, field)
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    enc = msg.encoding
    if enc in ("rgb8", "bgr8"):
        img = _rows(msg, 3, np.uint8, source, field)
        return img if enc == "rgb8" else np.ascontiguousarray(img[..., ::-1])
    if enc in ("rgba8", "bgra8"):
        img = _rows(msg, 4, np.uint8, source, field)[..., :3]
        return np.ascontiguousarray(img if enc == "rgba8" else img[..., ::-1])
    if enc in ("mono8", "8UC1"):
        return np.repeat(_rows(msg, 1, np.uint8, source, field), 3, axis=2)
    if enc in ("yuv422", "uyvy", "yuv422_yuy2", "yuyv", "YUYV"):
        packed = _rows(msg, 2, np.uint8, source, field)
        code = cv2.COLOR_YUV2RGB_UYVY if enc in ("yuv422", "uyvy") else cv2.COLOR_YUV2RGB_YUY2
        return cv2.cvtColor(packed, code)
    raise InputError(f"unknown colour encoding {enc!r}; this reader knows {', '.join(COLOUR_ENCODINGS)} "
                     "and compressed JPEG/PNG", source, field)


def _compressed_depth(msg, source, field):
    """``image_transport``'s compressedDepth: a 12-byte header (format, two float32 quantisation
    parameters) and a 16-bit PNG; 32FC1 stores quantised inverse depth ``a / z + b``."""
    data = np.asarray(msg.data, dtype=np.uint8).tobytes()
    fmt = msg.format.lower()
    if "png" not in fmt or len(data) <= 12:
        raise InputError(f"unknown compressedDepth format {msg.format!r} (png only)", source, field)
    img = cv2.imdecode(np.frombuffer(data[12:], np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None or img.dtype != np.uint16 or img.ndim != 2:
        raise InputError(f"cannot decode the compressedDepth image (format {msg.format!r})", source, field)
    if fmt.startswith("16uc1") or fmt.startswith("mono16"):
        return img, 1.0
    if fmt.startswith("32fc1"):
        _, a, b = struct.unpack("<iff", data[:12])
        with np.errstate(divide="ignore"):
            z = np.where(img > 0, a / (img.astype(np.float32) - b), np.nan).astype(np.float32)
        return z, 1000.0
    raise InputError(f"unknown compressedDepth encoding {msg.format!r} (16UC1 or 32FC1)", source, field)


def decode_depth(msg, units_m: float | None = None, source=None, field: str = "depth"):
    """The values of a depth image and the millimetres per value.

    REP 118: ``16UC1`` depth is in millimetres, ``32FC1`` in metres; a RealSense SDK recording
    stores ``mono16`` with its own depth units (``units_m`` metres per unit, usually 0.001).

    Parameters
    ----------
    msg : Image or CompressedImage
        ``16UC1``, ``mono16`` or ``32FC1``; compressed: ``compressedDepth`` PNG (16UC1 or 32FC1).
    units_m : float, optional
        Metres per unit of 16-bit depth (the RealSense depth units); None: REP 118's millimetres.
    source : str or Path, optional
        The bag, named in errors.
    field : str
        The topic, named in errors.

    Returns
    -------
    values : (H, W) uint16 or float32 ndarray
        As stored; 0, NaN and inf are invalid depth.
    mm_per_unit : float
        Millimetres per value.

    Raises
    ------
    InputError
        An unknown encoding or data that does not fit the size.
    """
    scale16 = 1.0 if units_m is None else float(units_m) * 1000.0
    if hasattr(msg, "format"):
        if "compresseddepth" not in msg.format.lower():
            raise InputError(f"a compressed depth image must be compressedDepth, got {msg.format!r}", source, field)
        values, scale = _compressed_depth(msg, source, field)
        return values, (scale16 if values.dtype == np.uint16 else scale)
    enc = msg.encoding
    if enc in ("16UC1", "mono16"):
        return _rows(msg, 1, np.uint16, source, field)[..., 0], scale16
    if enc == "32FC1":
        return _rows(msg, 1, np.float32, source, field)[..., 0], 1000.0
    raise InputError(f"unknown depth encoding {enc!r}; this reader knows {', '.join(DEPTH_ENCODINGS)} "
                     "and compressedDepth PNG", source, field)


@dataclass(frozen=True)
class CameraInfo:
    """A ``sensor_msgs/CameraInfo``, as numbers.

    Attributes
    ----------
    width, height : int
        Image size (pixels).
    K : (3, 3) ndarray
        Intrinsics of the raw (distorted) image.
    D : (N,) ndarray
        Distortion coefficients of ``distortion_model``.
    distortion_model : str
        ``plumb_bob``, ``rational_polynomial``, ``equidistant``, or a RealSense name (``Brown Conrady``,
        ``Inverse Brown Conrady``, ...).
    P : (3, 4) ndarray
        Projection of the rectified image (zeros when not given).
    frame_id : str
        The camera's optical frame.
    stamp_ns : int
        Header stamp.
    binned_or_cropped : bool
        Binning or a region of interest is set (not supported by the import).
    """

    width: int
    height: int
    K: np.ndarray
    D: np.ndarray
    distortion_model: str
    P: np.ndarray
    frame_id: str
    stamp_ns: int
    binned_or_cropped: bool


def _field(msg, name):
    """A field under its ROS 2 (lower-case) or ROS 1 (upper-case) name."""
    return getattr(msg, name) if hasattr(msg, name) else getattr(msg, name.upper())


def decode_camera_info(msg, source=None, field: str = "camera_info") -> CameraInfo:
    """A ``sensor_msgs/CameraInfo`` (ROS 1 or ROS 2 field names) as :class:`CameraInfo`.

    Parameters
    ----------
    msg : CameraInfo
        A decoded message.
    source : str or Path, optional
        The bag, named in errors.
    field : str
        The topic, named in errors.

    Returns
    -------
    CameraInfo

    Raises
    ------
    InputError
        A zero size, or ``K`` with a non-positive or non-finite focal length.
    """
    K = np.asarray(_field(msg, "k"), dtype=float).reshape(3, 3)
    if int(msg.width) <= 0 or int(msg.height) <= 0:
        raise InputError(f"camera info has image size {msg.width}x{msg.height}", source, field)
    if not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InputError(f"camera info has no valid intrinsics K = {K.ravel().tolist()}", source, field)
    roi = msg.roi
    cropped = bool(int(roi.width) and int(roi.height) and (int(roi.width), int(roi.height)) != (msg.width, msg.height))
    binned = int(msg.binning_x) > 1 or int(msg.binning_y) > 1
    return CameraInfo(int(msg.width), int(msg.height), K, np.asarray(_field(msg, "d"), dtype=float).ravel(),
                      str(msg.distortion_model), np.asarray(_field(msg, "p"), dtype=float).reshape(3, 4),
                      msg.header.frame_id.lstrip("/"), stamp_ns(msg.header.stamp), binned or cropped)


def _unit_quaternion(q, source, field) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    n = float(np.linalg.norm(q))
    if not np.isfinite(n) or abs(n - 1.0) > QUATERNION_TOL:
        raise InputError(f"not a unit quaternion (x, y, z, w) = {q.tolist()}", source, field)
    return q / n


def decode_transform(tf, source=None, field: str = "transform"):
    """A ``geometry_msgs/Transform`` as (translation in mm, unit quaternion ``(x, y, z, w)``).

    Parameters
    ----------
    tf : Transform
        ``translation`` in metres, ``rotation`` a quaternion.
    source : str or Path, optional
        The bag, named in errors.
    field : str
        Named in errors.

    Returns
    -------
    t_mm : (3,) ndarray
    q_xyzw : (4,) ndarray

    Raises
    ------
    InputError
        A non-finite translation or a quaternion whose norm is not 1 within 1e-3.
    """
    t = np.array([tf.translation.x, tf.translation.y, tf.translation.z], dtype=float) * 1000.0
    if not np.all(np.isfinite(t)):
        raise InputError(f"non-finite translation {t.tolist()}", source, field)
    r = tf.rotation
    return t, _unit_quaternion([r.x, r.y, r.z, r.w], source, field)
