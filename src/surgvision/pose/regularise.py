"""Pose-specific feature regularisation (paper Eq. 9, sec. 5.4.1, Fig. 4).

``R`` is diagonal, 1 on the type's regularisation mask and ``tau`` off it. Eq. 9 as printed,
``1/2 |beta R|^2``, would make background weights *cheaper* (penalty ``tau^2``); the text says
``tau < 1`` "attenuates background features" and that the model ends with "about 50 % fewer
parameters", i.e. background weights are pushed to zero. Both readings are a plain SVM on
rescaled features: minimising ``1/2 |beta~|^2`` on features ``r * x`` gives the template
``w = r * beta~`` and the penalty ``1/2 sum (w_k / r_k)^2``. So

* ``"intent"`` (default): ``r = tau`` off the mask, penalty ``1/tau^2`` there: attenuated;
* ``"printed"``: ``r = 1/tau`` off the mask, penalty ``tau^2`` there, as Eq. 9 is typeset;
* ``"none"``: ``r = 1`` (the paper's ``noreg``).

Masks: the binary sum of the dilated exemplar skeletons of a type (or of its annotated tool
regions), thresholded at ``share`` of the type's examples so that one stray exemplar does not
open a cell; shaft types: a band along the type's orientation through the sub-part.

What the readings do on LAPA: ``docs/design/pose-learning.md``.
"""

from __future__ import annotations

import cv2
import numpy as np

from surgvision.errors import InputError

READINGS = ("intent", "printed", "none")


def type_masks(masks: np.ndarray, labels: np.ndarray, n_types: int, share: float = 0.1) -> np.ndarray:
    """``(n_types, T, T)`` bool: cells covered by at least ``share`` of each type's exemplar masks
    (the binary sum of dilated exemplar skeletons of Fig. 4).

    Parameters
    ----------
    masks : (n, T, T) bool ndarray
        Exemplar masks (:func:`surgvision.pose.examples.example_mask`).
    labels : (n,) int ndarray
        End-effector type of each example.
    n_types : int
        Number of types.
    share : float
        A cell is on when at least ``max(1, share * n_i)`` of the type's ``n_i`` exemplars cover it.

    Returns
    -------
    (n_types, T, T) bool ndarray
        The regularisation masks (all off for a type without examples).
    """
    out = np.zeros((n_types,) + masks.shape[1:], bool)
    for i in range(n_types):
        m = masks[labels == i]
        if len(m):
            out[i] = m.sum(axis=0) >= max(1.0, share * len(m))
    return out


def shaft_masks(angles, cells: int, sbin: int) -> np.ndarray:
    """``(nS, ws, ws)`` bool: the cells a shaft of half the sub-part's width crosses at each angle.

    Parameters
    ----------
    angles : (n_S,) array_like
        Orientation (rad) of each shaft type.
    cells : int
        Sub-part side ``w_s`` in cells.
    sbin : int
        FHOG cell size in pixels.

    Returns
    -------
    (n_S, w_s, w_s) bool ndarray
        Cells at least a quarter covered by a band of half the sub-part's width through its centre.
    """
    side = cells * sbin
    out = []
    for a in angles:
        canvas = np.zeros((side, side), np.float32)
        c = np.array([side / 2.0, side / 2.0])
        u = np.array([np.cos(a), np.sin(a)]) * side
        p0, p1 = tuple(int(v) for v in np.rint(c - u)), tuple(int(v) for v in np.rint(c + u))
        cv2.line(canvas, p0, p1, 1.0, max(1, side // 2))
        out.append(canvas.reshape(cells, sbin, cells, sbin).mean(axis=(1, 3)) >= 0.25)
    return np.array(out, bool)


def scale_vectors(masks: np.ndarray, channels: int, reading: str = "intent", tau: float = 0.1) -> np.ndarray:
    """Per-type feature scales ``r`` (flattened ``(n, h*w*c)``) for a regularisation reading of Eq. 9
    (see the module docstring).

    Parameters
    ----------
    masks : (n, h, w) bool ndarray
        Regularisation masks per type.
    channels : int
        Feature channels ``c``.
    reading : {"intent", "printed", "none"}
        ``r`` off the mask: ``tau``, ``1 / tau`` or 1; on the mask always 1.
    tau : float
        The paper's ``tau`` (0.1), in ``(0, 1]``.

    Returns
    -------
    (n, h*w*c) float32 ndarray
        Scales in the features' ``(y, x, channel)`` order; an example's features are multiplied by
        its type's row, and the learned template is ``r * beta~``.

    Raises
    ------
    InputError
        For an unknown reading or ``tau`` outside ``(0, 1]``.
    """
    if reading not in READINGS:
        raise InputError(f"must be one of {READINGS}, got {reading!r}", field="regularisation")
    if not 0 < tau <= 1:
        raise InputError(f"tau must be in (0, 1], got {tau!r}", field="tau")
    off = {"intent": tau, "printed": 1.0 / tau, "none": 1.0}[reading]
    r = np.where(masks, 1.0, off).astype(np.float32)
    return np.repeat(r[..., None], channels, axis=-1).reshape(len(masks), -1)
