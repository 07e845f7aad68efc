"""Calibration boards (chessboard and ChArUco): description, detection and per-image PnP."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from surgvision.errors import InputError
from surgvision.io.fields import check_keys, integer, mapping, number, string

CHARUCO_DICTIONARIES = ("DICT_4X4_50", "DICT_4X4_100", "DICT_5X5_100", "DICT_5X5_250", "DICT_6X6_250")


@dataclass(frozen=True)
class Board:
    """A planar calibration target.

    Attributes
    ----------
    kind : {"chessboard", "charuco"}
    cols, rows : int
        Chessboard: inner corners per row and column. ChArUco: squares in x and y.
    square_mm : float
        Side of one square.
    marker_mm : float
        ChArUco marker side (ignored for a chessboard).
    dictionary : str
        ChArUco dictionary name (OpenCV ``cv2.aruco.DICT_*``).
    """

    kind: str
    cols: int
    rows: int
    square_mm: float
    marker_mm: float = 0.0
    dictionary: str = "DICT_5X5_100"

    @classmethod
    def from_dict(cls, d, source=None, field="board") -> "Board":
        """Build a board from its JSON description, validating each field.

        Parameters
        ----------
        d : dict
            ``{"type": "chessboard" | "charuco", "cols", "rows", "square_mm"}``, for ChArUco also
            ``"marker_mm"`` and optionally ``"dictionary"`` (default ``DICT_5X5_100``). ``"kind"`` is
            accepted in place of ``"type"``.
        source : str or Path, optional
            The file ``d`` came from, named in errors.
        field : str
            The field of ``source`` holding ``d``, named in errors.

        Returns
        -------
        Board

        Raises
        ------
        InputError
            ``d`` is not an object, the type is unknown, a field is missing or of another type
            (``cols: 7.9`` and ``rows: true`` are refused, not truncated), ``cols`` or ``rows`` is
            not an integer in ``[2, 1000]``, ``square_mm`` is not in ``(0, 10000]``, or (ChArUco)
            ``marker_mm`` is not in ``(0, square_mm)`` or the dictionary is not one of
            ``CHARUCO_DICTIONARIES``.
        """
        mapping(d, source, field, "a board object")
        check_keys(d, ("type", "kind", "cols", "rows", "square_mm", "marker_mm", "dictionary"), source, field)
        kind = d.get("type", d.get("kind"))
        if kind not in ("chessboard", "charuco"):
            raise InputError(f"type must be 'chessboard' or 'charuco', got {kind!r}", source, f"{field}.type")
        for key in ("cols", "rows", "square_mm"):
            if key not in d:
                raise InputError("missing", source, f"{field}.{key}")
        cols = integer(d["cols"], source, f"{field}.cols", 2, 1000)
        rows = integer(d["rows"], source, f"{field}.rows", 2, 1000)
        sq = number(d["square_mm"], source, f"{field}.square_mm", 0.0, 10_000.0, lo_open=True)
        marker = number(d.get("marker_mm", 0.0), source, f"{field}.marker_mm", 0.0, 10_000.0)
        dictionary = string(d.get("dictionary", "DICT_5X5_100"), source, f"{field}.dictionary")
        if kind == "charuco":
            if not 0 < marker < sq:
                raise InputError("marker_mm must be in (0, square_mm)", source, f"{field}.marker_mm")
            if dictionary not in CHARUCO_DICTIONARIES:
                raise InputError(f"unknown dictionary {dictionary!r}; one of {CHARUCO_DICTIONARIES}",
                                 source, f"{field}.dictionary")
        return cls(kind, cols, rows, sq, marker, dictionary)

    def to_dict(self) -> dict:
        """The JSON description read by :meth:`from_dict`.

        Returns
        -------
        dict
            ``type``, ``cols``, ``rows``, ``square_mm``, and for ChArUco ``marker_mm`` and
            ``dictionary``.
        """
        d = {"type": self.kind, "cols": self.cols, "rows": self.rows, "square_mm": self.square_mm}
        if self.kind == "charuco":
            d.update(marker_mm=self.marker_mm, dictionary=self.dictionary)
        return d

    def object_points(self) -> np.ndarray:
        """Corner positions in the board frame (mm, z = 0), in detection order.

        Returns
        -------
        (N, 3) float ndarray
            Chessboard: the ``cols x rows`` inner corners row by row, the first at the origin.
            ChArUco: the ``(cols - 1) x (rows - 1)`` inner corners indexed by ChArUco corner id, the
            first at ``(square_mm, square_mm)``.
        """
        if self.kind == "chessboard":
            gx, gy = np.meshgrid(np.arange(self.cols), np.arange(self.rows))
            return np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1) * [self.square_mm, self.square_mm, 1]
        return np.asarray(self.cv_charuco().getChessboardCorners(), dtype=float).reshape(-1, 3)

    def size_mm(self) -> tuple[float, float]:
        """Printed extent (width, height) of the whole board in mm.

        Returns
        -------
        width, height : float
            Chessboard: ``(cols + 1, rows + 1)`` squares. ChArUco: ``(cols, rows)`` squares.
        """
        if self.kind == "chessboard":
            return (self.cols + 1) * self.square_mm, (self.rows + 1) * self.square_mm
        return self.cols * self.square_mm, self.rows * self.square_mm

    def origin_offset_mm(self) -> np.ndarray:
        """Position of the board frame's origin from the board image's top-left, in mm.

        Returns
        -------
        (2,) float ndarray
            ``(square_mm, square_mm)`` for a chessboard, whose origin is its first inner corner;
            ``(0, 0)`` for ChArUco, whose origin is the board's own top-left corner.
        """
        if self.kind == "chessboard":
            return np.array([self.square_mm, self.square_mm])
        return np.zeros(2)

    def cv_charuco(self):
        """The OpenCV ChArUco board of this description (ChArUco boards only).

        Returns
        -------
        cv2.aruco.CharucoBoard
            ``cols x rows`` squares of ``square_mm``, markers of ``marker_mm`` from ``dictionary``.
        """
        dic = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        return cv2.aruco.CharucoBoard((self.cols, self.rows), self.square_mm, self.marker_mm, dic)

    def render(self, px_per_mm: float) -> np.ndarray:
        """A grey image of the printed board, ``px_per_mm`` pixels per mm (white margin excluded).

        Parameters
        ----------
        px_per_mm : float
            Resolution of the image.

        Returns
        -------
        (H, W) uint8 ndarray
            ``(H, W)`` is :meth:`size_mm` times ``px_per_mm``, rounded; black squares are 0 and
            white ones 255, the top-left square black.
        """
        w_mm, h_mm = self.size_mm()
        W, H = int(round(w_mm * px_per_mm)), int(round(h_mm * px_per_mm))
        if self.kind == "charuco":
            return self.cv_charuco().generateImage((W, H), marginSize=0, borderBits=1)
        img = np.full((H, W), 255, np.uint8)
        s = self.square_mm * px_per_mm
        for j in range(self.rows + 1):
            for i in range(self.cols + 1):
                if (i + j) % 2 == 0:
                    cv2.rectangle(img, (int(round(i * s)), int(round(j * s))),
                                  (int(round((i + 1) * s)) - 1, int(round((j + 1) * s)) - 1), 0, -1)
        return img


def detect_board(image, board: Board, source=None):
    """Detect board corners in one image.

    Parameters
    ----------
    image : (H, W, 3) uint8 ndarray or (H, W) uint8 ndarray
        RGB or grey image.
    board : Board
        The board to look for. A ChArUco board needs at least 6 corners to count as found.
    source : str or Path, optional
        Not used.

    Returns
    -------
    image_points : (N, 2) ndarray or None
        Sub-pixel corners, None when the board is not found.
    object_points : (N, 3) ndarray or None
        The matching board-frame points.
    """
    img = np.asarray(image)
    gray = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    if board.kind == "chessboard":
        found, corners = cv2.findChessboardCorners(gray, (board.cols, board.rows),
                                                   flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
        if not found:
            return None, None
        corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1),
                                   (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3))
        return corners.reshape(-1, 2).astype(float), board.object_points()
    detector = cv2.aruco.CharucoDetector(board.cv_charuco())
    ch_corners, ch_ids, _, _ = detector.detectBoard(gray)
    if ch_ids is None or len(ch_ids) < 6:
        return None, None
    obj = board.object_points()[ch_ids.ravel()]
    # ChArUco corners are interpolated from marker homographies; a sub-pixel refinement on the
    # chessboard saddle points makes them as precise as plain chessboard corners.
    refined = cv2.cornerSubPix(gray, ch_corners.astype(np.float32).reshape(-1, 1, 2), (4, 4), (-1, -1),
                               (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3))
    return refined.reshape(-1, 2).astype(float), obj


def board_pose(image_points, object_points, K) -> np.ndarray:
    """``board2cam`` (4x4) from corner correspondences by ``cv2.solvePnP`` (iterative, no distortion).

    Parameters
    ----------
    image_points : (N, 2) array_like
        Pixel ``(x, y)`` of the corners, e.g. from :func:`detect_board`.
    object_points : (N, 3) array_like
        The matching board-frame points (mm).
    K : (3, 3) array_like
        Camera intrinsic matrix (:attr:`PinholeCamera.K <surgvision.geometry.camera.PinholeCamera.K>`).

    Returns
    -------
    (4, 4) ndarray or None
        The board-to-camera transform (mm), None when ``cv2.solvePnP`` fails.
    """
    ok, rvec, tvec = cv2.solvePnP(np.asarray(object_points, np.float64), np.asarray(image_points, np.float64),
                                  np.asarray(K, np.float64), None, flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        return None
    T = np.eye(4)
    T[:3, :3] = cv2.Rodrigues(rvec)[0]
    T[:3, 3] = tvec.ravel()
    return T
