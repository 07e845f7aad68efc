"""``surgvision table MODE``: the scrub-nurse table (MVVS): map, evaluate, sweep, simulate, detect,
compose, train, val, plan, calibrate. Parsing and calls only; the work is in the library."""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

from surgvision.cli._common import (
    add_batch_args,
    executor,
    floats,
    json_arg,
    nonneg_int,
    positive_int,
    unit,
    with_flags,
)
from surgvision.cli.bag import register_import_bag
from surgvision.cli.selfcal import register_selfcal
from surgvision.cli.serve import register_stream
from surgvision.errors import InputError

# fields of the library's errors -> the flags that set them
CAPTURE_FLAGS = {"intrinsics": "--intrinsics", "cam2ee": "--hand-eye", "ee2cam": "--hand-eye",
                 "table_plane": "--plane", "predictions": "--predictions"}
TRAIN_FLAGS = {"backend": "--backend", "out": "--out", "lr": "--lr", "device": "--device"}


def voting_rules(args, allow_several: bool = False) -> dict:
    """``--voting`` and the soft-voting flags (``--min-evidence``, ``--confusion``, ``--miss-rate``,
    ``--fill-views``, ``--label-noise``, ``--cut-weight``, ``--no-view-matching``) as name ->
    SoftVoting (None: the paper's)."""
    from surgvision.io.jsonfile import read_json
    from surgvision.mapping.soft_voting import SoftVoting

    names = [v.strip() for v in args.voting.split(",") if v.strip()]
    if not names or len(set(names)) != len(names) or not set(names) <= {"paper", "soft"}:
        raise InputError(f"expected paper, soft{' or paper,soft' if allow_several else ''}, got {args.voting!r}",
                         field="--voting")
    if len(names) > 1 and not allow_several:
        raise InputError("one voting here ('table evaluate' compares several)", field="--voting")
    if not 0 <= args.miss_rate < 1:
        raise InputError(f"expected a probability in [0, 1), got {args.miss_rate}", field="--miss-rate")
    noise = SoftVoting.label_noise if args.label_noise is None else args.label_noise
    if not 0 <= noise < 1:
        raise InputError(f"expected a share in [0, 1), got {noise}", field="--label-noise")
    if args.confusion and args.label_noise is not None:
        raise InputError("not used with --confusion (its likelihoods are calibrated already)", field="--label-noise")
    cut = SoftVoting.cut_weight if args.cut_weight is None else args.cut_weight
    if not 0 <= cut <= 1:
        raise InputError(f"expected a weight in [0, 1], got {cut}", field="--cut-weight")
    fill = SoftVoting.fill_views if args.fill_views is None else args.fill_views
    if args.confusion and args.no_view_matching:
        raise InputError("not used with --confusion (its likelihoods depend on the label alone)",
                         field="--no-view-matching")
    soft = SoftVoting(args.min_evidence, miss_rate=args.miss_rate, fill_views=fill, label_noise=noise, cut_weight=cut,
                      view_matching=not args.no_view_matching)
    if args.confusion:  # checked against each capture's classes when it is voted
        calibrated = SoftVoting.from_report(read_json(args.confusion, "confusion report"), args.confusion,
                                            args.min_evidence)
        soft = dataclasses.replace(soft, confusion=calibrated.confusion, classes=calibrated.classes)
    return {n: None if n == "paper" else soft for n in names}


def photo_selection(args):
    """``--photos`` and ``--backgrounds`` as sets of photo numbers (None: all)."""
    from surgvision.detection.datasets import parse_photo_ids

    return parse_photo_ids(args.photos, "--photos"), parse_photo_ids(args.backgrounds, "--backgrounds")


def load_capture(args):
    """The capture of ``table map``: a capture folder or the A0 layout with its settings from flags."""
    from surgvision.mapping.capture import open_capture

    cfg, src = json_arg(getattr(args, "config", None), "config")
    settings = dict(cfg or {})
    sources = {k: src for k in settings}
    for key, arg in (("intrinsics", "intrinsics"), ("table_plane", "plane")):
        val, vsrc = json_arg(getattr(args, arg, None), arg)
        if val is not None:
            settings[key], sources[key] = val, vsrc
    he, hsrc = json_arg(getattr(args, "hand_eye", None), "hand-eye")
    if he is not None:
        got = {k: he[k] for k in ("cam2ee", "ee2cam") if k in he} if isinstance(he, dict) else {"cam2ee": he}
        settings.update(got)
        sources.update({k: hsrc for k in got})
    try:
        return open_capture(args.capture, settings, sources, getattr(args, "predictions", None))
    except InputError as e:
        if e.source not in (None, str(Path(args.capture))):
            raise  # a field of a file, not a setting of the command line
        raise with_flags(e, CAPTURE_FLAGS) from None


def cmd_map(args) -> int:
    from surgvision.mapping.jobs import map_job

    cap = load_capture(args)
    out = Path(args.out) if args.out else Path("surgvision-runs") / "map" / cap.name
    [soft] = voting_rules(args).values()
    summary = map_job(cap, out, args.match_iou, args.radius, not args.no_plot, args.gt, args.eval_iou,
                      not args.conflict_first, soft, args.overlays)
    if args.json:
        print(json.dumps(summary))
        return 0
    print(f"{summary['capture']}: {summary['instruments']} instruments, {summary['unassigned']} unassigned "
          f"candidates, {summary['rejected']} rejected instances from {summary['views']} views")
    if "errors" in summary:
        e = summary["errors"]
        print(f"against ground truth: {e['correct']} correct, {e['errors']} errors "
              f"(misclassification {e['misclassification']}, omission {e['omission']}, "
              f"false detection {e['false_detection']}, redundancy {e['redundancy']}); MNVC {summary['mnvc']}")
    iou = summary["cross_view_iou"]
    print(f"{summary['candidates']} candidates; median cross-view IoU of one instrument's lifted polygons "
          f"{'n/a' if iou is None else f'{iou:.2f}'}")
    print(f"wrote {out / 'location_map.geojson'}" + (f" and {summary['overlays']} overlays in {out / 'overlays'}"
                                                      if args.overlays else ""))
    return 0


def cmd_evaluate(args) -> int:
    from surgvision.mapping.jobs import compare_votings, format_comparison, format_table

    votings = voting_rules(args, allow_several=True)
    with executor(args) as ex:
        docs = compare_votings(args.dataset, votings, args.match_iou, args.eval_iou, args.radius,
                               Path(args.out) if args.out else None, args.plots, args.gt,
                               assign_first=not args.conflict_first, keep_going=args.keep_going, executor=ex)
    results, doc = next(iter(docs.values()))
    if args.json:
        print(json.dumps(doc if len(docs) == 1 else {name: d for name, (_, d) in docs.items()}))
    elif results:
        print(format_table(results, doc) if len(docs) == 1 else format_comparison(docs))
    for f in doc["failures"]:
        print(f"surgvision: error: {f['error']}", file=sys.stderr)
    return 2 if doc["failures"] else 0


def cmd_sweep(args) -> int:
    from surgvision.io.atomic import write_json
    from surgvision.mapping.jobs import sweep_dataset
    from surgvision.mapping.plot import plot_sweep

    for t in args.iou:
        if not 0 <= t < 1:
            raise InputError(f"matching thresholds must be in [0, 1), got {t}", field="--iou")
    [soft] = voting_rules(args).values()
    with executor(args) as ex:
        doc = sweep_dataset(args.dataset, args.iou, args.eval_iou, args.radius, assign_first=not args.conflict_first,
                            executor=ex, soft=soft)
    raw = doc.pop("_raw")
    out = Path(args.out)
    write_json(out / "sweep.json", doc)
    plot_sweep(out / "sweep.png", args.iou, raw, title="Correct instruments vs views (Fig. 6)")
    if args.json:
        print(json.dumps(doc))
        return 0
    for t in args.iou:
        m = doc["mean"][f"{t:g}"]
        print(f"IoU {t:<4g} mean correct after 1/5/10/last views: {m[0]:.2f} / {m[min(4, len(m) - 1)]:.2f} / "
              f"{m[min(9, len(m) - 1)]:.2f} / {m[-1]:.2f}")
    print(f"wrote {out / 'sweep.png'} and {out / 'sweep.json'}")
    return 0


def cmd_simulate(args) -> int:
    if args.boards:
        from surgvision.geometry.board import Board
        from surgvision.sim.boards import simulate_calibration

        board = Board("charuco", 8, 6, 30.0, 22.0) if args.boards == "charuco" else Board("chessboard", 9, 6, 25.0)
        simulate_calibration(Path(args.out), board, args.views, args.seed)
        print(f"wrote {args.views} {args.boards} views, poses.json, board.json, intrinsics.json into {args.out}")
        return 0
    if args.render:
        from surgvision.sim.rendered_capture import render_dataset

        photos, bgs = photo_selection(args)
        with executor(args) as ex:
            paths = render_dataset(Path(args.out), args.arrangements, args.views, args.seed, args.singles,
                                   args.instruments, executor=ex, photos=photos, backgrounds=bgs,
                                   photo_per_view=not args.same_photo, geometry=args.geometry or "a0")
        src = f"cut-outs of {args.singles}" if args.singles else "procedural instruments"
        src += f", {args.geometry or 'a0'} geometry"
        if not args.same_photo:
            src += ", each view an instrument's photo at random"
        print(f"rendered {len(paths)} captures ({args.views} views, {src}) into {args.out}; "
              f"next: 'surgvision table detect {args.out} --model M'")
        return 0
    if args.singles or args.instruments or args.photos or args.backgrounds or args.same_photo or args.geometry:
        raise InputError("--singles, --instruments, --photos, --backgrounds, --same-photo and --geometry need --render",
                         field="--render")
    from surgvision.sim.detector import get_profile
    from surgvision.sim.table_capture import simulate_dataset

    profile = get_profile(args.profile)
    with executor(args) as ex:
        paths = simulate_dataset(Path(args.out), args.arrangements, args.views, profile, args.seed, executor=ex)
    print(f"wrote {len(paths)} captures ({args.views} views, profile {profile.name}) into {args.out}")
    return 0


def cmd_detect(args) -> int:
    from surgvision.mapping.detect_views import detect_dataset

    try:
        rows = detect_dataset(args.data, args.model, force=args.force, top=args.top, px_per_mm=args.px_per_mm)
    except InputError as e:
        raise with_flags(e, {"px_per_mm": "--px-per-mm"}) from None
    done = [r for r in rows if not r.get("skipped")]
    for r in done:
        scaled = f", views resampled x{r['median_factor']:.2f} (median)" if "median_factor" in r else ""
        print(f"{r['capture']}: {r['views']} views, {r['predictions']} predictions, "
              f"{r['median_ms_per_view']:.0f} ms per view{scaled}")
    if len(done) < len(rows):
        print(f"{len(rows) - len(done)} captures already had this model's predictions (--force redoes them)")
    print(f"next: 'surgvision table evaluate {args.data}'")
    return 0


def cmd_compose(args) -> int:
    from surgvision.sim.compose import compose_dataset

    if len(args.per_image) != 2 or any(v != int(v) for v in args.per_image):
        raise InputError("expected two whole numbers min,max", field="--per-image")
    out = compose_dataset(args.singles, args.n, args.out, args.seed, int(args.per_image[0]), int(args.per_image[1]))
    print(f"wrote {args.n} composed images (label images in masks/, annotations.json) into {out}; "
          f"next: 'surgvision table train --data {out} --out M'")
    return 0


def cmd_train(args) -> int:
    from surgvision.detection import train_detector

    opts = {"epochs": args.epochs, "device": args.device, "backbone": args.backbone, "batch_size": args.batch_size,
            "lr": args.lr, "min_size": args.min_size, "init": args.init, "val": args.val, "max_steps": args.max_steps}
    given = [f"--{k.replace('_', '-')}" for k, v in opts.items() if v is not None]
    if args.backend == "classical" and given:
        raise InputError(f"{', '.join(given)}: only for --backend maskrcnn", field="--backend")
    if args.backend != "classical" and args.coarse_copies is not None:
        raise InputError("--coarse-copies: only for --backend classical", field="--backend")
    photos, bgs = photo_selection(args)
    try:
        det = train_detector(args.data, args.backend, args.out, seed=args.seed, options=opts, photos=photos,
                             backgrounds=bgs, coarse_copies=args.coarse_copies)
    except InputError as e:
        raise with_flags(e, TRAIN_FLAGS) from None
    if args.backend == "maskrcnn":
        st = det.stats
        state = "finished" if st["finished"] else "stopped early (run it again to resume)"
        best = f", best val mask AP50 {st['best_val_mask_AP50']:.1f}" if st.get("best_val_mask_AP50") is not None else ""
        print(f"maskrcnn ({det.cfg.backbone}, {st['device']}): {len(det.class_names)} classes, {st['steps']} steps, "
              f"{st['epochs_done']} of {det.cfg.epochs} epochs, {state}{best}; {st['seconds_this_call']} s -> "
              f"{args.out}/model (losses.png, history.json, last.pt, best.pt)")
        return 0
    print(f"{args.backend} detector: {len(det.class_names)} classes, {det.stats['views']} views "
          f"({det.stats['views_not_segmented']} not segmented, their masks used), {det.stats['seconds']} s -> {args.out}")
    return 0


def cmd_val(args) -> int:
    from surgvision.detection import load_detector, plot_validation, validate_detector
    from surgvision.io.atomic import ensure_dir, write_json

    det = load_detector(args.model)
    report, _, results = validate_detector(det, args.data)
    if args.out:
        out = Path(args.out)
        ensure_dir(out)
        write_json(out / "report.json", report)
        write_json(out / "predictions.json", results)
        plot_validation(report, det.class_names, out / "validation.png")
    if args.json:
        print(json.dumps(report))
        return 0
    for kind, name in (("bbox", "box"), ("segm", "mask")):
        r = report[kind]
        print(f"{name:4s} AP {r['AP']:5.1f}  AP50 {r['AP50']:5.1f}   ({report['instances']} instances, "
              f"{report['images']} images)")
    print("per-class mask AP: " + ", ".join(f"{k} {v}" for k, v in report["segm"]["per_class_AP"].items()))
    sv = report["single_view"]
    if sv["instruments"]:
        print(f"instruments named right {100 * sv['named_right']:.1f} %, merged with a neighbour "
              f"{100 * sv['merged']:.1f} %, cut by the frame {100 * sv['cut_by_frame']:.1f} %")
    print(f"median prediction time per view: {report['median_predict_s'] * 1e3:.0f} ms")
    return 0


def cmd_plan(args) -> int:
    from surgvision.geometry.viewpoints import PoseSampler, plan_to_dict
    from surgvision.io.atomic import write_json

    kw = {}
    if args.base:
        if len(args.base) != 3:
            raise InputError("expected X0,Y0,Z0 in mm", field="--base")
        kw = dict(zip(("x0", "y0", "z0"), args.base))
    sampler = PoseSampler(**kw)
    doc = plan_to_dict(sampler.plan(args.views, args.seed), sampler, args.seed)
    write_json(args.out, doc)
    print(f"wrote {args.views} poses (home first) to {args.out}")
    return 0


def cmd_calibrate(args) -> int:
    from surgvision.geometry.board import Board
    from surgvision.geometry.camera import PinholeCamera
    from surgvision.geometry.handeye import calibrate_from_images, read_poses
    from surgvision.io.atomic import write_json
    from surgvision.io.images import list_images

    images = list_images(args.images)
    if not images:
        raise InputError("no images found", field="--images")
    board_d, bsrc = json_arg(args.board, "board")
    board = Board.from_dict(board_d, bsrc)
    intr, isrc = json_arg(args.intrinsics, "intrinsics")
    camera = PinholeCamera.from_dict(intr, isrc)
    poses = read_poses(args.poses)
    res, skipped = calibrate_from_images(images, poses, board, camera, args.method)
    doc = res.to_dict()
    doc["images"] = [{"image": str(i), "used": s is None, **({"skipped": s} if s else {})} for i, s in zip(images, skipped)]
    write_json(args.out, doc)
    print(f"{res.method}: cam2ee from {res.n_views} of {len(images)} views; residual {res.residual_mm:.3f} mm, "
          f"{res.residual_deg:.3f} deg (board pose spread in the base frame)")
    print(f"wrote {args.out} (cam2ee = camera to end effector = the paper's X^-1; ee2cam = X)")
    return 0


def add_photo_args(p, verb: str) -> None:
    """``--photos`` and ``--backgrounds``: a held-out split of a singles folder's photos."""
    p.add_argument("--photos", help=f"singles folder: the photos to {verb}, by their number K in inst_XX_K.png "
                                    "(e.g. 1-8; train and render from disjoint sets)")
    p.add_argument("--backgrounds", help=f"singles folder: the empty-table images to {verb}, by K in bg_K.png")


def register(sub) -> None:
    """Add ``table`` and its modes to the top-level subparsers ``sub``."""
    t = sub.add_parser("table", help="scrub-nurse table mapping (multi-view voting)")
    ts = t.add_subparsers(dest="mode", metavar="MODE")

    def common_map(q, several: bool = False):
        q.add_argument("--match-iou", type=unit, default=0.3, help="polygon matching threshold (paper: 0.3)")
        q.add_argument("--eval-iou", type=unit, default=0.3, help="evaluation threshold (paper: 0.3)")
        q.add_argument("--radius", type=nonneg_int, default=4, help="pixels searched around invalid depth (default 4)")
        q.add_argument("--conflict-first", action="store_true",
                       help="withhold every tied class before assigning at a vote count (default: assign first)")
        add_voting_args(q, several)

    def add_voting_args(q, several: bool = False):
        q.add_argument("--voting", default="paper",
                       help="paper (the paper's class steps 1-4, default) or soft (class evidence summed, one global "
                            "assignment)" + ("; paper,soft prints both side by side" if several else ""))
        q.add_argument("--min-evidence", type=float, default=0.0,
                       help="soft: evidence (summed log-likelihood ratio) a candidate needs for a class (default 0: "
                            "any positive evidence)")
        q.add_argument("--confusion", help="soft: a 'table val' report.json; its confusion matrix turns each "
                                           "predicted label into P(class | label) instead of the class_scores")
        q.add_argument("--miss-rate", type=float, default=0.0,
                       help="soft: probability that a view misses an instrument it sees whole; each view that saw "
                            "a candidate's place and had no polygon there is evidence against it (default 0: "
                            "not counted)")
        q.add_argument("--fill-views", type=nonneg_int, metavar="N",
                       help="soft: the set is complete, so a candidate seen in at least N views that is not a "
                            "piece of another takes a class, of any evidence where nothing else claims it "
                            "(default 2; 0: off)")
        q.add_argument("--label-noise", type=float, metavar="E",
                       help="soft: share of predictions whose class distribution (class_scores, or the label and "
                            "its score) is taken to say nothing: the evidence of (1 - E) s + E / K bounds what one "
                            "confident wrong view costs (default 0.7; not with --confusion)")
        q.add_argument("--cut-weight", type=float, metavar="W",
                       help="soft: weight of the evidence of a polygon cut by its view's frame, against 1 for a "
                            "whole one (default 1)")
        q.add_argument("--no-view-matching", action="store_true",
                       help="soft: read each view's class_scores as they are, instead of scaled to a view that "
                            "shows each instrument at most once (two components cannot both be one class)")

    m = ts.add_parser("map", help="fuse a capture's views into a location map (GeoJSON + PNG)")
    m.add_argument("capture", help="capture folder (capture.json) or the authors' A0 layout")
    m.add_argument("--out", help="run folder (default surgvision-runs/map/<capture>)")
    m.add_argument("--predictions", help="COCO results file overriding the capture's")
    m.add_argument("--intrinsics", help="JSON file or inline JSON {fx, fy, cx, cy, width, height} (A0 layout)")
    m.add_argument("--hand-eye", help="JSON with cam2ee or ee2cam, e.g. from 'table calibrate' (A0 layout)")
    m.add_argument("--plane", help="table plane JSON {normal, offset} (base frame, mm)")
    m.add_argument("--config", help="JSON with any of intrinsics, cam2ee/ee2cam, table_plane, classes (A0 layout)")
    m.add_argument("--gt", help="ground truth (GeoJSON location map or COCO of the home view)")
    m.add_argument("--no-plot", action="store_true", help="skip the PNG")
    m.add_argument("--overlays", action="store_true",
                   help="also write overlays/view_K.png: each view's predictions beside the final map projected "
                        "back into it (with classes)")
    m.add_argument("--json", action="store_true", help="print a JSON summary")
    common_map(m)
    m.set_defaults(func=cmd_map)

    e = ts.add_parser("evaluate", help="Table 1: ESV, EMV, MNVC, mIoU over a dataset of captures")
    e.add_argument("dataset", help="folder of captures (sub-folders with capture.json) or one capture")
    e.add_argument("--json", action="store_true", help="print one JSON object")
    e.add_argument("--out", help="write evaluation.json (and with --plots one map per arrangement) here")
    e.add_argument("--plots", action="store_true", help="with --out: a Fig. 5-style PNG per arrangement")
    e.add_argument("--gt", choices=["location_map", "coco"], help="which ground truth of the capture to use")
    e.add_argument("--keep-going", action="store_true",
                   help="evaluate the other captures when one has bad input; list it and exit 2 at the end")
    common_map(e, several=True)
    add_batch_args(e)
    e.set_defaults(func=cmd_evaluate)

    s = ts.add_parser("sweep", help="Fig. 6: correct instruments vs views per matching threshold")
    s.add_argument("dataset")
    s.add_argument("--iou", type=floats, default=[0.1, 0.3, 0.5, 0.7], help="thresholds, e.g. 0.1,0.3,0.5,0.7")
    s.add_argument("--out", default="surgvision-runs/sweep", help="folder for sweep.png and sweep.json")
    s.add_argument("--json", action="store_true")
    s.add_argument("--eval-iou", type=unit, default=0.3)
    s.add_argument("--radius", type=nonneg_int, default=4)
    s.add_argument("--conflict-first", action="store_true", help="tie order, see 'table evaluate --help'")
    add_voting_args(s)
    add_batch_args(s)
    s.set_defaults(func=cmd_sweep)

    si = ts.add_parser("simulate", help="simulated captures (predictions of a detector profile)")
    si.add_argument("out")
    si.add_argument("--arrangements", type=positive_int, default=20)
    si.add_argument("--views", type=positive_int, default=15)
    si.add_argument("--profile", default="M1", help="detector error profile: M1, M2 or M3")
    si.add_argument("--seed", type=int, default=0)
    si.add_argument("--render", action="store_true",
                    help="render pixels (RGB, depth, ground-truth masks) instead of simulating predictions; "
                         "then run 'table detect' (--profile is not used)")
    si.add_argument("--singles", help="with --render: real cut-outs from a singles folder "
                                      "(inst_XX/*.png + masks/, BG/); default: procedural instruments")
    si.add_argument("--instruments", type=positive_int,
                    help="with --render: instruments per table (default: one of each class)")
    add_photo_args(si, "render from")
    si.add_argument("--same-photo", action="store_true",
                    help="with --render: every view shows an instrument from the same photo (default: each view "
                         "from one of its photos at random, registered onto the same footprint)")
    si.add_argument("--geometry", choices=["a0", "compact"],
                    help="with --render: the table's layout, rig and poses; a0 (default): the A0 capture's "
                         "self-calibrated rig, poses spread like its published ones, 15-40 mm gaps, the photos at "
                         "their real scale; compact: the earlier twin, Eq. 3 as printed, all instruments 4 mm apart "
                         "at the validation images' pixel scale")
    si.add_argument("--boards", choices=["chessboard", "charuco"],
                    help="instead: rendered calibration-board views with their poses (for 'table calibrate')")
    add_batch_args(si)
    si.set_defaults(func=cmd_simulate)

    de = ts.add_parser("detect", help="run a per-view detector on every view of a capture (or of every capture "
                                      "below a folder): writes predictions.json and names it in capture.json")
    de.add_argument("data", help="capture folder or dataset folder")
    de.add_argument("--model", required=True, help="detector model from 'table train'")
    de.add_argument("--top", type=positive_int, default=1,
                    help="classes kept per instance (default 1: second guesses would be redundant detections)")
    de.add_argument("--force", action="store_true", help="redo captures that already have this model's predictions")
    de.add_argument("--px-per-mm", type=float, default=None,
                    help="pixels per mm of the detector's training images (1.7 for the authors' singles photos): "
                         "each view is resampled to that scale first, by its depth at the centre or else the "
                         "table plane (default: views as they are)")
    de.set_defaults(func=cmd_detect)

    co = ts.add_parser("compose", help="composed training images: cut-outs laid on cloth photos and rendered "
                                       "from robot poses (label-image layout + COCO annotations)")
    co.add_argument("--singles", help="singles folder with the cut-outs and cloth photos (default: procedural)")
    co.add_argument("--n", type=positive_int, default=500, help="images (default 500)")
    co.add_argument("--per-image", type=floats, default=[2, 8], help="min,max instruments per image (default 2,8)")
    co.add_argument("--out", required=True)
    co.add_argument("--seed", type=int, default=0)
    co.set_defaults(func=cmd_compose)

    tr = ts.add_parser("train", help="train a per-view instrument detector from single-instrument photos")
    tr.add_argument("--data", required=True, help="singles folder (inst_XX/*.png with inst_XX/masks/, BG/*.png) "
                                                  "or label-image folder (im_N.png + masks/, from 'table compose')")
    tr.add_argument("--backend", default="classical", help="detector backend: classical (default) or maskrcnn "
                                                            "(needs the extra: pip install 'surgvision[maskrcnn]')")
    tr.add_argument("--out", required=True, help="model path (classical: writes .npz + .json) or run folder (maskrcnn)")
    tr.add_argument("--seed", type=int, default=0)
    add_photo_args(tr, "train on")
    cl = tr.add_argument_group("classical only")
    cl.add_argument("--coarse-copies", type=nonneg_int, metavar="N",
                    help="copies of each training image learnt at a coarser resolution, as a robot's views reach the "
                         "detector (default 1; 0: the images as they are, for views at the photos' scale)")
    mr = tr.add_argument_group("maskrcnn only")
    mr.add_argument("--backbone", choices=["mobilenet_v3", "resnet50"], help="default mobilenet_v3")
    mr.add_argument("--epochs", type=positive_int, help="default 12")
    mr.add_argument("--batch-size", type=positive_int, help="default 2")
    mr.add_argument("--lr", type=float, help="SGD learning rate (default 0.01)")
    mr.add_argument("--min-size", type=positive_int, help="input short side in px (default 480)")
    mr.add_argument("--device", help="auto (default: CUDA when present), cpu or cuda[:N]")
    mr.add_argument("--init", help="initialise from a local checkpoint (state dict or a run's .pt)")
    mr.add_argument("--val", help="label-image folder validated after every epoch (best.pt keeps the best mask AP50)")
    mr.add_argument("--max-steps", type=positive_int, help="stop after this many steps in all (resume later)")
    tr.set_defaults(func=cmd_train)

    va = ts.add_parser("val", help="COCO box and mask AP of a detector on label images (im_N.png + masks/)")
    va.add_argument("--model", required=True)
    va.add_argument("--data", required=True, help="folder of images with masks/ label images (pixel = class id)")
    va.add_argument("--out", help="folder for report.json, predictions.json (COCO results) and validation.png")
    va.add_argument("--json", action="store_true", help="print the report as JSON")
    va.set_defaults(func=cmd_val)

    pl = ts.add_parser("plan", help="home pose + random viewpoints by the paper's Eq. 3, for a robot controller")
    pl.add_argument("--views", type=positive_int, default=15)
    pl.add_argument("--seed", type=int, default=0)
    pl.add_argument("--base", type=floats, help="X0,Y0,Z0 in mm (default 500,0,650)")
    pl.add_argument("--out", required=True)
    pl.set_defaults(func=cmd_plan)

    c = ts.add_parser("calibrate", help="hand-eye calibration (Park & Martin) from board images and robot poses")
    c.add_argument("--images", nargs="+", required=True, help="image files, globs or a folder (sorted by name)")
    c.add_argument("--poses", required=True, help="poses JSON ({poses: [[X,Y,Z,A,B,C],..]} or a view plan) or N x 6 .npy")
    c.add_argument("--board", required=True, help="board JSON {type: chessboard|charuco, cols, rows, square_mm, ...}")
    c.add_argument("--intrinsics", required=True, help="intrinsics JSON {fx, fy, cx, cy, width, height}")
    c.add_argument("--method", default="PARK", help="PARK (default), TSAI, HORAUD, ANDREFF, DANIILIDIS")
    c.add_argument("--out", default="handeye.json")
    c.set_defaults(func=cmd_calibrate)
    register_import_bag(ts)
    register_selfcal(ts)
    register_stream(ts)
