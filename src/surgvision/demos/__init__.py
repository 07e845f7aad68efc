"""``surgvision demo``: both halves of the library on data made by our own code, offline.

Parts: ``video`` (synthetic tool video → learn → detect → the RPMM metrics), ``pixels`` (rendered
table views → classical detector → map → Table 1) and ``table`` (simulated per-view predictions →
map → Table 1, Fig. 5 and Fig. 6 of the MVVS paper).
"""

from __future__ import annotations

from pathlib import Path

from surgvision.demos.figure import demo_figure
from surgvision.demos.pixels import pixels_demo
from surgvision.demos.table import table_demo
from surgvision.demos.video import video_demo

#: name, title, what it writes
PARTS = (("video", "tool pose in video", "recall.png, metrics.json, overlays/, model.run/"),
         ("pixels", "scrub-nurse table from pixels (rendered views, classical detector)",
          "table1.txt, evaluation/, captures/arr_NN/rgb/"),
         ("table", "scrub-nurse table mapping", "table1.txt, evaluation/, map_arr_00/, sweep.png"))


def run_demo(out, part: str = "all", arrangements: int = 10, say=print) -> None:
    """Run one part of the demo, or all of them, into ``out``; all of them also write ``out/demo.png``
    (:func:`~surgvision.demos.figure.demo_figure`).

    Parameters
    ----------
    out : str or Path
        The demo folder; the video and pixels parts write into ``out/video`` and ``out/pixels``,
        the table part into ``out`` itself.
    part : {"all", "video", "pixels", "table"}
    arrangements : int
        Simulated arrangements of the table part.
    say : callable
        Where progress lines go.
    """
    out = Path(out)
    for name, title, files in PARTS:
        if part not in ("all", name):
            continue
        say(f"== {title} ==")
        if name == "video":
            video_demo(out / name, say=say)
        elif name == "pixels":
            pixels_demo(out / name, say=say)
        else:
            table_demo(out, arrangements, say=say)
            say(f"done: see {out}/ ({files})")
            continue
        say(f"{name} part done: see {out / name}/ ({files})")
    if part == "all":
        say(f"wrote {demo_figure(out)} (the README's figure: the first table's map, a tool detected in the video)")


__all__ = ["PARTS", "demo_figure", "pixels_demo", "run_demo", "table_demo", "video_demo"]
