"""Eye-in-hand calibration: the paper's X (``ee2cam``) and its inverse ``cam2ee``.

The MVVS paper lifts camera points with ``p_base = ee2base @ X^-1 @ p_cam`` (Eq. 1) where X maps
end-effector to camera coordinates; it calibrates X with Park & Martin's method [1]_. OpenCV's
``cv2.calibrateHandEye`` returns the rotation and translation of the **camera in the gripper
frame**, i.e. ``cam2ee = X^-1`` directly; this module keeps that name.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from surgvision.errors import CalibrationError, InputError
from surgvision.geometry.board import board_pose, detect_board
from surgvision.geometry.poses import check_transform, invert, matrix_from_xyzabc, read_pose_array, rotation_angle
from surgvision.io.fields import array
from surgvision.io.jsonfile import read_json

METHODS = ("PARK", "TSAI", "HORAUD", "ANDREFF", "DANIILIDIS")


@dataclass
class HandEyeResult:
    """Result of :func:`calibrate_hand_eye`.

    Attributes
    ----------
    cam2ee : (4, 4) ndarray
        Camera to end-effector (OpenCV's output; the paper's X^-1, so that Eq. 1 reads
        ``p_base = ee2base @ cam2ee @ p_cam``), mm.
    method : str
        The solver used, one of ``METHODS`` (``PARK`` is the paper's Park & Martin).
    n_views : int
        Number of robot/board pose pairs it was solved from.
    residual_mm : float
        RMS distance of the per-view board positions in the base frame from their mean
        (``ee2base_i @ cam2ee @ board2cam_i`` should be one constant transform).
    residual_deg : float
        RMS angle of the per-view board orientations from their mean.
    """

    cam2ee: np.ndarray
    method: str
    n_views: int
    residual_mm: float
    residual_deg: float

    @property
    def ee2cam(self) -> np.ndarray:
        """The paper's X."""
        return invert(self.cam2ee)

    def to_dict(self) -> dict:
        """The calibration file's JSON, with both ``cam2ee`` and ``ee2cam`` (the paper's X).

        Returns
        -------
        dict
            ``format`` ``surgvision.handeye``, ``version`` 1, ``cam2ee`` and ``ee2cam`` as nested
            lists, ``method``, ``n_views``, ``residual_mm`` and ``residual_deg``.
        """
        return {"format": "surgvision.handeye", "version": 1, "cam2ee": self.cam2ee.tolist(),
                "ee2cam": self.ee2cam.tolist(), "method": self.method, "n_views": self.n_views,
                "residual_mm": self.residual_mm, "residual_deg": self.residual_deg}


def calibrate_hand_eye(ee2base, board2cam, method: str = "PARK") -> HandEyeResult:
    """Solve AX = XB for an eye-in-hand camera.

    The MVVS paper calibrates its X (``ee2cam``) with Park & Martin's method [1]_ to lift camera
    points into the base frame by Eq. 1; ``cv2.calibrateHandEye`` is used and returns ``cam2ee``
    (= X^-1) directly.

    Parameters
    ----------
    ee2base : sequence of (4, 4) array_like
        Robot poses (end effector in base).
    board2cam : sequence of (4, 4) array_like
        Board poses in the camera, e.g. from :func:`surgvision.geometry.board.board_pose`.
    method : str
        One of ``PARK`` (default, as the paper), ``TSAI``, ``HORAUD``, ``ANDREFF``, ``DANIILIDIS``.

    Returns
    -------
    HandEyeResult
        ``cam2ee`` with the residual spread of the board poses in the base frame
        (:func:`hand_eye_residual`).

    Raises
    ------
    InputError
        ``method`` is unknown, the two sequences differ in length, or a pose is not a rigid
        transform (:class:`~surgvision.errors.GeometryError`).
    CalibrationError
        Fewer than 3 views, or the solver returns non-finite values (degenerate motions).

    References
    ----------
    .. [1] F. C. Park and B. J. Martin, "Robot sensor calibration: solving AX = XB on the Euclidean
           group", IEEE Trans. Robot. Autom. 10(5), 1994. https://doi.org/10.1109/70.326576
    """
    method = method.upper()
    if method not in METHODS:
        raise InputError(f"unknown hand-eye method {method!r}; one of {', '.join(METHODS)}", field="method")
    if len(ee2base) != len(board2cam):
        raise InputError(f"{len(ee2base)} robot poses but {len(board2cam)} board poses", field="poses")
    if len(ee2base) < 3:
        raise CalibrationError(f"hand-eye calibration needs at least 3 views, got {len(ee2base)}")
    A = [check_transform(T, field=f"ee2base[{i}]") for i, T in enumerate(ee2base)]
    B = [check_transform(T, field=f"board2cam[{i}]") for i, T in enumerate(board2cam)]
    flag = getattr(cv2, f"CALIB_HAND_EYE_{method}")
    R, t = cv2.calibrateHandEye([a[:3, :3] for a in A], [a[:3, 3] for a in A],
                                [b[:3, :3] for b in B], [b[:3, 3] for b in B], method=flag)
    X_inv = np.eye(4)
    X_inv[:3, :3] = R
    X_inv[:3, 3] = np.asarray(t).ravel()
    if not np.all(np.isfinite(X_inv)):
        raise CalibrationError("hand-eye solver returned non-finite values (degenerate motions?)")
    rms_mm, rms_deg = hand_eye_residual(A, B, X_inv)
    return HandEyeResult(X_inv, method, len(A), rms_mm, rms_deg)


def hand_eye_residual(ee2base, board2cam, cam2ee) -> tuple[float, float]:
    """RMS spread (mm, deg) of ``board2base_i = ee2base_i @ cam2ee @ board2cam_i`` over the views.

    The board is fixed in the base frame, so with a correct ``cam2ee`` every view gives the same
    ``board2base``; the spread measures the calibration's error.

    Parameters
    ----------
    ee2base : sequence of (4, 4) array_like
        Robot poses (end effector in base).
    board2cam : sequence of (4, 4) array_like
        Board poses in the camera, in the order of ``ee2base``.
    cam2ee : (4, 4) ndarray
        The hand-eye transform to test (the paper's X^-1).

    Returns
    -------
    rms_mm : float
        RMS distance of the per-view board origins from their mean, mm.
    rms_deg : float
        RMS angle of the per-view board orientations from their chordal mean rotation, degrees.
    """
    W = [np.asarray(a) @ cam2ee @ np.asarray(b) for a, b in zip(ee2base, board2cam)]
    t = np.array([w[:3, 3] for w in W])
    rms_mm = float(np.sqrt(np.mean(np.sum((t - t.mean(axis=0)) ** 2, axis=1))))
    U, _, Vt = np.linalg.svd(sum(w[:3, :3] for w in W))
    Rm = U @ np.diag([1, 1, np.linalg.det(U @ Vt)]) @ Vt
    ang = np.array([rotation_angle(Rm.T @ w[:3, :3]) for w in W])
    return rms_mm, float(np.degrees(np.sqrt(np.mean(ang ** 2))))


def read_poses(path) -> list:
    """Robot poses for calibration: ``{"poses": [[X, Y, Z, A, B, C], ...]}``, a view plan of
    :func:`surgvision.geometry.viewpoints.plan_to_dict`, or an ``N x 6`` ``.npy`` (the A0 layout).

    Parameters
    ----------
    path : str or Path
        A ``.npy`` of XYZABC rows, or a JSON file: a view plan (each view's ``ee2base`` is used) or
        ``{"poses": [...]}`` of XYZABC poses (mm, rad, ``xyzabc_zyx_mm_rad``).

    Returns
    -------
    list of (4, 4) ndarray
        ``ee2base`` of each pose, in file order.

    Raises
    ------
    InputError
        The file is missing or corrupt, has neither layout, or a pose is invalid (not 6 finite
        values, or a matrix that is not a rigid transform: :class:`~surgvision.errors.GeometryError`).
    """
    path = Path(path)
    if path.suffix == ".npy":
        return [matrix_from_xyzabc(p, path, f"row {i}") for i, p in enumerate(read_pose_array(path))]
    d = read_json(path, "poses")
    if isinstance(d, dict) and isinstance(d.get("views"), list):
        out = []
        for i, v in enumerate(d["views"]):
            if not isinstance(v, dict) or "ee2base" not in v:
                raise InputError("each view needs ee2base", path, f"views[{i}]")
            out.append(check_transform(array(v["ee2base"], (4, 4), path, f"views[{i}].ee2base", -1e5, 1e5), path,
                                       f"views[{i}].ee2base"))
        return out
    if isinstance(d, dict) and isinstance(d.get("poses"), list):
        return [matrix_from_xyzabc(array(p, (6,), path, f"poses[{i}]", -1e5, 1e5), path, f"poses[{i}]")
                for i, p in enumerate(d["poses"])]
    raise InputError("expected {\"poses\": [[X, Y, Z, A, B, C], ...]} or a view plan", source=path)


def calibrate_from_images(images, ee2base, board, camera, method: str = "PARK") -> tuple[HandEyeResult, list]:
    """Detect the board in each image, solve PnP, and calibrate (:func:`calibrate_hand_eye`).

    Returns the result and, per image, ``None`` if used or the reason it was skipped.

    Parameters
    ----------
    images : sequence of str or Path
        Image files, one per robot pose.
    ee2base : sequence of (4, 4) array_like
        Robot pose at each image, e.g. from :func:`read_poses`.
    board : Board
        The calibration board in view.
    camera : PinholeCamera
        Intrinsics; every image must have its size.
    method : str
        Hand-eye solver, see :func:`calibrate_hand_eye`.

    Returns
    -------
    result : HandEyeResult
        Calibrated from the images where the board was found and PnP succeeded.
    skipped : list of (str or None)
        Per image, None when used, else ``"board not found"`` or ``"solvePnP failed"``.

    Raises
    ------
    InputError
        The numbers of images and poses differ, an image is unreadable or of the wrong size, or a
        pose is not a rigid transform.
    CalibrationError
        Fewer than 3 images are usable, or the solver fails (:func:`calibrate_hand_eye`).
    """
    if len(images) != len(ee2base):
        raise InputError(f"{len(images)} images but {len(ee2base)} poses", field="images, poses")
    A, B, skipped = [], [], []
    for path, T in zip(images, ee2base):
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            raise InputError("unreadable or corrupt image", source=path)
        if img.shape[:2] != (camera.height, camera.width):
            raise InputError(f"image is {img.shape[1]}x{img.shape[0]}, intrinsics say {camera.width}x{camera.height}",
                             source=path)
        pts, obj = detect_board(cv2.cvtColor(img, cv2.COLOR_BGR2RGB), board)
        if pts is None:
            skipped.append("board not found")
            continue
        P = board_pose(pts, obj, camera.K)
        if P is None:
            skipped.append("solvePnP failed")
            continue
        A.append(T)
        B.append(P)
        skipped.append(None)
    return calibrate_hand_eye(A, B, method), skipped
