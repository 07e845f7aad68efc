"""The pixels part of ``surgvision demo``: rendered singles → classical detector → rendered captures
→ ``table detect`` → mapping and Table 1, with no data at all (procedural instruments and cloth)."""

from __future__ import annotations

from pathlib import Path


def pixels_demo(out, arrangements: int = 3, say=print) -> dict:
    """Run the chain into ``out``; returns the Table-1 document of the rendered captures."""
    from surgvision.io.atomic import write_text
    from surgvision.sim.rendered_capture import render_dataset, write_rendered_singles
    from surgvision.table import perview
    from surgvision.table.detect_capture import detect_dataset
    from surgvision.table.jobs import evaluate_dataset, format_table

    out = Path(out)
    say("rendering single-instrument photos of the 18 procedural instruments ...")
    singles = write_rendered_singles(out / "singles", views=6, backgrounds=4, seed=0)
    say("training the classical per-view detector on them ...")
    det = perview.train(singles, out=out / "detector", progress=False)
    say(f"  {det.stats['views']} photos, {det.stats['seconds']} s")
    say(f"rendering {arrangements} tables x 15 views (RGB, depth, ground truth) ...")
    render_dataset(out / "captures", arrangements, 15, seed=0, show_progress=False)
    say("detecting instruments in every view ...")
    rows = detect_dataset(out / "captures", out / "detector", progress=False)
    ms = sorted(r["median_ms_per_view"] for r in rows if "median_ms_per_view" in r)
    if ms:
        say(f"  median {ms[len(ms) // 2]:.0f} ms per 640x480 view")
    say("mapping and evaluating (Table 1) ...")
    results, doc = evaluate_dataset(out / "captures", out=out / "evaluation", plots=True)
    table = format_table(results, doc)
    write_text(out / "table1.txt", table + "\n")
    say(table)
    return doc
