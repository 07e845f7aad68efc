"""The exception family of surgvision.

Every error that bad input can cause is a :class:`SurgvisionError`; its message names the file and
the field, so that the command line can print it on one line and exit 2 without a traceback.
"""

from __future__ import annotations

from pathlib import Path


class SurgvisionError(Exception):
    """Base class of every error surgvision raises on purpose."""


class InputError(SurgvisionError, ValueError):
    """Bad input: a file, a field in it, or an argument.

    Parameters
    ----------
    message : str
        What is wrong, and where possible what to do.
    source : str or Path, optional
        The file (or argument) the bad value came from.
    field : str, optional
        The field inside ``source``, e.g. ``views[3].pose``.
    """

    def __init__(self, message: str, source: str | Path | None = None, field: str | None = None):
        self.source = None if source is None else str(source)
        self.field = field
        self.reason = message
        where = ""
        if self.source is not None and field is not None:
            where = f"{self.source}: {field}: "
        elif self.source is not None:
            where = f"{self.source}: "
        elif field is not None:
            where = f"{field}: "
        super().__init__(where + message)


class GeometryError(InputError):
    """A transform, pose or plane that is not what it claims to be (e.g. not a rotation)."""


class CalibrationError(SurgvisionError):
    """Hand-eye or camera calibration could not be computed from the data given."""
