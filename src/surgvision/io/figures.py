"""Figures as files: matplotlib on its non-interactive backend, written atomically.

matplotlib is slow to import and only the plotting verbs need it, so it is imported here, on first
use, and nowhere else; the Agg backend is selected once, by :func:`pyplot`, and never at import
time of a library module (that would change a user's notebook backend behind their back).
"""

from __future__ import annotations

import sys
from pathlib import Path

from surgvision.io.atomic import atomic_path


def pyplot():
    """``matplotlib.pyplot``, with the file-only Agg backend unless pyplot is already in use.

    Returns
    -------
    module
        ``matplotlib.pyplot``.
    """
    import matplotlib

    if "matplotlib.pyplot" not in sys.modules:
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: str | Path, dpi: int = 100, close: bool = True) -> Path:
    """Write ``fig`` as a PNG at ``path`` atomically (temp file + rename) and close it.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure to write.
    path : str or Path
        Its parent folders are created.
    dpi : int
        Resolution of the PNG in dots per inch.
    close : bool
        Close the figure afterwards (figures are otherwise kept alive by pyplot).

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    if close:
        pyplot().close(fig)
    return path
