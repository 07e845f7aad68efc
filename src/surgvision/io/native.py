"""What native libraries print: libpng, OpenCV and ffmpeg write warnings straight to file
descriptor 2, before and beside surgvision's own one-line error. Readers run those calls inside
:func:`native_stderr`, which captures the text so it can go into the error message (or the debug
log) instead of the user's terminal.
"""

from __future__ import annotations

import os
import sys
import tempfile
from contextlib import contextmanager
from typing import Iterator

from surgvision.log import logger


class Captured:
    """The text a native library wrote while :func:`native_stderr` was active.

    Attributes
    ----------
    text : str
        Stripped, undecodable bytes replaced; empty until the block has ended.
    """

    text: str = ""

    def first_line(self) -> str:
        """The first non-empty line of :attr:`text` (native messages tend to repeat), or ``""``."""
        return next((ln.strip() for ln in self.text.splitlines() if ln.strip()), "")


@contextmanager
def native_stderr() -> Iterator[Captured]:
    """Redirect file descriptor 2 to a temporary file while the block runs; yield what was written.

    Python's own ``sys.stderr`` is flushed first, so nothing of ours is captured by mistake. The
    captured text is also logged at debug level (``-vv``), so it is never lost. Where the process
    has no descriptor 2 nothing is redirected.

    Yields
    ------
    Captured
        Its ``text`` is set when the block ends.

    Examples
    --------
    >>> with native_stderr() as c:
    ...     _ = os.write(2, b"libpng warning: iCCP: known incorrect sRGB profile\\n")
    >>> c.first_line()
    'libpng warning: iCCP: known incorrect sRGB profile'
    """
    out = Captured()
    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError, AttributeError):
        yield out
        return
    with tempfile.TemporaryFile() as tmp:
        os.dup2(tmp.fileno(), 2)
        try:
            yield out
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            out.text = tmp.read().decode("utf-8", errors="replace").strip()
            if out.text:
                logger.debug("native library output: %s", out.text)
