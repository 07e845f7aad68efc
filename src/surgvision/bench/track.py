"""``surgvision bench track``: per-frame detection and tracking by detection on the same frames, in one
run: milliseconds per frame, the speed-up, and what tracking does to the paper's measures. Beside the
wall-clock median each case gives the median CPU time of the process per frame and the machine's
load average: on a shared machine the wall clock counts the other users' work too.

Cases:

* ``lapa_test_per_frame`` / ``lapa_test_tracked``: the 300 shared LAPA test frames with the model
  ``surgvision bench lapa`` trains (``--model``, else the one in ``OUT/lapa``, else trained there),
  two tools per frame, NMS 0.2; centre KT@20, shaft K+@2.0 and the median shaft orientation error of
  both. Frames are read into memory first, so both time detection only. The tracked case's
  baseline is the per-frame case; the target is 40 ms per frame (25 fps; issue 20).
* ``lapa_validation_per_frame`` / ``lapa_validation_tracked`` (``--validation``, instead of the two
  above): how the settings were chosen without the test frames. A model learned as ``bench lapa``
  learns, on the first 300 LAPA training frames (by frame number), on the last 100 training frames.
* ``synthetic_crossing_per_frame`` / ``synthetic_crossing_tracked``: a model learned on a synthetic
  two-tool video (``pose simulate``) tracks a held-out video whose two tools cross
  (``--crossing``); identity switches are counted (CLEAR MOT, :func:`surgvision.pose.evaluate.identity_switches`).
  ``--crossing-seeds`` adds held-out videos of other seeds (``synthetic_crossing_seedS``);
  ``--synthetic`` runs only these cases.

The tracker's settings are :class:`surgvision.pose.track.TrackConfig`'s defaults, chosen on the LAPA
training frames (``docs/design/pose-learning.md``); the test frames are a test, not a tuning target.
"""

from __future__ import annotations

import os
import resource
import time
from pathlib import Path

import numpy as np

from surgvision.bench.lapa import LAPA_CONFIG, NMS_OVERLAP, PAPER_TABLE2
from surgvision.bench.train import split
from surgvision.data import dataset
from surgvision.errors import InputError
from surgvision.io.atomic import write_json
from surgvision.io.images import read_rgb
from surgvision.log import progress
from surgvision.pose.detect import detect
from surgvision.pose.evaluate import evaluate, identity_switches
from surgvision.pose.jobs import image_ids_from_gt, result_record
from surgvision.pose.lapa import lapa_to_coco
from surgvision.pose.model import load_model
from surgvision.pose.track import TrackConfig, Tracker
from surgvision.pose.train import TrainConfig, train
from surgvision.sim.video import simulate_video

TARGET_S = 0.040   # issue 20: <= 40 ms per frame on the 2-core machine
PAPER_LAPA_S = 3.8  # the paper's detection time per LAPA frame (Table 1, its machine)
VALIDATION_TRAIN_FRAMES = 300  # the first 300 LAPA training frames train, the last 100 validate


def _per_frame(model, frames, top: int, overlap: float, show_progress, refine_deg=None, nms="box"):
    """Detection of every frame alone: per-frame seconds and COCO records (image id = index + 1)."""
    times, cpu, recs = [], [], []
    for k, img in enumerate(progress(frames, "per-frame detection", enabled=show_progress, unit="frame")):
        t0, c0 = time.perf_counter(), time.process_time()
        dets, _ = detect(model, img, overlap=overlap, refine_deg=refine_deg, nms=nms)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        recs += [result_record(d, k + 1, model.keypoint_names) for d in dets[:top]]
    return np.array(times), np.array(cpu), recs


def _tracked(model, frames, cfg: TrackConfig, show_progress):
    """The tracker over the frames in order: per-frame seconds, records with track ids, statistics."""
    tracker = Tracker(model, cfg)
    times, cpu, recs = [], [], []
    for k, img in enumerate(progress(frames, "tracking", enabled=show_progress, unit="frame")):
        t0, c0 = time.perf_counter(), time.process_time()
        tools = tracker.step(img)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        recs += [dict(result_record(t.detection, k + 1, model.keypoint_names), track_id=t.track_id) for t in tools]
    return np.array(times), np.array(cpu), recs, tracker.stats


def _renumbered(recs, ids):
    """Records of frame index ``k + 1`` given the ground truth's image id of frame ``k``."""
    return [dict(r, image_id=ids[r["image_id"] - 1]) for r in recs]


def _measures(gt, path) -> dict:
    ev = evaluate(gt, path)
    return {"center_kt20": ev["summary"].get("center_kt20"), "center_kt20_by_tool": ev.get("center_kt20_by_tool"),
            "shaft_kplus2.0": ev.get("k_plus", {}).get("2.0"),
            "shaft_angle_error_deg": ev.get("shaft_angle_error_deg", {}).get("median")}


def _pair(name, frames, gt, ids, model, cfg, out: Path, show_progress, paper_s=None) -> list[dict]:
    """The per-frame and the tracked case of one set of frames."""
    t_det, c_det, recs = _per_frame(model, frames, cfg.max_tracks, cfg.overlap, show_progress, cfg.refine_deg,
                                    cfg.nms)
    write_json(out / f"{name}.per_frame.json", _renumbered(recs, ids), indent=None)
    t_trk, c_trk, trecs, stats = _tracked(model, frames, cfg, show_progress)
    write_json(out / f"{name}.tracked.json", _renumbered(trecs, ids), indent=None)
    rss = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)
    load = round(os.getloadavg()[0], 1)
    per = {"case": f"{name}_per_frame", "median_s": float(np.median(t_det)), "mean_s": float(np.mean(t_det)),
           "cpu_median_s": float(np.median(c_det)), "load_average": load,
           "baseline": None, "baseline_median_s": None, "target_s": None, "paper_s": paper_s, "peak_rss_mb": rss,
           "frames": len(frames), **_measures(gt, out / f"{name}.per_frame.json")}
    trk = {"case": f"{name}_tracked", "median_s": float(np.median(t_trk)), "mean_s": float(np.mean(t_trk)),
           "cpu_median_s": float(np.median(c_trk)), "load_average": load,
           "baseline": f"{name}_per_frame (same frames, same run)", "baseline_median_s": per["median_s"],
           "target_s": TARGET_S, "paper_s": paper_s, "peak_rss_mb": rss, "frames": len(frames),
           "speedup_median": per["median_s"] / float(np.median(t_trk)),
           "speedup_mean": per["mean_s"] / float(np.mean(t_trk)),
           "full_frame_searches": stats["full"], "triggered": stats["triggered"], "births": stats["births"],
           "config": cfg.to_dict(), **_measures(gt, out / f"{name}.tracked.json")}
    return [per, trk]


def _synthetic(out: Path, quick: bool, cfg: TrackConfig, show_progress, seed: int = 11) -> list[dict]:
    """A model learned on a synthetic two-tool video tracks a held-out video of two crossing tools
    (video seed ``seed``; cases of a seed other than 11 are named ``..._seed<seed>``)."""
    n_train, n_test = (60, 40) if quick else (150, 120)
    model_path = out / "model"
    if not model_path.with_suffix(".json").is_file():
        tr = simulate_video(out / "train", n_train, seed=10, tools=2, show_progress=False)
        train(tr, tr.parent, model_path, config=TrainConfig(mining_rounds=1, random_negatives=2000, seed=10),
              show_progress=show_progress, plots=False)
    name = "crossing" if seed == 11 else f"crossing-{seed}"
    te = simulate_video(out / name, n_test, seed=seed, tools=2, crossing=True, show_progress=False)
    model = load_model(model_path)
    files = sorted((out / name).glob("frame_*.png"))
    frames = [read_rgb(p) for p in files]
    names = image_ids_from_gt(te)
    ids = [names[p.name] for p in files]
    case = "synthetic_crossing" if seed == 11 else f"synthetic_crossing_seed{seed}"
    cases = _pair(case, frames, te, ids, model, cfg, out, show_progress)
    for c, kind in zip(cases, ("per_frame", "tracked")):
        if kind == "tracked":
            c.update(identity_switches(te, out / f"{case}.{kind}.json"))
            c["crossings"] = 1
    return cases


def lapa_model(out: Path, show_progress=None) -> Path:
    """The LAPA model of ``surgvision bench lapa`` in ``out`` (trained there if it is not)."""
    lapa = dataset("lapa-sznitman-2012")
    if not (out / "model.json").is_file():
        write_json(out / "train.json", lapa_to_coco(lapa / "train.xml", lapa / "train"), indent=None)
        train(out / "train.json", lapa / "train", out / "model", config=TrainConfig.from_mapping(LAPA_CONFIG),
              show_progress=show_progress)
    return out / "model"


def _validation(out: Path, cfg: TrackConfig, show_progress) -> list[dict]:
    """The pair on the validation split of the LAPA training frames (module docstring)."""
    lapa = dataset("lapa-sznitman-2012")
    out.mkdir(parents=True, exist_ok=True)
    tr, va = split(lapa_to_coco(lapa / "train.xml", lapa / "train"), VALIDATION_TRAIN_FRAMES)
    gt = out / "val.json"
    write_json(gt, va, indent=None)
    if not (out / "model.json").is_file():
        write_json(out / "train.json", tr, indent=None)
        train(out / "train.json", lapa / "train", out / "model", config=TrainConfig.from_mapping(LAPA_CONFIG),
              show_progress=show_progress)
    images = sorted(va["images"], key=lambda im: im["id"])
    frames = [read_rgb(lapa / "train" / im["file_name"]) for im in images]
    return _pair("lapa_validation", frames, gt, [im["id"] for im in images], load_model(out / "model"), cfg, out,
                 show_progress, PAPER_LAPA_S)


def _lapa(out: Path, model, cfg: TrackConfig, show_progress) -> list[dict]:
    lapa = dataset("lapa-sznitman-2012")
    out.mkdir(parents=True, exist_ok=True)
    m = load_model(model if model is not None else lapa_model(out, show_progress))
    gt = out / "test.json"
    doc = lapa_to_coco(lapa / "test.xml", lapa / "test")
    write_json(gt, doc, indent=None)
    files = sorted((lapa / "test").glob("*.png"))
    ids_by_name = image_ids_from_gt(gt)
    files = [p for p in files if p.name in ids_by_name]
    frames = [read_rgb(p) for p in files]
    return _pair("lapa_test", frames, gt, [ids_by_name[p.name] for p in files], m, cfg, out, show_progress,
                 PAPER_LAPA_S)


def run_track_bench(out="track-bench", model=None, quick: bool = False, full_every: int | None = None,
                    show_progress=None, validation: bool = False, settings: dict | None = None,
                    synthetic_only: bool = False, crossing_seeds=(11,)) -> dict:
    """Run the cases (module docstring); returns ``{"cases": [...]}`` as DESIGN.md specifies.

    Parameters
    ----------
    out : str or Path
        Folder for models, videos and results.
    model : str or Path, optional
        The LAPA model to use (default: trained as ``bench lapa`` does, into ``OUT/lapa``).
    quick : bool
        Only the synthetic cases, on shorter videos (a smoke test).
    full_every : int, optional
        Overrides the tracker's full-frame interval.
    show_progress : bool, optional
        Progress bars.
    validation : bool
        The LAPA cases on the validation split of the training frames instead of the test frames.
    settings : dict, optional
        Tracker settings other than the defaults (:meth:`TrackConfig.from_mapping`).
    synthetic_only : bool
        Only the synthetic crossing cases (full length), no LAPA cases.
    crossing_seeds : sequence of int
        Seeds of the held-out crossing videos (one pair of cases each; 11 is the standard one).

    Returns
    -------
    dict
        ``{"cases": [...]}``.

    Raises
    ------
    InputError
        For a ``model`` that cannot be read, a ``full_every`` below 1, bad ``settings``, no
        ``crossing_seeds``, or ``validation`` without the LAPA data.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cfg = TrackConfig.from_mapping(dict(settings or {}, **({} if full_every is None else {"full_every": full_every})))
    if validation:
        if dataset("lapa-sznitman-2012") is None:
            raise InputError("lapa-sznitman-2012 not found: set SURGVISION_DATA", field="SURGVISION_DATA")
        cases = _validation(out / "validation", cfg, show_progress)
    else:
        seeds = [int(k) for k in crossing_seeds]
        if not seeds:
            raise InputError("name at least one crossing video seed", field="crossing_seeds")
        cases = []
        for seed in seeds:
            cases += _synthetic(out / ("synthetic-quick" if quick else "synthetic"), quick, cfg, show_progress, seed)
    if not quick and not validation and not synthetic_only:
        if dataset("lapa-sznitman-2012") is None:
            if model is not None:
                raise InputError("lapa-sznitman-2012 not found: set SURGVISION_DATA", field="SURGVISION_DATA")
        else:
            cases += _lapa(out / "lapa", model, cfg, show_progress)
    doc = {"cases": cases, "paper_lapa_table2": PAPER_TABLE2, "nms_overlap_lapa": NMS_OVERLAP}
    write_json(out / "bench.json", doc)
    return doc


def _pct(v) -> str:
    return "   -  " if v is None else f"{100 * v:5.1f} %"


def format_case(c: dict) -> str:
    """One line of ``surgvision bench track``."""
    line = (f"{c['case']:<30} median {1000 * c['median_s']:7.1f} ms  mean {1000 * c['mean_s']:7.1f} ms per frame"
            f" (CPU {1000 * c['cpu_median_s']:.1f} ms, load {c['load_average']})"
            f"  centre KT@20 {_pct(c.get('center_kt20'))}  shaft K+@2.0 {_pct(c.get('shaft_kplus2.0'))}")
    if c.get("shaft_angle_error_deg") is not None:
        line += f"  orientation error {c['shaft_angle_error_deg']:.1f} deg"
    if c.get("baseline_median_s"):
        line += (f"  x{c['speedup_median']:.1f} faster (median; mean x{c['speedup_mean']:.1f})"
                 f"  target {1000 * c['target_s']:.0f} ms  {c['full_frame_searches']} full-frame searches")
    if "switches" in c:
        line += f"  identity switches {c['switches']} ({c['crossings']} crossing), {c['result_tracks']} track ids"
    return line
