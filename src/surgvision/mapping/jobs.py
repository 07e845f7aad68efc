"""Whole-dataset jobs behind the CLI: map one capture, evaluate and sweep many."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from surgvision.batch import InProcess, TaskFailure
from surgvision.errors import InputError
from surgvision.io.atomic import atomic_path, write_json
from surgvision.io.geojson import location_map_geojson, write_geojson
from surgvision.io.images import read_rgb
from surgvision.log import logger
from surgvision.mapping.capture import find_captures, predictions_by_view, read_capture
from surgvision.mapping.convergence import mnvc
from surgvision.mapping.evaluate import evaluate_run, match_errors, summarize
from surgvision.mapping.groundtruth import ground_truth
from surgvision.mapping.overlays import cross_view_iou, overlay_view, project_polygon
from surgvision.mapping.pipeline import decode_view_predictions, lift_capture, map_capture, vote_incrementally
from surgvision.mapping.plot import plot_errors_by_views, plot_location_map
from surgvision.mapping.soft_voting import SoftVoting


def map_job(capture, out: Path, match_iou: float = 0.3, radius: int = 4, plot: bool = True,
            gt_path=None, eval_iou: float = 0.3, assign_first: bool = True, soft: SoftVoting | None = None,
            overlays: bool = False) -> dict:
    """Map one capture; write ``location_map.geojson``, ``views.json``, ``config.json`` and a plot.

    The ``table map`` verb: :func:`~surgvision.mapping.pipeline.map_capture` over all views, and,
    where there is ground truth, the errors of the final map after all views and its MNVC.

    Parameters
    ----------
    capture : Capture or str or Path
        The capture, or its folder or ``capture.json``.
    out : Path
        Output folder (created where needed).
    match_iou : float
        Matching threshold (paper: 0.3).
    radius : int
        Neighbourhood (pixels) searched for a valid point where the depth is invalid.
    plot : bool
        Also write ``location_map.png`` (:func:`~surgvision.mapping.plot.plot_location_map`).
    gt_path : str or Path, optional
        Ground-truth file overriding the capture's own (:func:`~surgvision.mapping.groundtruth.ground_truth`).
    eval_iou : float
        Evaluation threshold (paper: 0.3).
    assign_first : bool
        Tie order of :func:`~surgvision.mapping.voting.assign_classes`.
    soft : SoftVoting, optional
        Soft voting instead of the paper's class steps (:mod:`surgvision.mapping.soft_voting`).
    overlays : bool
        Also write ``overlays/view_K.png``: each view's predictions beside the final map projected
        into it (:func:`~surgvision.mapping.overlays.overlay_view`).

    Returns
    -------
    dict
        Summary: ``capture``, ``views``, ``instruments``, ``unassigned``, ``rejected``,
        ``conflicts`` (class names), ``cross_view_iou`` (median IoU of one instrument's lifted
        polygons in different views, :func:`~surgvision.mapping.overlays.cross_view_iou`), and
        with ground truth ``errors``
        (:meth:`~surgvision.mapping.evaluate.ErrorReport.counts`) and ``mnvc``.

    Raises
    ------
    InputError
        An invalid capture, predictions, point cloud, table plane or ground truth.
    """
    cap = capture if not isinstance(capture, (str, Path)) else read_capture(capture)
    run = map_capture(cap, match_iou, radius, assign_first, soft)
    final = run.final
    gt = None
    if gt_path is not None or cap.ground_truth:
        gt = ground_truth(cap, gt_path)
    geo = location_map_geojson(final, cap.classes, cap.plane(), run.rejected(),
                               meta={"capture": cap.name, "match_iou": match_iou, **_voting_meta(soft)})
    out = Path(out)
    write_geojson(out / "location_map.geojson", geo)
    per_view = []
    for vm, fm in zip(run.view_maps, run.maps):
        per_view.append({"view": vm.view_id, "polygons": int(len(vm.corners)), "rejected": len(vm.rejected),
                         "instruments": len(fm.assigned),
                         "classes": sorted(cap.classes[k] for k in fm.class_layout())})
    write_json(out / "views.json", per_view)
    write_json(out / "config.json", {"capture": str(cap.source), "match_iou": match_iou, "radius_px": radius,
                                     "eval_iou": eval_iou, "assign_first": assign_first, **_voting_meta(soft),
                                     "table_plane": cap.plane().to_dict()})
    summary = {"capture": cap.name, "views": len(cap.views), "instruments": len(final.assigned),
               "unassigned": sum(c.class_id is None for c in final.candidates),
               "rejected": len(run.rejected()), "conflicts": [cap.classes[k] for k in final.conflicts],
               "candidates": len(final.candidates), "cross_view_iou": cross_view_iou(final)["median"]}
    if overlays:
        summary["overlays"] = write_overlays(run, out / "overlays")
    report = None
    if gt is not None:
        cls, polys = final.instruments()
        report = match_errors(cls, polys, gt[0], gt[1], eval_iou)
        summary["errors"] = report.counts()
        summary["mnvc"] = mnvc([fm.class_layout() for fm in run.maps])
    if plot:
        plot_location_map(out / "location_map.png", final, cap.classes, *(gt or (None, None)), report,
                          title=f"{cap.name}: multi-view voting, {final.n_views} views")
    return summary


def write_overlays(run, folder: Path) -> int:
    """``folder/view_K.png`` for every view of a mapping run: its predictions beside the final map
    projected into it; returns the number written."""
    cap, final = run.capture, run.final
    preds = predictions_by_view(cap)
    cls, polys = final.instruments()
    plane = cap.plane()
    for v in cap.views:
        if v.image is None:
            continue
        masks, mcls, _, _ = decode_view_predictions(cap, preds[v.id])
        px = [project_polygon(p, plane, cap.camera, v.ee2base, cap.cam2ee) for p in polys]
        img = overlay_view(read_rgb(v.image), masks, mcls, px, cls, cap.classes, f"view {v.id}: predictions")
        with atomic_path(Path(folder) / f"view_{v.id}.png") as tmp:
            cv2.imwrite(str(tmp), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    return len(cap.views)


def _voting_meta(soft: SoftVoting | None) -> dict:
    """How a map was voted, for its files."""
    if soft is None:
        return {"voting": "paper"}
    return {"voting": "soft", "min_evidence": soft.min_evidence, "miss_rate": soft.miss_rate,
            "fill_views": soft.fill_views, "label_noise": None if soft.confusion is not None else soft.label_noise,
            "cut_weight": soft.cut_weight, "view_matching": soft.view_matching and soft.confusion is None,
            "confusion": soft.confusion is not None}


def _evaluate_capture(path, st) -> dict:
    """One capture's evaluation under each voting (a batch task; bad input raises and becomes the
    task's failure). The views are lifted once and voted once per rule."""
    cap = read_capture(path)
    gcls, gpolys = ground_truth(cap, None, st["gt_kind"])
    for _, soft in st["votings"]:
        if soft is not None:
            soft.check_classes(cap.classes, cap.source)
    vms = lift_capture(cap, st["radius"])
    out = {}
    for k, (name, soft) in enumerate(st["votings"]):
        maps = vote_incrementally(vms, len(cap.classes), st["match_iou"], st["assign_first"], soft)
        res = evaluate_run(cap.name, vms, maps, gcls, gpolys, st["eval_iou"])
        out[name] = res
        if st["plots_to"] is not None:
            folder, suffix = Path(st["plots_to"]), "" if k == 0 else f"_{name}"
            at = (res.mnvc or len(maps)) - 1
            plot_location_map(folder / f"{cap.name}_map{suffix}.png", maps[at], cap.classes, gcls, gpolys, res.multi,
                              title=f"{cap.name}: final map at {at + 1} views, {name} voting "
                                    f"(ESV {res.esv}, EMV {res.emv})")
            write_geojson(folder / f"{cap.name}_map{suffix}.geojson",
                          location_map_geojson(maps[at], cap.classes, cap.plane(),
                                               [dict(r, view_id=v.view_id) for v in vms for r in v.rejected],
                                               meta=_voting_meta(soft)))
    return out


def evaluate_dataset(dataset, match_iou: float = 0.3, eval_iou: float = 0.3, radius: int = 4,
                     out: Path | None = None, plots: bool = False, gt_kind: str | None = None,
                     show_progress: bool | None = None, assign_first: bool = True, keep_going: bool = False,
                     executor=None, soft: SoftVoting | None = None):
    """ESV, EMV, MNVC and mIoU of every capture of a dataset (Table 1), under one voting.

    :func:`compare_votings` with one rule: the paper's, or ``soft``. With ``keep_going`` a capture
    with bad input is listed in ``doc["failures"]`` (file and reason) and the others are still
    evaluated; otherwise the first bad capture raises.

    Parameters
    ----------
    dataset : str or Path
        A capture folder, or a folder of captures (:func:`~surgvision.mapping.capture.find_captures`).
    match_iou : float
        Matching threshold (paper: 0.3).
    eval_iou : float
        Evaluation threshold (paper: 0.3).
    radius : int
        Neighbourhood (pixels) searched for a valid point where the depth is invalid.
    out : Path, optional
        Folder for ``evaluation.json`` (and the plots); nothing is written without it.
    plots : bool
        With ``out``, also write each capture's final map at MNVC views (or its last view) as
        ``NAME_map.png`` and ``NAME_map.geojson``.
    gt_kind : {"location_map", "coco"}, optional
        Which ground-truth entry of each capture to use; by default the capture's own choice
        (:func:`~surgvision.mapping.groundtruth.ground_truth`).
    show_progress : bool, optional
        Progress bar on stderr; None: on when stderr is a terminal.
    assign_first : bool
        Tie order of :func:`~surgvision.mapping.voting.assign_classes`.
    keep_going : bool
        Skip captures with bad input instead of raising.
    executor : optional
        Where the captures run (``surgvision.batch``, e.g. ``InProcess`` or ``DaskExecutor``);
        in this process by default.
    soft : SoftVoting, optional
        Soft voting instead of the paper's class steps (:mod:`surgvision.mapping.soft_voting`).

    Returns
    -------
    results : list of ArrangementResult
        One per evaluated capture, in :func:`~surgvision.mapping.capture.find_captures` order.
    doc : dict
        ``arrangements`` (:meth:`~surgvision.mapping.evaluate.ArrangementResult.to_dict` each), the
        keys of :func:`~surgvision.mapping.evaluate.summarize`, ``failures`` and ``config``: the
        content of ``evaluation.json``.

    Raises
    ------
    InputError
        No captures at ``dataset``, or, without ``keep_going``, a capture with bad input.
    """
    name = "paper" if soft is None else "soft"
    return compare_votings(dataset, {name: soft}, match_iou, eval_iou, radius, out, plots, gt_kind,
                           show_progress, assign_first, keep_going, executor)[name]


def compare_votings(dataset, votings: dict, match_iou: float = 0.3, eval_iou: float = 0.3, radius: int = 4,
                    out: Path | None = None, plots: bool = False, gt_kind: str | None = None,
                    show_progress: bool | None = None, assign_first: bool = True, keep_going: bool = False,
                    executor=None) -> dict:
    """Table 1 of every capture of a dataset under several votings of the same predictions.

    Parameters
    ----------
    dataset : str or Path
        A capture folder, or a folder of captures.
    votings : dict
        Name -> :class:`~surgvision.mapping.soft_voting.SoftVoting`, or None for the paper's
        voting; the first is written to ``evaluation.json``, each other to
        ``evaluation_NAME.json`` (and its plots with the suffix ``_NAME``); with ``plots`` or more
        than one voting, ``errors_by_views.png`` shows the errors of each against the views.
    match_iou, eval_iou, radius, out, plots, gt_kind, show_progress, assign_first, keep_going, executor
        As for :func:`evaluate_dataset`.

    Returns
    -------
    dict
        Name -> ``(results, doc)`` as :func:`evaluate_dataset` returns them.

    Raises
    ------
    InputError
        No captures at ``dataset``, no voting, or, without ``keep_going``, a capture with bad input.
    """
    if not votings:
        raise InputError("no voting to evaluate", field="votings")
    settings = {"match_iou": match_iou, "eval_iou": eval_iou, "radius": radius, "gt_kind": gt_kind,
                "assign_first": assign_first, "votings": list(votings.items()),
                "plots_to": str(out) if (out is not None and plots) else None}
    paths = find_captures(dataset)
    ex = executor or InProcess()
    per = {name: [] for name in votings}
    failures = []
    for path, r in zip(paths, ex.map(_evaluate_capture, paths, shared=settings, desc="evaluate",
                                     show_progress=show_progress)):
        if isinstance(r, TaskFailure):
            if not keep_going:
                raise InputError(r.error)
            logger.warning("skipped %s: %s", path, r.error)
            failures.append({"capture": str(path), "error": r.error})
            continue
        for name in votings:
            per[name].append(r[name])
    docs = {}
    for k, (name, soft) in enumerate(votings.items()):
        results = per[name]
        doc = {"arrangements": [r.to_dict() for r in results], **summarize(results), "failures": failures,
               "config": {"match_iou": match_iou, "eval_iou": eval_iou, "radius_px": radius,
                          "assign_first": assign_first, **_voting_meta(soft)}}
        if out is not None:
            write_json(Path(out) / ("evaluation.json" if k == 0 else f"evaluation_{name}.json"), doc)
        docs[name] = (results, doc)
    if out is not None and (plots or len(votings) > 1):
        plot_errors_by_views(Path(out) / "errors_by_views.png", {n: [r.errors_per_view for r in per[n]] for n in votings})
    return docs


def format_table(results, doc) -> str:
    """A Table-1-style text table: ESV, EMV, MNVC per arrangement, sums and means, mIoU.

    Parameters
    ----------
    results : list of ArrangementResult
        The arrangements, one column each.
    doc : dict
        The evaluation document of :func:`evaluate_dataset` (its ``sum``, ``mean``,
        ``error_reduction`` and ``not_converged``).

    Returns
    -------
    str
        Rows ``Arr``, ``ESV``, ``EMV``, ``MNVC`` (``-`` where not converged) with ``Sum`` and ``Ave``
        columns, then a line with mIoU, the error reduction and the number not converged, and a
        line with the taxonomy of Fig. 1 (single view / final map).
    """
    ids = [r.id for r in results]
    w = max(4, *(len(i) for i in ids)) if ids else 4

    def row(name, vals, s, m):
        cells = "".join(f"{v:>{w + 1}}" for v in vals)
        return f"{name:<6}{cells}{s:>7}{m:>8}"

    fmt = lambda v: "-" if v is None else str(v)  # noqa: E731
    mean = doc["mean"]
    lines = [row("Arr", ids, "Sum", "Ave"),
             row("ESV", [r.esv for r in results], doc["sum"]["esv"], f"{mean['esv']:.2f}"),
             row("EMV", [r.emv for r in results], doc["sum"]["emv"], f"{mean['emv']:.2f}"),
             row("MNVC", [fmt(r.mnvc) for r in results], fmt(doc["sum"]["mnvc"]),
                 "-" if mean["mnvc"] is None else f"{mean['mnvc']:.2f}")]
    red = doc["error_reduction"]
    miou = mean["miou"]
    lines.append(f"mIoU {'-' if miou is None else f'{100 * miou:.1f} %'}   error reduction "
                 f"{'-' if red is None else f'{100 * red:.1f} %'}   not converged {doc['not_converged']}"
                 f" of {len(results)}")
    lines.append(_taxonomy_line(results))
    return "\n".join(lines)


def _taxonomy_line(results) -> str:
    """The errors of Fig. 1 summed over the arrangements, single view / final map."""
    kinds = ("misclassification", "omission", "redundancy", "false_detection")
    one = {k: sum(r.single.counts()[k] for r in results) for k in kinds}
    many = {k: sum(r.multi.counts()[k] for r in results) for k in kinds}
    return "single / multi view: " + ", ".join(f"{k.replace('_', ' ')} {one[k]} / {many[k]}" for k in kinds)


def format_comparison(docs: dict) -> str:
    """Table 1 of several votings side by side: ESV once, then EMV and MNVC per voting.

    Parameters
    ----------
    docs : dict
        Name -> ``(results, doc)`` of :func:`compare_votings`, the same captures in each.

    Returns
    -------
    str
        Rows ``Arr``, ``ESV``, then ``EMV`` and ``MNVC`` of each voting (named in the row label),
        with ``Sum`` and ``Ave`` columns; a summary line per voting (error reduction, converged,
        mIoU, taxonomy).
    """
    first = next(iter(docs.values()))[0]
    ids = [r.id for r in first]
    w = max(4, *(len(i) for i in ids)) if ids else 4
    lw = max(10, *(len(n) + 5 for n in docs))

    def row(label, vals, total, mean):
        return f"{label:<{lw}}" + "".join(f"{v:>{w + 1}}" for v in vals) + f"{total:>7}{mean:>8}"

    fmt = lambda v: "-" if v is None else str(v)  # noqa: E731
    fmt2 = lambda v: "-" if v is None else f"{v:.2f}"  # noqa: E731
    doc0 = next(iter(docs.values()))[1]
    lines = [row("Arr", ids, "Sum", "Ave"),
             row("ESV", [r.esv for r in first], doc0["sum"]["esv"], fmt2(doc0["mean"]["esv"]))]
    for name, (results, doc) in docs.items():
        lines.append(row(f"EMV {name}", [r.emv for r in results], doc["sum"]["emv"], fmt2(doc["mean"]["emv"])))
    for name, (results, doc) in docs.items():
        lines.append(row(f"MNVC {name}", [fmt(r.mnvc) for r in results], fmt(doc["sum"]["mnvc"]),
                         fmt2(doc["mean"]["mnvc"])))
    for name, (results, doc) in docs.items():
        red, miou = doc["error_reduction"], doc["mean"]["miou"]
        lines.append(f"{name}: error reduction {'-' if red is None else f'{100 * red:.1f} %'}, "
                     f"not converged {doc['not_converged']} of {len(results)}, "
                     f"mIoU {'-' if miou is None else f'{100 * miou:.1f} %'}; {_taxonomy_line(results)}")
    return "\n".join(lines)


def _sweep_capture(path, st) -> tuple[str, dict]:
    """One capture's correct-instrument counts after each view, per threshold (a batch task)."""
    cap = read_capture(path)
    gcls, gpolys = ground_truth(cap)
    if st["soft"] is not None:
        st["soft"].check_classes(cap.classes, cap.source)
    vms = lift_capture(cap, st["radius"])
    rows = {}
    for t in st["thresholds"]:
        maps = vote_incrementally(vms, len(cap.classes), t, st["assign_first"], st["soft"])
        rows[t] = [match_errors(*fm.instruments(), gcls, gpolys, st["eval_iou"]).n_correct for fm in maps]
    return cap.name, rows


def sweep_dataset(dataset, thresholds, eval_iou: float = 0.3, radius: int = 4, show_progress=None,
                  assign_first: bool = True, executor=None, soft: SoftVoting | None = None) -> dict:
    """Fig. 6: correct instruments after each view, per matching threshold, per arrangement.

    Section "Determination of suitable IoU thresholds": each capture is lifted once and voted
    incrementally once per threshold; an instrument counts as correct as in
    :func:`~surgvision.mapping.evaluate.match_errors`.

    Parameters
    ----------
    dataset : str or Path
        A capture folder, or a folder of captures; each needs ground truth.
    thresholds : sequence of float
        Matching thresholds to compare (Fig. 6 studies four, among them 0.3 and 0.5).
    eval_iou : float
        Evaluation threshold (paper: 0.3).
    radius : int
        Neighbourhood (pixels) searched for a valid point where the depth is invalid.
    show_progress : bool, optional
        Progress bar on stderr; None: on when stderr is a terminal.
    assign_first : bool
        Tie order of :func:`~surgvision.mapping.voting.assign_classes`.
    executor : optional
        Where the captures run (``surgvision.batch``); in this process by default.
    soft : SoftVoting, optional
        Soft voting instead of the paper's class steps (:mod:`surgvision.mapping.soft_voting`).

    Returns
    -------
    dict
        ``thresholds``, ``arrangements`` (capture names), ``correct`` and ``mean`` keyed by the
        threshold formatted with ``:g`` (per arrangement the counts after 1 .. V views, and their
        mean over arrangements; captures of fewer views than the longest keep their final count
        in the mean), and ``_raw`` (those ``(A, V)`` arrays keyed by the float threshold, as
        :func:`~surgvision.mapping.plot.plot_sweep` takes them).

    Raises
    ------
    InputError
        No captures, or a capture with bad input or without ground truth.
    """
    st = {"thresholds": list(thresholds), "eval_iou": eval_iou, "radius": radius, "assign_first": assign_first,
          "soft": soft}
    correct = {t: [] for t in thresholds}
    names = []
    for r in (executor or InProcess()).map(_sweep_capture, find_captures(dataset), shared=st, desc="sweep",
                                          show_progress=show_progress):
        if isinstance(r, TaskFailure):
            raise InputError(r.error)
        names.append(r[0])
        for t in thresholds:
            correct[t].append(r[1][t])
    full = {t: _carried(correct[t]) for t in thresholds}
    return {"thresholds": list(thresholds), "arrangements": names,
            "correct": {f"{t:g}": correct[t] for t in thresholds},
            "mean": {f"{t:g}": (full[t].mean(axis=0).round(4).tolist() if len(full[t]) else []) for t in thresholds},
            "_raw": full}


def _carried(rows) -> np.ndarray:
    """``(A, V)`` counts after 1 .. V views, V the most views of any arrangement; one with fewer
    views keeps its final count (its map does not change after its last view)."""
    n = max((len(r) for r in rows), default=0)
    return np.array([list(r) + [r[-1] if r else 0] * (n - len(r)) for r in rows], float).reshape(len(rows), n)
