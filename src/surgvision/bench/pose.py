"""``surgvision bench pose``: per-frame detection time with models of the paper's sizes (Table 1).

Random templates (timing only): each end-effector component has 3 anchors and links to 2 shaft
components; shaft types in adjacent 20-degree bins (as learning makes them) with segments more
than 20 degrees from every type not pooled; pooling partNbest with N = 6, N* = 3; 13 levels. The paper's times (Matlab/C++, its
machine) are printed beside ours; the share of each step comes from the detector's own timers.
"""

from __future__ import annotations

import resource
import time
import tracemalloc

import numpy as np

from surgvision.pose.detect import _detect, detect
from surgvision.pose.model import KEYPOINTS, EndEffector, RPMModel, Shaft
from surgvision.sim.tool import render_tool

CASES = [
    # name, image (h, w), n_ee, ee size, n_shaft, shaft size, target s, paper s
    ("remi_111x6x6_6shafts_640x480", (480, 640), 111, 6, 6, 3, 0.25, 0.5),
    ("lapa_86x20x20_5shafts_384x288", (288, 384), 86, 20, 5, 4, 0.4, 3.8),
    ("phdv_1122x10x10_10shafts_640x360", (360, 640), 1122, 10, 10, 3, 2.0, 17.9),
]


def random_model(n_ee, ee_size, n_shaft, shaft_size, seed=0):
    rng = np.random.default_rng(seed)
    ees = []
    for _ in range(n_ee):
        anchors = rng.integers(-2, ee_size + 2, size=(3, 2))
        kp = rng.uniform(0, ee_size, size=(len(KEYPOINTS), 2))
        ees.append(EndEffector(rng.normal(size=(ee_size, ee_size, 10)).astype(np.float32), anchors, kp))
    # shaft types as learning makes them: adjacent 20-degree bins (REMI's 6 types cover 120 degrees);
    # segments more than one bin from every type are not pooled, as in a learned model
    shafts = [Shaft(rng.normal(size=(shaft_size, shaft_size, 10)).astype(np.float32), a)
              for a in np.radians(-150 + 20 * np.arange(n_shaft))]
    bias = np.full((n_ee, n_shaft), -np.inf)
    for i in range(n_ee):
        bias[i, rng.choice(n_shaft, 2, replace=False)] = rng.normal(0, 0.1, 2)
    return RPMModel(ees, shafts, bias, pooling={"rule": "partNbest", "n_best": 6, "n_star": 3, "max_angle_deg": 20.0})


def run_pose_bench(repeats: int = 3, quick: bool = False) -> dict:
    """Run the cases; returns ``{"cases": [...]}`` as DESIGN.md specifies."""
    cases = []
    for name, shape, n_ee, es, n_s, ss, target, paper in CASES:
        if quick:
            n_ee = min(n_ee, 20)
        model = random_model(n_ee, es, n_s, ss)
        img, _ = render_tool(shape, (shape[1] * 0.45, shape[0] * 0.55), np.radians(-30), 1.0)
        detect(model, img[:64, :64])  # compile outside the timing
        times, steps, every = [], [], []
        for _ in range(1 if quick else repeats):
            t0 = time.perf_counter()
            _, t = detect(model, img)
            times.append(time.perf_counter() - t0)
            steps.append(t)
            # the same model pooling every segment with its nearest type (no angular limit), interleaved
            t0 = time.perf_counter()
            detect(model, img, pooling={"max_angle_deg": None})
            every.append(time.perf_counter() - t0)
        # the same model with BLAS free to use its threads (detect() limits it to one), in a block of
        # its own after a settling run: interleaving single calls mixes the two states
        _detect(model, img)
        free = []
        for _ in range(1 if quick else repeats):
            t0 = time.perf_counter()
            _detect(model, img)
            free.append(time.perf_counter() - t0)
        tracemalloc.start()
        detect(model, img)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        med = float(np.median(times))
        share = {k: round(float(np.median([s[k] for s in steps])) / med, 3) for k in steps[0]}
        cases.append({"case": name + ("_quick" if quick else ""), "median_s": med, "baseline": "paper (its machine)",
                      "baseline_median_s": paper, "target_s": target, "paper_s": paper,
                      "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
                      "traced_peak_mb": round(peak / 2**20, 1), "step_share": share,
                      "n_end_effector": n_ee, "n_shaft": n_s,
                      "all_segments_median_s": float(np.median(every)),
                      "blas_threads_free_median_s": float(np.median(free))})
    return {"cases": cases}


def format_case(c: dict) -> str:
    """One line of ``surgvision bench pose``."""
    shares = ", ".join(f"{k} {100 * v:.0f} %" for k, v in c["step_share"].items())
    return (f"{c['case']:<38} {c['median_s']:7.3f} s  target {c['target_s']:.2f} s  paper {c['paper_s']:.1f} s"
            f"  (every segment pooled: {c['all_segments_median_s']:.3f} s; BLAS threads free:"
            f" {c['blas_threads_free_median_s']:.3f} s)"
            f"  traced peak {c['traced_peak_mb']:.0f} MB  ({shares})")
