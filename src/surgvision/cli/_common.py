"""Argument types and helpers shared by the verb groups of the ``surgvision`` command."""

from __future__ import annotations

import argparse
import json
import re

from surgvision.errors import InputError


def floats(text: str) -> list[float]:
    """An argparse type: comma-separated numbers."""
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def unit(text: str) -> float:
    """An argparse type: a number in [0, 1)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not 0.0 <= v < 1.0:
        raise argparse.ArgumentTypeError(f"expected a value in [0, 1), got {v}")
    return v


def int_at_least(low: int):
    """An argparse type: an integer >= ``low``."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if v < low:
            raise argparse.ArgumentTypeError(f"expected an integer >= {low}, got {v}")
        return v

    return parse


positive_int = int_at_least(1)
nonneg_int = int_at_least(0)


def json_arg(value: str | None, what: str):
    """``(object, source)`` of an argument that is a JSON file path or inline JSON (``{`` or ``[``)."""
    from surgvision.io.jsonfile import read_json

    if value is None:
        return None, None
    if value.lstrip().startswith(("{", "[")):
        try:
            return json.loads(value), f"--{what}"
        except json.JSONDecodeError as e:
            raise InputError(f"invalid inline JSON: {e.msg}", field=f"--{what}") from None
    return read_json(value, what), value


def with_flags(err: InputError, flags: dict) -> InputError:
    """The library names fields, not command-line flags: name the flags that set the fields instead.

    ``flags`` maps a field name (``intrinsics``) to its flag (``--intrinsics``); an error whose
    field names none of them is returned as it is. Callers pass only errors about settings the
    command line gave, not errors about a field inside a file.
    """
    parts = [f for f in re.split(r",\s*", err.field or "") if f]
    if not any(f in flags for f in parts):
        return err
    return InputError(err.reason, err.source, ", ".join(dict.fromkeys(flags.get(f, f) for f in parts)))


def executor(args):
    """The batch executor the ``--workers`` / ``--scheduler`` arguments ask for."""
    from surgvision.batch import get_executor

    return get_executor(getattr(args, "workers", None), getattr(args, "scheduler", None))


def add_batch_args(p) -> None:
    """``--workers`` and ``--scheduler`` of the batch verbs."""
    p.add_argument("--workers", type=positive_int, help="run the tasks on a local Dask cluster of N worker processes")
    p.add_argument("--scheduler", help="run the tasks on an existing Dask cluster (tcp://HOST:PORT)")
