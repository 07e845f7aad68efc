"""Atomic file writes: a temporary file in the same folder, fsync, then rename.

A reader never sees a half-written file and an interrupted job leaves the previous version intact.
"""

from __future__ import annotations

import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

from surgvision.errors import InputError


@contextmanager
def atomic_path(path: str | Path, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` if the block succeeds.

    The temporary file is created in ``path``'s folder (so the final :func:`os.replace` is a rename
    on one file system), fsynced, then renamed; if the block raises it is removed and ``path`` keeps
    its previous contents.

    Parameters
    ----------
    path : str or Path
        The file to write; missing parent folders are created.
    suffix : str, optional
        Suffix of the temporary file. Defaults to the target's suffix so that libraries that choose a
        format by the file name (matplotlib, OpenCV) still do so.

    Yields
    ------
    Path
        The temporary file (already created, empty) to write to.

    Raises
    ------
    InputError
        ``path`` is a folder, or one of its parents is a file.
    """
    path = Path(path)
    if path.is_dir():
        raise InputError("is a folder; a file was expected here", source=path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise InputError("cannot write here: a parent is a file, not a folder", source=path) from None
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix or path.suffix or ".tmp",
                               dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        with open(tmp_path, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp_path, path)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (:func:`atomic_path`).

    Parameters
    ----------
    path : str or Path
        The file to write; missing parent folders are created.
    data : bytes
        The complete new contents.

    Raises
    ------
    InputError
        ``path`` is a folder, or one of its parents is a file.
    """
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically.

    Parameters
    ----------
    path : str or Path
        The file to write; missing parent folders are created.
    text : str
        The complete new contents, encoded as UTF-8.

    Raises
    ------
    InputError
        ``path`` is a folder, or one of its parents is a file.
    """
    write_bytes(path, text.encode("utf-8"))


def write_json(path: str | Path, obj: Any, indent: int | None = 1) -> None:
    """Write ``obj`` as JSON atomically; keys keep their order so outputs are byte-stable.

    Parameters
    ----------
    path : str or Path
        The file to write; missing parent folders are created.
    obj : object
        Anything :func:`json.dumps` serialises; NaN and infinities are refused (``allow_nan=False``)
        because they are not JSON.
    indent : int or None
        Indentation of nested levels; None writes one compact line. A newline ends the file.

    Raises
    ------
    InputError
        ``path`` is a folder, or one of its parents is a file.
    ValueError
        ``obj`` contains NaN or an infinity.
    TypeError
        ``obj`` contains a value JSON cannot represent (e.g. a numpy array).
    """
    write_text(path, json.dumps(obj, indent=indent, allow_nan=False) + "\n")
