"""ROS bags at the edge: reading ROS 1 and ROS 2 recordings, decoding their messages, the tf tree.

Reads ROS 1 ``.bag`` files (RealSense SDK recordings among them), ROS 2 bags (a folder with
``metadata.yaml``, or a bare ``.db3`` or ``.mcap`` file: sqlite3 and mcap storage) with the
optional `rosbags` library (``pip install 'surgvision[ros]'``), imported only when a bag is opened.
Messages are decoded into plain numpy values in surgvision's units: images ``H x W x 3 uint8`` RGB,
depth with its millimetres per unit, translations in **mm** (ROS uses metres) and rotations as unit
quaternions ``(x, y, z, w)`` (ROS order). Times are integer nanoseconds of the messages' header
stamps. :class:`TfBuffer` holds ``tf`` and ``tf_static`` and looks up the transform between two
frames at any stamp, interpolating each moving edge between its samples (linear in translation,
SLERP in rotation), as ROS's tf2 does; it never extrapolates.

RealSense SDK recordings (``rs2::recorder``, the RealSense Viewer) use their own topic layout:
``/device_0/sensor_S/<Stream>_N/image/data`` with ``.../info/camera_info``, the depth units in
``/device_0/sensor_S/option/Depth Units/value`` (metres per unit) and the stream extrinsics in
``.../tf/<group>``; :func:`camera_info_topic_for`, :func:`realsense_depth_units_topic` and
:func:`realsense_extrinsics_topics` know it.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass
from decimal import Decimal, InvalidOperation
from pathlib import Path

import cv2
import numpy as np

from surgvision.errors import InputError

ROS_EXTRA = "reading ROS bags needs the optional extra: pip install 'surgvision[ros]'"
IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"
TF_TYPE = "tf2_msgs/msg/TFMessage"
TF_TOPICS = ("/tf", "/tf_static")
_RS_STREAM = re.compile(r"^(/device_\d+/sensor_\d+)/[A-Za-z]+_\d+")
QUATERNION_TOL = 1e-3


def stamp_ns(stamp) -> int:
    """Nanoseconds of a ROS time (``sec``, ``nanosec``), e.g. a header's ``stamp``.

    Parameters
    ----------
    stamp : builtin_interfaces/Time
        Any object with integer ``sec`` and ``nanosec``.

    Returns
    -------
    int
        ``sec * 10**9 + nanosec``.
    """
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def format_stamp(ns: int) -> str:
    """A stamp in seconds with all nine decimals, exact (``1700000000.000000005``).

    Parameters
    ----------
    ns : int
        Nanoseconds.

    Returns
    -------
    str
        Seconds, as ``rostopic echo`` shows them.

    Examples
    --------
    >>> format_stamp(1_000_000_000_005)
    '1000.000000005'
    """
    sign = "-" if ns < 0 else ""
    ns = abs(int(ns))
    return f"{sign}{ns // 1_000_000_000}.{ns % 1_000_000_000:09d}"


def parse_stamp(text: str, field: str = "at") -> int:
    """Nanoseconds of a stamp given in seconds (``1700000000.25``), parsed without rounding error.

    Parameters
    ----------
    text : str
        Seconds, a non-negative decimal number.
    field : str
        Named in the error.

    Returns
    -------
    int
        Nanoseconds (rounded to the nearest one).

    Raises
    ------
    InputError
        Not a non-negative number.

    Examples
    --------
    >>> parse_stamp("1700000000.123456789")
    1700000000123456789
    """
    try:
        v = Decimal(text.strip())
    except InvalidOperation:
        raise InputError(f"expected a stamp in seconds, got {text!r}", field=field) from None
    if not v.is_finite() or v < 0:
        raise InputError(f"expected a non-negative stamp in seconds, got {text!r}", field=field)
    return int((v * 1_000_000_000).to_integral_value())


# ---------------------------------------------------------------------------------------- bags


def _rosbags():
    """The parts of rosbags we use, imported when a bag is opened (an optional extra)."""
    try:
        from rosbags.highlevel import AnyReader, AnyReaderError
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise InputError(ROS_EXTRA, field="rosbags") from None
    return AnyReader, AnyReaderError, get_typestore(Stores.ROS2_HUMBLE)


def _check_bag_path(path: Path) -> None:
    if not path.exists():
        raise InputError("no such bag", source=path)
    if path.is_dir():
        if not (path / "metadata.yaml").is_file():
            raise InputError("a ROS 2 bag folder needs its metadata.yaml", source=path)
    elif path.suffix not in (".bag", ".db3", ".mcap"):
        raise InputError("expected a ROS 1 .bag, a ROS 2 bag folder, a .db3 or an .mcap file", source=path)


class Recording:
    """One or more bags read as one recording (e.g. the camera's ``.bag`` and the robot's bag).

    Use as a context manager; each bag is opened with its own reader, so ROS 1 and ROS 2 bags
    can be mixed. Message types come from the bags' own definitions (ROS 2 bags without any: the
    Humble types).

    Parameters
    ----------
    paths : list of str or Path
        ROS 1 ``.bag`` files, ROS 2 bag folders, ``.db3`` or ``.mcap`` files.

    Raises
    ------
    InputError
        A missing path or one that is no bag; on opening, rosbags missing (the ``ros`` extra) or a
        bag it cannot read; a topic with two message types.
    """

    def __init__(self, paths):
        self.paths = [Path(p) for p in paths]
        if not self.paths:
            raise InputError("no bag given", field="bags")
        for p in self.paths:
            _check_bag_path(p)
        self._readers: list = []
        self._error = Exception

    @property
    def name(self) -> str:
        """The bags, for error messages (one path, or the paths joined by ``+``)."""
        return "+".join(str(p) for p in self.paths)

    def __enter__(self) -> "Recording":
        AnyReader, self._error, default = _rosbags()
        try:
            for p in self.paths:
                r = AnyReader([p], default_typestore=default)
                try:
                    r.open()
                except self._error as e:
                    raise InputError(f"cannot read the bag: {e}", source=p) from None
                self._readers.append(r)
        except BaseException:
            self.__exit__(None, None, None)
            raise
        self.topics = {}
        for p, r in zip(self.paths, self._readers):
            for topic, info in r.topics.items():
                if self.topics.get(topic, info.msgtype) != info.msgtype:
                    raise InputError(f"topic {topic} is {self.topics[topic]} in one bag and {info.msgtype} in "
                                     "another", source=p)
                self.topics[topic] = info.msgtype
        return self

    def __exit__(self, *exc) -> None:
        for r in self._readers:
            r.close()
        self._readers = []

    def messages(self, topics, start_ns: int | None = None, stop_ns: int | None = None):
        """Decode the messages of ``topics``, bag by bag, in each bag's record order.

        Parameters
        ----------
        topics : collection of str
            Topics to read (those a bag lacks are skipped).
        start_ns, stop_ns : int, optional
            Only messages recorded at or after ``start_ns`` and before ``stop_ns`` (the bag's
            record time, not the header stamp).

        Yields
        ------
        (topic, log_ns, bag, msg)
            The topic, the record time (ns), the bag's index in ``paths`` and the message.

        Raises
        ------
        InputError
            A message that cannot be decoded.
        """
        topics = set(topics)
        for i, (p, r) in enumerate(zip(self.paths, self._readers)):
            cons = [c for c in r.connections if c.topic in topics]
            if not cons:
                continue
            try:
                for con, log_ns, raw in r.messages(connections=cons, start=start_ns, stop=stop_ns):
                    yield con.topic, log_ns, i, r.deserialize(raw, con.msgtype)
            except self._error as e:
                raise InputError(f"cannot decode a message: {e}", source=p) from None

    def message_at(self, topic: str, bag: int, log_ns: int):
        """The message of ``topic`` recorded at ``log_ns`` in bag ``bag`` (from :meth:`messages`).

        Parameters
        ----------
        topic : str
            Its topic.
        bag : int
            Index of its bag in ``paths``.
        log_ns : int
            Its record time.

        Returns
        -------
        object
            The decoded message.

        Raises
        ------
        InputError
            No such message.
        """
        r = self._readers[bag]
        cons = [c for c in r.connections if c.topic == topic]
        try:
            for window in ((log_ns, log_ns + 1), (None, None)):  # older rosbags miss some windows in mcap
                for con, t, raw in r.messages(connections=cons, start=window[0], stop=window[1]):
                    if t == log_ns:
                        return r.deserialize(raw, con.msgtype)
        except self._error as e:
            raise InputError(f"cannot decode a message: {e}", source=self.paths[bag]) from None
        raise InputError(f"no message of {topic} recorded at {format_stamp(log_ns)}", source=self.paths[bag])


def topics_of_type(topics: dict, msgtypes) -> list:
    """The topics of a recording whose message type is one of ``msgtypes``, sorted.

    Parameters
    ----------
    topics : dict
        Topic -> message type (``Recording.topics``).
    msgtypes : str or tuple of str
        ROS 2 style names, e.g. ``sensor_msgs/msg/Image``.

    Returns
    -------
    list of str
    """
    msgtypes = (msgtypes,) if isinstance(msgtypes, str) else tuple(msgtypes)
    return sorted(t for t, m in topics.items() if m in msgtypes)


def is_realsense_layout(topics) -> bool:
    """Whether a recording uses the RealSense SDK's topic layout (``/file_version``, ``/device_N/...``).

    Parameters
    ----------
    topics : collection of str
        The recording's topics.

    Returns
    -------
    bool
    """
    return "/file_version" in topics and any(_RS_STREAM.match(t) for t in topics)


def camera_info_topic_for(image_topic: str, topics) -> str | None:
    """The camera info topic that belongs to an image topic, when the recording has it.

    ROS drivers publish ``<ns>/camera_info`` beside ``<ns>/image_raw`` (and its transports
    ``.../compressed``, ``.../compressedDepth``); the RealSense SDK writes
    ``<stream>/info/camera_info`` beside ``<stream>/image/data``.

    Parameters
    ----------
    image_topic : str
        The image (or depth) topic.
    topics : collection of str
        The recording's topics.

    Returns
    -------
    str or None
        The first candidate the recording has.
    """
    cands = []
    m = re.match(r"^(.*)/image/data$", image_topic)
    if m:
        cands.append(f"{m.group(1)}/info/camera_info")
    base = re.sub(r"/(compressed|compressedDepth|theora)$", "", image_topic)
    cands.append(base.rsplit("/", 1)[0] + "/camera_info")
    return next((c for c in cands if c in topics), None)


def realsense_depth_units_topic(depth_topic: str) -> str | None:
    """The depth-units option topic of a RealSense SDK depth stream (metres per unit), or None.

    Parameters
    ----------
    depth_topic : str
        e.g. ``/device_0/sensor_0/Depth_0/image/data``.

    Returns
    -------
    str or None
        ``/device_0/sensor_0/option/Depth Units/value``; None for a topic outside the layout.
    """
    m = _RS_STREAM.match(depth_topic)
    return f"{m.group(1)}/option/Depth Units/value" if m else None


def realsense_extrinsics_topics(stream_topic: str, topics) -> list:
    """The extrinsics topics (``<stream>/tf/<group>``) of a RealSense SDK stream, sorted.

    Each holds a ``geometry_msgs/Transform`` from the group's reference stream to this stream
    (librealsense's ``rs2_extrinsics``: ``p_stream = R p_reference + t``, metres).

    Parameters
    ----------
    stream_topic : str
        The stream's image topic (``.../image/data``).
    topics : collection of str
        The recording's topics.

    Returns
    -------
    list of str
    """
    m = re.match(r"^(.*)/image/data$", stream_topic)
    if not m:
        return []
    return sorted(t for t in topics if re.fullmatch(re.escape(m.group(1)) + r"/tf/\d+", t))


# ------------------------------------------------------------------------------------ messages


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
        ``YUYV``). Compressed:
        whatever OpenCV decodes (JPEG, PNG).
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


def matrices_from_quaternions(q) -> np.ndarray:
    """Rotation matrices of unit quaternions ``(x, y, z, w)`` (ROS order).

    Parameters
    ----------
    q : (..., 4) array_like
        Unit quaternions.

    Returns
    -------
    (..., 3, 3) ndarray

    Examples
    --------
    >>> R = matrices_from_quaternions([0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)])  # 90 deg about z
    >>> np.round(R).astype(int).tolist()
    [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    """
    q = np.asarray(q, dtype=float)
    x, y, z, w = np.moveaxis(q, -1, 0)
    R = np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
                  2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
                  2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], axis=-1)
    return R.reshape(q.shape[:-1] + (3, 3))


def slerp(q0, q1, f) -> np.ndarray:
    """Spherical linear interpolation of unit quaternions, the shorter way round.

    Parameters
    ----------
    q0, q1 : (..., 4) array_like
        Unit quaternions ``(x, y, z, w)`` at ``f = 0`` and ``f = 1``.
    f : (...) array_like
        Fractions in ``[0, 1]``.

    Returns
    -------
    (..., 4) ndarray
        Unit quaternions; nearly equal ones are interpolated linearly and renormalised.

    Examples
    --------
    >>> q90 = [0, 0, np.sin(np.pi / 4), np.cos(np.pi / 4)]
    >>> np.round(slerp([0, 0, 0, 1], q90, 0.5), 6).tolist()  # 45 deg about z
    [0.0, 0.0, 0.382683, 0.92388]
    """
    q0 = np.asarray(q0, dtype=float)
    q1 = np.asarray(q1, dtype=float)
    f = np.asarray(f, dtype=float)[..., None]
    d = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(d < 0, -q1, q1)  # q and -q are one rotation: take the shorter arc
    d = np.abs(d)
    theta = np.arccos(np.clip(d, -1.0, 1.0))
    s = np.sin(theta)
    near = s < 1e-9
    safe = np.where(near, 1.0, s)
    w0 = np.where(near, 1.0 - f, np.sin((1.0 - f) * theta) / safe)
    w1 = np.where(near, f, np.sin(f * theta) / safe)
    q = w0 * q0 + w1 * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


# ------------------------------------------------------------------------------------------ tf


@dataclass
class _Edge:
    parent: str
    static: bool
    samples: list
    times: np.ndarray | None = None
    t: np.ndarray | None = None
    q: np.ndarray | None = None


class TfBuffer:
    """The transforms of ``tf`` and ``tf_static``, looked up between any two frames at any stamp.

    Each edge maps its child frame into its parent (``child2parent``, as in ``TransformStamped``).
    A moving edge is interpolated between its two samples around the stamp: translation linearly,
    rotation by SLERP; a stamp before the first or after the last sample of an edge on the chain is
    refused (tf2 does not extrapolate either). A static edge holds at every stamp.

    Parameters
    ----------
    source : str or Path, optional
        The recording, named in errors.
    """

    def __init__(self, source=None):
        self.source = source
        self._edges: dict = {}
        self._ready = True

    def add_message(self, msg, static: bool) -> None:
        """Add the transforms of a ``tf2_msgs/TFMessage``.

        Parameters
        ----------
        msg : TFMessage
            Its ``transforms`` (``TransformStamped``: parent ``header.frame_id``, ``child_frame_id``).
        static : bool
            From ``tf_static``.

        Raises
        ------
        InputError
            A transform that is not rigid, or a frame given two parents.
        """
        for ts in msg.transforms:
            parent, child = ts.header.frame_id.lstrip("/"), ts.child_frame_id.lstrip("/")
            t, q = decode_transform(ts.transform, self.source, f"tf {parent} -> {child}")
            self.add(parent, child, stamp_ns(ts.header.stamp), t, q, static)

    def add(self, parent: str, child: str, stamp: int, t_mm, q_xyzw, static: bool = False) -> None:
        """Add one sample of the edge ``child2parent``.

        Parameters
        ----------
        parent, child : str
            Frame names.
        stamp : int
            Nanoseconds (ignored for a static edge).
        t_mm : (3,) array_like
            Translation of the child's origin in the parent, mm.
        q_xyzw : (4,) array_like
            Unit quaternion of the child's axes in the parent.
        static : bool
            A static transform (``tf_static``).

        Raises
        ------
        InputError
            ``child`` already has another parent, or ``parent == child``.
        """
        if parent == child or not child:
            raise InputError(f"a transform from frame {child!r} to itself or to no frame", self.source, "tf")
        e = self._edges.get(child)
        if e is None:
            e = self._edges[child] = _Edge(parent, static, [])
        elif e.parent != parent:
            raise InputError(f"frame {child!r} has two parents in tf: {e.parent!r} and {parent!r}", self.source, "tf")
        e.static = e.static and static
        e.samples.append((int(stamp), np.asarray(t_mm, float), np.asarray(q_xyzw, float)))
        self._ready = False

    def _prepare(self) -> None:
        if self._ready:
            return
        for e in self._edges.values():
            if e.static:  # the latest publication holds
                e.samples = e.samples[-1:]
            order = sorted(range(len(e.samples)), key=lambda i: e.samples[i][0])
            times, keep = [], []
            for i in order:  # one sample per stamp: the last one recorded
                if times and times[-1] == e.samples[i][0]:
                    keep[-1] = i
                else:
                    times.append(e.samples[i][0])
                    keep.append(i)
            e.times = np.array(times, dtype=np.int64)
            e.t = np.array([e.samples[i][1] for i in keep])
            e.q = np.array([e.samples[i][2] for i in keep])
        self._ready = True

    @property
    def frames(self) -> list:
        """Every frame named in the buffer, sorted."""
        return sorted(set(self._edges) | {e.parent for e in self._edges.values()})

    def _ancestors(self, frame: str) -> list:
        out = [frame]
        while out[-1] in self._edges:
            out.append(self._edges[out[-1]].parent)
            if len(out) > len(self._edges) + 1:
                raise InputError(f"tf has a loop through frame {frame!r}", self.source, "tf")
        return out

    def chain(self, target: str, source: str):
        """The edges from ``source`` up to the common ancestor and from ``target`` up to it.

        Parameters
        ----------
        target, source : str
            Frame names.

        Returns
        -------
        up : list of str
            Child frames of the edges from ``source`` to the common ancestor.
        down : list of str
            Child frames of the edges from ``target`` to the common ancestor.

        Raises
        ------
        InputError
            A frame not in tf, or two frames in trees that do not connect.
        """
        known = set(self.frames)
        for f in (target, source):
            if f not in known:
                shown = ", ".join(sorted(known)[:12]) or "none"
                raise InputError(f"frame {f!r} is not in tf (frames there: {shown})", self.source, "tf")
        a, b = self._ancestors(source), self._ancestors(target)
        common = next((f for f in a if f in set(b)), None)
        if common is None:
            raise InputError(f"the tf chain from {source!r} to {target!r} does not connect: {source!r} hangs from "
                             f"{a[-1]!r} and {target!r} from {b[-1]!r}", self.source, "tf")
        return a[:a.index(common)], b[:b.index(common)]

    def is_static(self, target: str, source: str) -> bool:
        """Whether every edge between the two frames is static.

        Parameters
        ----------
        target, source : str
            Frame names.

        Returns
        -------
        bool

        Raises
        ------
        InputError
            As :meth:`chain`.
        """
        up, down = self.chain(target, source)
        return all(self._edges[c].static for c in up + down)

    def covered(self, target: str, source: str, stamps) -> np.ndarray:
        """Which stamps lie within the samples of every moving edge between the two frames.

        Parameters
        ----------
        target, source : str
            Frame names.
        stamps : (N,) array_like of int
            Nanoseconds.

        Returns
        -------
        (N,) bool ndarray

        Raises
        ------
        InputError
            As :meth:`chain`.
        """
        self._prepare()
        s = np.asarray(stamps, dtype=np.int64)
        ok = np.ones(s.shape, bool)
        up, down = self.chain(target, source)
        for c in up + down:
            e = self._edges[c]
            if not e.static:
                ok &= (s >= e.times[0]) & (s <= e.times[-1])
        return ok

    def _edge_at(self, child: str, s: np.ndarray) -> np.ndarray:
        e = self._edges[child]
        T = np.zeros(s.shape + (4, 4))
        T[..., 3, 3] = 1.0
        if e.static:
            T[..., :3, :3] = matrices_from_quaternions(e.q[0])
            T[..., :3, 3] = e.t[0]
            return T
        bad = (s < e.times[0]) | (s > e.times[-1])
        if bad.any():
            first = int(s[bad][0])
            raise InputError(f"stamp {format_stamp(first)} is outside the tf samples of {e.parent} -> {child} "
                             f"({format_stamp(e.times[0])} to {format_stamp(e.times[-1])}); tf is not "
                             "extrapolated", self.source, "tf")
        if len(e.times) == 1:
            T[..., :3, :3] = matrices_from_quaternions(e.q[0])
            T[..., :3, 3] = e.t[0]
            return T
        i = np.clip(np.searchsorted(e.times, s, side="right") - 1, 0, len(e.times) - 2)
        f = (s - e.times[i]) / (e.times[i + 1] - e.times[i]).astype(float)
        T[..., :3, 3] = e.t[i] + f[..., None] * (e.t[i + 1] - e.t[i])
        T[..., :3, :3] = matrices_from_quaternions(slerp(e.q[i], e.q[i + 1], f))
        return T

    def lookup(self, target: str, source: str, stamps) -> np.ndarray:
        """The transform ``source2target`` at each stamp (mm), e.g. ``ee2base`` = ``lookup(base, ee, t)``.

        Parameters
        ----------
        target, source : str
            Frame names.
        stamps : (N,) array_like of int
            Nanoseconds.

        Returns
        -------
        (N, 4, 4) ndarray
            ``p_target = T @ p_source``, translations in mm.

        Raises
        ------
        InputError
            As :meth:`chain`, or a stamp outside the samples of a moving edge on the chain.
        """
        self._prepare()
        s = np.asarray(stamps, dtype=np.int64).reshape(-1)
        up, down = self.chain(target, source)
        src2anc = np.broadcast_to(np.eye(4), s.shape + (4, 4)).copy()
        for c in up:
            src2anc = self._edge_at(c, s) @ src2anc
        tgt2anc = np.broadcast_to(np.eye(4), s.shape + (4, 4)).copy()
        for c in down:
            tgt2anc = self._edge_at(c, s) @ tgt2anc
        R = np.swapaxes(tgt2anc[..., :3, :3], -1, -2)  # rigid inverse of tgt2anc
        anc2tgt = np.zeros_like(tgt2anc)
        anc2tgt[..., :3, :3] = R
        anc2tgt[..., :3, 3] = -np.einsum("nij,nj->ni", R, tgt2anc[..., :3, 3])
        anc2tgt[..., 3, 3] = 1.0
        return anc2tgt @ src2anc
