"""``surgvision demo``: both halves on data made by our own code (:mod:`surgvision.demos`)."""

from __future__ import annotations

from surgvision.cli._common import positive_int


def cmd_demo(args) -> int:
    from surgvision.demos import run_demo

    run_demo(args.out, args.part, args.arrangements, say=lambda m: print(m, flush=True))
    return 0


def register(sub) -> None:
    """Add ``demo`` to the top-level subparsers ``sub``."""
    d = sub.add_parser("demo", help="offline: simulated tool video -> learn -> detect -> metrics; simulated "
                                    "scrub-nurse table -> map -> evaluate -> plots")
    d.add_argument("--out", default="surgvision-demo", help="output folder (default ./surgvision-demo)")
    d.add_argument("--arrangements", type=positive_int, default=10, help="simulated arrangements (default 10)")
    d.add_argument("--part", choices=["all", "video", "pixels", "table"], default="all",
                   help="which part to run (default all): video, pixels (rendered table views -> detector -> map) "
                        "or table (simulated predictions -> map)")
    d.set_defaults(func=cmd_demo)
