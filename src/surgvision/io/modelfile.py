"""Model files: arrays in ``.npz`` (never pickles) beside versioned JSON metadata."""

from __future__ import annotations

import io
import zipfile
import zlib
from pathlib import Path

import numpy as np

from surgvision.errors import InputError
from surgvision.io.jsonfile import read_json

#: the suffixes of model files, dropped from a model path given with one of them
MODEL_SUFFIXES = (".json", ".npz", ".pt")


def model_paths(path, *suffixes: str) -> list:
    """The files of a model path given as ``NAME`` or ``NAME`` + one of :data:`MODEL_SUFFIXES`.

    Only those suffixes are dropped, so a model named ``m.v2`` is ``m.v2.json`` + ``m.v2.npz``
    (``Path.with_suffix("")`` would make it ``m.*``).

    Parameters
    ----------
    path : str or Path
        The model path.
    *suffixes : str
        The suffixes wanted, e.g. ``".npz", ".json"``; none gives the bare name.

    Returns
    -------
    list of Path
        ``NAME + suffix`` for each suffix, or ``[NAME]``.

    Examples
    --------
    >>> [p.name for p in model_paths("runs/m.v2", ".npz", ".json")]
    ['m.v2.npz', 'm.v2.json']
    >>> [p.name for p in model_paths("m.json")]
    ['m']
    """
    p = Path(path)
    base = p.with_suffix("") if p.suffix in MODEL_SUFFIXES else p
    return [base.with_name(base.name + s) for s in suffixes] if suffixes else [base]


def write_npz(path, arrays: dict) -> None:
    """``np.savez_compressed`` with fixed zip timestamps, so equal arrays give equal bytes (training
    is deterministic down to the file).

    Members are written in sorted name order, each as ``NAME.npy`` without pickles. The write itself
    is not atomic: callers pass the temporary path of :func:`~surgvision.io.atomic.atomic_path`.

    Parameters
    ----------
    path : str or Path or file-like
        The ``.npz`` to write; its folder must exist.
    arrays : dict of str to array_like
        Member name (without ``.npy``) to array; object arrays are refused.

    Raises
    ------
    ValueError
        An array has dtype object (it would need pickling).
    """
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name in sorted(arrays):
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.ascontiguousarray(arrays[name]), allow_pickle=False)
            info = zipfile.ZipInfo(name + ".npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            zf.writestr(info, buf.getvalue())


def read_npz(path, what: str = "model") -> dict:
    """All arrays of an ``.npz`` (no pickles); a missing, corrupt or truncated file raises
    :class:`InputError` naming it.

    Parameters
    ----------
    path : str or Path
        The ``.npz`` file.
    what : str
        What the arrays belong to (e.g. ``"model"``, ``"detector"``), named in error messages.

    Returns
    -------
    dict of str to ndarray
        Every member, loaded into memory (the file is closed on return).

    Raises
    ------
    InputError
        The file is missing, is not a zip file (a lone ``.npy`` included), is corrupt or truncated,
        holds a member that is not an ``.npy`` array, or holds pickled objects.
    """
    try:
        with open(path, "rb") as fh:  # our handle: closed even on error
            if not zipfile.is_zipfile(fh):  # e.g. a lone .npy, which np.load returns as an array
                raise InputError(f"corrupt or truncated {what} arrays: not an .npz (zip) file", source=path)
            fh.seek(0)
            with np.load(fh, allow_pickle=False) as z:
                out = {}
                for k in z.files:
                    a = z[k]
                    if not isinstance(a, np.ndarray):  # a member that is not an .npy array
                        raise InputError(f"corrupt {what} arrays: member {k!r} is not an array", source=path)
                    out[k] = a
                return out
    except FileNotFoundError:
        raise InputError(f"{what} arrays not found", source=path) from None
    except (ValueError, OSError, EOFError, zipfile.BadZipFile, zlib.error, KeyError) as e:
        raise InputError(f"corrupt or truncated {what} arrays: {e}", source=path) from None


def read_meta(path, fmt: str, version: int, what: str = "model") -> dict:
    """The metadata JSON of a model file, refused unless its ``format`` and ``version`` match.

    Parameters
    ----------
    path : str or Path
        The ``NAME.json`` beside the model's ``NAME.npz``.
    fmt : str
        The expected ``format``, e.g. ``surgvision.rpmm``.
    version : int
        The one ``version`` this surgvision reads.
    what : str
        What the file describes (e.g. ``"model"``, ``"detector"``), named in error messages.

    Returns
    -------
    dict
        The parsed metadata.

    Raises
    ------
    InputError
        The file is missing or corrupt, is not an object, or its ``format`` or ``version`` differ.
    """
    meta = read_json(path, f"{what} metadata")
    if not isinstance(meta, dict) or meta.get("format") != fmt:
        raise InputError(f"not a {fmt} {what} file", path, "format")
    if meta.get("version") != version:
        raise InputError(f"{what} version {meta.get('version')!r}; this surgvision reads version {version}",
                         path, "version")
    return meta


def read_class_names(meta: dict, source) -> list:
    """The ``class_names`` of a detector's metadata: a non-empty list of strings.

    Parameters
    ----------
    meta : dict
        Metadata from :func:`read_meta`.
    source : str or Path
        The metadata file, named in errors.

    Returns
    -------
    list of str
        Class names indexed by 0-based class id.

    Raises
    ------
    InputError
        ``class_names`` is missing, empty, or holds a non-string.
    """
    names = meta.get("class_names")
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise InputError("expected a non-empty list of names", source, "class_names")
    return names
