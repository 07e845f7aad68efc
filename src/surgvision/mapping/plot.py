"""Plots in the style of the MVVS paper: location maps (Fig. 4/5) and the threshold sweep (Fig. 6)."""

from __future__ import annotations

import numpy as np

from surgvision.io.figures import pyplot, save_figure


def _colour(k, n):
    import matplotlib

    return matplotlib.colormaps["tab20"](k % 20 / 19.0 if n > 1 else 0.0)


def _closed(p):
    p = np.asarray(p)
    return np.vstack([p, p[:1]])


def plot_location_map(path, final_map, classes, gt_classes=None, gt_polys=None, report=None, title: str = ""):
    """Two panels: every view's polygons coloured by class (Fig. 4a) and the final map (Fig. 4b/5c)
    with labels, ground truth (dashed) and each error marked.

    Parameters
    ----------
    path : str or Path
        PNG file to write.
    final_map : FinalMap
        The final location map to draw.
    classes : sequence of str
        Class names, indexed by 0-based class id.
    gt_classes : sequence of int, optional
        Ground-truth class ids; not used (the drawing needs only ``gt_polys`` and ``report``).
    gt_polys : list of (K, 2) array_like, optional
        Ground-truth polygons on the table plane (mm), drawn dashed on both panels.
    report : ErrorReport, optional
        :func:`~surgvision.mapping.evaluate.match_errors` of ``final_map.instruments()`` against
        the ground truth; its errors are marked (needs ``gt_polys``).
    title : str
        Figure title.
    """
    plt = pyplot()
    focus = [final_map.corners[c.final] for c in final_map.assigned] + list(gt_polys or [])
    if not focus:
        focus = list(final_map.corners) or [np.zeros((1, 2))]
    pts = np.concatenate(focus)
    lo, hi = pts.min(axis=0) - 80, pts.max(axis=0) + 80
    w, h = hi - lo
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, max(4.0, min(9.0, 6.0 * h / w)) + 0.8), sharex=True, sharey=True)
    n = len(classes)
    for poly, k in zip(final_map.corners, final_map.class_ids):
        q = _closed(poly)
        a.plot(q[:, 0], q[:, 1], lw=0.6, color=_colour(int(k), n), alpha=0.7)
    a.set_title(f"all views: {len(final_map.corners)} polygons from {final_map.n_views} views")
    if gt_polys is not None:
        for ax in (a, b):
            for p in gt_polys:
                q = _closed(p)
                ax.plot(q[:, 0], q[:, 1], "k--", lw=0.8, alpha=0.6)
    for c in final_map.candidates:
        q = _closed(final_map.corners[c.final])
        if c.class_id is None:
            b.plot(q[:, 0], q[:, 1], color="0.6", lw=0.8, ls=":")
            continue
        b.fill(q[:, 0], q[:, 1], color=_colour(c.class_id, n), alpha=0.45, lw=0)
        b.plot(q[:, 0], q[:, 1], color=_colour(c.class_id, n), lw=1.2)
        cx, cy = q[:-1].mean(axis=0)
        b.text(cx, cy, classes[c.class_id], fontsize=7, ha="center", va="center",
               bbox={"boxstyle": "round,pad=0.1", "fc": "white", "ec": "none", "alpha": 0.6})
    if report is not None and gt_polys is not None:
        assigned = final_map.assigned
        marks = []
        for g, _, _ in report.misclassified:
            marks.append((np.mean(gt_polys[g], axis=0), "misclassification", "tab:orange"))
        for g in report.omitted:
            marks.append((np.mean(gt_polys[g], axis=0), "omission", "tab:red"))
        for p in report.false:
            marks.append((np.mean(final_map.corners[assigned[p].final], axis=0), "false detection", "tab:purple"))
        for p, _ in report.redundant:
            marks.append((np.mean(final_map.corners[assigned[p].final], axis=0), "redundancy", "tab:brown"))
        seen = set()
        for (x, y), label, col in marks:
            b.plot(x + 0.02 * w, y + 0.02 * h, "X", ms=11, color=col, mec="k", alpha=0.85,
                   label=None if label in seen else label)
            seen.add(label)
        if seen:
            b.legend(loc="upper right", fontsize=8)
        b.set_title(f"final map: {report.n_correct} correct, {report.n_errors} errors")
    else:
        b.set_title(f"final map: {len(final_map.assigned)} instruments")
    outside = int(np.sum(np.any((final_map.corners.reshape(-1, 2) < lo) | (final_map.corners.reshape(-1, 2) > hi), axis=1)))
    if outside:
        a.text(0.01, 0.01, "polygons beyond the instruments are cut off", transform=a.transAxes, fontsize=7, color="0.4")
    for ax in (a, b):
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.set_xlabel("x (mm, base frame)")
        ax.grid(alpha=0.3)
    a.set_ylabel("y (mm, base frame)")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


def plot_sweep(path, thresholds, correct, n_instruments: int = 18, title: str = ""):
    """Fig. 6: correct instruments against the number of views, one line per matching threshold.

    ``correct[t]`` is an ``(A, V)`` array: arrangements x views.

    Parameters
    ----------
    path : str or Path
        PNG file to write.
    thresholds : sequence of float
        Matching thresholds, one line each.
    correct : mapping of float to (A, V) array_like
        Per threshold, correctly identified instruments per arrangement after 1 .. V views (the
        ``_raw`` entry of :func:`~surgvision.mapping.jobs.sweep_dataset`); the line is the mean over
        arrangements, the band min to max.
    n_instruments : int
        Number of instruments, drawn as a dashed line (paper: 18).
    title : str
        Figure title; a default one when empty.
    """
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for t in thresholds:
        arr = np.asarray(correct[t], dtype=float)
        v = np.arange(1, arr.shape[1] + 1)
        ax.plot(v, arr.mean(axis=0), marker="o", ms=3, label=f"IoU {t:g}")
        ax.fill_between(v, arr.min(axis=0), arr.max(axis=0), alpha=0.1)
    ax.axhline(n_instruments, color="k", lw=0.8, ls="--")
    ax.set_xlabel("number of viewpoints")
    ax.set_ylabel("correctly identified instruments (mean, min-max band)")
    ax.set_title(title or "correct instruments vs views per matching threshold")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


def plot_errors_by_views(path, errors: dict, title: str = ""):
    """Errors of the final map against the number of views, one line per voting.

    Parameters
    ----------
    path : str or Path
        PNG file to write.
    errors : mapping of str to list of list of int
        Per voting, per arrangement, the errors of the final map after 1, 2, ... views
        (:attr:`~surgvision.mapping.evaluate.ArrangementResult.errors_per_view`, the paper's
        per-instrument count); a shorter capture keeps its last map. The line is the mean over
        arrangements, the band min to max.
    title : str
        Figure title; a default one when empty.
    """
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for name, per in errors.items():
        if not per:
            continue
        n = max(len(e) for e in per)
        arr = np.array([list(e) + [e[-1]] * (n - len(e)) if e else [0] * n for e in per], dtype=float)
        v = np.arange(1, n + 1)
        ax.plot(v, arr.mean(axis=0), marker="o", ms=3, label=f"{name} voting")
        ax.fill_between(v, arr.min(axis=0), arr.max(axis=0), alpha=0.12)
    ax.set_xlabel("number of viewpoints")
    ax.set_ylabel("errors per arrangement (mean, min-max band)")
    ax.set_title(title or "errors of the final map against views")
    ax.set_ylim(bottom=0)
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
