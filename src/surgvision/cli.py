"""The ``surgvision`` command: verbs grouped by task (``surgvision table map``, ``surgvision demo``).

Errors from bad input print one line (``surgvision: error: <file>: <field>: <what>``) and exit 2;
heavy libraries are imported inside the verbs so that ``surgvision --help`` is instant.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from surgvision import __version__
from surgvision.errors import InputError, SurgvisionError


def _floats(text: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def _unit(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not 0.0 <= v < 1.0:
        raise argparse.ArgumentTypeError(f"expected a value in [0, 1), got {v}")
    return v


def _int_at_least(low: int):
    """An argparse type: an integer >= ``low``."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if v < low:
            raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {v}")
        return v

    return parse


_positive_int = _int_at_least(1)
_nonneg_int = _int_at_least(0)
_pos_int = _int_at_least(1)


def _json_arg(value: str | None, what: str):
    """A JSON file path, or inline JSON (starting with '{' or '[')."""
    from surgvision.io.jsonfile import read_json

    if value is None:
        return None, None
    if value.lstrip().startswith(("{", "[")):
        try:
            return json.loads(value), f"--{what}"
        except json.JSONDecodeError as e:
            raise InputError(f"invalid inline JSON: {e.msg}", field=f"--{what}") from None
    return read_json(value, what), value


# ---------------------------------------------------------------- table verbs

def _load_capture(args):
    from surgvision.table.capture import is_a0_layout, read_a0, read_capture

    path = Path(args.capture)
    if not path.exists():
        raise InputError("no such capture", source=path)
    if path.is_dir() and is_a0_layout(path) and not (path / "capture.json").exists():
        cfg, src = _json_arg(getattr(args, "config", None), "config")
        cfg = dict(cfg or {})
        for key, arg in (("intrinsics", "intrinsics"), ("table_plane", "plane")):
            val, _ = _json_arg(getattr(args, arg, None), arg)
            if val is not None:
                cfg[key] = val
        he, _ = _json_arg(getattr(args, "hand_eye", None), "hand-eye")
        if he is not None:
            cfg.update({k: he[k] for k in ("cam2ee", "ee2cam") if k in he} if isinstance(he, dict) else {"cam2ee": he})
        if getattr(args, "predictions", None):
            cfg["predictions"] = args.predictions
        cap = read_a0(path, cfg, src)
        if cap.predictions is None:
            raise InputError("A0 layout has no predictions: give --predictions (COCO results, image_id = view K)",
                             source=path)
        return cap
    cap = read_capture(path)
    if getattr(args, "predictions", None):
        cap.predictions = Path(args.predictions)
    if getattr(args, "plane", None):
        from surgvision.geometry.plane import Plane

        val, src = _json_arg(args.plane, "plane")
        cap.table_plane = Plane.from_dict(val, src)
    return cap


def cmd_table_map(args) -> int:
    from surgvision.table.jobs import map_job

    cap = _load_capture(args)
    out = Path(args.out) if args.out else Path("surgvision-runs") / "map" / cap.name
    summary = map_job(cap, out, args.match_iou, args.radius, not args.no_plot, args.gt, args.eval_iou,
                      not args.conflict_first)
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"{summary['capture']}: {summary['instruments']} instruments, {summary['unassigned']} unassigned "
              f"candidates, {summary['rejected']} rejected instances from {summary['views']} views")
        if "errors" in summary:
            e = summary["errors"]
            print(f"against ground truth: {e['correct']} correct, {e['errors']} errors "
                  f"(misclassification {e['misclassification']}, omission {e['omission']}, "
                  f"false detection {e['false_detection']}, redundancy {e['redundancy']}); MNVC {summary['mnvc']}")
        print(f"wrote {out / 'location_map.geojson'}")
    return 0


def cmd_table_evaluate(args) -> int:
    from surgvision.table.jobs import evaluate_dataset, format_table

    with _executor(args) as ex:
        results, doc = evaluate_dataset(args.dataset, args.match_iou, args.eval_iou, args.radius,
                                        Path(args.out) if args.out else None, args.plots, args.gt,
                                        assign_first=not args.conflict_first, keep_going=args.keep_going,
                                        executor=ex)
    if args.json:
        print(json.dumps(doc))
    elif results:
        print(format_table(results, doc))
    for f in doc["failures"]:
        print(f"surgvision: error: {f['error']}", file=sys.stderr)
    return 2 if doc["failures"] else 0


def cmd_table_sweep(args) -> int:
    from surgvision.io.atomic import write_json
    from surgvision.table.jobs import sweep_dataset
    from surgvision.table.plot import plot_sweep

    for t in args.iou:
        if not 0 <= t < 1:
            raise InputError(f"matching thresholds must be in [0, 1), got {t}", field="--iou")
    with _executor(args) as ex:
        doc = sweep_dataset(args.dataset, args.iou, args.eval_iou, args.radius, assign_first=not args.conflict_first,
                            executor=ex)
    raw = doc.pop("_raw")
    out = Path(args.out)
    write_json(out / "sweep.json", doc)
    plot_sweep(out / "sweep.png", args.iou, raw, title="Correct instruments vs views (Fig. 6)")
    if args.json:
        print(json.dumps(doc))
    else:
        for t in args.iou:
            m = doc["mean"][f"{t:g}"]
            print(f"IoU {t:<4g} mean correct after 1/5/10/last views: {m[0]:.2f} / {m[min(4, len(m) - 1)]:.2f} / "
                  f"{m[min(9, len(m) - 1)]:.2f} / {m[-1]:.2f}")
        print(f"wrote {out / 'sweep.png'} and {out / 'sweep.json'}")
    return 0


def cmd_table_simulate(args) -> int:
    from surgvision.sim.detector import get_profile
    from surgvision.sim.table_capture import simulate_dataset

    if args.boards:
        from surgvision.geometry.board import Board
        from surgvision.sim.boards import simulate_calibration

        board = Board("charuco", 8, 6, 30.0, 22.0) if args.boards == "charuco" else Board("chessboard", 9, 6, 25.0)
        simulate_calibration(Path(args.out), board, args.views, args.seed)
        print(f"wrote {args.views} {args.boards} views, poses.json, board.json, intrinsics.json into {args.out}")
        return 0
    if args.render:
        from surgvision.sim.rendered_capture import render_dataset

        with _executor(args) as ex:
            paths = render_dataset(Path(args.out), args.arrangements, args.views, args.seed, args.singles,
                                   args.instruments, executor=ex)
        src = f"cut-outs of {args.singles}" if args.singles else "procedural instruments"
        print(f"rendered {len(paths)} captures ({args.views} views, {src}) into {args.out}; "
              f"next: 'surgvision table detect {args.out} --model M'")
        return 0
    if args.singles or args.instruments:
        raise InputError("--singles and --instruments need --render", field="--render")
    profile = get_profile(args.profile)
    with _executor(args) as ex:
        paths = simulate_dataset(Path(args.out), args.arrangements, args.views, profile, args.seed, executor=ex)
    print(f"wrote {len(paths)} captures ({args.views} views, profile {profile.name}) into {args.out}")
    return 0


def cmd_table_detect(args) -> int:
    from surgvision.table.detect_capture import detect_dataset

    rows = detect_dataset(args.data, args.model, force=args.force, top=args.top)
    done = [r for r in rows if not r.get("skipped")]
    for r in done:
        print(f"{r['capture']}: {r['views']} views, {r['predictions']} predictions, "
              f"{r['median_ms_per_view']:.0f} ms per view")
    if len(done) < len(rows):
        print(f"{len(rows) - len(done)} captures already had this model's predictions (--force redoes them)")
    print(f"next: 'surgvision table evaluate {args.data}'")
    return 0


def cmd_table_compose(args) -> int:
    from surgvision.sim.compose import compose_dataset

    if len(args.per_image) != 2 or any(v != int(v) for v in args.per_image):
        raise InputError("expected two whole numbers min,max", field="--per-image")
    out = compose_dataset(args.singles, args.n, args.out, args.seed, int(args.per_image[0]), int(args.per_image[1]))
    print(f"wrote {args.n} composed images (label images in masks/, annotations.json) into {out}; "
          f"next: 'surgvision table train --data {out} --out M'")
    return 0


def cmd_table_train(args) -> int:
    from surgvision.table import perview

    opts = {"epochs": args.epochs, "device": args.device, "backbone": args.backbone, "batch_size": args.batch_size,
            "lr": args.lr, "min_size": args.min_size, "init": args.init, "val": args.val, "max_steps": args.max_steps}
    det = perview.train(args.data, args.backend, args.out, seed=args.seed, options=opts)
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


def cmd_table_val(args) -> int:
    from surgvision.io.atomic import write_json
    from surgvision.table import perview

    det = perview.load(args.model)
    report, _, results = perview.validate(det, args.data)
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        write_json(out / "report.json", report)
        write_json(out / "predictions.json", results)
        perview.plot_validation(report, det.class_names, out / "validation.png")
    if args.json:
        print(json.dumps(report))
    else:
        for kind, name in (("bbox", "box"), ("segm", "mask")):
            r = report[kind]
            print(f"{name:4s} AP {r['AP']:5.1f}  AP50 {r['AP50']:5.1f}   ({report['instances']} instances, "
                  f"{report['images']} images)")
        print("per-class mask AP: " + ", ".join(f"{k} {v}" for k, v in report["segm"]["per_class_AP"].items()))
        print(f"median prediction time per view: {report['median_predict_s'] * 1e3:.0f} ms")
    return 0


def cmd_table_plan(args) -> int:
    from surgvision.io.atomic import write_json
    from surgvision.table.planning import PoseSampler, plan_to_dict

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


def cmd_table_calibrate(args) -> int:
    import glob

    from surgvision.geometry.board import Board
    from surgvision.geometry.camera import PinholeCamera
    from surgvision.geometry.handeye import calibrate_from_images, read_poses
    from surgvision.io.atomic import write_json

    images = []
    for pattern in args.images:
        p = Path(pattern)
        if p.is_dir():
            images += sorted(str(q) for q in p.iterdir() if q.suffix.lower() in (".png", ".jpg", ".jpeg", ".bmp"))
        else:
            images += sorted(glob.glob(pattern))
    if not images:
        raise InputError("no images found", field="--images")
    board_d, bsrc = _json_arg(args.board, "board")
    board = Board.from_dict(board_d, bsrc)
    intr, isrc = _json_arg(args.intrinsics, "intrinsics")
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


# ---------------------------------------------------------------- pose verbs

def cmd_pose_detect(args) -> int:
    from surgvision.pose.jobs import detect_job
    from surgvision.pose.model import load_model

    model = load_model(args.model)
    with _executor(args) as ex:
        s = detect_job(model, args.images, Path(args.out), args.gt, Path(args.plot) if args.plot else None,
                       args.threshold, args.top, args.det_mode, overlap=args.overlap, executor=ex)
    print(f"{s['detections']} detections in {s['frames']} frames; wrote {args.out}")
    if s["failures"]:
        raise InputError(f"{len(s['failures'])} input(s) failed, the rest is in {args.out}: "
                         + "; ".join(s["failures"]))
    return 0


def _executor(args):
    from surgvision.batch import get_executor

    return get_executor(getattr(args, "workers", None), getattr(args, "scheduler", None))


def _add_batch_args(p) -> None:
    p.add_argument("--workers", type=_pos_int, help="run the tasks on a local Dask cluster of N worker processes")
    p.add_argument("--scheduler", help="run the tasks on an existing Dask cluster (tcp://HOST:PORT)")


def cmd_pose_evaluate(args) -> int:
    from surgvision.io.atomic import write_json
    from surgvision.pose.evaluate import evaluate, plot_curves, select_metrics

    doc = evaluate(args.gt, args.pred)
    if args.metrics:
        doc = select_metrics(doc, args.metrics)
    if args.plot:
        plot_curves(doc, Path(args.plot) / "recall.png")
        write_json(Path(args.plot) / "metrics.json", doc)
    if args.json:
        print(json.dumps(doc))
    else:
        print(f"{doc['n_tools']} annotated tools, {doc['n_detections']} detections")
        for k, v in doc["summary"].items():
            print(f"  {k:<16} {100 * v:5.1f} %")
        for name, e in doc["keypoints"].items():
            kt20, ap = e.get("kt", {}).get("20"), e.get("apk", {}).get("0.2")
            print(f"  {name:<12}" + (f" KT@20px {100 * kt20:5.1f} %" if kt20 is not None else "")
                  + (f"  APK@0.2 {100 * ap:5.1f} %" if ap is not None else ""))
        for stick, e in doc.get("strict_pcp", {}).items():
            print(f"  strictPCP {stick:<18} @0.5 {100 * e['0.5']:5.1f} %")
        print("  like the paper's tables:      shaft  center    left   right")
        for t, label in (("table2", "Table 2 (KT-based)"), ("table3", "Table 3 (KBB-based)")):
            row = doc["tables"][t]
            print(f"    {label:<24}" + "".join(f"{'' if row[k] is None else f'{100 * row[k]:.1f}':>8}"
                                             for k in ("shaft", "center", "left_tip", "right_tip")))
    return 0


def cmd_pose_train(args) -> int:
    from surgvision.pose.train import TrainConfig, read_config, train

    cfg = read_config(args.config) if args.config else TrainConfig()
    if args.seed is not None:
        cfg.seed = args.seed
    with _executor(args) as ex:
        rep = train(args.coco, args.images, Path(args.out), args.negatives, cfg, args.run, show_progress=None,
                    executor=ex)
    t = rep["times_s"]
    print(f"{rep['positives']} positives, {rep['end_effector_types']} end-effector types, {rep['shaft_types']} shaft "
          f"types ({rep['template_cells']} x {rep['template_cells']} cells), {len(rep['rounds'])} rounds")
    print("  time per stage: " + ", ".join(f"{k} {v:.1f} s" for k, v in t.items()))
    print(f"wrote {rep['model']} (+ .json); run folder {rep['run_dir']}")
    return 0


def cmd_pose_simulate(args) -> int:
    from surgvision.sim.video import simulate_video

    ann = simulate_video(args.out, args.frames, args.seed, args.tools)
    print(f"wrote {args.frames} frames with {args.tools} tool(s) and {ann}")
    return 0


def cmd_pose_convert(args) -> int:
    from surgvision.io.atomic import write_json
    from surgvision.pose.sznitman2012 import lapa_to_coco

    doc = lapa_to_coco(args.xml, args.images)
    write_json(args.out, doc, indent=None)
    print(f"{len(doc['images'])} frames, {len(doc['annotations'])} tools; wrote {args.out}")
    return 0


# ---------------------------------------------------------------- demo and bench

def cmd_demo(args) -> int:
    from surgvision.sim.detector import get_profile
    from surgvision.sim.table_capture import simulate_dataset
    from surgvision.table.jobs import evaluate_dataset, format_table, map_job, sweep_dataset
    from surgvision.table.plot import plot_sweep
    from surgvision.io.atomic import write_json, write_text

    out = Path(args.out)

    def say(m):
        print(m, flush=True)

    parts = (("video", "tool pose in video", "surgvision.pose.demo", "video_demo",
              "recall.png, metrics.json, overlays/, model.run/"),
             ("pixels", "scrub-nurse table from pixels (rendered views, classical detector)",
              "surgvision.table.pixels_demo", "pixels_demo", "table1.txt, evaluation/, captures/arr_NN/rgb/"))
    for name, title, module, func, files in parts:
        if args.part in ("all", name):
            import importlib

            say(f"== {title} ==")
            getattr(importlib.import_module(module), func)(out / name, say=say)
            say(f"{name} part done: see {out / name}/ ({files})")
            if args.part == name:
                return 0
    say("== scrub-nurse table mapping ==")
    data = out / "captures"
    print(f"simulating {args.arrangements} arrangements x 15 views (detector profile M1, seed 0) ...", flush=True)
    simulate_dataset(data, args.arrangements, 15, get_profile("M1"), 0)
    print("mapping the first capture ...", flush=True)
    s = map_job(data / "arr_00", out / "map_arr_00")
    print(f"  {s['instruments']} instruments mapped; wrote {out / 'map_arr_00' / 'location_map.geojson'} and .png")
    print("evaluating every capture (Table 1) ...", flush=True)
    results, doc = evaluate_dataset(data, out=out / "evaluation", plots=True)
    table = format_table(results, doc)
    write_text(out / "table1.txt", table + "\n")
    print(table)
    print("sweeping the matching threshold (Fig. 6) ...", flush=True)
    sw = sweep_dataset(data, [0.1, 0.3, 0.5, 0.7])
    raw = sw.pop("_raw")
    write_json(out / "sweep.json", sw)
    plot_sweep(out / "sweep.png", [0.1, 0.3, 0.5, 0.7], raw, title="Correct instruments vs views (Fig. 6, M1)")
    print(f"done: see {out}/ (table1.txt, evaluation/, map_arr_00/, sweep.png)")
    return 0


def _bench(args, runner, line) -> int:
    """Run a benchmark; print its JSON, or one formatted line per case."""
    doc = runner(repeats=args.repeats, quick=args.quick)
    if args.json:
        print(json.dumps(doc))
    else:
        for c in doc["cases"]:
            print(line(c))
    return 0


def _table_line(c) -> str:
    base = f"  baseline {c['baseline']} {1e3 * c['baseline_median_s']:.2f} ms, x{c['speedup']:.1f}" if c["baseline"] else ""
    tgt = f"  target {1e3 * c['target_s']:.1f} ms" if c["target_s"] else ""
    return f"{c['case']:<34} {1e3 * c['median_s']:8.3f} ms{tgt}{base}"


def _features_line(c) -> str:
    line = f"{c['case']:<36} {1e3 * c['median_s']:9.2f} ms  target {1e3 * c['target_s']:.0f} ms"
    if c.get("baseline_median_s"):
        line += f"  baseline {1e3 * c['baseline_median_s']:.0f} ms ({c['baseline']}), x{c['speedup']:.0f}"
    if c.get("flops"):
        line += (f"  {c['flops'] / 1e9:.1f} GFLOP = {1e3 * c['gemm_bound_s']:.0f} ms at the measured"
                 f" {c['gemm_gflops']:.0f} GFLOP/s; traced peak {c['traced_peak_mb']:.0f} MB")
    return line


def _pose_line(c) -> str:
    shares = ", ".join(f"{k} {100 * v:.0f} %" for k, v in c["step_share"].items())
    return (f"{c['case']:<38} {c['median_s']:7.3f} s  target {c['target_s']:.2f} s  paper {c['paper_s']:.1f} s"
            f"  (every segment pooled: {c['all_segments_median_s']:.3f} s; BLAS threads free:"
            f" {c['blas_threads_free_median_s']:.3f} s)"
            f"  traced peak {c['traced_peak_mb']:.0f} MB  ({shares})")


def _batch_line(c) -> str:
    return (f"{c['case']:<30} cluster ({c['workers']} workers) {c['throughput_per_s']:7.1f} {c['unit']}/s, "
            f"in-process {c['baseline_throughput_per_s']:7.1f} {c['unit']}/s: x{c['speedup']:.2f} "
            f"(target >= x{c['target_ratio']}), outputs identical")


def _bench_cmd(module: str, runner: str, line):
    """The command of one benchmark: import its runner lazily (keeps --help fast), print its lines."""
    def cmd(args) -> int:
        import importlib

        return _bench(args, getattr(importlib.import_module(f"surgvision.bench.{module}"), runner), line)

    return cmd


cmd_bench_table = _bench_cmd("table", "run_table_bench", _table_line)
cmd_bench_features = _bench_cmd("features", "run_features_bench", _features_line)
cmd_bench_pose = _bench_cmd("pose", "run_pose_bench", _pose_line)
cmd_bench_batch = _bench_cmd("batch", "run_batch_bench", _batch_line)


def _perview_line(c) -> str:
    line = f"{c['case']:<34} {1e3 * c['median_s']:9.1f} ms"
    if c.get("target_s"):
        line += f"  target {1e3 * c['target_s']:.0f} ms"
    if c.get("baseline") == "input_800px":
        line += f"  (at 800 px {1e3 * c['baseline_median_s']:.0f} ms: 480 px is x{c['speedup']:.1f} faster; CPU)"
    elif c.get("baseline"):
        line += (f"  ({c['baseline']} {1e3 * c['baseline_median_s']:.1f} ms; classifying "
                 f"{c['instances_per_view']:.0f} instances takes {100 * c['classification_share']:.0f} %)")
    if c.get("training_photos"):
        line += f"  ({c['training_photos']} training photos)"
    return line


cmd_bench_perview = _bench_cmd("perview", "run_perview_bench", _perview_line)


def cmd_bench_lapa(args) -> int:
    from surgvision.bench.sznitman2012 import format_report, run_lapa_bench

    r = run_lapa_bench(Path(args.out), args.model)
    print(json.dumps(r) if args.json else format_report(r))
    return 0


# ---------------------------------------------------------------- parser

def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="surgvision", description="Surgical instrument detection and pose.")
    p.add_argument("--version", action="version", version=f"surgvision {__version__}")
    p.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    sub = p.add_subparsers(dest="task", metavar="TASK")

    d = sub.add_parser("demo", help="offline: simulated tool video -> learn -> detect -> metrics; simulated "
                                    "scrub-nurse table -> map -> evaluate -> plots")
    d.add_argument("--out", default="surgvision-demo", help="output folder (default ./surgvision-demo)")
    d.add_argument("--arrangements", type=_positive_int, default=10, help="simulated arrangements (default 10)")
    d.add_argument("--part", choices=["all", "video", "pixels", "table"], default="all",
                   help="which part to run (default all): video, pixels (rendered table views -> detector -> map) "
                        "or table (simulated predictions -> map)")
    d.set_defaults(func=cmd_demo)

    t = sub.add_parser("table", help="scrub-nurse table mapping (multi-view voting)")
    ts = t.add_subparsers(dest="mode", metavar="MODE")

    def common_map(q):
        q.add_argument("--match-iou", type=_unit, default=0.3, help="polygon matching threshold (paper: 0.3)")
        q.add_argument("--eval-iou", type=_unit, default=0.3, help="evaluation threshold (paper: 0.3)")
        q.add_argument("--radius", type=_nonneg_int, default=4, help="pixels searched around invalid depth (default 4)")
        q.add_argument("--conflict-first", action="store_true",
                       help="withhold every tied class before assigning at a vote count (default: assign first)")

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
    m.add_argument("--json", action="store_true", help="print a JSON summary")
    common_map(m)
    m.set_defaults(func=cmd_table_map)

    e = ts.add_parser("evaluate", help="Table 1: ESV, EMV, MNVC, mIoU over a dataset of captures")
    e.add_argument("dataset", help="folder of captures (sub-folders with capture.json) or one capture")
    e.add_argument("--json", action="store_true", help="print one JSON object")
    e.add_argument("--out", help="write evaluation.json (and with --plots one map per arrangement) here")
    e.add_argument("--plots", action="store_true", help="with --out: a Fig. 5-style PNG per arrangement")
    e.add_argument("--gt", choices=["location_map", "coco"], help="which ground truth of the capture to use")
    e.add_argument("--keep-going", action="store_true",
                   help="evaluate the other captures when one has bad input; list it and exit 2 at the end")
    common_map(e)
    _add_batch_args(e)
    e.set_defaults(func=cmd_table_evaluate)

    s = ts.add_parser("sweep", help="Fig. 6: correct instruments vs views per matching threshold")
    s.add_argument("dataset")
    s.add_argument("--iou", type=_floats, default=[0.1, 0.3, 0.5, 0.7], help="thresholds, e.g. 0.1,0.3,0.5,0.7")
    s.add_argument("--out", default="surgvision-runs/sweep", help="folder for sweep.png and sweep.json")
    s.add_argument("--json", action="store_true")
    s.add_argument("--eval-iou", type=_unit, default=0.3)
    s.add_argument("--radius", type=_nonneg_int, default=4)
    s.add_argument("--conflict-first", action="store_true", help="tie order, see 'table evaluate --help'")
    _add_batch_args(s)
    s.set_defaults(func=cmd_table_sweep)

    si = ts.add_parser("simulate", help="simulated captures (predictions of a detector profile)")
    si.add_argument("out")
    si.add_argument("--arrangements", type=_positive_int, default=20)
    si.add_argument("--views", type=_positive_int, default=15)
    si.add_argument("--profile", default="M1", help="detector error profile: M1, M2 or M3")
    si.add_argument("--seed", type=int, default=0)
    si.add_argument("--render", action="store_true",
                    help="render pixels (RGB, depth, ground-truth masks) instead of simulating predictions; "
                         "then run 'table detect' (--profile is not used)")
    si.add_argument("--singles", help="with --render: real cut-outs from a singles folder "
                                      "(inst_XX/*.png + masks/, BG/); default: procedural instruments")
    si.add_argument("--instruments", type=_positive_int,
                    help="with --render: instruments per table (default: one of each class)")
    si.add_argument("--boards", choices=["chessboard", "charuco"],
                    help="instead: rendered calibration-board views with their poses (for 'table calibrate')")
    _add_batch_args(si)
    si.set_defaults(func=cmd_table_simulate)

    de = ts.add_parser("detect", help="run a per-view detector on every view of a capture (or of every capture "
                                      "below a folder): writes predictions.json and names it in capture.json")
    de.add_argument("data", help="capture folder or dataset folder")
    de.add_argument("--model", required=True, help="detector model from 'table train'")
    de.add_argument("--top", type=_positive_int, default=1,
                    help="classes kept per instance (default 1: second guesses would be redundant detections)")
    de.add_argument("--force", action="store_true", help="redo captures that already have this model's predictions")
    de.set_defaults(func=cmd_table_detect)

    co = ts.add_parser("compose", help="composed training images: cut-outs laid on cloth photos and rendered "
                                       "from robot poses (label-image layout + COCO annotations)")
    co.add_argument("--singles", help="singles folder with the cut-outs and cloth photos (default: procedural)")
    co.add_argument("--n", type=_positive_int, default=500, help="images (default 500)")
    co.add_argument("--per-image", type=_floats, default=[2, 8], help="min,max instruments per image (default 2,8)")
    co.add_argument("--out", required=True)
    co.add_argument("--seed", type=int, default=0)
    co.set_defaults(func=cmd_table_compose)

    tr = ts.add_parser("train", help="train a per-view instrument detector from single-instrument photos")
    tr.add_argument("--data", required=True, help="singles folder (inst_XX/*.png with inst_XX/masks/, BG/*.png) "
                                                  "or label-image folder (im_N.png + masks/, from 'table compose')")
    tr.add_argument("--backend", default="classical", help="detector backend: classical (default) or maskrcnn "
                                                            "(needs the extra: pip install 'surgvision[maskrcnn]')")
    tr.add_argument("--out", required=True, help="model path (classical: writes .npz + .json) or run folder (maskrcnn)")
    tr.add_argument("--seed", type=int, default=0)
    mr = tr.add_argument_group("maskrcnn only")
    mr.add_argument("--backbone", choices=["mobilenet_v3", "resnet50"], help="default mobilenet_v3")
    mr.add_argument("--epochs", type=_positive_int, help="default 12")
    mr.add_argument("--batch-size", type=_positive_int, help="default 2")
    mr.add_argument("--lr", type=float, help="SGD learning rate (default 0.01)")
    mr.add_argument("--min-size", type=_positive_int, help="input short side in px (default 480)")
    mr.add_argument("--device", help="auto (default: CUDA when present), cpu or cuda[:N]")
    mr.add_argument("--init", help="initialise from a local checkpoint (state dict or a run's .pt)")
    mr.add_argument("--val", help="label-image folder validated after every epoch (best.pt keeps the best mask AP50)")
    mr.add_argument("--max-steps", type=_positive_int, help="stop after this many steps in all (resume later)")
    tr.set_defaults(func=cmd_table_train)

    va = ts.add_parser("val", help="COCO box and mask AP of a detector on label images (im_N.png + masks/)")
    va.add_argument("--model", required=True)
    va.add_argument("--data", required=True, help="folder of images with masks/ label images (pixel = class id)")
    va.add_argument("--out", help="folder for report.json, predictions.json (COCO results) and validation.png")
    va.add_argument("--json", action="store_true", help="print the report as JSON")
    va.set_defaults(func=cmd_table_val)

    pl = ts.add_parser("plan", help="home pose + random viewpoints by the paper's Eq. 3, for a robot controller")
    pl.add_argument("--views", type=_positive_int, default=15)
    pl.add_argument("--seed", type=int, default=0)
    pl.add_argument("--base", type=_floats, help="X0,Y0,Z0 in mm (default 500,0,650)")
    pl.add_argument("--out", required=True)
    pl.set_defaults(func=cmd_table_plan)

    c = ts.add_parser("calibrate", help="hand-eye calibration (Park & Martin) from board images and robot poses")
    c.add_argument("--images", nargs="+", required=True, help="image files, globs or a folder (sorted by name)")
    c.add_argument("--poses", required=True, help="poses JSON ({poses: [[X,Y,Z,A,B,C],..]} or a view plan) or N x 6 .npy")
    c.add_argument("--board", required=True, help="board JSON {type: chessboard|charuco, cols, rows, square_mm, ...}")
    c.add_argument("--intrinsics", required=True, help="intrinsics JSON {fx, fy, cx, cy, width, height}")
    c.add_argument("--method", default="PARK", help="PARK (default), TSAI, HORAUD, ANDREFF, DANIILIDIS")
    c.add_argument("--out", default="handeye.json")
    c.set_defaults(func=cmd_table_calibrate)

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
    pd.add_argument("--top", type=_nonneg_int, default=1, help="detections kept per frame (0 = all after NMS)")
    pd.add_argument("--overlap", type=float, default=0.1, help="NMS overlap threshold (paper: 0.1)")
    _add_batch_args(pd)
    pd.add_argument("--mode", default="full", choices=["full", "end_effector", "shaft"], dest="det_mode",
                    help="full model, end-effector only (0 sub-parts) or shaft only")
    pd.set_defaults(func=cmd_pose_detect)

    pe = ps.add_parser("evaluate", help="KT, KBB, APK and K+ of COCO keypoint results against annotations")
    pe.add_argument("--gt", required=True, help="COCO keypoints annotations")
    pe.add_argument("--pred", required=True, help="results of 'pose detect' (or any COCO keypoint results)")
    pe.add_argument("--plot", help="folder for recall curves and metrics.json")
    pe.add_argument("--json", action="store_true")
    pe.add_argument("--metrics", help="comma-separated subset of kt,kbb,apk,pcp,kplus (default all)")
    pe.set_defaults(func=cmd_pose_evaluate)

    pt = ps.add_parser("train", help="learn a model from COCO keypoint annotations (SVM + hard-negative mining)")
    pt.add_argument("--coco", required=True, help="COCO keypoints of the training frames")
    pt.add_argument("--images", required=True, help="folder of the frames the annotations name")
    pt.add_argument("--negatives", help="folder of images without tools (default: scikit-image's sample images)")
    pt.add_argument("--config", help="YAML (or JSON) settings; see surgvision.pose.train.TrainConfig")
    pt.add_argument("--seed", type=int, help="overrides the configuration's seed")
    pt.add_argument("--run", help="run folder (default OUT.run): configuration, curves, pictures, resumable state")
    pt.add_argument("--out", required=True, help="model path without suffix (writes OUT.npz + OUT.json)")
    _add_batch_args(pt)
    pt.set_defaults(func=cmd_pose_train)

    pm = ps.add_parser("simulate", help="synthetic tool video (frames + COCO keypoints) for tests and demos")
    pm.add_argument("out", help="output folder")
    pm.add_argument("--frames", type=_pos_int, default=120)
    pm.add_argument("--seed", type=int, default=0)
    pm.add_argument("--tools", type=int, choices=[1, 2], default=1)
    pm.set_defaults(func=cmd_pose_simulate)

    pc = ps.add_parser("convert", help="dataset annotations to COCO keypoints")
    pc.add_argument("format", choices=["lapa"], help="the source layout (LAPA: Sznitman et al. 2012)")
    pc.add_argument("xml", help="the annotation file (train.xml, test.xml)")
    pc.add_argument("--images", required=True, help="folder with the NNNNNN.png frames")
    pc.add_argument("--out", required=True, help="COCO keypoints JSON")
    pc.set_defaults(func=cmd_pose_convert)

    b = sub.add_parser("bench", help="benchmarks (ratios against a baseline run in the same process)")
    bs = b.add_subparsers(dest="mode", metavar="MODE")
    for name, help_, repeats, quick, func in (
            ("table", "multi-view voting: fuse, add a view, scaling 5..60 views", 30,
             "fewer repeats and sizes (smoke test)", cmd_bench_table),
            ("features", "FHOG, pyramids and multi-template convolution", 10, "fewer repeats (smoke test)",
             cmd_bench_features),
            ("pose", "RPMM detection per frame with models of the paper's sizes (random templates)", 3,
             "20 end-effector templates, one repeat (smoke test)", cmd_bench_pose),
            ("batch", "batch verbs in-process vs a local Dask cluster of 2 workers", 1, "40 frames and 20 captures",
             cmd_bench_batch),
            ("perview", "per-view instrument detector: prediction per 640x480 view and training time", 3,
             "fewer views and photos, no real data (smoke test)", cmd_bench_perview)):
        bx = bs.add_parser(name, help=help_)
        bx.add_argument("--json", action="store_true")
        bx.add_argument("--repeats", type=_positive_int, default=repeats)
        bx.add_argument("--quick", action="store_true", help=quick)
        bx.set_defaults(func=func)
    bl = bs.add_parser("lapa", help="train on the LAPA training frames, detect and evaluate on its test frames")
    bl.add_argument("--out", default="lapa-bench", help="folder for the model, results and metrics")
    bl.add_argument("--model", help="evaluate this model instead of training one")
    bl.add_argument("--json", action="store_true")
    bl.set_defaults(func=cmd_bench_lapa)
    return p


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from surgvision.log import setup_logging

    setup_logging(args.verbose)
    if not hasattr(args, "func"):
        sub = {"table": "table", "bench": "bench", "pose": "pose"}.get(getattr(args, "task", None))
        parser.parse_args(([sub] if sub else []) + ["--help"])
        return 2
    try:
        return args.func(args)
    except SurgvisionError as e:
        print(f"surgvision: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("surgvision: interrupted; finished outputs are kept, run again to resume", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into `head` and the like: stop quietly, as Unix tools do
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141


if __name__ == "__main__":
    sys.exit(main())
