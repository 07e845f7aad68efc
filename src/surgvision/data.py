"""Where the real data lives: ``SURGVISION_DATA`` or ``../shared/data``.

Data from the shared folder is never copied into the repository; code and tests find it through
:func:`data_dir` alone.
"""

from __future__ import annotations

import os
from pathlib import Path

from surgvision.errors import InputError


def data_dir(required: bool = False) -> Path | None:
    """Return the folder of real data sets, or None when there is none.

    The folder is the value of the environment variable ``SURGVISION_DATA`` when it is set, else
    ``../shared/data`` relative to the current directory, else ``shared/data`` beside the checkout
    that holds this package (``<repo>/../shared/data``).

    Parameters
    ----------
    required : bool
        Raise :class:`InputError` instead of returning None when no folder exists.
    """
    env = os.environ.get("SURGVISION_DATA")
    if env:
        path = Path(env)
        if path.is_dir():
            return path
        if required:
            raise InputError("folder does not exist", source=env, field="SURGVISION_DATA")
        return None
    candidates = [Path.cwd() / ".." / "shared" / "data",
                  Path(__file__).resolve().parents[3] / "shared" / "data"]
    for cand in candidates:
        if cand.is_dir():
            return cand.resolve()
    if required:
        raise InputError("no data folder: set SURGVISION_DATA or place it at ../shared/data")
    return None


def dataset(name: str, required: bool = False) -> Path | None:
    """Return ``data_dir() / name`` if it exists (e.g. ``"rsn-mvvs-A0"``)."""
    root = data_dir(required=required)
    if root is None:
        return None
    path = root / name
    if path.is_dir():
        return path
    if required:
        raise InputError("data set not found", source=path)
    return None
