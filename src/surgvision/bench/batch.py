"""``surgvision bench batch``: throughput of the batch verbs in-process against a local Dask cluster
of 2 workers, in the same process (issue: batch work beyond one machine).

Cases: pose detection over 200 synthetic frames (the hand-built tool model, 16-frame tasks) and
table evaluation over 200 simulated captures (one capture per task). Both clusters' outputs are
checked equal to the in-process ones. On a 2-core machine the cluster can at best match the
in-process run (which already uses both cores through numba's threads); the gain comes with more
machines: throughput scales with the workers while a task (~16 frames, ~0.7 s per capture) is
much longer than Dask's ~1 ms per-task overhead, i.e. nearly linearly up to hundreds of workers for
these sizes, until the shared file system or the scheduler becomes the limit.
"""

from __future__ import annotations

import json
import tempfile
import time
from pathlib import Path

from surgvision.batch import DaskExecutor, InProcess
from surgvision.mapping.jobs import evaluate_dataset
from surgvision.pose.jobs import detect_job
from surgvision.sim.detector import get_profile
from surgvision.sim.table_capture import simulate_dataset
from surgvision.sim.tool import hand_built_model
from surgvision.sim.video import simulate_video


def run_batch_bench(repeats: int = 1, quick: bool = False, workers: int = 2, data: Path | None = None) -> dict:
    n_frames, n_caps = (40, 20) if quick else (200, 200)
    root = Path(data or tempfile.mkdtemp(prefix="surgvision-bench-batch-"))
    cases = []
    with DaskExecutor(workers=workers) as cluster:
        frames = root / f"frames_{n_frames}"
        if not (frames / "annotations.json").is_file():
            simulate_video(frames, n_frames, seed=7)
        caps = root / f"captures_{n_caps}"
        simulate_dataset(caps, n_caps, 15, get_profile("M1"), 3, executor=cluster)
        model = hand_built_model()

        def detect(ex, out):
            detect_job(model, [frames], out, gt=frames / "annotations.json", executor=ex)
            return (Path(out)).read_bytes()

        def evaluate(ex, out):
            _, doc = evaluate_dataset(caps, executor=ex)
            return json.dumps(doc, sort_keys=True).encode()

        for name, fn, n, unit in (("pose_detect_%d_frames" % n_frames, detect, n_frames, "frames"),
                                  ("table_evaluate_%d_captures" % n_caps, evaluate, n_caps, "captures")):
            t_in, t_cl = [], []
            for _ in range(repeats):
                t0 = time.perf_counter()
                a = fn(InProcess(), root / f"{name}_a.json")
                t_in.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                b = fn(cluster, root / f"{name}_b.json")
                t_cl.append(time.perf_counter() - t0)
                if a != b:
                    raise AssertionError(f"{name}: the cluster's output differs from the in-process one")
            tin, tcl = min(t_in), min(t_cl)
            cases.append({"case": name, "median_s": tcl, "baseline": "in-process", "baseline_median_s": tin,
                          "speedup": tin / tcl, "target_ratio": 0.8, "workers": workers,
                          "throughput_per_s": n / tcl, "baseline_throughput_per_s": n / tin, "unit": unit,
                          "same_output": True})
    return {"cases": cases}


def format_case(c: dict) -> str:
    """One line of ``surgvision bench batch``."""
    return (f"{c['case']:<30} cluster ({c['workers']} workers) {c['throughput_per_s']:7.1f} {c['unit']}/s, "
            f"in-process {c['baseline_throughput_per_s']:7.1f} {c['unit']}/s: x{c['speedup']:.2f} "
            f"(target >= x{c['target_ratio']}), outputs identical")
