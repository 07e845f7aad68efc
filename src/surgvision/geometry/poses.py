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

    Parameters
    ----------
    R : (3, 3) array_like
        The matrix to check.
    source : str or Path, optional
        The file ``R`` came from, named in errors.
    field : str
        The field of ``source`` holding ``R``, named in errors.
    tol : float
        Tolerance of both tests (``ROTATION_TOL``, 1e-6, the conventions' bound).

    Returns
    -------
    (3, 3) float64 ndarray
        ``R``, unchanged (not re-orthonormalised).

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

    Parameters
    ----------
    T : (4, 4) array_like
        The matrix to check, e.g. an ``ee2base`` or ``cam2ee`` read from a file.
    source : str or Path, optional
        The file ``T`` came from, named in errors.
    field : str
        The field of ``source`` holding ``T``, named in errors.
    tol : float
        Tolerance of the last row and of the rotation tests.

    Returns
    -------
    (4, 4) float64 ndarray
        ``T``, unchanged.

    Raises
    ------
    GeometryError
        If ``T`` is not 4x4, not finite, its last row is not ``[0, 0, 0, 1]`` within ``tol``, or its
        rotation block fails :func:`check_rotation`.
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

    ``R = Rz(A) Ry(B) Rx(C)``, translation ``(X, Y, Z)`` in mm; see the module docstring. For a
    robot pose this is ``ee2base``, the first factor of the MVVS paper's Eq. 1.

    Parameters
    ----------
    pose : (6,) array_like
        ``(X, Y, Z, A, B, C)``: mm and radians (``xyzabc_zyx_mm_rad``); any shape with 6 values.
    source : str or Path, optional
        The file the pose came from, named in errors.
    field : str
        The field of ``source`` holding the pose, named in errors.

    Returns
    -------
    (4, 4) float ndarray
        The homogeneous transform.

    Raises
    ------
    GeometryError
        ``pose`` does not have 6 values or they are not all finite.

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

    Parameters
    ----------
    T : (4, 4) array_like
        A rigid transform (validated by :func:`check_transform`).
    source : str or Path, optional
        The file ``T`` came from, named in errors.
    field : str
        The field of ``source`` holding ``T``, named in errors.

    Returns
    -------
    (6,) float ndarray
        ``(X, Y, Z, A, B, C)`` in mm and radians.

    Raises
    ------
    GeometryError
        ``T`` is not a rigid transform.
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
    """Inverse of a rigid transform, ``[R^T, -R^T t]``.

    Exact and cheaper than a general inverse, e.g. ``ee2cam = invert(cam2ee)``.

    Parameters
    ----------
    T : (4, 4) array_like
        A rigid transform; it is not validated (see :func:`check_transform`).

    Returns
    -------
    (4, 4) float ndarray
        The inverse transform (``target2source`` of a ``source2target``).
    """
    T = np.asarray(T, dtype=float)
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def transform_points(T, points) -> np.ndarray:
    """Apply a 4x4 transform to ``(..., 3)`` points.

    With ``T = ee2base @ cam2ee`` this is the MVVS paper's Eq. 1, ``p_base = ee2base X^-1 p_cam``.

    Parameters
    ----------
    T : (4, 4) array_like
        An affine (normally rigid) transform; its last row is ignored.
    points : (..., 3) array_like
        Points in ``T``'s source frame.

    Returns
    -------
    (..., 3) float ndarray
        ``R p + t`` in ``T``'s target frame; NaN points stay NaN.
    """
    T = np.asarray(T, dtype=float)
    pts = np.asarray(points, dtype=float)
    return pts @ T[:3, :3].T + T[:3, 3]


def wrap_angle(a):
    """Wrap angles into ``(-pi, pi]``; poses near +-pi must be wrapped before averaging.

    Parameters
    ----------
    a : float or array_like
        Angles in radians.

    Returns
    -------
    float ndarray or numpy.float64
        ``a`` shifted by multiples of ``2 pi`` into ``(-pi, pi]``, same shape (a numpy float for a
        scalar).
    """
    a = np.asarray(a, dtype=float)
    return np.pi - np.mod(np.pi - a, 2 * np.pi)


def rotation_angle(R) -> float:
    """Angle (rad) of a rotation matrix, robust near 0 and pi.

    Parameters
    ----------
    R : (3, 3) array_like
        A rotation matrix.

    Returns
    -------
    float
        The rotation angle in ``[0, pi]``, ``atan2(|axis term|, (trace R - 1) / 2)``.
    """
    R = np.asarray(R, dtype=float)
    c = (np.trace(R) - 1.0) / 2.0
    s = np.linalg.norm([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2.0
    return float(np.arctan2(s, c))


def read_pose_array(path) -> np.ndarray:
    """Read an ``N x 6`` ``.npy`` of XYZABC poses (the A0 layout's ``pose.npy``), validated.

    Parameters
    ----------
    path : str or Path
        The ``.npy`` file (no pickles).

    Returns
    -------
    (N, 6) float ndarray
        One ``(X, Y, Z, A, B, C)`` row per view, mm and radians. Only the shape is checked here;
        :func:`matrix_from_xyzabc` refuses non-finite rows.

    Raises
    ------
    InputError
        The file is missing, unreadable or corrupt (an ``.npz`` included), or the array is not an
        ``N x 6`` array of numbers.
    """
    try:
        arr = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise InputError("pose file not found", source=path) from None
    except (ValueError, OSError, EOFError) as e:
        raise InputError(f"cannot read poses: {e}", source=path) from None
    if not isinstance(arr, np.ndarray) or arr.dtype.kind not in "iuf":  # strings, objects: not poses
        raise InputError(f"expected an N x 6 array of numbers, got dtype {getattr(arr, 'dtype', type(arr))}",
                         source=path)
    if arr.ndim != 2 or arr.shape[1] != 6:
        raise InputError(f"expected N x 6 poses, got shape {arr.shape}", source=path)
    return arr.astype(float)
