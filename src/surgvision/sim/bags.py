"""Simulated robot recordings: a capture played back as the ROS bag a scrub-nurse robot would record.

The arm starts at the home view, stands still at each view for ``dwell_s`` seconds and moves to the
next in ``move_s`` (translation linear, rotation by scipy's SLERP, so the moving tf is not made by
the reader's own interpolation), while the camera streams at ``fps`` and the robot publishes
``base_link -> tool0`` on ``/tf`` at ``tf_hz``, offset from the camera's stamps so that every image
falls between two tf samples. ``/tf_static`` holds ``world -> base_link`` and the hand-eye, split as
a RealSense driver does (``tool0 -> camera_link -> camera_color_optical_frame``). Topics are those of
the realsense-ros driver: ``/camera/color/image_raw`` (raw ``rgb8`` or PNG ``.../compressed``),
``/camera/aligned_depth_to_color/image_raw`` (``32FC1`` metres or ``16UC1`` mm) and their
``camera_info``. :func:`write_realsense_bag` writes a RealSense SDK recording instead (its topic
layout, the depth stream in its own camera). Written with rosbags (the ``ros`` extra).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from surgvision.errors import InputError
from surgvision.geometry.camera import PinholeCamera
from surgvision.geometry.poses import invert
from surgvision.io.images import read_depth, read_rgb
from surgvision.mapping.capture import Capture

KINDS = ("ros1", "ros2-sqlite3", "ros2-mcap")
COLOUR_TOPIC = "/camera/color/image_raw"
DEPTH_TOPIC = "/camera/aligned_depth_to_color/image_raw"
OPTICAL_FRAME = "camera_color_optical_frame"
# camera_link axes (x forward, y left, z up) of the optical frame (x right, y down, z forward)
OPTICAL2LINK = np.array([[0.0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 0], [0, 0, 0, 1]])
T0_NS = 1_700_000_000 * 10**9


def _rosbags():
    try:
        from rosbags.rosbag1 import Writer as Writer1
        from rosbags.rosbag2 import StoragePlugin
        from rosbags.rosbag2 import Writer as Writer2
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    except ImportError:
        raise InputError("writing ROS bags needs the optional extra: pip install 'surgvision[ros]'",
                         field="rosbags") from None
    return Writer1, Writer2, StoragePlugin, Stores, get_typestore, get_types_from_msg


class BagWriter:
    """One bag being written: its typestore, writer and connections, for either ROS version.

    Parameters
    ----------
    path : Path
        A ``.bag`` file (``ros1``) or a ROS 2 bag folder, not yet existing.
    kind : str
        ``ros1``, ``ros2-sqlite3`` or ``ros2-mcap``.
    """

    def __init__(self, path: Path, kind: str):
        if kind not in KINDS:
            raise InputError(f"unknown bag kind {kind!r}; expected one of {', '.join(KINDS)}", field="kind")
        Writer1, Writer2, Plugin, Stores, get_typestore, get_types_from_msg = _rosbags()
        self.ros1 = kind == "ros1"
        self.ts = get_typestore(Stores.ROS1_NOETIC if self.ros1 else Stores.ROS2_HUMBLE)
        if self.ros1:  # rosbags' Noetic store lacks tf2_msgs: its one-line definition
            self.ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
        if self.ros1:
            self.w = Writer1(path)
            self.w.set_compression(Writer1.CompressionFormat.LZ4)
        else:
            plugin = Plugin.MCAP if kind == "ros2-mcap" else Plugin.SQLITE3
            self.w = Writer2(path, version=9, storage_plugin=plugin)
        self.cons: dict = {}
        self.seq = 0

    def __enter__(self):
        self.w.open()
        return self

    def __exit__(self, *exc):
        self.w.close()

    def t(self, name):
        return self.ts.types[name]

    def header(self, stamp: int, frame: str):
        Time = self.t("builtin_interfaces/msg/Time")
        kw = {"stamp": Time(sec=stamp // 10**9, nanosec=stamp % 10**9), "frame_id": frame}
        if self.ros1:
            self.seq += 1
            kw["seq"] = self.seq
        return self.t("std_msgs/msg/Header")(**kw)

    def write(self, topic: str, msg, log_ns: int) -> None:
        mt = msg.__msgtype__
        if topic not in self.cons:
            self.cons[topic] = self.w.add_connection(topic, mt, typestore=self.ts)
        raw = self.ts.serialize_ros1(msg, mt) if self.ros1 else self.ts.serialize_cdr(msg, mt)
        self.w.write(self.cons[topic], log_ns, raw)

    def image(self, stamp, frame, arr: np.ndarray, encoding: str):
        a = np.ascontiguousarray(arr)
        H, W = a.shape[:2]
        return self.t("sensor_msgs/msg/Image")(
            header=self.header(stamp, frame), height=H, width=W, encoding=encoding, is_bigendian=0,
            step=a.strides[0], data=a.view(np.uint8).reshape(-1))

    def compressed(self, stamp, frame, rgb: np.ndarray):
        ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        return self.t("sensor_msgs/msg/CompressedImage")(header=self.header(stamp, frame), format="rgb8; png compressed bgr8",
                                                          data=buf.reshape(-1))

    def camera_info(self, stamp, frame, cam: PinholeCamera, D=None, model="plumb_bob"):
        K = cam.K
        P = np.hstack([K, np.zeros((3, 1))])
        D = np.zeros(5) if D is None else np.asarray(D, float)
        names = ("D", "K", "R", "P") if self.ros1 else ("d", "k", "r", "p")
        arrays = dict(zip(names, (D, K.ravel(), np.eye(3).ravel(), P.ravel())))
        roi = self.t("sensor_msgs/msg/RegionOfInterest")(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        return self.t("sensor_msgs/msg/CameraInfo")(header=self.header(stamp, frame), height=cam.height, width=cam.width,
                                                     distortion_model=model, binning_x=0, binning_y=0, roi=roi, **arrays)

    def transform(self, T: np.ndarray):
        """A geometry_msgs/Transform of a 4x4 (mm) in metres; the quaternion by scipy (x, y, z, w)."""
        x, y, z = np.asarray(T)[:3, 3] / 1000.0
        qx, qy, qz, qw = Rotation.from_matrix(np.asarray(T)[:3, :3]).as_quat()
        return self.t("geometry_msgs/msg/Transform")(
            translation=self.t("geometry_msgs/msg/Vector3")(x=x, y=y, z=z),
            rotation=self.t("geometry_msgs/msg/Quaternion")(x=qx, y=qy, z=qz, w=qw))

    def tf(self, edges, stamp: int):
        """A tf2_msgs/TFMessage of ``(parent, child, child2parent)`` edges."""
        ts = [self.t("geometry_msgs/msg/TransformStamped")(header=self.header(stamp, p), child_frame_id=c,
                                                            transform=self.transform(T)) for p, c, T in edges]
        return self.t("tf2_msgs/msg/TFMessage")(transforms=ts)


def motion(ee2base: list, dwell_s: float, move_s: float, t0_ns: int = T0_NS):
    """The arm's pose as a function of time: standing ``dwell_s`` at each pose, moving ``move_s``
    between two (translation linear in time, rotation by scipy's SLERP).

    Parameters
    ----------
    ee2base : list of (4, 4) ndarray
        The poses of the stops, in order.
    dwell_s, move_s : float
        Seconds standing at each stop and moving between two.
    t0_ns : int
        Stamp of the start of the first stop.

    Returns
    -------
    callable
        ``pose(t_ns) -> (stop index, (4, 4) ee2base)``: the last stop reached and the pose.
    """
    period = dwell_s + move_s
    rots = Rotation.from_matrix(np.array([T[:3, :3] for T in ee2base]))

    def pose(t: int):
        k = min(int((t - t0_ns) / 1e9 // period), len(ee2base) - 1)
        f = ((t - t0_ns) / 1e9 - k * period - dwell_s) / move_s
        if f <= 0 or k + 1 >= len(ee2base):
            return k, ee2base[k]
        T = np.eye(4)
        T[:3, 3] = (1 - f) * ee2base[k][:3, 3] + f * ee2base[k + 1][:3, 3]
        T[:3, :3] = Slerp([0.0, 1.0], rots[[k, k + 1]])([f]).as_matrix()[0]
        return k, T

    return pose


def timeline(ee2base: list, fps: float, dwell_s: float, move_s: float, tf_hz: float, t0_ns: int = T0_NS):
    """Stamps of a recording of :func:`motion`.

    Parameters
    ----------
    ee2base : list of (4, 4) ndarray
        The poses of the stops, in order.
    fps, tf_hz : float
        Camera and tf rates.
    dwell_s, move_s : float
        As :func:`motion`.
    t0_ns : int
        Stamp of the first tf sample.

    Returns
    -------
    tf : list of (stamp, (4, 4) ndarray)
        ``ee2base`` at each tf stamp.
    images : list of (stamp, int)
        Camera stamps (a third of a tf period after a tf sample) and the stop whose images are
        shown (the last one reached).
    stops : list of (start, end)
        Stamps of each stop.
    """
    period = dwell_s + move_s
    end = t0_ns + int(round((len(ee2base) * period - move_s) * 1e9))
    stops = [(t0_ns + int(round(k * period * 1e9)), t0_ns + int(round((k * period + dwell_s) * 1e9)))
             for k in range(len(ee2base))]
    pose = motion(ee2base, dwell_s, move_s, t0_ns)
    tf = [(int(t), pose(int(t))[1]) for t in np.arange(t0_ns, end + 1, int(1e9 / tf_hz))]
    offset = int(1e9 / tf_hz / 3)
    images = [(int(t), pose(int(t))[0]) for t in np.arange(t0_ns + offset, end, int(1e9 / fps))]
    return tf, images, stops


def _depth_m(cap: Capture, v) -> np.ndarray:
    d = read_depth(v.depth, (cap.camera.height, cap.camera.width)).astype(np.float64) * cap.depth_scale_mm
    return np.where(d > 0, d / 1000.0, np.nan).astype(np.float32)


def _colour(cap: Capture, v) -> np.ndarray:
    """The view's image; a capture without images gets a picture of its depth (any pixels will do)."""
    if v.image is not None:
        return read_rgb(v.image)
    d = read_depth(v.depth).astype(np.float64) if v.depth is not None else np.zeros((cap.camera.height, cap.camera.width))
    g = np.clip((d - d[d > 0].min() if (d > 0).any() else d) / 20.0, 0, 255).astype(np.uint8)
    return np.repeat(g[..., None], 3, axis=2)


def write_capture_bag(cap: Capture, path, kind: str = "ros1", *, fps: float = 4.0, dwell_s: float = 1.5,
                      move_s: float = 1.0, tf_hz: float = 20.0, colour: str = "png", depth: str | None = "32FC1",
                      hand_eye_in_tf: bool = True, camera: bool = True, extra_static=(), t0_ns: int = T0_NS) -> dict:
    """Write ``cap`` as a robot recording (see the module docstring); returns its stamps.

    Parameters
    ----------
    cap : Capture
        The views to play back (poses, images or depth, intrinsics, hand-eye).
    path : str or Path
        A ``.bag`` file (``ros1``) or a ROS 2 bag folder to create.
    kind : str
        ``ros1``, ``ros2-sqlite3`` or ``ros2-mcap``.
    fps, dwell_s, move_s, tf_hz : float
        Camera rate, seconds at each view, seconds between views, tf rate.
    colour : str
        ``png`` (CompressedImage on ``.../image_raw/compressed``) or ``raw`` (``rgb8`` Image).
    depth : str or None
        ``32FC1`` (metres), ``16UC1`` (mm, rounded) or None (no depth topic).
    hand_eye_in_tf : bool
        Publish the hand-eye on ``/tf_static``.
    camera : bool
        Write the camera topics; False: tf only (a robot's bag beside a camera recording).
    extra_static : sequence of (parent, child, (4, 4) ndarray)
        More static transforms (mm).
    t0_ns : int
        First stamp.

    Returns
    -------
    dict
        ``stops`` (start and end stamp of each view's stop), ``images`` (camera stamps) and
        ``topics`` (the colour topic and depth topic written).
    """
    path = Path(path)
    T = [v.ee2base for v in cap.views]
    tf, images, stops = timeline(T, fps, dwell_s, move_s, tf_hz, t0_ns)
    colour_topic = COLOUR_TOPIC + ("/compressed" if colour == "png" else "")
    link2ee = cap.cam2ee @ invert(OPTICAL2LINK)
    with BagWriter(path, kind) as bag:
        static = [("world", "base_link", np.eye(4))] + list(extra_static)
        if hand_eye_in_tf:
            static += [("tool0", "camera_link", link2ee), ("camera_link", OPTICAL_FRAME, OPTICAL2LINK)]
        bag.write("/tf_static", bag.tf(static, t0_ns), t0_ns)
        msgs = [(t, "/tf", bag.tf([("base_link", "tool0", M)], t)) for t, M in tf]
        if camera:
            cols = [_colour(cap, v) for v in cap.views]
            deps = [_depth_m(cap, v) for v in cap.views] if depth else None
            for t, k in images:
                img = bag.compressed(t, OPTICAL_FRAME, cols[k]) if colour == "png" else bag.image(
                    t, OPTICAL_FRAME, cols[k], "rgb8")
                msgs.append((t, colour_topic, img))
                msgs.append((t, "/camera/color/camera_info", bag.camera_info(t, OPTICAL_FRAME, cap.camera)))
                if depth:
                    msgs.append((t, DEPTH_TOPIC.rsplit("/", 1)[0] + "/camera_info",
                                 bag.camera_info(t, OPTICAL_FRAME, cap.camera)))
                if depth == "32FC1":
                    msgs.append((t, DEPTH_TOPIC, bag.image(t, OPTICAL_FRAME, deps[k], "32FC1")))
                elif depth == "16UC1":
                    mm = np.nan_to_num(deps[k] * 1000.0, nan=0.0)
                    msgs.append((t, DEPTH_TOPIC, bag.image(t, OPTICAL_FRAME, np.rint(mm).astype(np.uint16), "16UC1")))
        for t, topic, m in sorted(msgs, key=lambda x: x[0]):
            bag.write(topic, m, t + 2_000_000)  # recorded 2 ms after the stamp, as a recorder does
    return {"stops": stops, "images": [t for t, _ in images], "topics": (colour_topic, DEPTH_TOPIC if depth else None)}


def plane_depth(cam: PinholeCamera, cam2base: np.ndarray, normal, offset: float) -> np.ndarray:
    """Depth (mm, along the camera axis) of the plane ``n . p = offset`` (base frame) at each pixel.

    Parameters
    ----------
    cam : PinholeCamera
        The camera.
    cam2base : (4, 4) ndarray
        Camera pose.
    normal : (3,) array_like
        Unit normal.
    offset : float
        ``d`` of ``n . p = d``, mm.

    Returns
    -------
    (H, W) ndarray
        NaN where the plane is behind the camera.
    """
    u, v = np.meshgrid(np.arange(cam.width, dtype=float), np.arange(cam.height, dtype=float))
    rays = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones_like(u)], axis=-1)
    n_cam = cam2base[:3, :3].T @ np.asarray(normal, float)
    c = float(offset - np.asarray(normal, float) @ cam2base[:3, 3])
    z = c / (rays @ n_cam)
    return np.where(z > 0, z, np.nan)


def write_realsense_bag(cap: Capture, path, depth_camera: PinholeCamera, depth2color: np.ndarray, plane,
                        *, fps: float = 4.0, dwell_s: float = 1.5, move_s: float = 1.0, tf_hz: float = 20.0,
                        depth_units_m: float = 0.0001, t0_ns: int = T0_NS) -> dict:
    """A RealSense SDK recording of ``cap``'s views (ROS 1, the SDK's topics); no robot tf.

    Colour is the views' images in ``/device_0/sensor_1/Color_0``; depth is ``mono16`` in
    ``/device_0/sensor_0/Depth_0``, seen by ``depth_camera`` at ``depth2color`` from the colour
    camera, of the table plane alone (``plane``, base frame), in ``depth_units_m`` metres per unit;
    the extrinsics ``.../tf/0`` map the depth stream (the reference) into each stream. The stamps
    are those of :func:`write_capture_bag` with the same timing, so its tf-only bag completes it.

    Parameters
    ----------
    cap : Capture
        The views.
    path : str or Path
        The ``.bag`` to create.
    depth_camera : PinholeCamera
        Intrinsics of the depth imager.
    depth2color : (4, 4) ndarray
        Depth camera frame to colour camera frame (mm).
    plane : Plane
        The table (``normal``, ``offset``), base frame.
    fps, dwell_s, move_s, tf_hz : float
        As :func:`write_capture_bag`.
    depth_units_m : float
        Metres per depth unit.
    t0_ns : int
        First tf stamp.

    Returns
    -------
    dict
        ``stops`` and ``images`` as :func:`write_capture_bag`, and the topics.
    """
    path = Path(path)
    T = [v.ee2base for v in cap.views]
    _, images, stops = timeline(T, fps, dwell_s, move_s, tf_hz, t0_ns)
    colour_topic = "/device_0/sensor_1/Color_0/image/data"
    depth_topic = "/device_0/sensor_0/Depth_0/image/data"
    cols = [_colour(cap, v) for v in cap.views]
    deps = []
    for v in cap.views:  # depth2base = ee2base @ cam2ee @ depth2color
        z = plane_depth(depth_camera, v.ee2base @ cap.cam2ee @ depth2color, plane.normal, plane.offset)
        deps.append(np.where(np.isfinite(z), np.rint(z / (depth_units_m * 1000.0)), 0).astype(np.uint16))
    with BagWriter(path, "ros1") as bag:
        UInt32, Float32 = bag.t("std_msgs/msg/UInt32"), bag.t("std_msgs/msg/Float32")
        bag.write("/file_version", UInt32(data=3), 0)
        bag.write("/device_0/sensor_0/option/Depth Units/value", Float32(data=depth_units_m), 0)
        bag.write("/device_0/sensor_0/Depth_0/info/camera_info", bag.camera_info(0, "", depth_camera,
                                                                                  np.zeros(5), "Brown Conrady"), 0)
        bag.write("/device_0/sensor_1/Color_0/info/camera_info", bag.camera_info(0, "", cap.camera,
                                                                                  np.zeros(5), "Inverse Brown Conrady"), 0)
        bag.write("/device_0/sensor_0/Depth_0/tf/0", bag.transform(np.eye(4)), 0)
        bag.write("/device_0/sensor_1/Color_0/tf/0", bag.transform(depth2color), 0)
        for t, k in images:
            log = t - t0_ns  # the SDK's record time starts at 0; header stamps are the frames' (global) time
            bag.write(colour_topic, bag.image(t, "", cols[k], "rgb8"), log)
            bag.write(depth_topic, bag.image(t + 1_000_000, "", deps[k], "mono16"), log + 1_000_000)
    return {"stops": stops, "images": [t for t, _ in images], "topics": (colour_topic, depth_topic)}
