"""Reading JSON files with errors that name the file."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from surgvision.errors import InputError


def read_json(path: str | Path, what: str = "JSON") -> Any:
    """Parse a JSON file; a missing, truncated or corrupt file raises :class:`InputError`.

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
        The file is missing, unreadable, not UTF-8, or not valid JSON (line and column named).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{what} file not found", source=path) from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"cannot read {what}: {e}", source=path) from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(f"corrupt or truncated {what} (line {e.lineno}, column {e.colno}: {e.msg})",
                         source=path) from None
