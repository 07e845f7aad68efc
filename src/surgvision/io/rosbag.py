"""ROS bags at the edge: reading ROS 1 and ROS 2 recordings, decoding their messages, the tf tree.

Reads ROS 1 ``.bag`` files (RealSense SDK recordings among them), ROS 2 bags (a folder with
``metadata.yaml``, or a bare ``.db3`` or ``.mcap`` file: sqlite3 and mcap storage) with the
optional `rosbags` library (``pip install 'surgvision[ros]'``), imported only when a bag is opened.
Times are integer nanoseconds of the messages' header stamps. The messages are decoded into
surgvision's units by :mod:`surgvision.io.ros_messages`; ``tf`` and ``tf_static`` are held by
:class:`surgvision.io.tf_tree.TfBuffer`.

RealSense SDK recordings (``rs2::recorder``, the RealSense Viewer) use their own topic layout:
``/device_0/sensor_S/<Stream>_N/image/data`` with ``.../info/camera_info``, the depth units in
``/device_0/sensor_S/option/Depth Units/value`` (metres per unit) and the stream extrinsics in
``.../tf/<group>``; :func:`camera_info_topic_for`, :func:`realsense_depth_units_topic` and
:func:`realsense_extrinsics_topics` know it.
"""

from __future__ import annotations

import re
from decimal import Decimal, InvalidOperation
from pathlib import Path

from surgvision.errors import InputError

ROS_EXTRA = "reading ROS bags needs the optional extra: pip install 'surgvision[ros]'"
IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"
TF_TYPE = "tf2_msgs/msg/TFMessage"
TF_TOPICS = ("/tf", "/tf_static")
_RS_STREAM = re.compile(r"^(/device_\d+/sensor_\d+)/[A-Za-z]+_\d+")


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
