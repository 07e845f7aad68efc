"""The joint, cost-sensitive linear SVM of the RPMM (paper Eq. 6-9), with block-sparse examples.

Every example ``x_n`` (Eq. 8) has three non-zero blocks: a co-occurrence indicator of its
end-effector/shaft pair ``(i, j)`` (value ``bias_feature``, so the bias ``b_ES^ij`` equals
``bias_feature * beta``), the end-effector features ``phi_E^i`` and the features of one shaft
sub-part ``phi_S^j``. The examples are stored as dense blocks plus their ``(i, j)`` labels, never
as one wide matrix.

Objective (Eq. 9 with the regularisation folded into the features, see
:mod:`surgvision.pose.regularise`)::

    min_beta  1/2 |beta|^2 + sum_n C_n max(0, 1 - y_n <beta, x_n>),   C_n = C+ or C-

Two solvers: :func:`train_dcd`, dual coordinate descent (Hsieh et al. 2008; the solver Yang &
Ramanan use, which the paper names) in numba over the blocks, and :func:`train_liblinear`,
scikit-learn's ``LinearSVC`` (liblinear, L1 loss, dual) with per-sample weights on the
equivalent sparse matrix. Both minimise the same objective (:func:`objective`) and stop on the same
rule (projected-gradient spread). liblinear, which shrinks its active set, is the default: on the
LAPA problem it reaches the same objective in about half the time; DCD stays for warm starts and as
the independent second method of the tests (measurements in ``docs/design/pose-learning.md``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.sparse import csr_matrix
from sklearn.svm import LinearSVC


@dataclass
class Examples:
    """Block-sparse SVM examples: the ``x_n`` of Eq. 8 and their labels.

    Attributes
    ----------
    xe : (n, dE) float32 ndarray
        End-effector features (already scaled by the regularisation).
    xs : (n, dS) float32 ndarray
        Shaft sub-part features (scaled).
    comp : (n,) int ndarray
        End-effector type ``i``.
    shaft : (n,) int ndarray
        Shaft type ``j``.
    y : (n,) int8 ndarray
        +1 positives, -1 negatives.
    """

    xe: np.ndarray
    xs: np.ndarray
    comp: np.ndarray
    shaft: np.ndarray
    y: np.ndarray

    def __len__(self):
        return len(self.y)

    def costs(self, c_pos: float, c_neg: float) -> np.ndarray:
        """Per-example cost ``C_n`` of Eq. 9.

        Parameters
        ----------
        c_pos, c_neg : float
            ``C+`` and ``C-`` (paper: 2.0 and 0.2, for ``m+ << m-``).

        Returns
        -------
        (n,) float64 ndarray
            ``C+`` for positives, ``C-`` for negatives.
        """
        return np.where(self.y > 0, c_pos, c_neg).astype(np.float64)


@dataclass
class Weights:
    """``beta`` of Eq. 6 by block: biases ``(nE, nS)``, end-effector ``(nE, dE)``, shaft ``(nS, dS)``.

    Attributes
    ----------
    b : (n_E, n_S) float ndarray
        Weights of the co-occurrence indicators; the bias is ``b_ES^ij = bias_feature * b[i, j]``.
    we : (n_E, d_E) float ndarray
        End-effector weights ``beta~`` per type, on the scaled features.
    ws : (n_S, d_S) float ndarray
        Shaft sub-part weights per type, on the scaled features.
    """

    b: np.ndarray
    we: np.ndarray
    ws: np.ndarray

    @classmethod
    def zeros(cls, n_e, n_s, d_e, d_s):
        """All-zero weights.

        Parameters
        ----------
        n_e, n_s : int
            Numbers of end-effector and shaft types.
        d_e, d_s : int
            Feature lengths of an end-effector window and of a sub-part.

        Returns
        -------
        Weights
        """
        return cls(np.zeros((n_e, n_s)), np.zeros((n_e, d_e)), np.zeros((n_s, d_s)))


@njit(cache=True, inline="always")
def _score_one(xe, xs, k, i, j, b, we, ws, bias_feature):
    """``<beta, x_k>`` over the example's three blocks."""
    s = b[i, j] * bias_feature
    for t in range(xe.shape[1]):
        s += we[i, t] * xe[k, t]
    for t in range(xs.shape[1]):
        s += ws[j, t] * xs[k, t]
    return s


@njit(cache=True)
def _scores(xe, xs, comp, shaft, b, we, ws, bias_feature):
    out = np.empty(xe.shape[0])
    for k in range(xe.shape[0]):
        out[k] = _score_one(xe, xs, k, comp[k], shaft[k], b, we, ws, bias_feature)
    return out


def scores(ex: Examples, w: Weights, bias_feature: float) -> np.ndarray:
    """``<beta, x_n>`` of every example (Eq. 7), over its three blocks.

    Parameters
    ----------
    ex : Examples
        The examples.
    w : Weights
        The weights.
    bias_feature : float
        Value of the co-occurrence indicator.

    Returns
    -------
    (n,) float64 ndarray
    """
    return _scores(ex.xe, ex.xs, ex.comp, ex.shaft, w.b, w.we, w.ws, float(bias_feature))


def objective(ex: Examples, w: Weights, c: np.ndarray, bias_feature: float) -> float:
    """The primal objective of Eq. 9 (regularisation folded into the features):
    ``1/2 |beta|^2 + sum_n C_n max(0, 1 - y_n <beta, x_n>)``.

    Parameters
    ----------
    ex : Examples
        The examples.
    w : Weights
        The weights.
    c : (n,) ndarray
        Per-example costs (:meth:`Examples.costs`).
    bias_feature : float
        Value of the co-occurrence indicator.

    Returns
    -------
    float
    """
    reg = 0.5 * (np.sum(w.b ** 2) + np.sum(w.we ** 2) + np.sum(w.ws ** 2))
    loss = np.maximum(0.0, 1.0 - ex.y * scores(ex, w, bias_feature))
    return float(reg + np.sum(c * loss))


@njit(cache=True)
def _dcd(xe, xs, comp, shaft, y, c, alpha, b, we, ws, bias_feature, order, max_epochs, eps):
    n = xe.shape[0]
    q = np.empty(n)
    for k in range(n):
        s = bias_feature * bias_feature
        for t in range(xe.shape[1]):
            s += xe[k, t] * xe[k, t]
        for t in range(xs.shape[1]):
            s += xs[k, t] * xs[k, t]
        q[k] = s
    epochs = 0
    for ep in range(max_epochs):
        epochs = ep + 1
        pg_max, pg_min = -np.inf, np.inf
        for r in range(n):
            k = order[ep, r]
            i, j = comp[k], shaft[k]
            g = y[k] * _score_one(xe, xs, k, i, j, b, we, ws, bias_feature) - 1.0
            a = alpha[k]
            if a <= 0.0:
                pg = min(g, 0.0)
            elif a >= c[k]:
                pg = max(g, 0.0)
            else:
                pg = g
            pg_max = max(pg_max, pg)
            pg_min = min(pg_min, pg)
            if pg != 0.0 and q[k] > 0.0:
                a_new = min(max(a - g / q[k], 0.0), c[k])
                d = (a_new - a) * y[k]
                if d != 0.0:
                    alpha[k] = a_new
                    b[i, j] += d * bias_feature
                    for t in range(xe.shape[1]):
                        we[i, t] += d * xe[k, t]
                    for t in range(xs.shape[1]):
                        ws[j, t] += d * xs[k, t]
        if pg_max - pg_min < eps:
            break
    return epochs


@njit(cache=True)
def _primal_from_dual(xe, xs, comp, shaft, y, alpha, b, we, ws, bias_feature):
    for k in range(xe.shape[0]):
        d = alpha[k] * y[k]
        if d == 0.0:
            continue
        i, j = comp[k], shaft[k]
        b[i, j] += d * bias_feature
        for t in range(xe.shape[1]):
            we[i, t] += d * xe[k, t]
        for t in range(xs.shape[1]):
            ws[j, t] += d * xs[k, t]


def train_dcd(ex: Examples, n_e: int, n_s: int, c: np.ndarray, bias_feature: float = 10.0,
              alpha0: np.ndarray | None = None, seed: int = 0, max_epochs: int = 500, eps: float = 1e-3):
    """Dual coordinate descent for Eq. 9 over block-sparse examples.

    Parameters
    ----------
    ex : Examples
        The examples (features already scaled by the regularisation).
    n_e, n_s : int
        Numbers of end-effector and shaft types.
    c : (n,) ndarray
        Per-example cost ``C+`` or ``C-``.
    bias_feature : float
        Value of the co-occurrence indicator (voc-dpm uses 10 so that biases are regularised less).
    alpha0 : (n,) ndarray, optional
        Warm start (dual variables of examples kept from the previous mining round).
    seed : int
        Seeds the coordinate order (training is deterministic for a fixed seed).
    max_epochs, eps : int, float
        Stop when the projected gradient's spread falls under ``eps`` (liblinear's rule).

    Returns
    -------
    w : Weights
        The primal weights ``beta``.
    alpha : (n,) ndarray
        The dual variables, in ``[0, C_n]``.
    epochs : int
        Epochs run (at most ``max_epochs``).
    """
    n = len(ex)
    alpha = np.zeros(n) if alpha0 is None else np.clip(np.asarray(alpha0, float), 0, c).copy()
    w = Weights.zeros(n_e, n_s, ex.xe.shape[1], ex.xs.shape[1])
    y = ex.y.astype(np.float64)
    _primal_from_dual(ex.xe, ex.xs, ex.comp, ex.shaft, y, alpha, w.b, w.we, w.ws, float(bias_feature))
    rng = np.random.default_rng(seed)
    # one permutation per epoch, drawn up front in blocks so the numba loop needs no RNG
    epochs_done, block = 0, 50
    while epochs_done < max_epochs:
        m = min(block, max_epochs - epochs_done)
        order = np.stack([rng.permutation(n) for _ in range(m)]) if n else np.zeros((m, 0), np.int64)
        e = _dcd(ex.xe, ex.xs, ex.comp, ex.shaft, y, c, alpha, w.b, w.we, w.ws, float(bias_feature), order, m, eps)
        epochs_done += e
        if e < m:
            break
    return w, alpha, epochs_done


def block_matrix(ex: Examples, n_e: int, n_s: int, bias_feature: float = 10.0):
    """The equivalent sparse matrix (columns: biases, end-effector blocks, shaft blocks): the ``x_n``
    of Eq. 8 as rows.

    Parameters
    ----------
    ex : Examples
        The examples.
    n_e, n_s : int
        Numbers of end-effector and shaft types.
    bias_feature : float
        Value of the co-occurrence indicator.

    Returns
    -------
    scipy.sparse.csr_matrix
        ``(n, n_E n_S + n_E d_E + n_S d_S)``; row ``n`` holds ``bias_feature`` in column
        ``i n_S + j``, the end-effector features in block ``i`` and the sub-part features in block
        ``j``.
    """
    n, de, ds = len(ex), ex.xe.shape[1], ex.xs.shape[1]
    nb = n_e * n_s
    cols = np.concatenate([(ex.comp * n_s + ex.shaft)[:, None], nb + ex.comp[:, None] * de + np.arange(de),
                           nb + n_e * de + ex.shaft[:, None] * ds + np.arange(ds)], axis=1)
    vals = np.concatenate([np.full((n, 1), bias_feature), ex.xe, ex.xs], axis=1)
    indptr = np.arange(n + 1) * cols.shape[1]
    return csr_matrix((vals.ravel(), cols.ravel(), indptr), shape=(n, nb + n_e * de + n_s * ds))


def train_liblinear(ex: Examples, n_e: int, n_s: int, c: np.ndarray, bias_feature: float = 10.0,
                    seed: int = 0, max_iter: int = 5000, tol: float = 1e-4) -> Weights:
    """Eq. 9 by scikit-learn's ``LinearSVC`` (liblinear dual, hinge loss, no intercept: the
    biases are the indicator columns), ``C = 1`` and the costs as sample weights.

    Parameters
    ----------
    ex : Examples
        The examples (features already scaled by the regularisation); both classes must occur.
    n_e, n_s : int
        Numbers of end-effector and shaft types.
    c : (n,) ndarray
        Per-example cost ``C+`` or ``C-``.
    bias_feature : float
        Value of the co-occurrence indicator.
    seed : int
        liblinear's random state (its coordinate order).
    max_iter : int
        Iteration limit.
    tol : float
        Stop when the projected gradient's spread falls under ``tol``.

    Returns
    -------
    Weights
        The primal weights ``beta`` by block.
    """
    X = block_matrix(ex, n_e, n_s, bias_feature)
    clf = LinearSVC(C=1.0, loss="hinge", dual=True, fit_intercept=False, tol=tol, max_iter=max_iter,
                    random_state=seed)
    clf.fit(X, ex.y.astype(int), sample_weight=c)
    coef = clf.coef_.ravel()  # classes_ is [-1, 1]: coef_ scores the positive class
    de, ds = ex.xe.shape[1], ex.xs.shape[1]
    nb = n_e * n_s
    return Weights(coef[:nb].reshape(n_e, n_s).copy(), coef[nb:nb + n_e * de].reshape(n_e, de).copy(),
                   coef[nb + n_e * de:].reshape(n_s, ds).copy())
