"""``surgvision bench perview``: per-view instrument detector speed (classical backend).

Cases, each on 640 x 480 views:

* ``classical_predict_rendered``: a detector trained on rendered procedural singles predicts
  rendered table views (18 instruments each); target 100 ms per view (the per-view detector issue).
  Baseline: the segmentation alone (cloth model and components) on the same views, so the ratio is
  the cost of classifying the instances.
* ``classical_train_rendered_singles``: the training time of that detector (no target).
* ``classical_predict_real`` / ``classical_train_real``: the same on ``rsn-instruments-2022`` (its
  singles for training, its ``val`` images for prediction), where the data is present.
* ``maskrcnn_<backbone>_predict_480``: Mask R-CNN inference per view on the CPU at the backend's
  480 px input, where torch is installed; baseline: the same model at torchvision's default 800 px.
  The weights are random (speed does not depend on them), the score threshold is 0 and the
  detections are capped at 18 (an 18-instrument table), so the mask post-processing costs what
  it costs on a real view.
"""

from __future__ import annotations

import resource
import tempfile
import time
from pathlib import Path

import numpy as np

from surgvision.data import dataset
from surgvision.detection import train_detector
from surgvision.detection.classical import instance_masks
from surgvision.detection.maskrcnn import MaskRCNNConfig, MaskRCNNDetector
from surgvision.geometry.poses import matrix_from_xyzabc
from surgvision.geometry.viewpoints import PoseSampler
from surgvision.io.images import read_rgb
from surgvision.sim.cutouts import procedural_cutouts
from surgvision.sim.render import compose_table, photometric, render_geometry
from surgvision.sim.rendered_capture import write_rendered_singles
from surgvision.sim.scene import Rig


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _per_view(fn, images, repeats: int) -> float:
    """Median over views of the median over ``repeats`` of ``fn(image)``."""
    per = []
    for im in images:
        ts = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            fn(im)
            ts.append(time.perf_counter() - t0)
        per.append(np.median(ts))
    return float(np.median(per))


def _predict_cases(name: str, det, images, repeats: int, extra: dict) -> dict:
    det.predict(images[0])  # warm caches and lazy imports outside the timings
    t = _per_view(det.predict, images, repeats)
    tb = _per_view(lambda im: instance_masks(im, det.threshold, det.min_area), images, repeats)
    n = float(np.mean([len(det.predict(im, top=1).class_ids) for im in images]))
    return {"case": name, "median_s": t, "baseline": "segmentation_only", "baseline_median_s": tb,
            "target_s": 0.1, "paper_s": None, "peak_rss_mb": round(_rss_mb(), 1), "views": len(images),
            "instances_per_view": round(n, 1), "classification_share": round(1 - tb / t, 3) if t > 0 else None,
            **extra}


def _train_case(name: str, seconds: float, photos: int) -> dict:
    return {"case": name, "median_s": seconds, "baseline": None, "baseline_median_s": None, "target_s": None,
            "paper_s": None, "peak_rss_mb": round(_rss_mb(), 1), "training_photos": photos}


def run_perview_bench(repeats: int = 3, quick: bool = False) -> dict:
    """Run the cases; returns ``{"cases": [...]}`` as DESIGN.md specifies."""
    repeats = 1 if quick else repeats
    cases = []
    cutset = procedural_cutouts()
    with tempfile.TemporaryDirectory() as tmp:
        singles = write_rendered_singles(Path(tmp) / "singles", cutset, views=3 if quick else 6,
                                         backgrounds=2 if quick else 4, seed=0)
        t0 = time.perf_counter()
        det = train_detector(singles, show_progress=False)
        cases.append(_train_case("classical_train_rendered_singles", time.perf_counter() - t0, det.stats["views"]))
    rig, rng = Rig.default(), np.random.default_rng(1)
    sampler = PoseSampler()
    images = []
    for k in range(2 if quick else 6):
        home = matrix_from_xyzabc(sampler.home)
        scene = compose_table(cutset, rig, home, rng)
        T = matrix_from_xyzabc(sampler.home if k == 0 else sampler.sample(1, rng)[0])
        rgb, lab = render_geometry(scene, rig, T)
        images.append(photometric(rgb, lab > 0, rng))
    cases.append(_predict_cases("classical_predict_rendered", det, images, repeats, {"instruments_per_view": 18}))
    cases += _maskrcnn_cases(images[:2] if quick else images[:4], 1 if quick else repeats, quick)
    real = dataset("rsn-instruments-2022")
    if real is not None and not quick:
        t0 = time.perf_counter()
        det = train_detector(real / "singles", show_progress=False)
        cases.append(_train_case("classical_train_real", time.perf_counter() - t0, det.stats["views"]))
        paths = sorted((real / "val").glob("*.png"))[:10]
        cases.append(_predict_cases("classical_predict_real", det, [read_rgb(p) for p in paths], repeats, {}))
    return {"cases": cases}


def _maskrcnn_cases(images, repeats: int, quick: bool) -> list[dict]:
    try:
        import torch  # noqa: F401
    except ImportError:
        return []
    names = [f"inst_{k:02d}" for k in range(18)]
    out = []
    for backbone in (("mobilenet_v3",) if quick else ("mobilenet_v3", "resnet50")):
        t = {}
        for size in (480, 800):
            cfg = MaskRCNNConfig(backbone=backbone, min_size=size, max_size=max(640, size * 4 // 3),
                                 score_threshold=0.0, detections_per_img=18, device="cpu")
            det = MaskRCNNDetector(names, cfg)
            det.predict(images[0])
            t[size] = _per_view(det.predict, images, repeats)
        out.append({"case": f"maskrcnn_{backbone}_predict_480", "median_s": t[480], "baseline": "input_800px",
                    "baseline_median_s": t[800], "target_s": None, "paper_s": None,
                    "peak_rss_mb": round(_rss_mb(), 1), "views": len(images), "detections_per_view": 18,
                    "speedup": t[800] / t[480], "device": "cpu"})
    return out


def format_case(c: dict) -> str:
    """One line of ``surgvision bench perview``."""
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
