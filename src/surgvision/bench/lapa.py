"""The LAPA benchmark, ``surgvision bench lapa`` (module named after the dataset's paper, Sznitman et
al. 2012; RPMM paper sec. 5.5, Tables 2-3): train on the shared LAPA training frames, detect on the
shared test frames, evaluate, and print our figures beside the paper's.

Protocol: the model is learned with ``configs/sznitman2012.yaml``'s settings (rotations 270-360 degrees,
regularised multiresolution features); detection keeps the two best tools per frame after NMS
(the frames show two tools); correspondence is Hungarian on centre distance. The paper reports
one tool on its own LAPA split (POSE 58.0, FMP 57.9, RPMM 66.7 % centre KT at 20 px); we report
each annotated tool (tool 0 is the moving one the paper evaluates) and both together.

NMS: the paper runs none on LAPA (Table 1) because it keeps one tool; keeping both needs it, and
the paper's PHDV overlap (10 %) suppresses the second tool here because the oriented boxes span the
shaft to the border. The overlap is chosen on a validation split of the *training* frames (first
300 train, last 100 validate; ``python -m surgvision.bench.train --out D`` then ``--out D
--overlaps``): tool 0 / tool 1 centre KT@20 at overlaps 0.1: 74.0 / 70.9 %, 0.2: 78.0 / 80.2 %,
0.3: 76.0 / 80.2 %, 0.4: 76.0 / 80.2 %, 0.5: 74.0 / 74.4 %, hence 0.2.
"""

from __future__ import annotations

import time
from pathlib import Path

from surgvision.data import dataset
from surgvision.errors import InputError
from surgvision.io.atomic import write_json
from surgvision.pose.evaluate import evaluate
from surgvision.pose.jobs import detect_job
from surgvision.pose.lapa import lapa_to_coco
from surgvision.pose.model import load_model
from surgvision.pose.train import TrainConfig, train

PAPER_CENTRE_KT20 = {"POSE": 0.580, "FMP": 0.579, "RPMM": 0.667}
# the paper's LAPA columns: Table 2 (KT-based: shaft K+ 2.0, centre KT 20 px, tips KBB 0.2) and
# Table 3 (KBB-based: shaft K+ 2.0, centre and tips KBB 0.2), "Ours" rows
PAPER_TABLE2 = {"shaft": 0.363, "center": 0.667, "left_tip": 0.601, "right_tip": 0.527}
PAPER_TABLE3 = {"shaft": 0.391, "center": 0.643, "left_tip": 0.803, "right_tip": 0.749}
NMS_OVERLAP = 0.2
# shaft orientation refinement (surgvision.pose.shaft), chosen on the same validation split
# (``surgvision bench track --validation``; docs/benchmarks.md, "Tracking and the shaft")
REFINE_DEG = 15.0
LAPA_CONFIG = {"rotation_range_deg": [270, 360], "rotation_step_deg": 5, "flip": False,
               "regularisation": "intent", "multiresolution": True, "mining_rounds": 3}


def run_lapa_bench(out, model=None, show_progress=None) -> dict:
    """Train (unless ``model`` is given), detect, evaluate; returns the JSON-ready report."""
    lapa = dataset("lapa-sznitman-2012")
    if lapa is None:
        raise InputError("lapa-sznitman-2012 not found: set SURGVISION_DATA", field="SURGVISION_DATA")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "train.json", lapa_to_coco(lapa / "train.xml", lapa / "train"), indent=None)
    write_json(out / "test.json", lapa_to_coco(lapa / "test.xml", lapa / "test"), indent=None)
    report = {}
    if model is None:
        t0 = time.perf_counter()
        rep = train(out / "train.json", lapa / "train", out / "model", config=TrainConfig.from_mapping(LAPA_CONFIG),
                    show_progress=show_progress)
        report["train"] = {"s": time.perf_counter() - t0, "times_s": rep["times_s"],
                           "end_effector_types": rep["end_effector_types"], "shaft_types": rep["shaft_types"]}
        model = out / "model"
    m = load_model(model)
    frames = sorted(str(p) for p in (lapa / "test").glob("*.png"))
    t0 = time.perf_counter()
    detect_job(m, frames, out / "results.json", gt=out / "test.json", top=2, show_progress=show_progress,
               overlap=NMS_OVERLAP, refine_deg=REFINE_DEG)
    report["detect_s_per_frame"] = (time.perf_counter() - t0) / len(frames)
    ev = evaluate(out / "test.json", out / "results.json")
    write_json(out / "metrics.json", ev)
    report.update({"frames": len(frames), "tools": ev["n_tools"], "nms_overlap": NMS_OVERLAP, "refine_deg": REFINE_DEG,
                   "center_kt20": ev["summary"]["center_kt20"], "center_kt20_by_tool": ev["center_kt20_by_tool"],
                   "center_apk0.2": ev["keypoints"]["center"].get("apk", {}).get("0.2"),
                   "center_kbb0.2": ev["keypoints"]["center"].get("kbb", {}).get("0.2"),
                   "paper_table2": PAPER_TABLE2, "paper_table3": PAPER_TABLE3,
                   "shaft_kplus2.0": ev.get("k_plus", {}).get("2.0"),
                   "shaft_angle_error_deg": ev.get("shaft_angle_error_deg", {}).get("median"),
                   "paper_center_kt20": PAPER_CENTRE_KT20, "target_center_kt20": 0.70})
    write_json(out / "bench.json", report)
    return report


def format_report(r: dict) -> str:
    by = r["center_kt20_by_tool"]
    lines = [f"LAPA: {r['frames']} test frames, {r['tools']} annotated tools, "
             f"detection {r['detect_s_per_frame']:.2f} s/frame (paper 3.8 s)"]
    if "train" in r:
        t = r["train"]
        lines.append(f"  training {t['s'] / 60:.1f} min ({t['end_effector_types']} end-effector, {t['shaft_types']} "
                     "shaft types): " + ", ".join(f"{k} {v:.0f} s" for k, v in t["times_s"].items()))
    lines.append("  centre KT@20px   " + "  ".join(f"tool {k}: {100 * v:5.1f} %" for k, v in by.items())
                 + f"  both: {100 * r['center_kt20']:5.1f} %   (target >= 70 %)")
    lines.append("  paper (one tool, its own split): " + ", ".join(f"{k} {100 * v:.1f} %"
                                                                  for k, v in r["paper_center_kt20"].items()))
    if r.get("center_apk0.2") is not None:
        lines.append(f"  centre APK@0.2   {100 * r['center_apk0.2']:5.1f} %")
    lines.append("  like Tables 2-3 (LAPA column; tips are not annotated in the shared data):")
    lines.append(f"    {'':<8}{'ours':>8}{'Table 2':>9}{'Table 3':>9}")
    ours = {"shaft": r.get("shaft_kplus2.0"), "center": r["center_kt20"], "center KBB": r.get("center_kbb0.2")}
    for name, v in ours.items():
        key = name.split()[0]
        t2 = r["paper_table2"][key] if name != "center KBB" else None
        t3 = r["paper_table3"][key] if name != "center" else None
        cell = f"{100 * v:7.1f}" if v is not None else "      -"
        lines.append(f"    {name:<10}{cell} {'' if t2 is None else f'{100 * t2:8.1f}':>8} "
                     f"{'' if t3 is None else f'{100 * t3:8.1f}':>8}")
    if r.get("shaft_kplus2.0") is not None:
        lines.append(f"  shaft K+@2.0     {100 * r['shaft_kplus2.0']:5.1f} %   median orientation error "
                     f"{r['shaft_angle_error_deg']:.1f} deg")
    return "\n".join(lines)


