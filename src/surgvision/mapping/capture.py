"""Captures: a folder of views with robot poses, point clouds and per-view predictions.

Format (``capture.json`` beside ``rgb/``, ``xyz/`` or ``depth/``)::

    {"format": "surgvision.capture", "version": 1,
     "pose_convention": "xyzabc_zyx_mm_rad",          # R = Rz(A) Ry(B) Rx(C)
     "intrinsics": {"fx", "fy", "cx", "cy", "width", "height"},
     "cam2ee": [[4x4]]            # or "ee2cam" (the paper's X)
     "classes": ["C00", ...],     # category id c is classes[c - 1]; may be absent until 'table detect'
     "images_root": "/data/A0",   # optional: view images relative to this folder, not to the capture's
     "selfcal": {...},            # optional: what 'table selfcal' estimated (residual, std, stats)
     "table_plane": {"normal": [..], "offset": d},    # optional; else RANSAC on the clouds
     "depth_scale_mm": 1.0,       # for depth PNGs
     "views": [{"id": 1, "pose": [X, Y, Z, A, B, C], "image": "rgb/view_1.png",
                "xyz": "xyz/view_1.npy" | "depth": "depth/view_1.png"}, ...],   # home view first
     "predictions": "predictions.json",               # COCO results, image_id = view id
     "ground_truth": {"location_map": "gt.geojson"} | {"coco": "gt_home.json"}}

The authors' A0 layout (``rgb/view_K.png``, ``pose/pose.npy``) is read as is by :func:`read_a0`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from surgvision.errors import InputError
from surgvision.geometry.camera import PinholeCamera, check_cloud, valid_depth
from surgvision.geometry.plane import Plane, fit_plane_ransac
from surgvision.geometry.poses import (
    check_transform,
    invert,
    matrix_from_xyzabc,
    read_pose_array,
    rotation_angle,
    transform_points,
    xyzabc_from_matrix,
)
from surgvision.io.coco import read_results
from surgvision.io.fields import array, check_keys, integer, mapping, number, numbers, path_inside, string
from surgvision.io.images import read_depth
from surgvision.io.jsonfile import read_json
from surgvision.log import logger

FORMAT = "surgvision.capture"
VERSION = 1
POSE_CONVENTION = "xyzabc_zyx_mm_rad"

#: positions (robot poses, hand-eye translations) beyond 100 m from the base are mistakes, mm
MAX_POSITION_MM = 1e5
#: pose angles beyond a turn and a bit are mistakes (degrees given as radians), rad
MAX_ANGLE_RAD = 7.0
#: depth scales accepted, mm per unit: (0, 100]
MAX_DEPTH_SCALE_MM = 100.0
#: two descriptions of one transform (pose and ee2base, cam2ee and ee2cam) must agree this well
AGREE_MM, AGREE_RAD = 0.01, 1e-4
#: the largest view id (COCO image ids are 32-bit in most tools)
MAX_VIEW_ID = 2**31 - 1

CAPTURE_KEYS = ("format", "version", "name", "pose_convention", "intrinsics", "cam2ee", "ee2cam", "classes",
                "table_plane", "depth_scale_mm", "views", "predictions", "ground_truth", "predicted_by",
                "images_root", "selfcal")
VIEW_KEYS = ("id", "pose", "ee2base", "image", "xyz", "depth")
A0_CONFIG_KEYS = ("intrinsics", "cam2ee", "ee2cam", "table_plane", "classes", "predictions")


@dataclass
class View:
    """One viewpoint: robot pose and where its files are.

    Attributes
    ----------
    id : int
        View id; the ``image_id`` of its predictions.
    pose : (6,) ndarray
        End-effector pose ``(X, Y, Z, A, B, C)``, mm and radians, ``R = Rz(A) Ry(B) Rx(C)``.
    ee2base : (4, 4) ndarray
        The robot pose as a transform (the paper's ``0T_EE`` of Eq. 1): from ``pose``, or the
        view's own ``ee2base`` entry when given.
    image : Path, optional
        RGB image.
    xyz : Path, optional
        Organized point cloud ``.npy`` (camera frame, mm).
    depth : Path, optional
        16-bit depth PNG (``depth_scale_mm`` per unit); a view has ``xyz`` or ``depth``, not both.
    """

    id: int
    pose: np.ndarray
    ee2base: np.ndarray
    image: Path | None = None
    xyz: Path | None = None
    depth: Path | None = None


@dataclass
class Capture:
    """A multi-view capture of one instrument arrangement.

    Section "Preparation and generation of the data": views from a home pose and random poses
    around it (Eq. 3), each with an image and a point cloud.

    Attributes
    ----------
    root : Path
        Capture folder; relative paths of ``capture.json`` are resolved against it.
    camera : PinholeCamera
        Intrinsics.
    cam2ee : (4, 4) ndarray
        Hand-eye transform, the paper's ``X^-1`` (Eq. 1).
    classes : list of str
        Class names: class id ``k`` (0-based) is ``classes[k]``, COCO category id ``k + 1``; empty
        for a capture written by ``table selfcal`` until ``table detect`` gives it the model's.
    views : list of View
        Views in capture order; the first is the home view.
    table_plane : Plane, optional
        The table plane (base frame); None until given or fitted by :meth:`plane`.
    predictions : Path, optional
        COCO results file of the views' predictions (``image_id`` = view id).
    ground_truth : dict
        ``{"location_map": Path}`` and/or ``{"coco": Path}``; empty without ground truth.
    depth_scale_mm : float
        Millimetres per unit of the depth PNGs.
    source : Path, optional
        The file the capture was read from, named in error messages.
    name : str
        Capture name (``name`` in ``capture.json``, else the folder name).
    """

    root: Path
    camera: PinholeCamera
    cam2ee: np.ndarray
    classes: list
    views: list
    table_plane: Plane | None = None
    predictions: Path | None = None
    ground_truth: dict = field(default_factory=dict)
    depth_scale_mm: float = 1.0
    source: Path | None = None
    name: str = ""
    images_root: Path | None = None
    _clouds: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def view_ids(self) -> list:
        """The view ids, in capture order."""
        return [v.id for v in self.views]

    @property
    def home(self) -> View:
        """The home view (the first): ESV and the ground truth are taken there."""
        return self.views[0]

    def category_ids(self) -> list:
        """COCO category ids of the classes.

        Returns
        -------
        list of int
            ``1 .. len(classes)`` (1-based, ``category_id = class_id + 1``).
        """
        return list(range(1, len(self.classes) + 1))

    def load_cloud(self, view: View) -> np.ndarray | None:
        """The view's organized cloud (camera frame, mm), or None when the capture has none.

        Clouds are read once and kept: the plane fit and the lifting both need them.

        Parameters
        ----------
        view : View
            One of the capture's views.

        Returns
        -------
        (H, W, 3) float ndarray or None
            From the view's ``.npy`` or its depth PNG (scaled by ``depth_scale_mm``); None when the
            view has neither.

        Raises
        ------
        InputError
            A missing or corrupt file, or a cloud or depth image of another size than the camera's.
        """
        if view.id not in self._clouds:
            try:
                self._clouds[view.id] = self._read_cloud(view)
            except InputError as e:
                if e.field is not None and e.field.startswith("views["):
                    raise
                # the file is named by the error; name the capture's field that points at it too
                k = self.views.index(view)
                key = "xyz" if view.xyz is not None else "depth"
                raise InputError(e.reason, e.source, f"views[{k}].{key}") from None
        return self._clouds[view.id]

    def _read_cloud(self, view: View) -> np.ndarray | None:
        if view.xyz is not None:
            try:
                arr = np.load(view.xyz, allow_pickle=False)
            except FileNotFoundError:
                raise InputError("point cloud file not found", source=view.xyz) from None
            except (ValueError, OSError, EOFError) as e:
                raise InputError(f"corrupt point cloud: {e}", source=view.xyz) from None
            cloud = check_cloud(arr, self.camera, source=view.xyz, field="xyz")
            if not valid_depth(cloud).any():
                logger.warning("%s: no valid depth at all; every corner falls back to the table plane", view.xyz)
            return cloud
        if view.depth is not None:
            d = read_depth(view.depth, (self.camera.height, self.camera.width))
            return self.camera.cloud_from_depth(d.astype(np.float32) * self.depth_scale_mm)
        return None

    def plane(self, max_points_per_view: int = 4000, seed: int = 0) -> Plane:
        """The table plane: given in the capture, else fitted by RANSAC on all views' clouds.

        The common plane of section "Projection onto a common plane". A fitted plane is kept in
        ``table_plane``, so later calls return it whatever their arguments.

        Parameters
        ----------
        max_points_per_view : int
            Valid points drawn at random from each view's cloud (lifted with Eq. 1) for the fit.
        seed : int
            Seed of the sampling and of RANSAC.

        Returns
        -------
        Plane
            ``n . p = d`` in the base frame, normal up.

        Raises
        ------
        InputError
            No table plane and no point clouds, a cloud that cannot be read, or too few points on a
            plane.
        """
        if self.table_plane is not None:
            return self.table_plane
        rng = np.random.default_rng(seed)
        pts = []
        for v in self.views:
            cloud = self.load_cloud(v)
            if cloud is None:
                continue
            P = cloud.reshape(-1, 3)[valid_depth(cloud).reshape(-1)]
            if len(P) > max_points_per_view:
                P = P[rng.choice(len(P), max_points_per_view, replace=False)]
            pts.append(transform_points(v.ee2base @ self.cam2ee, P))
        if not pts:
            raise InputError("no point clouds and no table_plane: the corners cannot be lifted without the "
                             "table plane (capture.json table_plane, or a plane given with the capture)",
                             source=self.source,
                             field="table_plane")
        plane, _ = fit_plane_ransac(np.concatenate(pts), seed=seed)
        self.table_plane = plane
        return plane


def _rel(root: Path, value, source, fld) -> Path | None:
    return None if value is None else path_inside(root, value, source, fld)


def check_rigid(T, source, fld) -> np.ndarray:
    """A rigid transform read from a file (:func:`~surgvision.geometry.poses.check_transform`) whose
    translation is within :data:`MAX_POSITION_MM` (100 m).

    Parameters
    ----------
    T : object
        The value read: a 4x4 nested list of numbers.
    source : str or Path
        The file, named in errors.
    fld : str
        The field, named in errors.

    Returns
    -------
    (4, 4) float ndarray

    Raises
    ------
    InputError
        Not a 4x4 array of numbers (strings and booleans are refused), not rigid, or a translation
        beyond 100 m.
    """
    M = check_transform(array(T, (4, 4), source, fld), source, fld)
    if np.abs(M[:3, 3]).max() > MAX_POSITION_MM:
        raise InputError(f"translation {M[:3, 3].tolist()} mm is beyond 100 m", source, fld)
    return M


def _disagreement(A, B) -> tuple[float, float]:
    """Translation (mm) and rotation (rad) between two transforms meant to be equal."""
    D = invert(A) @ B
    return float(np.linalg.norm(D[:3, 3])), rotation_angle(D[:3, :3])


def hand_eye_from_dict(d: dict, source, prefix: str = "") -> np.ndarray:
    """``cam2ee`` from ``{"cam2ee": 4x4}`` or ``{"ee2cam": 4x4}`` (the paper's X), validated.

    Parameters
    ----------
    d : dict
        Holds ``cam2ee`` or ``ee2cam``, a 4x4 nested list; when both are given they must be each
        other's inverse (within 0.01 mm and 1e-4 rad).
    source : str or Path
        The file ``d`` came from, for error messages.
    prefix : str
        Prefix of the field names in error messages.

    Returns
    -------
    (4, 4) ndarray
        ``cam2ee``, the paper's ``X^-1`` (Eq. 1).

    Raises
    ------
    InputError
        Neither key, a matrix that is not a rigid transform (or moves more than 100 m), or two that
        disagree.
    """
    if "cam2ee" not in d and "ee2cam" not in d:
        raise InputError("missing hand-eye: give cam2ee (camera to end effector, OpenCV's "
                         "calibrateHandEye output) or ee2cam (the paper's X)", source, f"{prefix}cam2ee")
    cam2ee = check_rigid(d["cam2ee"], source, f"{prefix}cam2ee") if "cam2ee" in d else None
    if "ee2cam" in d:
        from_x = invert(check_rigid(d["ee2cam"], source, f"{prefix}ee2cam"))
        if cam2ee is None:
            return from_x
        dt, da = _disagreement(cam2ee, from_x)
        if dt > AGREE_MM or da > AGREE_RAD:
            raise InputError(f"cam2ee and ee2cam are both given but are not each other's inverse "
                             f"({dt:.3g} mm, {np.degrees(da):.3g} deg apart); give one of them", source,
                             f"{prefix}cam2ee, {prefix}ee2cam")
    return cam2ee


def check_pose(p, source, fld) -> np.ndarray:
    """A robot pose ``[X, Y, Z, A, B, C]`` as ``capture.json`` gives it, every number checked.

    Parameters
    ----------
    p : object
        The value read: a list of 6 numbers, X, Y, Z in mm and A, B, C in rad
        (``R = Rz(A) Ry(B) Rx(C)``, docs/conventions.md).
    source : str or Path or None
        The file (or request) it came from, named in errors.
    fld : str
        The field, named in errors.

    Returns
    -------
    (6,) ndarray

    Raises
    ------
    InputError
        Not 6 numbers (booleans and strings refused), a position beyond 100 m, or an angle beyond
        ±7 rad (degrees given for radians).
    """
    if not isinstance(p, list) or len(p) != 6:
        raise InputError("expected 6 numbers X, Y, Z (mm), A, B, C (rad)", source, fld)
    xyz = numbers(p[:3], 3, source, fld, -MAX_POSITION_MM, MAX_POSITION_MM)
    abc = numbers(p[3:], 3, source, fld, -MAX_ANGLE_RAD, MAX_ANGLE_RAD)
    return np.asarray(xyz + abc, dtype=float)


def _view_pose(v: dict, src, f) -> tuple[np.ndarray, np.ndarray]:
    """``(pose, ee2base)`` of a view given as ``pose``, ``ee2base`` or both (which must agree)."""
    if "pose" not in v and "ee2base" not in v:
        raise InputError("missing: give pose [X, Y, Z, A, B, C] (mm, rad) or ee2base (4x4)", src, f"{f}.pose")
    T = check_rigid(v["ee2base"], src, f"{f}.ee2base") if "ee2base" in v else None
    if "pose" not in v:
        return xyzabc_from_matrix(T, src, f"{f}.ee2base"), T
    pose = check_pose(v["pose"], src, f"{f}.pose")
    from_pose = matrix_from_xyzabc(pose, src, f"{f}.pose")
    if T is None:
        return pose, from_pose
    dt, da = _disagreement(T, from_pose)
    if dt > AGREE_MM or da > AGREE_RAD:
        raise InputError(f"pose and ee2base are both given but differ by {dt:.3g} mm and "
                         f"{np.degrees(da):.3g} deg; give one of them", src, f"{f}.pose, {f}.ee2base")
    return pose, T


def check_classes(classes, source, fld: str = "classes") -> list:
    """Class names: a non-empty list of unique, non-empty strings.

    Parameters
    ----------
    classes : object
        The value read.
    source : str or Path or None
        The file, named in errors.
    fld : str
        The field, named in errors.

    Returns
    -------
    list of str

    Raises
    ------
    InputError
        Not a non-empty list, a name that is not a non-empty string, or a repeated name.
    """
    if not isinstance(classes, list) or not classes:
        raise InputError("expected a non-empty list of class names", source, fld)
    for k, c in enumerate(classes):
        string(c, source, f"{fld}[{k}]")
    if len(set(classes)) != len(classes):
        raise InputError("class names must be unique", source, fld)
    return list(classes)


def _check_name(name, source) -> str:
    """A capture name: it names output files (``NAME_map.png``), so it must not be a path."""
    string(name, source, "name")
    if any(c in name for c in "/\\\x00") or name in (".", ".."):
        raise InputError(f"a capture name must not hold a path separator, got {name!r}", source, "name")
    return name


def read_capture(path: str | Path, calibrated: bool = True) -> Capture:
    """Read and validate a capture folder (or its ``capture.json``).

    Parameters
    ----------
    path : str or Path
        The capture folder or its ``capture.json`` (format in the module docstring).
    calibrated : bool
        Require the intrinsics and the hand-eye. ``table selfcal`` reads with False: a capture whose
        calibration was lost or never done is what it is for (``camera`` and ``cam2ee`` are then
        None where missing; whatever is given is still checked).

    Returns
    -------
    Capture
        Clouds are not read yet (:meth:`Capture.load_cloud`).

    Raises
    ------
    InputError
        An unreadable file, another format, version or pose convention, or an invalid or missing
        field (intrinsics, hand-eye, classes, table plane, depth scale, views, poses, paths,
        ground truth); the message names the field. Every field is checked for its type and a
        plausible range (``docs/formats.md``), and every path must lead inside the capture folder.
        An unknown key is warned about with the nearest known one (refused under ``--strict``).
    """
    path = Path(path)
    src = path / "capture.json" if path.is_dir() else path
    root = src.parent
    d = mapping(read_json(src, "capture"), src, None, "a capture object")
    if d.get("format") != FORMAT:
        raise InputError(f"format must be {FORMAT!r}, got {d.get('format')!r}", src, "format")
    if d.get("version") != VERSION or isinstance(d.get("version"), bool):
        raise InputError(f"unsupported version {d.get('version')!r} (this surgvision reads {VERSION})", src, "version")
    check_keys(d, CAPTURE_KEYS, src)
    conv = d.get("pose_convention", POSE_CONVENTION)
    if conv != POSE_CONVENTION:
        raise InputError(f"unsupported pose convention {conv!r}; expected {POSE_CONVENTION!r}", src, "pose_convention")
    name = _check_name(d["name"], src) if "name" in d else root.name
    if "intrinsics" not in d and calibrated:
        raise InputError("missing camera intrinsics", src, "intrinsics")
    camera = PinholeCamera.from_dict(d["intrinsics"], src) if "intrinsics" in d else None
    has_hand_eye = "cam2ee" in d or "ee2cam" in d
    cam2ee = hand_eye_from_dict(d, src) if has_hand_eye or calibrated else None
    # a capture written by 'table selfcal' has no classes until 'table detect' gives it the model's
    classes = check_classes(d.get("classes"), src) if "classes" in d else []
    images_root = _images_root(d["images_root"], root, src) if "images_root" in d else None
    if "selfcal" in d:
        mapping(d["selfcal"], src, "selfcal")
    plane = Plane.from_dict(d["table_plane"], src) if d.get("table_plane") is not None else None
    scale = number(d.get("depth_scale_mm", 1.0), src, "depth_scale_mm", 0.0, MAX_DEPTH_SCALE_MM, lo_open=True)
    if "predicted_by" in d:
        string(d["predicted_by"], src, "predicted_by")
    vs = d.get("views")
    if not isinstance(vs, list) or not vs:
        raise InputError("expected a non-empty list of views", src, "views")
    views, seen = [], set()
    for i, v in enumerate(vs):
        f = f"views[{i}]"
        mapping(v, src, f)
        check_keys(v, VIEW_KEYS, src, f)
        if "id" not in v:
            raise InputError("missing", src, f"{f}.id")
        vid = integer(v["id"], src, f"{f}.id", 0, MAX_VIEW_ID)
        if vid in seen:
            raise InputError(f"duplicate view id {vid}", src, f"{f}.id")
        seen.add(vid)
        pose, T = _view_pose(v, src, f)
        if v.get("xyz") is not None and v.get("depth") is not None:
            raise InputError("give xyz or depth, not both", src, f)
        views.append(View(vid, pose, T, _rel(images_root or root, v.get("image"), src, f"{f}.image"),
                          _rel(root, v.get("xyz"), src, f"{f}.xyz"), _rel(root, v.get("depth"), src, f"{f}.depth")))
    preds = _rel(root, d.get("predictions"), src, "predictions")
    gt = d.get("ground_truth") or {}
    if not isinstance(gt, dict) or not set(gt) <= {"location_map", "coco"}:
        raise InputError("expected {\"location_map\": path} or {\"coco\": path}", src, "ground_truth")
    gt = {k: _rel(root, p, src, f"ground_truth.{k}") for k, p in gt.items()}
    return Capture(root, camera, cam2ee, classes, views, plane, preds, gt, scale, src, name, images_root)


def _images_root(value, root: Path, src) -> Path:
    """``images_root``: the folder of views referenced, not copied (``table selfcal`` of the A0 layout).

    The one path of a capture that may lead out of its folder, and only to a folder of images: the
    views' ``image`` paths stay confined to it, and clouds, depth and predictions to the capture's.
    """
    string(value, src, "images_root")
    p = Path(value) if Path(value).is_absolute() else root / value
    if not p.is_dir():
        raise InputError(f"no such folder {value!r}", src, "images_root")
    return p


def capture_to_dict(cap: Capture) -> dict:
    """The JSON object of :func:`read_capture` (paths relative to the capture folder).

    Parameters
    ----------
    cap : Capture
        The capture; its paths must lie inside ``cap.root``.

    Returns
    -------
    dict
        The ``capture.json`` object: format, version, name, pose convention, intrinsics,
        ``cam2ee``, classes, the table plane when known, depth scale, views (id, pose and paths),
        predictions and ground truth.
    """
    def rel(p, root=cap.root):
        return None if p is None else Path(p).relative_to(root).as_posix()

    views = []
    for v in cap.views:
        e = {"id": v.id, "pose": [float(x) for x in v.pose]}
        for k in ("image", "xyz", "depth"):
            if getattr(v, k) is not None:
                e[k] = rel(getattr(v, k), cap.images_root if k == "image" and cap.images_root else cap.root)
        views.append(e)
    d = {"format": FORMAT, "version": VERSION, "name": cap.name, "pose_convention": POSE_CONVENTION,
         "intrinsics": cap.camera.to_dict(), "cam2ee": cap.cam2ee.tolist()}
    if cap.classes:
        d["classes"] = list(cap.classes)
    if cap.images_root is not None:
        d["images_root"] = str(cap.images_root)
    if cap.table_plane is not None:
        d["table_plane"] = cap.table_plane.to_dict()
    d["depth_scale_mm"] = cap.depth_scale_mm
    d["views"] = views
    if cap.predictions is not None:
        d["predictions"] = rel(cap.predictions)
    if cap.ground_truth:
        d["ground_truth"] = {k: rel(p) for k, p in cap.ground_truth.items()}
    return d


def is_a0_layout(path: str | Path) -> bool:
    """Whether ``path`` is in the MVVS authors' A0 layout (``rgb/view_K.png``, ``pose/pose.npy``).

    Parameters
    ----------
    path : str or Path
        A folder.

    Returns
    -------
    bool
        It has ``pose/pose.npy`` and an ``rgb`` folder.
    """
    path = Path(path)
    return (path / "pose" / "pose.npy").is_file() and (path / "rgb").is_dir()


def read_a0(path: str | Path, config: dict | None = None, sources: dict | None = None) -> Capture:
    """Read the MVVS authors' A0 layout (``rgb/view_K.png``, ``pose/pose.npy``) as a capture.

    Parameters
    ----------
    path : str or Path
        The A0 folder. ``pose.npy`` row K is the end-effector pose of view K (X, Y, Z in mm, A, B,
        C in rad, ``R = Rz(A) Ry(B) Rx(C)``).
    config : dict
        What the published data lacks: ``intrinsics``, ``cam2ee`` or ``ee2cam`` (the paper's X)
        and ``table_plane`` (A0 has no point clouds, so corners are lifted by the plane
        fallback); optional ``predictions`` (a COCO results path, ``image_id`` = K) and ``classes``.
    sources : dict, optional
        For error messages: the file each key of ``config`` came from.

    Returns
    -------
    Capture
        Views ordered by K; the first is taken as the home view.

    Raises
    ------
    InputError
        No views, a view without a pose row, or a missing or invalid setting (``classes`` as in
        ``capture.json``: unique non-empty strings).
    """
    path = Path(path)
    config = config or {}
    sources = sources or {}
    for src in set(sources.get(k) for k in config):
        check_keys({k: v for k, v in config.items() if sources.get(k) == src}, A0_CONFIG_KEYS, src)
    views = a0_views(path)
    missing = {}
    if "intrinsics" not in config:
        missing["intrinsics"] = "camera intrinsics"
    if "cam2ee" not in config and "ee2cam" not in config:
        missing["cam2ee"] = "hand-eye matrix (cam2ee or ee2cam)"
    if "table_plane" not in config:
        missing["table_plane"] = "table plane (A0 has no point clouds)"
    if missing:
        raise InputError("A0 layout lacks " + ", ".join(missing.values()), source=path, field=", ".join(missing))
    camera = PinholeCamera.from_dict(config["intrinsics"], sources.get("intrinsics"))
    cam2ee = hand_eye_from_dict(config, sources.get("cam2ee", sources.get("ee2cam")))
    plane = Plane.from_dict(config["table_plane"], sources.get("table_plane"))
    classes = (check_classes(config["classes"], sources.get("classes")) if config.get("classes") is not None
               else [f"C{i:02d}" for i in range(18)])
    preds = config.get("predictions")
    if preds is not None:
        string(preds, sources.get("predictions"), "predictions")
    return Capture(path, camera, cam2ee, classes, views, plane,
                   Path(preds) if preds else None, {}, 1.0, path, path.name)


def a0_views(path: str | Path) -> list:
    """The views of the authors' A0 layout: ``rgb/view_K.png`` with row K of ``pose/pose.npy``.

    Parameters
    ----------
    path : str or Path
        The A0 folder.

    Returns
    -------
    list of View
        Ordered by K.

    Raises
    ------
    InputError
        No images, or a view without a valid pose row.
    """
    path = Path(path)
    pose_file = path / "pose" / "pose.npy"
    poses = read_pose_array(pose_file)
    ks = sorted(int(p.stem.split("_")[1]) for p in (path / "rgb").glob("view_*.png")
                if p.stem.split("_")[1].isdigit())
    if not ks:
        raise InputError("no rgb/view_K.png images", source=path)
    views = []
    for k in ks:
        if k >= len(poses):
            raise InputError(f"view {k} has no pose row (pose.npy has {len(poses)} rows)", source=pose_file)
        T = matrix_from_xyzabc(check_pose(poses[k].tolist(), pose_file, f"row {k}"), pose_file, f"row {k}")
        views.append(View(k, poses[k].copy(), T, path / "rgb" / f"view_{k}.png"))
    return views


def open_capture(path: str | Path, settings: dict | None = None, sources: dict | None = None,
                 predictions: str | Path | None = None) -> Capture:
    """A capture folder (``capture.json``) or the authors' A0 layout, with settings given apart.

    Parameters
    ----------
    path : str or Path
        A capture folder, its ``capture.json``, or an A0 folder.
    settings : dict, optional
        For the A0 layout, everything :func:`read_a0` reads from ``config``; for a capture folder
        only ``table_plane`` is taken (it replaces the capture's own).
    sources : dict, optional
        The file each setting came from, named in error messages.
    predictions : str or Path, optional
        COCO results replacing the capture's own (A0: its only predictions).

    Returns
    -------
    Capture

    Raises
    ------
    InputError
        No such path, an invalid capture or setting, or an A0 capture without predictions.
    """
    path = Path(path)
    settings = dict(settings or {})
    sources = sources or {}
    if not path.exists():
        raise InputError("no such capture", source=path)
    if path.is_dir() and is_a0_layout(path) and not (path / "capture.json").exists():
        if predictions:
            settings["predictions"] = str(predictions)
        cap = read_a0(path, settings, sources)
        if cap.predictions is None:
            raise InputError("A0 layout has no predictions: give a COCO results file (image_id = view K)",
                             source=path, field="predictions")
        return cap
    cap = read_capture(path)
    if predictions:
        cap.predictions = Path(predictions)
    if settings.get("table_plane") is not None:
        cap.table_plane = Plane.from_dict(settings["table_plane"], sources.get("table_plane"))
    return cap


def predictions_by_view(cap: Capture) -> dict:
    """Read the capture's predictions (COCO results) grouped by view id, validated.

    Parameters
    ----------
    cap : Capture
        The capture; ``cap.predictions`` names the file.

    Returns
    -------
    dict[int, list of dict]
        View id -> its records (every view present, possibly with none), each with ``_index``, its
        position in the file.

    Raises
    ------
    InputError
        No predictions file, or an unreadable file or record (unknown category or view id, ...).
    """
    if cap.predictions is None:
        raise InputError("capture has no predictions: run a detector on its views or give a COCO results file",
                         source=cap.source, field="predictions")
    if not cap.classes:
        raise InputError("capture has no class list: 'table detect' gives it the detector's", source=cap.source,
                         field="classes")
    recs = read_results(cap.predictions, cap.category_ids(), cap.view_ids)
    out = {vid: [] for vid in cap.view_ids}
    for r in recs:
        out[r["image_id"]].append(r)
    return out


def find_captures(path: str | Path) -> list[Path]:
    """A capture folder itself, or every sub-folder holding a ``capture.json`` (sorted by name).

    Parameters
    ----------
    path : str or Path
        A capture folder, a ``.json`` file, or a dataset folder with one capture per sub-folder.

    Returns
    -------
    list of Path
        ``[path]`` for a capture folder or a ``.json`` path, else the capture sub-folders.

    Raises
    ------
    InputError
        No such folder, or no ``capture.json`` in it or its sub-folders.
    """
    path = Path(path)
    if (path / "capture.json").is_file() or path.suffix == ".json":
        return [path]
    if not path.is_dir():
        raise InputError("no such dataset folder", source=path)
    caps = sorted(p.parent for p in path.glob("*/capture.json"))
    if not caps:
        raise InputError("no capture.json here or in its sub-folders", source=path)
    return caps
