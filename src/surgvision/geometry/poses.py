"""Robot poses: XYZABC 6-vectors and 4x4 homogeneous transforms.

A pose is ``(X, Y, Z, A, B, C)``: a translation in mm and the rotation
``R = Rz(A) @ Ry(B) @ Rx(C)`` in radians (the convention of the MVVS authors' A0 capture; scipy's
``Rotation.from_euler('ZYX', [A, B, C])``). Converters are named ``<target>_from_<source>``.
"""

from __future__ import annotations

import numpy as np

from surgvision.errors import GeometryError, InputError

ROTATION_TOL = 1e-6


def _rz(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _ry(b: float) -> np.ndarray:
    c, s = np.cos(b), np.sin(b)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rx(c_: float) -> np.ndarray:
    c, s = np.cos(c_), np.sin(c_)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def check_rotation(R, source=None, field="rotation", tol: float = ROTATION_TOL) -> np.ndarray:
    """Validate a 3x3 rotation matrix and return it as float64.

    Raises
    ------
    GeometryError
        If ``R`` is not 3x3, not finite, ``||R^T R - I|| > tol`` (Frobenius) or ``det R`` is
        not 1 within ``tol``.
    """
    R = np.asarray(R, dtype=float)
    if R.shape != (3, 3):
        raise GeometryError(f"expected a 3x3 rotation, got shape {R.shape}", source, field)
    if not np.all(np.isfinite(R)):
        raise GeometryError("rotation has non-finite entries", source, field)
    err = np.linalg.norm(R.T @ R - np.eye(3))
    if err > tol:
        raise GeometryError(f"not a rotation: ||R^T R - I|| = {err:.3g} > {tol:g}", source, field)
    det = np.linalg.det(R)
    if abs(det - 1.0) > tol:
        raise GeometryError(f"not a rotation: det R = {det:.6g} (a reflection?)", source, field)
    return R


def check_transform(T, source=None, field="transform", tol: float = ROTATION_TOL) -> np.ndarray:
    """Validate a 4x4 rigid homogeneous transform and return it as float64.

    The last row must be ``[0, 0, 0, 1]`` and the upper-left block a rotation
    (:func:`check_rotation`).
    """
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4):
        raise GeometryError(f"expected a 4x4 transform, got shape {T.shape}", source, field)
    if not np.all(np.isfinite(T)):
        raise GeometryError("transform has non-finite entries", source, field)
    if np.abs(T[3] - [0.0, 0.0, 0.0, 1.0]).max() > tol:
        raise GeometryError(f"last row must be [0, 0, 0, 1], got {T[3].tolist()}", source, field)
    check_rotation(T[:3, :3], source, field, tol)
    return T


def matrix_from_xyzabc(pose, source=None, field="pose") -> np.ndarray:
    """Return the 4x4 transform of a pose ``(X, Y, Z, A, B, C)``.

    ``R = Rz(A) Ry(B) Rx(C)``, translation ``(X, Y, Z)`` in mm; see the module docstring.

    Examples
    --------
    >>> import numpy as np
    >>> T = matrix_from_xyzabc([500, 0, 650, -np.pi, 0, np.pi])
    >>> np.round(T[:3, :3]).astype(int).tolist()
    [[-1, 0, 0], [0, 1, 0], [0, 0, -1]]
    """
    p = np.asarray(pose, dtype=float).reshape(-1)
    if p.shape != (6,):
        raise GeometryError(f"expected 6 values X, Y, Z, A, B, C, got {p.size}", source, field)
    if not np.all(np.isfinite(p)):
        raise GeometryError("pose has non-finite values", source, field)
    T = np.eye(4)
    T[:3, :3] = _rz(p[3]) @ _ry(p[4]) @ _rx(p[5])
    T[:3, 3] = p[:3]
    return T


def xyzabc_from_matrix(T, source=None, field="transform") -> np.ndarray:
    """Return ``(X, Y, Z, A, B, C)`` of a 4x4 transform (inverse of :func:`matrix_from_xyzabc`).

    Angles are in ``(-pi, pi]`` with ``B`` in ``[-pi/2, pi/2]``; at gimbal lock (``|B| = pi/2``)
    ``C`` is set to 0 and the whole yaw goes to ``A``.
    """
    T = check_transform(T, source, field)
    R = T[:3, :3]
    sb = -R[2, 0]
    B = np.arcsin(np.clip(sb, -1.0, 1.0))
    if abs(abs(sb) - 1.0) < 1e-9:
        C = 0.0
        A = np.arctan2(-R[0, 1], R[1, 1])
    else:
        A = np.arctan2(R[1, 0], R[0, 0])
        C = np.arctan2(R[2, 1], R[2, 2])
    return np.array([T[0, 3], T[1, 3], T[2, 3], A, B, C])


def invert(T) -> np.ndarray:
    """Inverse of a rigid transform, ``[R^T, -R^T t]``."""
    T = np.asarray(T, dtype=float)
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def transform_points(T, points) -> np.ndarray:
    """Apply a 4x4 transform to ``(..., 3)`` points."""
    T = np.asarray(T, dtype=float)
    pts = np.asarray(points, dtype=float)
    return pts @ T[:3, :3].T + T[:3, 3]


def wrap_angle(a):
    """Wrap angles into ``(-pi, pi]``; poses near +-pi must be wrapped before averaging."""
    a = np.asarray(a, dtype=float)
    return np.pi - np.mod(np.pi - a, 2 * np.pi)


def rotation_angle(R) -> float:
    """Angle (rad) of a rotation matrix, robust near 0 and pi."""
    R = np.asarray(R, dtype=float)
    c = (np.trace(R) - 1.0) / 2.0
    s = np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2.0
    return float(np.arctan2(s, c))


def read_pose_array(path) -> np.ndarray:
    """Read an ``N x 6`` ``.npy`` of XYZABC poses (the A0 layout's ``pose.npy``), validated."""
    try:
        arr = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise InputError("pose file not found", source=path) from None
    except (ValueError, OSError, EOFError) as e:
        raise InputError(f"cannot read poses: {e}", source=path) from None
    if arr.ndim != 2 or arr.shape[1] != 6:
        raise InputError(f"expected N x 6 poses, got shape {arr.shape}", source=path)
    return arr.astype(float)
