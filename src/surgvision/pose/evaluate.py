"""``surgvision pose evaluate``: the paper's metrics over COCO keypoint annotations and results.

Correspondence: in each image, detections are matched one-to-one to annotated tools by the
Hungarian algorithm on centre distance (scipy), so KT, KBB, strictPCP and K+ score each annotated
tool with its detection (an unmatched tool counts as missed at every threshold). APK needs no
correspondence: it matches all detections per keypoint with the paper's protocol.

End-effector size ``D`` (KBB, APK): ``max(w, h)`` of the annotated end-effector keypoints (centre,
tips, head); where fewer than two are labelled (LAPA has only the centre) the annotation's ``scale``
is used instead, and the tool is skipped for KBB when it has neither.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from surgvision.errors import InputError
from surgvision.io.fields import array, document, integer, is_id, mapping, number
from surgvision.io.figures import pyplot, save_figure
from surgvision.io.jsonfile import read_json
from surgvision.pose.metrics import apk, ee_box_size, k_plus, kbb, kt, strict_pcp
from surgvision.pose.model import KEYPOINTS

EE_KEYPOINTS = ("center", "left_tip", "right_tip", "head")
KT_THRESHOLDS = np.arange(5, 55, 5)
ALPHAS = np.round(np.arange(0.05, 0.55, 0.05), 2)
KPLUS_ALPHAS = np.round(np.arange(1.0, 3.75, 0.25), 2)
PCP_ALPHAS = np.round(np.arange(0.1, 1.05, 0.1), 2)
STICKS = (("center", "left_tip"), ("center", "right_tip"))  # the jaws, as in the paper's REMI tables


def _pr(res, max_points: int = 200) -> dict:
    """A precision-recall curve, thinned to at most ``max_points`` for the JSON."""
    k = max(1, int(np.ceil(len(res.recall) / max_points)))
    return {"recall": [round(float(v), 4) for v in res.recall[::k]],
            "precision": [round(float(v), 4) for v in res.precision[::k]]}


def _optional_number(rec, key, source, field, lo, hi):
    """``rec[key]`` as a float in ``[lo, hi]``, or None where absent or null."""
    v = rec.get(key)
    return None if v is None else number(v, source, f"{field}.{key}", lo, hi)


def _optional_track(rec, source, field):
    """``rec["track_id"]`` as an integer, or None where absent or null."""
    v = rec.get("track_id")
    return None if v is None else integer(v, source, f"{field}.track_id")


def _keypoints(rec, names, source, field):
    k = rec.get("keypoints")
    if not isinstance(k, list) or len(k) != 3 * len(names):
        raise InputError(f"expected {3 * len(names)} keypoint numbers ({len(names)} keypoints)", source, field)
    # pixel coordinates within a million pixels of the image: larger ones are mistakes (and overflow)
    a = array(k, (len(k),), source, field, -1e6, 1e6).reshape(-1, 3)
    xy = a[:, :2].copy()
    xy[a[:, 2] <= 0] = np.nan
    return xy


def load(gt_path, pred_path):
    """Ground truth tools and detections per image id, validated.

    Parameters
    ----------
    gt_path : str or Path
        COCO keypoints file; keypoint names come from its first category (default
        :data:`surgvision.pose.model.KEYPOINTS`).
    pred_path : str or Path
        COCO keypoint results: a list of records, or ``{"images", "results"}`` as ``pose detect``
        writes without ``--gt``; the records' image ids must be the ground truth's.

    Returns
    -------
    names : tuple of str
        The keypoint names.
    tools : dict of int to list of dict
        Per image id, the annotated tools: ``"xy"`` ``(K, 2)`` (NaN where unlabelled), ``"angle"``
        (``shaft_angle`` or None), ``"scale"`` and ``"track"`` (``track_id`` or None).
    dets : dict of int to list of dict
        Per image id, the detections: ``"xy"`` ``(K, 2)`` (NaN at visibility 0), ``"score"``,
        ``"angle"`` (``shaft_angle`` or None), ``"track"`` (``track_id`` or None) and ``"end"``
        (``shaft_end`` or None).

    Raises
    ------
    InputError
        For an unreadable file, a ground truth that is not a COCO object with images and
        annotations, a category, image, annotation or result that is not an object, keypoint names
        without ``center``, two images with one id, an annotation or result of an unknown image id
        or (where the categories have ids) category id, keypoints that are not ``3 K`` finite
        numbers within a million pixels, results that are not a list, a score that is not a finite
        number, or a ``shaft_angle`` (rad, within ±7), ``scale`` (px, in ``[0, 1e5]``) or
        ``shaft_end`` that is not a number.
    """
    gt = read_json(gt_path, "COCO keypoints")
    document(gt, ("images", "annotations"), gt_path, "COCO keypoints")
    cats = gt.get("categories")
    if cats is None:
        cats = []
    if not isinstance(cats, list):
        raise InputError("expected a list of categories", gt_path, "categories")
    cat_ids = set()
    for n, c in enumerate(cats):
        mapping(c, gt_path, f"categories[{n}]")
        if "id" in c:
            cat_ids.add(integer(c["id"], gt_path, f"categories[{n}].id"))
    names = KEYPOINTS
    if cats and "keypoints" in cats[0]:
        kn = cats[0]["keypoints"]
        if not isinstance(kn, list) or not all(isinstance(k, str) for k in kn) or len(set(kn)) != len(kn):
            raise InputError("expected a list of unique keypoint names", gt_path, "categories[0].keypoints")
        names = tuple(kn)
    if "center" not in names:
        raise InputError("the keypoint names must include 'center' (the tool centre the detections are matched "
                         "by)", gt_path, "categories[0].keypoints")
    ids = set()
    for n, im in enumerate(gt["images"]):
        mapping(im, gt_path, f"images[{n}]")
        iid = integer(im.get("id"), gt_path, f"images[{n}].id")
        if iid in ids:  # two images with one id: the detections of one would be scored against both
            raise InputError(f"duplicate image id {iid}", gt_path, f"images[{n}].id")
        ids.add(iid)
    tools = {i: [] for i in ids}
    for n, a in enumerate(gt["annotations"]):
        f = f"annotations[{n}]"
        mapping(a, gt_path, f)
        if not is_id(a.get("image_id"), ids):
            raise InputError(f"image_id {a.get('image_id')!r} is not in images", gt_path, f"{f}.image_id")
        if cat_ids and "category_id" in a and not is_id(a["category_id"], cat_ids):
            raise InputError(f"unknown category id {a['category_id']!r} (categories: {sorted(cat_ids)})", gt_path,
                             f"{f}.category_id")
        tools[a["image_id"]].append({"xy": _keypoints(a, names, gt_path, f"{f}.keypoints"),
                                     "angle": _optional_number(a, "shaft_angle", gt_path, f, -7.0, 7.0),
                                     "scale": _optional_number(a, "scale", gt_path, f, 0.0, 1e5),
                                     "track": _optional_track(a, gt_path, f)})
    pred = read_json(pred_path, "results")
    recs = pred["results"] if isinstance(pred, dict) and "results" in pred else pred
    if not isinstance(recs, list):
        raise InputError("expected a COCO results list (or {images, results})", pred_path,
                         "results" if isinstance(pred, dict) else None)
    dets = {i: [] for i in ids}
    for n, r in enumerate(recs):
        f = f"[{n}]"
        mapping(r, pred_path, f)
        if not is_id(r.get("image_id"), ids):
            raise InputError(f"unknown image id {r.get('image_id')!r}", pred_path, f"{f}.image_id")
        if cat_ids and "category_id" in r and not is_id(r["category_id"], cat_ids):
            raise InputError(f"unknown category id {r['category_id']!r} (the ground truth's: {sorted(cat_ids)})",
                             pred_path, f"{f}.category_id")
        s = number(r.get("score"), pred_path, f"{f}.score")
        end = array(r["shaft_end"], (2,), pred_path, f"{f}.shaft_end", -1e6, 1e6) if "shaft_end" in r else None
        dets[r["image_id"]].append({"xy": _keypoints(r, names, pred_path, f"{f}.keypoints"), "score": s,
                                    "angle": _optional_number(r, "shaft_angle", pred_path, f, -7.0, 7.0),
                                    "track": _optional_track(r, pred_path, f), "end": end})
    return names, tools, dets


def _size(tool, names):
    ee = [names.index(k) for k in EE_KEYPOINTS if k in names]
    pts = tool["xy"][ee]
    if (~np.isnan(pts).any(axis=1)).sum() >= 2:
        return ee_box_size(pts)
    return float(tool["scale"]) if tool.get("scale") else float("nan")


def evaluate(gt_path, pred_path) -> dict:
    """All metrics of sec. 5.3 over one set of results; correspondence as the module docstring says.

    Parameters
    ----------
    gt_path : str or Path
        COCO keypoints file (see :func:`load`).
    pred_path : str or Path
        COCO keypoint results (see :func:`load`).

    Returns
    -------
    dict
        JSON-ready: ``n_tools``, ``n_detections``; ``keypoints``, per labelled keypoint: ``labelled``
        (count), ``kt`` (recall of Eq. 10 at T = 5, 10, ..., 50 px), ``kbb`` (Eq. 12 at alpha = 0.05,
        ..., 0.5), ``apk`` (AP at alpha = 0.1, 0.2, 0.3) and ``pr_0.2`` (its precision-recall curve);
        ``strict_pcp`` (Eq. 11 of the jaw sticks at alpha = 0.1, ..., 1.0); ``k_plus`` (Eq. 13 of the
        shaft, D = 25 px, D_phi = 3 degrees, alpha = 1.0, ..., 3.5, sec. 5.4.2) and
        ``shaft_angle_error_deg`` (median, n); ``summary`` (centre KT@20 px, tips KBB@0.2, shaft
        K+@2.0); ``center_kt20_by_tool`` (by the tool's rank within its frame) and ``tables``
        (the rows of the paper's Tables 2 and 3). Metrics without data are left out.

    Raises
    ------
    InputError
        As :func:`load`.
    """
    names, tools, dets = load(gt_path, pred_path)
    ci = names.index("center")
    pairs = []  # (tool, detection or None)
    for img, ts in tools.items():
        ds = dets[img]
        if ts and ds:
            C = np.array([[np.nan_to_num(np.linalg.norm(t["xy"][ci] - d["xy"][ci]), nan=1e9) for d in ds] for t in ts])
            r, c = linear_sum_assignment(C)
            matched = dict(zip(r.tolist(), c.tolist()))
        else:
            matched = {}
        pairs += [(dict(t, rank=k), ds[matched[k]] if k in matched else None) for k, t in enumerate(ts)]
    out = {"n_tools": len(pairs), "n_detections": sum(len(d) for d in dets.values()), "keypoints": {}}
    nanxy = np.full(2, np.nan)
    for k, name in enumerate(names):
        gt = np.array([t["xy"][k] for t, _ in pairs]).reshape(-1, 2)
        pr = np.array([d["xy"][k] if d is not None else nanxy for _, d in pairs]).reshape(-1, 2)
        D = np.array([_size(t, names) for t, _ in pairs])
        lab = ~np.isnan(gt).any(axis=1)
        if not lab.any():
            continue
        entry = {"labelled": int(lab.sum()),
                 "kt": {str(int(T)): float(np.nanmean(kt(pr, gt, T))) for T in KT_THRESHOLDS}}
        with np.errstate(invalid="ignore"):
            okD = lab & (D > 0)  # a tool without a positive size is not scored by KBB
        if okD.any():
            entry["kbb"] = {str(a): float(np.nanmean(kbb(pr[okD], gt[okD], D[okD], a))) for a in ALPHAS}
            images = []
            for img, ts in tools.items():
                ds = dets[img]
                images.append((np.array([d["xy"][k] for d in ds]).reshape(-1, 2), [d["score"] for d in ds],
                               np.array([t["xy"][k] for t in ts]).reshape(-1, 2),
                               [_size(t, names) for t in ts]))
            res = {a: apk(images, a) for a in (0.1, 0.2, 0.3)}
            entry["apk"] = {str(a): r.ap for a, r in res.items()}
            entry["pr_0.2"] = _pr(res[0.2])
        out["keypoints"][name] = entry
    # strictPCP of the jaw sticks where both ends are annotated
    for k1, k2 in STICKS:
        if k1 not in names or k2 not in names:
            continue
        i1, i2 = names.index(k1), names.index(k2)
        sel = [(t, d) for t, d in pairs if not np.isnan(t["xy"][[i1, i2]]).any()]
        if not sel:
            continue
        g1 = np.array([t["xy"][i1] for t, _ in sel])
        g2 = np.array([t["xy"][i2] for t, _ in sel])
        p1 = np.array([d["xy"][i1] if d is not None else nanxy for _, d in sel])
        p2 = np.array([d["xy"][i2] if d is not None else nanxy for _, d in sel])
        out.setdefault("strict_pcp", {})[f"{k1}-{k2}"] = {
            str(a): float(np.nanmean(strict_pcp(p1, p2, g1, g2, a))) for a in PCP_ALPHAS}
    # K+ of the shaft (ending = the tool centre, as for LAPA), D = 25 px, D_phi = 3 degrees (sec. 5.4.2)
    sh = [(t, d) for t, d in pairs if t.get("angle") is not None and not np.isnan(t["xy"][ci]).any()]
    if sh:
        res = {}
        for a in KPLUS_ALPHAS:
            ok = []
            for t, d in sh:
                if d is None or d.get("angle") is None:
                    ok.append(0.0)
                    continue
                end = d["end"] if d.get("end") is not None else d["xy"][ci]
                ok.append(float(k_plus(end, d["angle"], t["xy"][ci], t["angle"], 25.0, np.radians(3), a)))
            res[str(a)] = float(np.mean(ok))
        out["k_plus"] = res
        errs = [abs((d["angle"] - t["angle"] + np.pi) % (2 * np.pi) - np.pi) for t, d in sh
                if d is not None and d.get("angle") is not None]
        out["shaft_angle_error_deg"] = {"median": float(np.degrees(np.median(errs))) if errs else None,
                                        "n": len(errs)}
    summary = {}
    if "center" in out["keypoints"]:
        summary["center_kt20"] = out["keypoints"]["center"]["kt"]["20"]
        # per tool, by its rank within the frame's annotations (LAPA: tool 0 moves, tool 1 barely)
        by = {}
        for t, d in pairs:
            if not np.isnan(t["xy"][ci]).any():
                hit = d is not None and bool(kt(d["xy"][ci], t["xy"][ci], 20.0))
                by.setdefault(t["rank"], []).append(hit)
        out["center_kt20_by_tool"] = {str(r): float(np.mean(v)) for r, v in sorted(by.items())}
    tips = [out["keypoints"][n]["kbb"]["0.2"] for n in ("left_tip", "right_tip")
            if n in out["keypoints"] and "kbb" in out["keypoints"][n]]
    if tips:
        summary["tips_kbb0.2"] = float(np.mean(tips))
    if "k_plus" in out:
        summary["shaft_kplus2.0"] = out["k_plus"]["2.0"]
    out["summary"] = summary
    # the rows of the paper's Tables 2 (KT-based) and 3 (KBB-based) at their thresholds
    kp = out["keypoints"]
    out["tables"] = {
        "table2": {"shaft": out.get("k_plus", {}).get("2.0"), "center": kp.get("center", {}).get("kt", {}).get("20"),
                   "left_tip": kp.get("left_tip", {}).get("kbb", {}).get("0.2"),
                   "right_tip": kp.get("right_tip", {}).get("kbb", {}).get("0.2")},
        "table3": {"shaft": out.get("k_plus", {}).get("2.0"),
                   **{n: kp.get(n, {}).get("kbb", {}).get("0.2") for n in ("center", "left_tip", "right_tip")}}}
    return out


def identity_switches(gt_path, pred_path, T: float = 20.0) -> dict:
    """Identity switches of tracked results (CLEAR MOT, Bernardin & Stiefelhagen, EURASIP JIVP 2008,
    https://doi.org/10.1155/2008/246309, sec. 2.1.2): in every frame, an annotated track keeps the
    result track it was last matched to where that result is still closer than ``T`` px; the tools
    and results left are matched one-to-one (Hungarian on centre distance, only pairs closer than
    ``T``); a switch is an annotated track matched there to a result whose ``track_id`` differs from
    the one it was last matched to. So where two tools overlap and one result covers both, the tool
    it followed keeps it and the other is missed, not switched and back.

    Parameters
    ----------
    gt_path : str or Path
        COCO keypoints; a tool's track is its ``track_id``, else its rank within the frame.
    pred_path : str or Path
        Results with ``track_id`` (``pose track``), as :func:`load` reads them.
    T : float
        Match radius in pixels (the KT threshold).

    Returns
    -------
    dict
        ``switches``; ``matched`` (tool-frames matched), ``tool_frames`` (annotated), ``gt_tracks``
        and ``result_tracks`` (distinct ids) and ``by_track`` (switches per annotated track).

    Raises
    ------
    InputError
        As :func:`load`, and for a result without an integer ``track_id``.
    """
    names, tools, dets = load(gt_path, pred_path)
    ci = names.index("center")
    last, switches, matched, n_tools, seen = {}, {}, 0, 0, set()
    for img in sorted(tools):
        ts, ds = tools[img], dets[img]
        for n, d in enumerate(ds):
            if not isinstance(d["track"], int) or isinstance(d["track"], bool):
                raise InputError(f"a tracked result needs an integer track_id, got {d['track']!r}", pred_path,
                                 f"image {img} result {n}")
            seen.add(d["track"])
        n_tools += len(ts)
        if not ts or not ds:
            continue
        C = np.array([[np.nan_to_num(np.linalg.norm(t["xy"][ci] - d["xy"][ci]), nan=1e9) for d in ds] for t in ts])
        # only pairs closer than T may match (CLEAR MOT): a far result must not decide, through the
        # sum of distances, which of two near tools a near result is matched to
        C = np.where(C < T, C, 1e9)
        keys = [t["track"] if t["track"] is not None else r for r, t in enumerate(ts)]
        kept_t, kept_d = set(), set()
        for r, key in enumerate(keys):  # step 1: correspondences still valid are kept
            c = next((c for c, d in enumerate(ds) if c not in kept_d and key in last
                      and d["track"] == last[key] and C[r, c] < T), None)
            if c is not None:
                kept_t.add(r)
                kept_d.add(c)
                matched += 1
                switches.setdefault(key, 0)
        rows = [r for r in range(len(ts)) if r not in kept_t]
        cols = [c for c in range(len(ds)) if c not in kept_d]
        sub = C[np.ix_(rows, cols)]
        for i, j in zip(*linear_sum_assignment(sub)):  # step 2: the rest, one-to-one
            if sub[i, j] >= T:
                continue
            key, track = keys[rows[i]], ds[cols[j]]["track"]
            matched += 1
            if key in last and last[key] != track:
                switches[key] = switches.get(key, 0) + 1
            switches.setdefault(key, 0)
            last[key] = track
    return {"switches": int(sum(switches.values())), "matched": matched, "tool_frames": n_tools,
            "gt_tracks": len(switches), "result_tracks": len(seen), "by_track": {str(k): v for k, v in switches.items()}}


METRICS = ("kt", "kbb", "apk", "pcp", "kplus")


def select_metrics(doc: dict, wanted) -> dict:
    """``doc`` with only the metrics named in ``wanted``.

    Parameters
    ----------
    doc : dict
        The document of :func:`evaluate`.
    wanted : str or list of str
        Metric names from :data:`METRICS` (``kt``, ``kbb``, ``apk``, ``pcp``, ``kplus``), as a list or a
        comma-separated string.

    Returns
    -------
    dict
        A shallow copy of ``doc`` whose per-keypoint entries keep ``labelled`` and the wanted metrics;
        ``strict_pcp`` and ``k_plus`` with ``shaft_angle_error_deg`` go unless wanted. The summary
        and tables stay.

    Raises
    ------
    InputError
        For an empty selection or an unknown metric name.
    """
    names = [w.strip() for w in wanted.split(",")] if isinstance(wanted, str) else list(wanted)
    bad = [w for w in names if w not in METRICS]
    if bad or not names:
        raise InputError(f"unknown metrics {bad}; choose from {', '.join(METRICS)}", field="metrics")
    out = dict(doc)
    out["keypoints"] = {}
    for name, e in doc["keypoints"].items():
        keep = {"labelled": e["labelled"]}
        for m, keys in (("kt", ("kt",)), ("kbb", ("kbb",)), ("apk", ("apk", "pr_0.2"))):
            if m in names:
                keep.update({k: e[k] for k in keys if k in e})
        out["keypoints"][name] = keep
    if "pcp" not in names:
        out.pop("strict_pcp", None)
    if "kplus" not in names:
        for k in ("k_plus", "shaft_angle_error_deg"):
            out.pop(k, None)
    return out


def plot_curves(doc, path) -> None:
    """Recall against threshold per keypoint (KT and KBB), in the style of the paper's Fig. 5-7.

    Four panels: KT recall against T (Eq. 10), KBB recall against alpha (Eq. 12), shaft K+ recall
    against alpha (Eq. 13) and the APK precision-recall curves at alpha = 0.2.

    Parameters
    ----------
    doc : dict
        The document of :func:`evaluate` (or of :func:`select_metrics`).
    path : str or Path
        PNG file, written atomically (:func:`surgvision.io.figures.save_figure`).
    """
    plt = pyplot()
    fig, axes = plt.subplots(1, 4, figsize=(17, 3.8))
    for name, e in doc["keypoints"].items():
        if "kt" in e:
            axes[0].plot([float(t) for t in e["kt"]], list(e["kt"].values()), marker="o", ms=3, label=name)
        if "kbb" in e:
            axes[1].plot([float(a) for a in e["kbb"]], list(e["kbb"].values()), marker="o", ms=3, label=name)
    if "k_plus" in doc:
        axes[2].plot([float(a) for a in doc["k_plus"]], list(doc["k_plus"].values()), marker="o", ms=3, label="shaft")
    for name, e in doc["keypoints"].items():
        if "pr_0.2" in e:
            axes[3].plot(e["pr_0.2"]["recall"], e["pr_0.2"]["precision"], label=f"{name} (AP {e['apk']['0.2']:.2f})")
    axes[3].set_xlim(0, 1)
    axes[3].set_title("APK precision-recall, alpha = 0.2", fontsize=9)
    for ax, xl, yl in zip(axes, ("KT threshold (px)", "KBB alpha", "K+ alpha (D = 25 px, D_phi = 3 deg)", "recall"),
                          ("recall", "recall", "recall", "precision")):
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)


def format_report(doc: dict) -> str:
    """The text report of ``pose evaluate``: recall per metric and keypoint, and the rows of the
    paper's Tables 2 (KT-based) and 3 (KBB-based).

    Parameters
    ----------
    doc : dict
        The document of :func:`evaluate` (or of :func:`select_metrics`).

    Returns
    -------
    str
        Lines without a final newline.
    """
    lines = [f"{doc['n_tools']} annotated tools, {doc['n_detections']} detections"]
    for k, v in doc["summary"].items():
        lines.append(f"  {k:<16} {100 * v:5.1f} %")
    for name, e in doc["keypoints"].items():
        kt20, ap = e.get("kt", {}).get("20"), e.get("apk", {}).get("0.2")
        lines.append(f"  {name:<12}" + (f" KT@20px {100 * kt20:5.1f} %" if kt20 is not None else "")
                     + (f"  APK@0.2 {100 * ap:5.1f} %" if ap is not None else ""))
    for stick, e in doc.get("strict_pcp", {}).items():
        lines.append(f"  strictPCP {stick:<18} @0.5 {100 * e['0.5']:5.1f} %")
    lines.append("  like the paper's tables:      shaft  center    left   right")
    for t, label in (("table2", "Table 2 (KT-based)"), ("table3", "Table 3 (KBB-based)")):
        row = doc["tables"][t]
        lines.append(f"    {label:<24}" + "".join(f"{'' if row[k] is None else f'{100 * row[k]:.1f}':>8}"
                                                for k in ("shaft", "center", "left_tip", "right_tip")))
    return "\n".join(lines)
