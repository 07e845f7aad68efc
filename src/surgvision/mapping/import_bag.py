"""Captures from robot recordings: a ROS bag (or a RealSense recording) becomes a capture folder.

A scrub-nurse robot records its eye-in-hand camera and its arm as ROS topics: colour images, an
aligned depth image, the camera info and the ``tf`` tree. :func:`import_bag` picks the views (at
given stamps, or wherever the arm stood still long enough, as it does at each viewpoint of the MVVS
paper's Eq. 3 plan), takes each view's robot pose ``ee2base`` from tf at the image's stamp
(interpolated, :class:`~surgvision.io.tf_tree.TfBuffer`) and the hand-eye ``cam2ee`` from a static
transform in the bag or from the caller, and writes the capture folder that ``table detect`` and
``table map`` read: ``rgb/view_K.png``, ``depth/view_K.png`` (16-bit), ``bag_import.json`` (where each
view came from) and ``capture.json`` last, each atomically, so a folder without ``capture.json`` is
unfinished. Colour with lens distortion is undistorted onto the same ``K``; a depth stream in its own
camera (a RealSense recording's) is reprojected into the colour camera
(:mod:`surgvision.geometry.registration`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from surgvision.errors import InputError
from surgvision.geometry.camera import PinholeCamera
from surgvision.geometry.poses import check_transform, invert, rotation_angle, xyzabc_from_matrix
from surgvision.geometry.registration import align_depth, has_distortion, remap, undistort_maps
from surgvision.io.atomic import atomic_path, write_json
from surgvision.io.ros_messages import decode_camera_info, decode_depth, decode_image, decode_transform
from surgvision.io.rosbag import (
    CAMERA_INFO_TYPE,
    IMAGE_TYPES,
    TF_TYPE,
    Recording,
    camera_info_topic_for,
    format_stamp,
    is_realsense_layout,
    realsense_depth_units_topic,
    realsense_extrinsics_topics,
    stamp_ns,
    topics_of_type,
)
from surgvision.io.tf_tree import TfBuffer, matrices_from_quaternions
from surgvision.log import logger
from surgvision.mapping.capture import Capture, View, capture_to_dict

DEFAULT_CLASSES = [f"C{i:02d}" for i in range(18)]  # as read_a0: the 18 instruments of the MVVS set
STILL_TOL_MM = 1.0
STILL_TOL_DEG = 0.25
SYNC_TOL_S = 0.05
AT_TOL_S = 0.1
IMPORT_FORMAT = "surgvision.bag_import"
FLOAT_DEPTH_SCALE_MM = 0.1  # 32FC1 depth is stored in 0.1 mm units (up to 6.5 m)


@dataclass
class _Frame:
    """Where an image message lies in the recording."""

    stamp: int
    log_ns: int
    bag: int
    frame_id: str


@dataclass
class _Scan:
    """What one pass over the recording gathers (every message but the image pixels)."""

    colour: list
    depth: list
    infos: list
    depth_infos: list
    tf: TfBuffer
    depth_units_m: float | None
    extrinsics: dict


def _check_topic(rec: Recording, topic: str, types, field: str, what: str) -> None:
    have = rec.topics.get(topic)
    if have is None:
        cands = ", ".join(topics_of_type(rec.topics, types)) or "none"
        raise InputError(f"no topic {topic} in the bag ({what} topics there: {cands})", rec.name, field)
    if have not in types:
        raise InputError(f"topic {topic} is {have}, not {' or '.join(types)}", rec.name, field)


def _frame(msg, log_ns: int, bag: int, topic: str, warned: set) -> _Frame:
    s = stamp_ns(msg.header.stamp)
    if s == 0:  # some drivers leave the stamp empty: the record time is the best we have
        if topic not in warned:
            logger.warning("%s: header stamps are 0; using the bag's record times", topic)
            warned.add(topic)
        s = log_ns
    return _Frame(s, log_ns, bag, msg.header.frame_id.lstrip("/"))


def _scan(rec: Recording, image_topic, depth_topic, info_topic, depth_info_topic) -> _Scan:
    tf_topics = topics_of_type(rec.topics, TF_TYPE)
    units_topic = realsense_depth_units_topic(depth_topic) if depth_topic else None
    ext_topics = realsense_extrinsics_topics(image_topic, rec.topics)
    if depth_topic:
        ext_topics += realsense_extrinsics_topics(depth_topic, rec.topics)
    want = set(tf_topics) | {image_topic, info_topic} | set(ext_topics)
    want |= {t for t in (depth_topic, depth_info_topic, units_topic) if t and t in rec.topics}
    sc = _Scan([], [], [], [], TfBuffer(rec.name), None, {})
    warned: set = set()
    for topic, log_ns, bag, msg in rec.messages(want):
        if topic == image_topic:
            sc.colour.append(_frame(msg, log_ns, bag, topic, warned))
        if topic == depth_topic:
            sc.depth.append(_frame(msg, log_ns, bag, topic, warned))
        if topic == info_topic:
            sc.infos.append(decode_camera_info(msg, rec.name, topic))
        if topic == depth_info_topic:
            sc.depth_infos.append(decode_camera_info(msg, rec.name, topic))
        if topic in tf_topics:
            sc.tf.add_message(msg, static=topic.endswith("tf_static"))
        if topic == units_topic:
            sc.depth_units_m = float(str(np.float32(msg.data)))  # a float32's shortest decimal: 1e-04, not 1.00000005e-04
        if topic in ext_topics:
            sc.extrinsics[topic] = decode_transform(msg, rec.name, topic)
    for frames in (sc.colour, sc.depth):
        frames.sort(key=lambda f: f.stamp)
    if not sc.colour:
        raise InputError(f"no messages on {image_topic}", rec.name, "image_topic")
    if not sc.infos:
        raise InputError(f"no messages on {info_topic}", rec.name, "camera_info_topic")
    if depth_topic and not sc.depth:
        raise InputError(f"no messages on {depth_topic}", rec.name, "depth_topic")
    return sc


def _nearest(frames: list, stamp: int) -> int:
    """Index of the frame whose stamp is nearest ``stamp`` (frames sorted by stamp)."""
    stamps = np.array([f.stamp for f in frames], dtype=np.int64)
    i = int(np.searchsorted(stamps, stamp))
    cands = [j for j in (i - 1, i) if 0 <= j < len(frames)]
    return min(cands, key=lambda j: abs(int(stamps[j]) - stamp))


def _select_at(sc: _Scan, at_ns: list, base: str, ee: str, tol_s: float, source) -> list:
    picks = []
    for k, s in enumerate(at_ns):
        i = _nearest(sc.colour, s)
        gap = abs(sc.colour[i].stamp - s) / 1e9
        if gap > tol_s:
            raise InputError(f"no image within {tol_s:g} s of stamp {format_stamp(s)} (the nearest is "
                             f"{format_stamp(sc.colour[i].stamp)})", source, "at")
        if i in picks:
            raise InputError(f"stamp {format_stamp(s)} picks the same image as an earlier one", source, "at")
        picks.append(i)
    stamps = [sc.colour[i].stamp for i in picks]
    return list(zip(picks, sc.tf.lookup(base, ee, stamps)))


def still_stretches(stamps, ee2base, still_s: float, tol_mm: float = STILL_TOL_MM,
                    tol_deg: float = STILL_TOL_DEG) -> list:
    """The stretches of consecutive images over which the arm stood still for at least ``still_s``.

    A stretch grows while every pose stays within ``tol_mm`` and ``tol_deg`` of its first pose; the
    robot stops at each viewpoint of the plan (Eq. 3) to take the view, so each stop is one view.

    Parameters
    ----------
    stamps : (N,) array_like of int
        Image stamps (ns), increasing.
    ee2base : (N, 4, 4) array_like
        The robot pose at each stamp (mm).
    still_s : float
        Shortest stop that counts, seconds.
    tol_mm, tol_deg : float
        How far the end effector may move (translation, rotation angle) and still be standing.

    Returns
    -------
    list of (first, last)
        Index ranges (inclusive) of the stops, in time order.

    Raises
    ------
    InputError
        ``still_s`` not positive.
    """
    if not still_s > 0:
        raise InputError(f"must be a positive number of seconds, got {still_s!r}", field="still")
    s = np.asarray(stamps, dtype=np.int64)
    T = np.asarray(ee2base, dtype=float)
    tol_rad = np.radians(tol_deg)
    out, first = [], 0
    for j in range(1, len(s) + 1):
        if j < len(s):
            moved = np.linalg.norm(T[j, :3, 3] - T[first, :3, 3]) > tol_mm
            turned = rotation_angle(T[first, :3, :3].T @ T[j, :3, :3]) > tol_rad
            if not (moved or turned):
                continue
        if (s[j - 1] - s[first]) / 1e9 >= still_s:
            out.append((first, j - 1))
        first = j
    return out


def _select_still(sc: _Scan, still_s: float, base: str, ee: str, tol_mm: float, tol_deg: float, source) -> list:
    stamps = np.array([f.stamp for f in sc.colour], dtype=np.int64)
    idx = np.nonzero(sc.tf.covered(base, ee, stamps))[0]
    if idx.size == 0:
        raise InputError(f"no image lies within the tf samples of {ee} -> {base}", source, "tf")
    poses = sc.tf.lookup(base, ee, stamps[idx])
    picks = []
    for a, b in still_stretches(stamps[idx], poses, still_s, tol_mm, tol_deg):
        mid = (stamps[idx[a]] + stamps[idx[b]]) // 2  # the middle of the stop: settled, not yet leaving
        k = a + int(np.argmin(np.abs(stamps[idx[a:b + 1]] - mid)))
        picks.append((int(idx[k]), poses[k]))
    if not picks:
        raise InputError(f"the arm never stood still for {still_s:g} s (within {tol_mm:g} mm and {tol_deg:g} deg) "
                         f"in {len(idx)} posed images", source, "still")
    return picks


def _camera(info, image_topic: str, source, field: str):
    """Pinhole intrinsics and the undistortion maps (None when the image needs none)."""
    if info.binned_or_cropped:
        raise InputError("binned or cropped camera info (binning, roi) is not supported", source, field)
    rect = image_topic.rsplit("/", 1)[-1].startswith("image_rect") or "/image_rect" in image_topic
    if rect and np.any(info.P[:3, :3]):  # a rectified image: its pinhole model is P
        K, maps = info.P[:3, :3], None
    else:
        K = info.K
        maps = (undistort_maps(K, info.D, info.distortion_model, (info.width, info.height), source, field)
                if has_distortion(info.D) else None)
    # capture.json's ranges, checked here so that the error names the bag and the message's field
    intrinsics = {"fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2]),
                  "width": info.width, "height": info.height}
    cam = PinholeCamera.from_dict(intrinsics, source, "camera_info")
    return cam, maps


def _matrix(t_q) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = matrices_from_quaternions(t_q[1])
    T[:3, 3] = t_q[0]
    return T


def _depth_geometry(sc: _Scan, cam: PinholeCamera, info, depth_topic, image_topic, stamp: int, source):
    """How depth reaches the colour pixels: None (recorded aligned), or (depth camera, its
    undistortion maps, depth2color) for :func:`align_depth`."""
    if not sc.depth_infos:
        return None, "as recorded (no depth camera info: taken as aligned to colour)"
    di = min(sc.depth_infos, key=lambda i: abs(i.stamp_ns - stamp))
    same = (di.width, di.height) == (info.width, info.height) and np.allclose(di.K, info.K, rtol=1e-6, atol=1e-6)
    same_d = (np.allclose(di.D, info.D, atol=1e-12) if di.D.size == info.D.size
              else not (has_distortion(di.D) or has_distortion(info.D)))
    if same and same_d:
        return None, "as recorded (same camera info as colour)"
    dcam, dmaps = _camera(di, depth_topic, source, "depth_camera_info_topic")
    rs_c = realsense_extrinsics_topics(image_topic, sc.extrinsics)
    rs_d = realsense_extrinsics_topics(depth_topic, sc.extrinsics)
    groups = {t.rsplit("/", 1)[1] for t in rs_c} & {t.rsplit("/", 1)[1] for t in rs_d}
    if groups:  # both streams' extrinsics from one reference stream: depth2color = ref2color @ depth2ref
        g = sorted(groups)[0]
        ref2c = _matrix(sc.extrinsics[next(t for t in rs_c if t.endswith(f"/{g}"))])
        ref2d = _matrix(sc.extrinsics[next(t for t in rs_d if t.endswith(f"/{g}"))])
        return (dcam, dmaps, ref2c @ invert(ref2d)), f"reprojected into colour (RealSense extrinsics group {g})"
    cframe = sc.colour[0].frame_id or info.frame_id
    dframe = sc.depth[0].frame_id or di.frame_id
    known = set(sc.tf.frames)
    if cframe and dframe and {cframe, dframe} <= known:
        if sc.tf.is_static(cframe, dframe):
            T = sc.tf.lookup(cframe, dframe, [stamp])[0]
            return (dcam, dmaps, T), f"reprojected into colour (tf {dframe} -> {cframe})"
    raise InputError(f"the depth image is not aligned to the colour image (its camera info differs) and the bag has "
                     f"no fixed transform from its frame {dframe!r} to the colour frame {cframe!r}: record the "
                     "aligned depth (e.g. /camera/aligned_depth_to_color/image_raw)", source, "depth_topic")


def _hand_eye(sc: _Scan, info, ee: str, cam2ee, stamp: int, source):
    """``cam2ee``: the caller's, else the static tf chain from the image's frame to the end effector."""
    cframe = sc.colour[0].frame_id or info.frame_id
    from_tf = None
    if cframe and {cframe, ee} <= set(sc.tf.frames):
        try:
            if sc.tf.is_static(ee, cframe):
                from_tf = sc.tf.lookup(ee, cframe, [stamp])[0]
        except InputError:
            from_tf = None  # the frames do not connect: no hand-eye in the bag
    if cam2ee is not None:
        cam2ee = check_transform(cam2ee, field="hand_eye")
        if from_tf is not None:
            d = np.linalg.norm(from_tf[:3, 3] - cam2ee[:3, 3])
            a = np.degrees(rotation_angle(from_tf[:3, :3].T @ cam2ee[:3, :3]))
            logger.info("the given hand-eye is used; the bag's static %s -> %s differs by %.2f mm, %.3f deg",
                        cframe, ee, d, a)
        return cam2ee, "given"
    if from_tf is None:
        raise InputError(f"no hand-eye: the bag has no fixed tf chain from the camera frame {cframe!r} to {ee!r}; "
                         "give one (cam2ee or ee2cam, e.g. from 'table calibrate')", source, "hand_eye")
    return from_tf, f"tf {cframe} -> {ee}"


def _depth_mm(rec, sc, frame: _Frame, depth_topic, geom, cam, maps, source) -> tuple:
    msg = rec.message_at(depth_topic, frame.bag, frame.log_ns)
    values, mm_per_unit = decode_depth(msg, sc.depth_units_m, source, depth_topic)
    mm = values.astype(np.float64) * mm_per_unit
    if geom is None:
        if mm.shape != (cam.height, cam.width):
            raise InputError(f"depth image is {mm.shape[1]}x{mm.shape[0]} but the colour image is "
                             f"{cam.width}x{cam.height}", source, "depth_topic")
        if maps is not None:
            mm = remap(mm, maps, nearest=True)
    else:
        dcam, dmaps, depth2color = geom
        if mm.shape != (dcam.height, dcam.width):
            raise InputError(f"depth image is {mm.shape[1]}x{mm.shape[0]} but its camera info says "
                             f"{dcam.width}x{dcam.height}", source, "depth_topic")
        if dmaps is not None:
            mm = remap(mm, dmaps, nearest=True)
        mm = align_depth(mm, dcam.K, depth2color, cam.K, (cam.width, cam.height))
    scale = mm_per_unit if values.dtype == np.uint16 else FLOAT_DEPTH_SCALE_MM
    return mm, scale


def _quantise(mm: np.ndarray, scale: float) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        q = np.rint(mm / scale)
        q[~np.isfinite(q) | (q <= 0) | (q > 65535)] = 0  # beyond the 16-bit range: invalid, not clipped
    return q.astype(np.uint16)


def _write_view(rec, sc: _Scan, vid: int, f: _Frame, ee2base, out: Path, image_topic, depth_topic, cam, maps, geom,
                sync_tol_s: float, src):
    """Write one view's colour and depth images; returns its View, its record and the depth scale."""
    rgb = decode_image(rec.message_at(image_topic, f.bag, f.log_ns), src, image_topic)
    if rgb.shape[:2] != (cam.height, cam.width):
        raise InputError(f"image at {format_stamp(f.stamp)} is {rgb.shape[1]}x{rgb.shape[0]} but the camera "
                         f"info says {cam.width}x{cam.height}", src, "image_topic")
    if maps is not None:
        rgb = remap(rgb, maps)
    record = {"id": vid, "stamp": format_stamp(f.stamp)}
    img_path, depth_path, scale = out / "rgb" / f"view_{vid}.png", None, 1.0
    with atomic_path(img_path) as tmp:
        cv2.imwrite(str(tmp), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
    if depth_topic:
        j = _nearest(sc.depth, f.stamp)
        gap = abs(sc.depth[j].stamp - f.stamp) / 1e9
        if gap > sync_tol_s:
            raise InputError(f"no depth image within {sync_tol_s:g} s of the image at {format_stamp(f.stamp)} "
                             f"(nearest {gap:.3f} s away)", src, "depth_topic")
        mm, scale = _depth_mm(rec, sc, sc.depth[j], depth_topic, geom, cam, maps, src)
        depth_path = out / "depth" / f"view_{vid}.png"
        with atomic_path(depth_path) as tmp:
            cv2.imwrite(str(tmp), _quantise(mm, scale))
        record["depth_stamp"] = format_stamp(sc.depth[j].stamp)
    pose = xyzabc_from_matrix(ee2base, src, "tf")
    return View(vid, pose, ee2base, image=img_path, depth=depth_path), record, scale


def import_bag(bags, out, image_topic: str, *, depth_topic: str | None = None, camera_info_topic: str | None = None,
               base_frame: str = "base_link", ee_frame: str = "tool0", at=None, still_s: float | None = None,
               cam2ee=None, classes=None, name: str | None = None, still_tol_mm: float = STILL_TOL_MM,
               still_tol_deg: float = STILL_TOL_DEG, sync_tol_s: float = SYNC_TOL_S, at_tol_s: float = AT_TOL_S) -> dict:
    """Write a capture folder from a robot recording (ROS 1/2 bags, RealSense recordings).

    The views (section "Preparation and generation of the data" of the MVVS paper: images with
    their robot poses, home view first) are the images nearest the stamps ``at`` (in that order),
    or the middle image of each stop of the arm of at least ``still_s`` seconds (in time order: the
    recording should start at the home pose). Each view's ``ee2base`` (Eq. 1) is the tf chain
    ``ee_frame -> base_frame`` at the image's stamp; its depth is the depth image nearest in stamp.

    Parameters
    ----------
    bags : list of str or Path
        One recording, possibly in several bags (e.g. the camera's RealSense ``.bag`` and the
        robot's tf bag; their stamps must share a clock).
    out : str or Path
        The capture folder to write; it must not hold a finished capture.
    image_topic : str
        ``sensor_msgs/Image`` or ``CompressedImage`` colour topic.
    depth_topic : str, optional
        Depth aligned to colour (``16UC1`` mm, ``32FC1`` m, RealSense ``mono16``); or a depth stream
        with its own camera info and a fixed transform to the colour camera (tf, or the RealSense
        extrinsics), which is reprojected. None: a capture without clouds (map it with a table plane).
    camera_info_topic : str, optional
        Default: the image topic's sibling (``<ns>/camera_info``, RealSense ``<stream>/info/camera_info``).
    base_frame, ee_frame : str
        tf frames of the robot base and the end effector (mm, ROS metres converted).
    at : list of int, optional
        Stamps (ns) of the views; exclusive with ``still_s``.
    still_s : float, optional
        Take a view wherever the arm stood still this long (within ``still_tol_mm`` and ``still_tol_deg``).
    cam2ee : (4, 4) array_like, optional
        Hand-eye (mm); default: the fixed tf chain from the image's frame to ``ee_frame``.
    classes : list of str, optional
        The capture's class names (those of the detector that will run on it); default ``C00..C17``.
    name : str, optional
        Capture name; default the folder's name.
    still_tol_mm, still_tol_deg, sync_tol_s, at_tol_s : float
        Tolerances: standing still; depth to colour stamps; an ``at`` stamp to its image.

    Returns
    -------
    dict
        ``capture`` (name), ``out``, ``views``, ``images`` (colour messages in the recording),
        ``hand_eye`` (where it came from), ``depth`` (how it was aligned), ``stamps`` (per view) and
        ``seconds``.

    Raises
    ------
    InputError
        rosbags missing (extra ``ros``), an unreadable bag, a missing topic, a tf chain that does not
        connect or does not cover a view's stamp, depth of another size than colour that cannot be
        aligned, an unknown image encoding or distortion model, no hand-eye, no still stretch, a
        finished capture in ``out``; the message names the bag and the field.
    """
    t0 = time.perf_counter()
    out = Path(out)
    if (at is None) == (still_s is None):
        raise InputError("give either stamps or a still time", field="at, still")
    if at is not None and not len(at):
        raise InputError("no stamps given", field="at")
    if (out / "capture.json").exists():
        raise InputError("already holds a capture; choose another folder or remove it", out / "capture.json", "out")
    classes = list(classes) if classes else list(DEFAULT_CLASSES)
    with Recording(bags) as rec:
        src = rec.name
        _check_topic(rec, image_topic, IMAGE_TYPES, "image_topic", "image")
        if depth_topic:
            _check_topic(rec, depth_topic, IMAGE_TYPES, "depth_topic", "image")
        info_topic = camera_info_topic or camera_info_topic_for(image_topic, rec.topics)
        if info_topic is None:
            cands = ", ".join(topics_of_type(rec.topics, CAMERA_INFO_TYPE)) or "none"
            raise InputError(f"no camera info beside {image_topic}; name its topic (CameraInfo topics there: {cands})",
                             src, "camera_info_topic")
        _check_topic(rec, info_topic, (CAMERA_INFO_TYPE,), "camera_info_topic", "camera info")
        depth_info_topic = camera_info_topic_for(depth_topic, rec.topics) if depth_topic else None
        if depth_info_topic == info_topic:
            depth_info_topic = None
        sc = _scan(rec, image_topic, depth_topic, info_topic, depth_info_topic)
        picks = (_select_at(sc, list(at), base_frame, ee_frame, at_tol_s, src) if at is not None else
                 _select_still(sc, still_s, base_frame, ee_frame, still_tol_mm, still_tol_deg, src))
        home_stamp = sc.colour[picks[0][0]].stamp
        info = min(sc.infos, key=lambda i: abs(i.stamp_ns - home_stamp))
        cam, maps = _camera(info, image_topic, src, "camera_info_topic")
        hand_eye, he_src = _hand_eye(sc, info, ee_frame, cam2ee, home_stamp, src)
        geom, depth_how = (_depth_geometry(sc, cam, info, depth_topic, image_topic, home_stamp, src) if depth_topic
                           else (None, "none"))
        views, records, scale = [], [], 1.0
        for vid, (i, ee2base) in enumerate(picks, start=1):
            view, record, scale = _write_view(rec, sc, vid, sc.colour[i], ee2base, out, image_topic, depth_topic, cam,
                                              maps, geom, sync_tol_s, src)
            views.append(view)
            records.append(record)
    cap = Capture(out, cam, hand_eye, classes, views, depth_scale_mm=float(scale), name=name or out.name)
    write_json(out / "bag_import.json", {
        "format": IMPORT_FORMAT, "version": 1, "bags": [str(p) for p in rec.paths],
        "layout": "realsense" if is_realsense_layout(rec.topics) else "ros",
        "image_topic": image_topic, "depth_topic": depth_topic, "camera_info_topic": info_topic,
        "base_frame": base_frame, "ee_frame": ee_frame,
        "selection": ({"at": [format_stamp(s) for s in at]} if at is not None else
                      {"still_s": still_s, "tol_mm": still_tol_mm, "tol_deg": still_tol_deg}),
        "hand_eye": he_src, "undistorted": maps is not None, "depth": depth_how,
        "distortion": {"model": info.distortion_model, "D": info.D.tolist()}, "views": records})
    write_json(out / "capture.json", capture_to_dict(cap))
    return {"capture": cap.name, "out": str(out), "views": len(views), "images": len(sc.colour), "hand_eye": he_src,
            "depth": depth_how, "stamps": [r["stamp"] for r in records],
            "seconds": round(time.perf_counter() - t0, 3)}
