"""The ``surgvision`` command: ``TASK MODE`` verbs (``surgvision table map``, ``surgvision pose train``).

One module per verb group (:mod:`.table`, :mod:`.pose`, :mod:`.bench`, :mod:`.demo`, :mod:`.serve`), each with its
parser and thin commands; the work is in the library. Errors from bad input print one line
(``surgvision: error: <file>: <field>: <what>``) and exit 2; the verbs import the library only
when they run, so that ``surgvision --help`` is instant.
"""

from __future__ import annotations

import argparse
import os
import sys

from surgvision import __version__
from surgvision.cli import bench, demo, pose, serve, table
from surgvision.cli._common import with_flags
from surgvision.errors import InputError, SurgvisionError
from surgvision.log import setup_logging

STRICT_ENV = "SURGVISION_STRICT"  # surgvision.io.fields.STRICT_ENV (not imported: --help stays fast)

# fields of library errors about arguments (no file) -> the flags that set them
FLAGS = {"workers": "--workers", "scheduler": "--scheduler", "instruments": "--instruments",
         "per_image": "--per-image", "profile": "--profile", "images": "--images", "poses": "--poses",
         "metrics": "--metrics", "negatives": "--negatives", "port": "--port", "sync": "--sync", "rate": "--rate"}


def build_parser() -> argparse.ArgumentParser:
    """The parser of every verb."""
    p = argparse.ArgumentParser(prog="surgvision", description="Surgical instrument detection and pose.")
    p.add_argument("--version", action="version", version=f"surgvision {__version__}")
    p.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    p.add_argument("--strict", action="store_true",
                   help="refuse unknown (e.g. misspelt) keys in input files instead of warning about them")
    sub = p.add_subparsers(dest="task", metavar="TASK")
    demo.register(sub)
    table.register(sub)
    pose.register(sub)
    bench.register(sub)
    serve.register(sub)
    return p


def main(argv=None) -> int:
    """Run the command line ``argv`` (default ``sys.argv[1:]``); returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    setup_logging(args.verbose)
    if not hasattr(args, "func"):
        sub = {"table": "table", "bench": "bench", "pose": "pose"}.get(getattr(args, "task", None))
        try:  # the help of what was given, then the status of a usage error: no verb ran
            parser.parse_args(([sub] if sub else []) + ["--help"])
        except SystemExit:
            pass
        return 2
    # native libraries (OpenCV, libpng, ffmpeg) print warnings of their own: ours are the one line
    os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
    saved_strict = os.environ.get(STRICT_ENV)
    if args.strict:  # an environment variable, so that Dask workers started by the verb see it too
        os.environ[STRICT_ENV] = "1"
    try:
        return args.func(args)
    except SurgvisionError as e:
        if isinstance(e, InputError) and e.source is None:
            e = with_flags(e, FLAGS)
        print(f"surgvision: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("surgvision: interrupted; finished outputs are kept, run again to resume", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into `head` and the like: stop quietly, as Unix tools do
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except OSError as e:  # the file system said no (full disk, permissions): one line, not a traceback
        where = f"{e.filename}: " if e.filename else ""
        print(f"surgvision: error: {where}{e.strerror or e}", file=sys.stderr)
        return 2
    finally:
        if args.strict:
            if saved_strict is None:
                os.environ.pop(STRICT_ENV, None)
            else:
                os.environ[STRICT_ENV] = saved_strict

if __name__ == "__main__":
    sys.exit(main())
