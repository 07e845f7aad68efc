"""``surgvision bench MODE``: benchmarks that print ratios against a baseline run in the same process.
Each benchmark module formats its own lines (``format_case``); this module parses and calls."""

from __future__ import annotations

import importlib
import json
from pathlib import Path

from surgvision.cli._common import positive_int
from surgvision.errors import InputError

#: mode, help, default repeats, what --quick does, module, runner
BENCHES = (
    ("table", "multi-view voting: fuse, add a view, scaling 5..60 views", 30, "fewer repeats and sizes (smoke test)",
     "table", "run_table_bench"),
    ("features", "FHOG, pyramids and multi-template convolution", 10, "fewer repeats (smoke test)",
     "features", "run_features_bench"),
    ("pose", "RPMM detection per frame with models of the paper's sizes (random templates)", 3,
     "20 end-effector templates, one repeat (smoke test)", "pose", "run_pose_bench"),
    ("batch", "batch verbs in-process vs a local Dask cluster of 2 workers", 1, "40 frames and 20 captures",
     "batch", "run_batch_bench"),
    ("perview", "per-view instrument detector: prediction per 640x480 view and training time", 3,
     "fewer views and photos, no real data (smoke test)", "perview", "run_perview_bench"),
    ("selfcal", "calibration from the scene (15 views) vs board hand-eye calibration; errors against the truth", 10,
     "2 seeds of 8 views (smoke test)", "selfcal", "run_selfcal_bench"),
    ("serve", "map service on loopback: views/s and p50/p99 latency per view (--repeats: units of 150 views)", 3,
     "two captures, 32 views per case (smoke test)", "serve", "run_serve_bench"),
)


def _command(module: str, runner: str):
    """The command of one benchmark; its module is imported only when it runs (keeps --help fast)."""

    def cmd(args) -> int:
        mod = importlib.import_module(f"surgvision.bench.{module}")
        doc = getattr(mod, runner)(repeats=args.repeats, quick=args.quick)
        if args.json:
            print(json.dumps(doc))
        else:
            for c in doc["cases"]:
                print(mod.format_case(c))
        return 0

    return cmd


def cmd_lapa(args) -> int:
    from surgvision.bench.lapa import format_report, run_lapa_bench

    r = run_lapa_bench(Path(args.out), args.model)
    print(json.dumps(r) if args.json else format_report(r))
    return 0


def cmd_track(args) -> int:
    from surgvision.bench.track import format_case, run_track_bench

    settings = {}
    for kv in args.set or ():
        key, sep, value = kv.partition("=")
        if not sep:
            raise InputError(f"expected KEY=VALUE, got {kv!r}", field="--set")
        try:
            settings[key] = json.loads(value)
        except json.JSONDecodeError:
            settings[key] = value  # a word, e.g. smoothing=kalman
    try:
        seeds = [int(k) for k in args.crossing_seeds.split(",")]
    except ValueError:
        raise InputError(f"expected seeds like 11,12,13, got {args.crossing_seeds!r}", field="--crossing-seeds") from None
    doc = run_track_bench(Path(args.out), args.model, quick=args.quick, full_every=args.full_every,
                          validation=args.validation, settings=settings, synthetic_only=args.synthetic,
                          crossing_seeds=seeds)
    if args.json:
        print(json.dumps(doc))
    else:
        for c in doc["cases"]:
            print(format_case(c))
    return 0


def register(sub) -> None:
    """Add ``bench`` and its modes to the top-level subparsers ``sub``."""
    b = sub.add_parser("bench", help="benchmarks (ratios against a baseline run in the same process)")
    bs = b.add_subparsers(dest="mode", metavar="MODE")
    for name, help_, repeats, quick, module, runner in BENCHES:
        bx = bs.add_parser(name, help=help_)
        bx.add_argument("--json", action="store_true")
        bx.add_argument("--repeats", type=positive_int, default=repeats)
        bx.add_argument("--quick", action="store_true", help=quick)
        bx.set_defaults(func=_command(module, runner))
    bl = bs.add_parser("lapa", help="train on the LAPA training frames, detect and evaluate on its test frames")
    bl.add_argument("--out", default="lapa-bench", help="folder for the model, results and metrics")
    bl.add_argument("--model", help="evaluate this model instead of training one")
    bl.add_argument("--json", action="store_true")
    bl.set_defaults(func=cmd_lapa)
    bt = bs.add_parser("track", help="per-frame detection and tracking on the same frames: ms per frame, "
                       "speed-up, KT/K+, identity switches (LAPA test frames, synthetic crossing tools)")
    bt.add_argument("--out", default="track-bench", help="folder for models, videos and results")
    bt.add_argument("--model", help="the LAPA model (default: trained as bench lapa does, into OUT/lapa)")
    bt.add_argument("--full-every", type=positive_int, help="the tracker's full-frame interval")
    bt.add_argument("--quick", action="store_true", help="synthetic cases only, shorter videos (smoke test)")
    bt.add_argument("--validation", action="store_true",
                    help="instead of the test frames: a model of the first 300 LAPA training frames on the last 100")
    bt.add_argument("--synthetic", action="store_true", help="only the synthetic crossing cases (full length)")
    bt.add_argument("--crossing-seeds", default="11", metavar="S,S,...",
                    help="seeds of the held-out crossing videos (default 11)")
    bt.add_argument("--set", action="append", metavar="KEY=VALUE",
                    help="a tracker setting other than its default (surgvision.pose.track.TrackConfig), repeatable")
    bt.add_argument("--json", action="store_true")
    bt.set_defaults(func=cmd_track)
