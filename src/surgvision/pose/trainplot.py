"""Pictures of a learned model (like the paper's Fig. 4) and of the training curves."""

from __future__ import annotations

import cv2
import numpy as np

from surgvision.io.figures import pyplot, save_figure


def hog_picture(template: np.ndarray, cell_px: int = 12, sign: int = 1) -> np.ndarray:
    """Oriented-bar picture of the positive (``sign=1``) or negative (``-1``) weights of a reduced
    FHOG template (voc-dpm's ``visualizeHOG``): each of the 9 contrast-insensitive orientation
    channels draws a bar perpendicular to its gradient direction, as bright as its weight.

    Parameters
    ----------
    template : (h, w, c) ndarray
        A reduced FHOG template (the first 9 channels are the orientations, sec. 5.2).
    cell_px : int
        Pixels per cell side in the picture.
    sign : {1, -1}
        Draw the positive or the negative weights.

    Returns
    -------
    (h * cell_px, w * cell_px) float32 ndarray
        Brightness in ``[0, 1]``, scaled so that the 99th percentile of the drawn pixels is 1.
    """
    h, w = template.shape[:2]
    wt = np.maximum(sign * template[..., :9], 0)
    out = np.zeros((h * cell_px, w * cell_px), np.float32)
    half = cell_px / 2.0
    for o in range(9):
        a = o * np.pi / 9 + np.pi / 2  # bar along the edge, across the gradient
        bar = np.zeros((cell_px, cell_px), np.float32)
        d = np.array([np.cos(a), np.sin(a)]) * (half - 1)
        p0 = tuple(int(v) for v in np.rint([half - d[0], half - d[1]]))
        p1 = tuple(int(v) for v in np.rint([half + d[0], half + d[1]]))
        cv2.line(bar, p0, p1, 1.0, 1, cv2.LINE_AA)
        out += np.kron(wt[..., o], bar)
    m = np.percentile(out[out > 0], 99) if (out > 0).any() else 0.0  # a few strong bars do not dim the rest
    return np.clip(out / m, 0, 1) if m > 0 else out


def plot_templates(model, counts, path, max_types: int = 24) -> None:
    """Examples per end-effector type, the bias matrix, and the positive/negative weights of the
    most populated end-effector types and of every shaft type (paper Fig. 4).

    Parameters
    ----------
    model : RPMModel
        The learned model.
    counts : (n_E,) array_like
        Examples per end-effector type.
    path : str or Path
        PNG file, written atomically.
    max_types : int
        End-effector types shown, most populated first.
    """
    plt = pyplot()
    order = np.argsort(-np.asarray(counts), kind="stable")[:max_types]
    n_cols = 8
    n_rows = 3 + 2 * int(np.ceil(len(order) / n_cols)) + 2 * int(np.ceil(len(model.shafts) / n_cols))
    fig = plt.figure(figsize=(n_cols * 1.6, n_rows * 1.6 + 1))
    gs = fig.add_gridspec(n_rows, n_cols)
    ax = fig.add_subplot(gs[0:2, 0:5])
    ax.bar(np.arange(len(counts)), counts, color="tab:blue")
    ax.set_xlabel("end-effector type")
    ax.set_ylabel("examples")
    ax.set_title("examples per type")
    ax = fig.add_subplot(gs[0:2, 5:8])
    b = np.where(np.isfinite(model.bias), model.bias, np.nan)
    im = ax.imshow(b, aspect="auto", cmap="coolwarm", interpolation="nearest")
    fig.colorbar(im, ax=ax, fraction=0.05)
    ax.set_title("bias b_ES (blank: not linked)")
    ax.set_xlabel("shaft type")
    ax.set_ylabel("end-effector type")
    row = 3  # row 2 stays empty: room for the axis labels above
    for group, title in (([model.end_effectors[i].template for i in order], [f"E{i}" for i in order]),
                         ([s.template for s in model.shafts],
                          [f"S{j} {np.degrees(s.angle):.0f}°" for j, s in enumerate(model.shafts)])):
        for k, (t, name) in enumerate(zip(group, title)):
            r, c = row + 2 * (k // n_cols), k % n_cols
            for dr, sign in ((0, 1), (1, -1)):
                ax = fig.add_subplot(gs[r + dr, c])
                ax.imshow(hog_picture(t, sign=sign), cmap="gray" if sign > 0 else "Reds")
                ax.set_xticks([])
                ax.set_yticks([])
                if dr == 0:
                    ax.set_title(name, fontsize=8)
        row += 2 * int(np.ceil(len(group) / n_cols))
    fig.suptitle("learned model: positive weights (grey) and negative weights (red) per type")
    save_figure(fig, path, dpi=80)


def plot_curves(curves, path) -> None:
    """Objective, negatives in the cache and margins per mining round.

    Parameters
    ----------
    curves : list of dict
        One entry per round as :func:`surgvision.pose.train.train` reports them (``round``,
        ``objective``, ``negatives``, ``positives_above_margin``, ``negatives_below_margin``,
        optionally ``mined``).
    path : str or Path
        PNG file, written atomically.
    """
    plt = pyplot()
    r = [c["round"] for c in curves]
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.2))
    axes[0].plot(r, [c["objective"] for c in curves], "o-")
    axes[0].set_title("SVM objective (Eq. 9)")
    axes[1].plot(r, [c["negatives"] for c in curves], "o-", label="in cache")
    axes[1].plot(r, [c.get("mined", 0) for c in curves], "s--", label="mined after round")
    axes[1].legend()
    axes[1].set_title("hard negatives")
    axes[2].plot(r, [c["positives_above_margin"] for c in curves], "o-", label="positives >= 1")
    axes[2].plot(r, [c["negatives_below_margin"] for c in curves], "s-", label="negatives <= -1")
    axes[2].set_ylim(0, 1.05)
    axes[2].legend()
    axes[2].set_title("training examples outside the margin")
    for ax in axes:
        ax.set_xlabel("mining round")
    fig.tight_layout()
    save_figure(fig, path, dpi=80)
