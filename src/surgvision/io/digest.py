"""Digests of input files, for resumable jobs: a finished part is reused only while its inputs are
the ones it was computed from.

A path alone does not say that: frames replaced under the same names would let a resumed job reuse
stale results. :func:`file_state` is a file's size, modification time and SHA-256 of its content.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from surgvision.errors import InputError

_BLOCK = 1 << 20


def content_hash(path: str | Path) -> str:
    """SHA-256 of a file's bytes, read in 1 MiB blocks.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    str
        64 hex digits.

    Raises
    ------
    InputError
        The file cannot be read.
    """
    h = hashlib.sha256()
    try:
        with open(path, "rb") as fh:
            for block in iter(lambda: fh.read(_BLOCK), b""):
                h.update(block)
    except OSError as e:
        raise InputError(f"cannot read: {e.strerror or e}", source=path) from None
    return h.hexdigest()


def file_state(path: str | Path, mtime: bool = True) -> str:
    """``size:mtime_ns:sha256`` of a file (``size:sha256`` without ``mtime``).

    Parameters
    ----------
    path : str or Path
    mtime : bool
        Include the modification time: a file rewritten with the same bytes then counts as
        changed. Leave it out for digests that travel with copied data (a copy gets new times).

    Returns
    -------
    str

    Raises
    ------
    InputError
        The file cannot be read.
    """
    try:
        st = Path(path).stat()
    except OSError as e:
        raise InputError(f"cannot read: {e.strerror or e}", source=path) from None
    parts = [str(st.st_size)] + ([str(st.st_mtime_ns)] if mtime else []) + [content_hash(path)]
    return ":".join(parts)


def files_digest(paths, mtime: bool = True) -> str:
    """SHA-256 over the names and :func:`file_state` of several files, in the order given.

    Parameters
    ----------
    paths : iterable of str or Path
    mtime : bool
        As :func:`file_state`.

    Returns
    -------
    str
        64 hex digits.

    Raises
    ------
    InputError
        A file cannot be read.
    """
    h = hashlib.sha256()
    for p in paths:
        h.update(f"{p}\t{file_state(p, mtime)}\n".encode())
    return h.hexdigest()
