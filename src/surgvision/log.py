"""Logging and progress bars.

Warnings go to the ``surgvision`` logger, never to print. Progress bars (tqdm) write to stderr and
switch themselves off when stderr is not a terminal, unless asked for.
"""

from __future__ import annotations

import logging
import sys
from typing import Iterable, TypeVar

T = TypeVar("T")

logger = logging.getLogger("surgvision")


def setup_logging(verbosity: int = 0) -> None:
    """Send the ``surgvision`` logger to stderr: 0 warnings, 1 info, 2 debug."""
    level = {0: logging.WARNING, 1: logging.INFO}.get(verbosity, logging.DEBUG)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(levelname)s: %(message)s"))
    logger.handlers[:] = [handler]
    logger.setLevel(level)
    logger.propagate = False


def progress(items: Iterable[T], desc: str, total: int | None = None,
             enabled: bool | None = None, unit: str = "it") -> Iterable[T]:
    """Wrap ``items`` in a tqdm progress bar on stderr (off when stderr is no terminal); it shows
    the rate in ``unit``s per second (``frame``: frames per second)."""
    disable = (not sys.stderr.isatty()) if enabled is None else (not enabled)
    from tqdm.auto import tqdm  # deferred: the command line imports this module first; --help needs no bar

    return tqdm(items, desc=desc, total=total, disable=disable, leave=False, file=sys.stderr, unit=unit)
