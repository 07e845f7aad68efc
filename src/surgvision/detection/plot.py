"""Pictures of a detector's validation: confusion matrix, per-class AP, precision-recall curves."""

from __future__ import annotations

import numpy as np

from surgvision.io.figures import pyplot, save_figure


def plot_validation(report: dict, class_names, path) -> None:
    """Pictures of a validation: confusion matrix, per-class mask and box AP, precision-recall curves.

    One PNG, written atomically: the curves at IoU 0.5 and 0.75.

    Parameters
    ----------
    report : dict
        A report of :func:`~surgvision.detection.metrics.validate_detector`.
    class_names : list of str
        Names of classes 1..n.
    path : str or Path
        The PNG file.
    """
    plt = pyplot()
    C = np.array(report["confusion"])
    fig, (a, b, pr) = plt.subplots(1, 3, figsize=(20, 6), gridspec_kw={"width_ratios": [1.2, 1.2, 0.8]})
    a.imshow(C, cmap="Blues")
    a.set_xticks(range(C.shape[1]), [n[-2:] for n in class_names] + ["miss"], rotation=90)
    a.set_yticks(range(C.shape[0]), class_names)
    for (i, j), v in np.ndenumerate(C):
        if v:
            a.text(j, i, str(v), ha="center", va="center", fontsize=7)
    a.set_xlabel("predicted (best-scoring mask with IoU >= 0.5)")
    a.set_title("confusion on the validation instances")
    x = np.arange(len(class_names))
    for k, (kind, off) in enumerate((("segm", -0.2), ("bbox", 0.2))):
        per = report[kind]["per_class_AP"]
        b.bar(x + off, [per.get(n, 0.0) for n in class_names], 0.4,
              label=f"{'mask' if kind == 'segm' else 'box'} AP (all {report[kind]['AP']}, AP50 {report[kind]['AP50']})")
    b.set_xticks(x, class_names, rotation=90)
    b.set_ylabel("AP (IoU 0.5:0.95), %")
    b.legend()
    recall = np.linspace(0, 1, 101)
    for kind, colour in (("segm", "C0"), ("bbox", "C1")):
        for key, style in (("pr50", "-"), ("pr75", "--")):
            curve = report[kind].get(key) or []
            if curve:
                pr.plot(recall, curve, style, color=colour,
                        label=f"{'mask' if kind == 'segm' else 'box'} IoU {0.5 if key == 'pr50' else 0.75}")
    pr.set_xlabel("recall")
    pr.set_ylabel("precision (mean over classes)")
    pr.set_xlim(0, 1)
    pr.set_ylim(0, 1.02)
    pr.set_title("precision-recall")
    pr.legend()
    fig.tight_layout()
    save_figure(fig, path, dpi=100)
