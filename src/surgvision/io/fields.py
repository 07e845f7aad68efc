"""Typed checks of fields read from files: one place for "a finite number in range", "an integer, not
a boolean", "a string", "a path inside its folder" and "no misspelt keys".

Every check returns the converted value or raises :class:`~surgvision.errors.InputError` naming the
file and the field, so that each reader states its format's rules in a few lines. JSON gives
booleans as a kind of integer in Python and accepts ``"350"`` where a number is meant; these checks
refuse both rather than coerce them.

Unknown keys are warned about with the nearest known key; when the environment variable
``SURGVISION_STRICT`` is ``1`` (the command line's ``--strict``) they are refused instead.
"""

from __future__ import annotations

import difflib
import math
import os
from pathlib import Path

import numpy as np

from surgvision.errors import InputError
from surgvision.log import logger

#: the environment variable that turns unknown keys into errors (``surgvision --strict``)
STRICT_ENV = "SURGVISION_STRICT"


def strict() -> bool:
    """Whether unknown keys are refused (``SURGVISION_STRICT=1``) rather than warned about.

    Returns
    -------
    bool
    """
    return os.environ.get(STRICT_ENV, "") == "1"


def _join(field, key) -> str:
    return str(key) if not field else f"{field}.{key}"


def _range_text(lo, hi, lo_open, hi_open) -> str:
    left = "(" if lo_open else "["
    right = ")" if hi_open else "]"
    return f"{left}{'-inf' if lo is None else f'{lo:g}'}, {'inf' if hi is None else f'{hi:g}'}{right}"


def is_number(v) -> bool:
    """Whether ``v`` is an int or float and not a boolean (NaN and infinities included).

    Parameters
    ----------
    v : object

    Returns
    -------
    bool

    Examples
    --------
    >>> is_number(2.5), is_number(True), is_number("3")
    (True, False, False)
    """
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def is_id(v, known) -> bool:
    """Whether ``v`` is an integer id (not a boolean) among ``known`` (safe for lists and objects,
    which ``v in known`` would refuse with a TypeError).

    Parameters
    ----------
    v : object
    known : collection of int

    Returns
    -------
    bool

    Examples
    --------
    >>> is_id(3, {1, 3}), is_id(True, {1}), is_id([1], {1})
    (True, False, False)
    """
    return isinstance(v, int) and not isinstance(v, bool) and v in known


def number(v, source, field, lo=None, hi=None, *, lo_open: bool = False, hi_open: bool = False) -> float:
    """A finite number (not a boolean, not a string) within ``[lo, hi]``.

    Parameters
    ----------
    v : object
        The value read.
    source : str or Path or None
        The file, named in errors.
    field : str
        The field, named in errors.
    lo, hi : float, optional
        Bounds; None leaves that side open to infinity.
    lo_open, hi_open : bool
        Exclude the bound itself.

    Returns
    -------
    float

    Raises
    ------
    InputError
        Not a number, not finite, or out of range.

    Examples
    --------
    >>> number(3, "f.json", "x", 0, 10)
    3.0
    >>> number("3", "f.json", "x")
    Traceback (most recent call last):
    ...
    surgvision.errors.InputError: f.json: x: expected a number, got '3'
    """
    if not is_number(v):
        raise InputError(f"expected a number, got {v!r}", source, field)
    try:
        f = float(v)
    except OverflowError:  # an integer beyond float range
        raise InputError(f"number out of range, got {v!r}", source, field) from None
    if not math.isfinite(f):
        raise InputError(f"expected a finite number, got {v!r}", source, field)
    if ((lo is not None and (f < lo or (lo_open and f == lo)))
            or (hi is not None and (f > hi or (hi_open and f == hi)))):
        raise InputError(f"must be in {_range_text(lo, hi, lo_open, hi_open)}, got {f:g}", source, field)
    return f


def integer(v, source, field, lo=None, hi=None, *, integral_float: bool = False) -> int:
    """An integer (not a boolean) within ``[lo, hi]``.

    Parameters
    ----------
    v : object
        The value read.
    source : str or Path or None
        The file, named in errors.
    field : str
        The field, named in errors.
    lo, hi : int, optional
        Inclusive bounds.
    integral_float : bool
        Also accept a float with an integer value (``640.0``); ``7.9`` is refused either way.

    Returns
    -------
    int

    Raises
    ------
    InputError
        Not an integer, or out of range.

    Examples
    --------
    >>> integer(640.0, None, "width", 1, integral_float=True)
    640
    >>> integer(True, None, "cols")
    Traceback (most recent call last):
    ...
    surgvision.errors.InputError: cols: expected an integer, got True
    """
    ok = isinstance(v, int) and not isinstance(v, bool)
    if not ok and integral_float and isinstance(v, float) and math.isfinite(v) and v == int(v):
        v, ok = int(v), True
    if not ok:
        raise InputError(f"expected an integer, got {v!r}", source, field)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise InputError(f"must be an integer in {_range_text(lo, hi, False, False)}, got {v}", source, field)
    return int(v)


def string(v, source, field, choices=None, empty: bool = False) -> str:
    """A string, non-empty unless ``empty``, and one of ``choices`` when given.

    Parameters
    ----------
    v : object
        The value read.
    source : str or Path or None
        The file, named in errors.
    field : str
        The field, named in errors.
    choices : sequence of str, optional
        The accepted values.
    empty : bool
        Accept ``""``.

    Returns
    -------
    str

    Raises
    ------
    InputError
        Not a string, empty, or not one of ``choices``.
    """
    if not isinstance(v, str):
        raise InputError(f"expected a string, got {v!r}", source, field)
    if not v and not empty:
        raise InputError("expected a non-empty string", source, field)
    if choices is not None and v not in choices:
        raise InputError(f"must be one of {', '.join(map(str, choices))}, got {v!r}", source, field)
    return v


def boolean(v, source, field) -> bool:
    """``true`` or ``false``, nothing else (not 0 or 1).

    Parameters
    ----------
    v : object
        The value read.
    source : str or Path or None
        The file, named in errors.
    field : str
        The field, named in errors.

    Returns
    -------
    bool

    Raises
    ------
    InputError
        Not a boolean.
    """
    if not isinstance(v, bool):
        raise InputError(f"expected true or false, got {v!r}", source, field)
    return v


def mapping(v, source, field, what: str = "an object") -> dict:
    """A JSON object.

    Parameters
    ----------
    v : object
        The value read.
    source : str or Path or None
        The file, named in errors.
    field : str or None
        The field, named in errors (None: the whole file).
    what : str
        What was expected, for the message (e.g. ``"an object {normal, offset}"``).

    Returns
    -------
    dict

    Raises
    ------
    InputError
        Not an object.
    """
    if not isinstance(v, dict):
        raise InputError(f"expected {what}, got {type(v).__name__}", source, field)
    return v


def numbers(v, n, source, field, lo=None, hi=None) -> list:
    """A list of exactly ``n`` finite numbers, each within ``[lo, hi]``.

    Parameters
    ----------
    v : object
        The value read.
    n : int
        How many.
    source : str or Path or None
        The file, named in errors.
    field : str
        The field, named in errors; an element is named ``field[k]``.
    lo, hi : float, optional
        Bounds of every element.

    Returns
    -------
    list of float

    Raises
    ------
    InputError
        Not a list of ``n`` values, or an element fails :func:`number`.
    """
    if not isinstance(v, list) or len(v) != n:
        raise InputError(f"expected a list of {n} numbers, got {v!r}"[:200], source, field)
    return [number(x, source, f"{field}[{k}]", lo, hi) for k, x in enumerate(v)]


def check_keys(d: dict, known, source, field=None) -> None:
    """Warn about keys of ``d`` that are not in ``known``, naming the nearest known key; refuse them
    under :func:`strict`.

    A misspelt optional key (``dpeth``, ``table_plnae``) would otherwise be ignored in silence and
    the file read as if the field were absent.

    Parameters
    ----------
    d : dict
        The object read.
    known : collection of str
        Its documented keys.
    source : str or Path or None
        The file, named in the warning or error.
    field : str, optional
        Where ``d`` is in the file (None: the top level).

    Raises
    ------
    InputError
        Under :func:`strict`, for the first unknown key.
    """
    for key in d:
        if key in known:
            continue
        near = difflib.get_close_matches(str(key), list(known), n=1, cutoff=0.6)
        hint = f" (did you mean {near[0]!r}?)" if near else f" (known: {', '.join(sorted(known))})"
        if strict():
            raise InputError(f"unknown key{hint}", source, _join(field, key))
        where = f"{source}: " if source is not None else ""
        logger.warning("%s%s: unknown key, ignored%s", where, _join(field, key), hint)


def path_inside(root: Path, value, source, field) -> Path:
    """A relative path string, resolved against ``root`` and confined to it.

    Symbolic links are resolved before the check, so a link inside ``root`` that points inside it
    is accepted and one that leads out is refused, as are absolute paths and ``..`` that climbs out.
    A file from a robot or a colleague must not make surgvision read elsewhere on the machine.

    Parameters
    ----------
    root : Path
        The folder the path is relative to.
    value : object
        The value read.
    source : str or Path or None
        The file, named in errors.
    field : str
        The field, named in errors.

    Returns
    -------
    Path
        ``root / value`` (not resolved, so messages show the path as written).

    Raises
    ------
    InputError
        Not a non-empty string, an absolute path, or a path that leads outside ``root``.
    """
    if not isinstance(value, str) or not value:
        raise InputError(f"expected a relative path, got {value!r}", source, field)
    if "\x00" in value:
        raise InputError("path holds a NUL character", source, field)
    if Path(value).is_absolute():
        raise InputError(f"expected a path relative to the capture folder, got the absolute {value!r}",
                         source, field)
    p = Path(root) / value
    base = Path(root).resolve()
    try:
        inside = p.resolve().is_relative_to(base)
    except (OSError, RuntimeError):  # a symlink loop
        inside = False
    if not inside:
        raise InputError(f"path {value!r} leads outside the folder {str(root)!r}", source, field)
    return p


def array(v, shape: tuple, source, field, lo=None, hi=None):
    """A nested list (as JSON gives it) or an array of finite numbers of the given shape.

    Unlike ``np.asarray(v, dtype=float)``, which turns ``"350"`` into 350.0 and ``true`` into 1.0,
    every element must be a number.

    Parameters
    ----------
    v : object
        Nested lists of numbers, or a numeric ndarray (e.g. from an ``.npy``).
    shape : tuple of int
        The expected shape.
    source : str or Path or None
        The file, named in errors.
    field : str
        The field, named in errors.
    lo, hi : float, optional
        Bounds of every element.

    Returns
    -------
    float64 ndarray

    Raises
    ------
    InputError
        Another shape, an element that is not a finite number, or one out of range.
    """
    if isinstance(v, np.ndarray):
        if v.dtype.kind not in "iuf":
            raise InputError(f"expected numbers, got an array of dtype {v.dtype}", source, field)
        a = v.astype(float)
    else:
        def walk(x, depth):
            if depth == len(shape):
                if not is_number(x):
                    raise InputError(f"expected numbers, found {x!r}", source, field)
                return
            if not isinstance(x, list) or len(x) != shape[depth]:
                raise InputError(f"expected a {' x '.join(map(str, shape))} array of numbers", source, field)
            for y in x:
                walk(y, depth + 1)

        walk(v, 0)
        try:
            a = np.asarray(v, dtype=float)
        except OverflowError:
            raise InputError("a number is out of range", source, field) from None
    if a.shape != tuple(shape):
        raise InputError(f"expected shape {tuple(shape)}, got {a.shape}", source, field)
    if not np.all(np.isfinite(a)):
        raise InputError("expected finite numbers (no NaN or infinity)", source, field)
    if (lo is not None and (a < lo).any()) or (hi is not None and (a > hi).any()):
        raise InputError(f"every value must be in {_range_text(lo, hi, False, False)}", source, field)
    return a


def document(d, keys, source, what: str) -> dict:
    """A file's top level: an object whose ``keys`` are lists (``images``, ``annotations``).

    Parameters
    ----------
    d : object
        The parsed file.
    keys : sequence of str
        The keys that must hold lists.
    source : str or Path
        The file, named in errors.
    what : str
        What the file is (e.g. ``"COCO keypoints"``), for the message.

    Returns
    -------
    dict

    Raises
    ------
    InputError
        ``d`` is not an object (no field named), or a key is missing or not a list (that key named).
    """
    if not isinstance(d, dict):
        raise InputError(f"expected a {what} object with {', '.join(keys)}", source=source)
    for key in keys:
        if not isinstance(d.get(key), list):
            raise InputError("missing or not a list", source, key)
    return d
