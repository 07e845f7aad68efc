"""Reading JSON files with errors that name the file."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from surgvision.errors import InputError


class _NonFinite:
    """What ``NaN``, ``Infinity`` and ``-Infinity`` parse to: found afterwards, with its field."""

    def __init__(self, text: str):
        self.text = text


def _find_non_finite(obj, where: str = ""):
    """The field path and text of the first :class:`_NonFinite` in ``obj``, or None."""
    if isinstance(obj, _NonFinite):
        return where, obj.text
    items = obj.items() if isinstance(obj, dict) else enumerate(obj) if isinstance(obj, list) else ()
    for k, v in items:
        found = _find_non_finite(v, f"{where}.{k}" if isinstance(k, str) and where else
                                 (k if isinstance(k, str) else f"{where}[{k}]"))
        if found is not None:
            return found
    return None


def read_json(path: str | Path, what: str = "JSON") -> Any:
    """Parse a JSON file; a missing, truncated or corrupt file raises :class:`InputError`.

    ``NaN``, ``Infinity`` and ``-Infinity``, which Python's parser accepts but JSON does not (and
    :func:`~surgvision.io.atomic.write_json` refuses to write), are refused naming the field.

    Parameters
    ----------
    path : str or Path
        A UTF-8 JSON file.
    what : str
        What the file holds (e.g. ``"predictions"``), named in error messages.

    Returns
    -------
    object
        The parsed value (dict, list, str, number, bool or None).

    Raises
    ------
    InputError
        The file is missing, unreadable, not UTF-8, not valid JSON (line and column named), or holds
        ``NaN`` or an infinity (the field named).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{what} file not found", source=path) from None
    except IsADirectoryError:
        raise InputError(f"{what}: a folder, not a file", source=path) from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"cannot read {what}: {e}", source=path) from None
    seen = []

    def constant(name):
        seen.append(name)
        return _NonFinite(name)

    try:
        data = json.loads(text, parse_constant=constant)
    except json.JSONDecodeError as e:
        raise InputError(f"corrupt or truncated {what} (line {e.lineno}, column {e.colno}: {e.msg})",
                         source=path) from None
    except RecursionError:
        raise InputError(f"corrupt {what}: nested too deeply", source=path) from None
    if seen:
        fld, name = _find_non_finite(data) or ("", seen[0])
        raise InputError(f"{name} is not a JSON number (give a finite number)", path, fld or None)
    return data
