"""Atomic file writes: a temporary file in the same folder, fsync, then rename.

A reader never sees a half-written file and an interrupted job leaves the previous version intact.
The file gets the mode a plain ``open()`` would give it (``0666`` less the umask; a replaced file
keeps its own mode), not the ``0600`` of :func:`tempfile.mkstemp`: a colleague on the same
workstation can read a map.
"""

from __future__ import annotations

import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

from surgvision.errors import InputError


def _umask() -> int:
    """The process's umask, read without changing it where Linux tells it (``/proc/self/status``)."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)  # elsewhere: set and restore at once
    os.umask(mask)
    return mask


def ensure_dir(path: str | Path) -> Path:
    """Create the output folder ``path`` (and its parents) unless it exists.

    Parameters
    ----------
    path : str or Path
        The folder.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    InputError
        ``path`` or one of its parents is a file, or the folder cannot be created (permissions, a
        read-only file system, a name too long).
    """
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError):
        raise InputError("cannot create this folder: it, or one of its parents, is a file", source=path) from None
    except OSError as e:
        raise InputError(f"cannot create this folder: {e.strerror or e}", source=path) from None
    return path


@contextmanager
def atomic_path(path: str | Path, suffix: str | None = None, mode: int | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` if the block succeeds.

    The temporary file is created in ``path``'s folder (so the final :func:`os.replace` is a rename
    on one file system), fsynced, given the mode of a newly created file (``0666`` less the umask,
    or the mode of the file it replaces), then renamed; if the block raises it is removed and
    ``path`` keeps its previous contents.

    Parameters
    ----------
    path : str or Path
        The file to write; missing parent folders are created.
    suffix : str, optional
        Suffix of the temporary file. Defaults to the target's suffix so that libraries that choose a
        format by the file name (matplotlib, OpenCV) still do so.
    mode : int, optional
        The file's mode whatever the umask or the replaced file's mode (``0o600`` for a secret such
        as the service's token); by default that of a newly created file, as above.

    Yields
    ------
    Path
        The temporary file (already created, empty) to write to.

    Raises
    ------
    InputError
        ``path`` is a folder, one of its parents is a file, or the folder cannot be written to.
    """
    path = Path(path)
    if path.is_dir():
        raise InputError("is a folder; a file was expected here", source=path)
    ensure_dir(path.parent)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix or path.suffix or ".tmp",
                                   dir=path.parent)
    except OSError as e:
        raise InputError(f"cannot write here: {e.strerror or e}", source=path) from None
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        with open(tmp_path, "rb+") as fh:
            os.fsync(fh.fileno())
        if mode is None:
            try:
                mode = path.stat().st_mode & 0o7777
            except OSError:
                mode = 0o666 & ~_umask()
        os.chmod(tmp_path, mode)
        try:
            os.replace(tmp_path, path)
        except OSError as e:  # e.g. the target became a folder meanwhile
            raise InputError(f"cannot write here: {e.strerror or e}", source=path) from None
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def write_bytes(path: str | Path, data: bytes, mode: int | None = None) -> None:
    """Write ``data`` to ``path`` atomically (:func:`atomic_path`).

    Parameters
    ----------
    path : str or Path
        The file to write; missing parent folders are created.
    data : bytes
        The complete new contents.
    mode : int, optional
        The file's mode (:func:`atomic_path`); default: the umask's, or the replaced file's.

    Raises
    ------
    InputError
        ``path`` is a folder, one of its parents is a file, or the folder cannot be written to.
    """
    with atomic_path(path, mode=mode) as tmp:
        tmp.write_bytes(data)


def write_text(path: str | Path, text: str, mode: int | None = None) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically.

    Parameters
    ----------
    path : str or Path
        The file to write; missing parent folders are created.
    text : str
        The complete new contents, encoded as UTF-8.
    mode : int, optional
        The file's mode (:func:`atomic_path`); default: the umask's, or the replaced file's.

    Raises
    ------
    InputError
        ``path`` is a folder, or one of its parents is a file.
    """
    write_bytes(path, text.encode("utf-8"), mode)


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
