"""``surgvision bench features``: FHOG, pyramids and multi-template convolution.

Cases (RPMM issue targets on the 2-core CI machine): reduced FHOG of a 640x480 image (15 ms), a
13-level pyramid (80 ms), 111 templates of 6x6x10 over a 13-level 640x480 pyramid (80 ms), 1122
templates of 10x10x10 over a 13-level 640x360 pyramid (0.8 s, peak memory 500 MB). Pyramids are
padded by 6 cells on each side. Baselines run in the same process: ``scipy.signal.correlate`` per
template and level for the convolutions (on a subset of templates, scaled to the full count and
labelled so), and the pure-Python transcription of voc-dpm for the features (on a crop, scaled per
pixel). Each convolution case also gives its FLOP count and the time that count takes at the GEMM
rate measured in the same run.
"""

from __future__ import annotations

import resource
import time
import tracemalloc

import cv2
import numpy as np
from scipy.signal import correlate

from surgvision.features._reference import reference_fhog
from surgvision.features.conv import convolve_same_size
from surgvision.features.fhog import fhog
from surgvision.features.pyramid import feature_pyramid

PAD = (6, 6)


def _image(h, w, seed=0):
    rng = np.random.default_rng(seed)
    im = cv2.GaussianBlur(rng.uniform(0, 255, (h, w, 3)).astype(np.float32), (0, 0), 2.0)
    for _ in range(12):
        p = rng.integers(0, [w, h], size=(2, 2))
        cv2.line(im, tuple(map(int, p[0])), tuple(map(int, p[1])), tuple(float(v) for v in rng.uniform(0, 255, 3)), 3)
    return np.clip(im, 0, 255).astype(np.uint8)


def _median(fn, repeats):
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def gemm_rate(n: int = 1024, repeats: int = 5) -> float:
    """float32 FLOP/s of ``n x n`` matrix products on this machine, now."""
    a = np.random.default_rng(0).random((n, n), dtype=np.float32)
    b = a.T.copy()
    a @ b
    return 2 * n**3 / _median(lambda: a @ b, repeats)


def _rss_mb():
    return round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1)


def _conv_case(name, image, n_templates, size, target, repeats, n_baseline, rate):
    pyr = feature_pyramid(image, pad=PAD)
    rng = np.random.default_rng(1)
    T = rng.normal(size=(n_templates, size, size, 10)).astype(np.float32)
    run = lambda: [convolve_same_size(level, T) for level in pyr.levels]  # noqa: E731
    run()
    t = _median(run, repeats)
    tracemalloc.start()
    run()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    positions = sum(max(l.shape[0] - size + 1, 0) * max(l.shape[1] - size + 1, 0) for l in pyr.levels)
    flops = 2.0 * positions * size * size * 10 * n_templates

    def base():
        for level in pyr.levels:
            for k in range(n_baseline):
                correlate(level, T[k], mode="valid")

    tb = _median(base, 1) * n_templates / n_baseline
    return {"case": name, "median_s": t, "baseline": f"scipy.signal.correlate x {n_baseline} templates, scaled",
            "baseline_median_s": tb, "target_s": target, "paper_s": None, "peak_rss_mb": _rss_mb(),
            "traced_peak_mb": round(peak / 2**20, 1), "flops": flops, "gemm_gflops": round(rate / 1e9, 1),
            "gemm_bound_s": flops / rate, "positions": positions, "speedup": tb / t}


def run_features_bench(repeats: int = 10, quick: bool = False) -> dict:
    """Run all cases; returns ``{"cases": [...]}`` as DESIGN.md specifies."""
    repeats = 3 if quick else repeats
    im = _image(480, 640)
    fhog(im)
    cases = []
    t = _median(lambda: fhog(im), repeats * 3)
    # baseline: the test suite's literal transcription (pure Python) on a crop, scaled per pixel
    crop = im[:64, :64]
    base_t = _median(lambda: reference_fhog(crop, 8), 1) * (480 * 640) / (64 * 64)
    base = "python_transcription_scaled_from_64x64"
    cases.append({"case": "reduced_fhog_640x480", "median_s": t, "baseline": base, "baseline_median_s": base_t,
                  "target_s": 0.015, "paper_s": None, "peak_rss_mb": _rss_mb(),
                  "speedup": base_t / t})
    t = _median(lambda: feature_pyramid(im, pad=PAD), repeats)
    cases.append({"case": "pyramid_13_levels_640x480", "median_s": t, "baseline": None, "baseline_median_s": None,
                  "target_s": 0.080, "paper_s": None, "peak_rss_mb": _rss_mb(), "speedup": None})
    rate = gemm_rate()
    cases.append(_conv_case("conv_111x6x6x10_pyramid_640x480", im, 111, 6, 0.080, repeats, 3 if quick else 10, rate))
    im2 = _image(360, 640, seed=2)
    cases.append(_conv_case("conv_1122x10x10x10_pyramid_640x360", im2, 1122, 10, 0.8, max(3, repeats // 3),
                            2 if quick else 5, rate))
    return {"cases": cases}


def format_case(c: dict) -> str:
    """One line of ``surgvision bench features``."""
    line = f"{c['case']:<36} {1e3 * c['median_s']:9.2f} ms  target {1e3 * c['target_s']:.0f} ms"
    if c.get("baseline_median_s"):
        line += f"  baseline {1e3 * c['baseline_median_s']:.0f} ms ({c['baseline']}), x{c['speedup']:.0f}"
    if c.get("flops"):
        line += (f"  {c['flops'] / 1e9:.1f} GFLOP = {1e3 * c['gemm_bound_s']:.0f} ms at the measured"
                 f" {c['gemm_gflops']:.0f} GFLOP/s; traced peak {c['traced_peak_mb']:.0f} MB")
    return line
