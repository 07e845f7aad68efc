"""``surgvision pose MODE``: tool pose in surgical video (RPMM): detect, track, evaluate, train,
simulate, convert. Parsing and calls only."""

from __future__ import annotations

import json
from pathlib import Path

from surgvision.cli._common import add_batch_args, executor, nonneg_int, positive_int, with_flags
from surgvision.errors import InputError


def cmd_detect(args) -> int:
    from surgvision.pose.jobs import detect_job
    from surgvision.pose.model import load_model

    model = load_model(args.model)
    with executor(args) as ex:
        try:
            s = detect_job(model, args.images, Path(args.out), args.gt, Path(args.plot) if args.plot else None,
                           args.threshold, args.top, args.det_mode, overlap=args.overlap, executor=ex,
                           refine_deg=args.refine_deg or None)
        except InputError as e:
            raise with_flags(e, {"refine_deg": "--refine-deg"}) from None
    print(f"{s['detections']} detections in {s['frames']} frames; wrote {args.out}")
    if s["failures"]:
        raise InputError(f"{len(s['failures'])} input(s) failed, the rest is in {args.out}: "
                         + "; ".join(s["failures"]))
    return 0


TRACK_REFINE_DEG = 15.0  # as surgvision.pose.track.TrackConfig.refine_deg (that module loads slowly)
TRACK_FLAGS = {"full_every": "--full-every", "max_tracks": "--top", "threshold": "--threshold",
               "overlap": "--overlap", "window_px": "--window", "smoothing": "--smoothing",
               "refine_deg": "--refine-deg"}


def cmd_track(args) -> int:
    from surgvision.pose.model import load_model
    from surgvision.pose.track import TrackConfig
    from surgvision.pose.trackjob import track_job

    try:
        cfg = TrackConfig(full_every=args.full_every, max_tracks=args.top, threshold=args.threshold,
                          overlap=args.overlap, window_px=args.window, smoothing=args.smoothing,
                          refine_deg=args.refine_deg or None)
    except InputError as e:
        raise with_flags(e, TRACK_FLAGS) from None
    model = load_model(args.model)
    s = track_job(model, args.source, Path(args.out), args.gt, Path(args.overlay) if args.overlay else None, cfg,
                  fps=args.fps)
    st = s["stats"]
    print(f"{s['detections']} detections of {s['tracks']} track(s) in {s['frames']} frames "
          f"({st['full']} full-frame searches, {st['window']} window searches); "
          f"median {s['ms_per_frame'] or 0:.1f} ms per frame; wrote {args.out}"
          + (f" and {args.overlay}" if args.overlay else ""))
    if s["failures"]:
        raise InputError(f"{len(s['failures'])} frame(s) skipped, the rest is in {args.out}: "
                         + "; ".join(s["failures"]))
    return 0


def cmd_evaluate(args) -> int:
    from surgvision.io.atomic import write_json
    from surgvision.pose.evaluate import evaluate, format_report, plot_curves, select_metrics

    doc = evaluate(args.gt, args.pred)
    if args.metrics:
        doc = select_metrics(doc, args.metrics)
    if args.plot:
        plot_curves(doc, Path(args.plot) / "recall.png")
        write_json(Path(args.plot) / "metrics.json", doc)
    print(json.dumps(doc) if args.json else format_report(doc))
    return 0


def cmd_train(args) -> int:
    from surgvision.pose.train import TrainConfig, read_config, train

    cfg = read_config(args.config) if args.config else TrainConfig()
    if args.seed is not None:
        cfg.seed = args.seed
    with executor(args) as ex:
        rep = train(args.coco, args.images, Path(args.out), args.negatives, cfg, args.run, show_progress=None,
                    executor=ex)
    t = rep["times_s"]
    print(f"{rep['positives']} positives, {rep['end_effector_types']} end-effector types, {rep['shaft_types']} shaft "
          f"types ({rep['template_cells']} x {rep['template_cells']} cells), {len(rep['rounds'])} rounds")
    print("  time per stage: " + ", ".join(f"{k} {v:.1f} s" for k, v in t.items()))
    print(f"wrote {rep['model']} (+ .json); run folder {rep['run_dir']}")
    return 0


def cmd_simulate(args) -> int:
    from surgvision.sim.video import simulate_video

    ann = simulate_video(args.out, args.frames, args.seed, args.tools, crossing=args.crossing)
    print(f"wrote {args.frames} frames with {args.tools} tool(s){' crossing' if args.crossing else ''} and {ann}")
    return 0


def cmd_convert(args) -> int:
    from surgvision.io.atomic import write_json
    from surgvision.pose.lapa import lapa_to_coco

    doc = lapa_to_coco(args.xml, args.images)
    write_json(args.out, doc, indent=None)
    print(f"{len(doc['images'])} frames, {len(doc['annotations'])} tools; wrote {args.out}")
    return 0


def register(sub) -> None:
    """Add ``pose`` and its modes to the top-level subparsers ``sub``."""
    po = sub.add_parser("pose", help="tool pose in surgical video (rigid part mixtures model)")
    ps = po.add_subparsers(dest="mode", metavar="MODE")
    pd = ps.add_parser("detect", help="detect tools in images, folders of frames or videos; COCO keypoint results")
    pd.add_argument("model", help="model path without suffix (MODEL.npz + MODEL.json)")
    pd.add_argument("images", nargs="+", help="image files, folders of frames, or video files")
    pd.add_argument("--out", required=True, help="results JSON")
    pd.add_argument("--gt", help="COCO keypoints file whose image ids the results use")
    pd.add_argument("--plot", help="folder for overlays (box, shaft, keypoints)")
    pd.add_argument("--threshold", type=float, default=float("-inf"),
                    help="drop candidates scoring below")
    pd.add_argument("--top", type=nonneg_int, default=1, help="detections kept per frame (0 = all after NMS)")
    pd.add_argument("--overlap", type=float, default=0.1, help="NMS overlap threshold (paper: 0.1)")
    pd.add_argument("--refine-deg", type=float, default=0.0,
                    help="re-estimate each shaft's orientation from the image: the axis of a band along the "
                    "pooled shaft where it lies within this many degrees (0 = the pooled orientation)")
    add_batch_args(pd)
    pd.add_argument("--mode", default="full", choices=["full", "end_effector", "shaft"], dest="det_mode",
                    help="full model, end-effector only (0 sub-parts) or shaft only")
    pd.set_defaults(func=cmd_detect)

    pk = ps.add_parser("track", help="track tools through a video (tracking by detection); COCO keypoint results "
                       "with track ids")
    pk.add_argument("model", help="model path without suffix (MODEL.npz + MODEL.json)")
    pk.add_argument("source", nargs="+", help="a video file, folders or files of frames (in order), a camera "
                    "index (0) or a stream URL")
    pk.add_argument("--out", required=True, help="results JSON (COCO keypoint results with track_id)")
    pk.add_argument("--gt", help="COCO keypoints file whose image ids the results use")
    pk.add_argument("--overlay", help="video file (.mp4) with keypoints, shaft and track ids drawn")
    pk.add_argument("--full-every", type=positive_int, default=5,
                    help="a full-frame detection every N frames (and when a track's score drops)")
    pk.add_argument("--top", type=positive_int, default=2, help="tools tracked and reported per frame at most")
    pk.add_argument("--threshold", type=float, default=float("-inf"),
                    help="a detection scoring below neither starts nor continues a track")
    pk.add_argument("--overlap", type=float, default=0.2, help="NMS overlap threshold")
    pk.add_argument("--window", type=float, default=16.0, help="half side of a track's search window in pixels "
                    "(beyond its predicted motion)")
    pk.add_argument("--smoothing", default="one_euro", choices=["one_euro", "kalman", "none"],
                    help="how reported keypoints are smoothed over time")
    pk.add_argument("--refine-deg", type=float, default=TRACK_REFINE_DEG,
                    help="re-estimate each shaft's orientation from the image: the axis of a band along the "
                    "pooled shaft where it lies within this many degrees (0 = the pooled orientation)")
    pk.add_argument("--fps", type=float, default=25.0, help="frame rate of the overlay video")
    pk.set_defaults(func=cmd_track)

    pe = ps.add_parser("evaluate", help="KT, KBB, APK and K+ of COCO keypoint results against annotations")
    pe.add_argument("--gt", required=True, help="COCO keypoints annotations")
    pe.add_argument("--pred", required=True, help="results of 'pose detect' (or any COCO keypoint results)")
    pe.add_argument("--plot", help="folder for recall curves and metrics.json")
    pe.add_argument("--json", action="store_true")
    pe.add_argument("--metrics", help="comma-separated subset of kt,kbb,apk,pcp,kplus (default all)")
    pe.set_defaults(func=cmd_evaluate)

    pt = ps.add_parser("train", help="learn a model from COCO keypoint annotations (SVM + hard-negative mining)")
    pt.add_argument("--coco", required=True, help="COCO keypoints of the training frames")
    pt.add_argument("--images", required=True, help="folder of the frames the annotations name")
    pt.add_argument("--negatives", help="folder of images without tools (default: scikit-image's sample images)")
    pt.add_argument("--config", help="YAML (or JSON) settings; see surgvision.pose.train.TrainConfig")
    pt.add_argument("--seed", type=int, help="overrides the configuration's seed")
    pt.add_argument("--run", help="run folder (default OUT.run): configuration, curves, pictures, resumable state")
    pt.add_argument("--out", required=True, help="model path without suffix (writes OUT.npz + OUT.json)")
    add_batch_args(pt)
    pt.set_defaults(func=cmd_train)

    pm = ps.add_parser("simulate", help="synthetic tool video (frames + COCO keypoints) for tests and demos")
    pm.add_argument("out", help="output folder")
    pm.add_argument("--frames", type=positive_int, default=120)
    pm.add_argument("--seed", type=int, default=0)
    pm.add_argument("--tools", type=int, choices=[1, 2], default=1)
    pm.add_argument("--crossing", action="store_true", help="two tools whose paths cross (needs --tools 2)")
    pm.set_defaults(func=cmd_simulate)

    pc = ps.add_parser("convert", help="dataset annotations to COCO keypoints")
    pc.add_argument("format", choices=["lapa"], help="the source layout (LAPA: Sznitman et al. 2012)")
    pc.add_argument("xml", help="the annotation file (train.xml, test.xml)")
    pc.add_argument("--images", required=True, help="folder with the NNNNNN.png frames")
    pc.add_argument("--out", required=True, help="COCO keypoints JSON")
    pc.set_defaults(func=cmd_convert)
