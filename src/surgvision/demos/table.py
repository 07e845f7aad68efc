"""The table part of ``surgvision demo``: simulated captures (detector profile M1) → one mapping run
→ Table 1 with Fig. 5-style maps → the matching-threshold sweep of Fig. 6."""

from __future__ import annotations

from pathlib import Path

from surgvision.io.atomic import write_json, write_text
from surgvision.mapping.jobs import evaluate_dataset, format_table, map_job, sweep_dataset
from surgvision.mapping.plot import plot_sweep
from surgvision.sim.detector import get_profile
from surgvision.sim.table_capture import simulate_dataset

THRESHOLDS = [0.1, 0.3, 0.5, 0.7]


def table_demo(out, arrangements: int = 10, say=print) -> dict:
    """Simulate ``arrangements`` captures of 15 views into ``out``, map, evaluate and sweep them.

    Parameters
    ----------
    out : str or Path
        Output folder: ``captures/``, ``map_arr_00/``, ``evaluation/``, ``table1.txt``,
        ``sweep.json`` and ``sweep.png``.
    arrangements : int
        Simulated instrument arrangements (the paper has 20).
    say : callable
        Where progress lines go.

    Returns
    -------
    dict
        The Table-1 document of :func:`~surgvision.mapping.jobs.evaluate_dataset`.
    """
    out = Path(out)
    data = out / "captures"
    say(f"simulating {arrangements} arrangements x 15 views (detector profile M1, seed 0) ...")
    simulate_dataset(data, arrangements, 15, get_profile("M1"), 0)
    say("mapping the first capture ...")
    s = map_job(data / "arr_00", out / "map_arr_00")
    say(f"  {s['instruments']} instruments mapped; wrote {out / 'map_arr_00' / 'location_map.geojson'} and .png")
    say("evaluating every capture (Table 1) ...")
    results, doc = evaluate_dataset(data, out=out / "evaluation", plots=True)
    table = format_table(results, doc)
    write_text(out / "table1.txt", table + "\n")
    say(table)
    say("sweeping the matching threshold (Fig. 6) ...")
    sw = sweep_dataset(data, THRESHOLDS)
    raw = sw.pop("_raw")
    write_json(out / "sweep.json", sw)
    plot_sweep(out / "sweep.png", THRESHOLDS, raw, title="Correct instruments vs views (Fig. 6, M1)")
    return doc
