"""The pixels part of ``surgvision demo``: rendered singles → classical detector → rendered captures
→ ``table detect`` → mapping and Table 1, with no data at all (procedural instruments and cloth)."""

from __future__ import annotations

from pathlib import Path

from surgvision.detection import train_detector
from surgvision.io.atomic import write_text
from surgvision.mapping.detect_views import detect_dataset
from surgvision.mapping.jobs import evaluate_dataset, format_table
from surgvision.sim.rendered_capture import render_dataset, write_rendered_singles


def pixels_demo(out, arrangements: int = 3, say=print) -> dict:
    """Run the chain into ``out``; returns the Table-1 document of the rendered captures."""
    out = Path(out)
    say("rendering single-instrument photos of the 18 procedural instruments ...")
    singles = write_rendered_singles(out / "singles", views=6, backgrounds=4, seed=0)
    say("training the classical per-view detector on them ...")
    det = train_detector(singles, out=out / "detector", show_progress=False)
    say(f"  {det.stats['views']} photos, {det.stats['seconds']} s")
    say(f"rendering {arrangements} tables x 15 views (RGB, depth, ground truth) ...")
    render_dataset(out / "captures", arrangements, 15, seed=0, show_progress=False, geometry="compact")
    say("detecting instruments in every view ...")
    rows = detect_dataset(out / "captures", out / "detector", show_progress=False)
    ms = sorted(r["median_ms_per_view"] for r in rows if "median_ms_per_view" in r)
    if ms:
        say(f"  median {ms[len(ms) // 2]:.0f} ms per 640x480 view")
    say("mapping and evaluating (Table 1) ...")
    results, doc = evaluate_dataset(out / "captures", out=out / "evaluation", plots=True)
    table = format_table(results, doc)
    write_text(out / "table1.txt", table + "\n")
    say(table)
    return doc
