"""``surgvision serve`` (the map service) and ``surgvision table stream`` (a capture replayed into it).

Parsing and calls only: the service is :mod:`surgvision.serve`, the client :mod:`surgvision.client`
(both need the ``serve`` extra, imported when a verb runs).
"""

from __future__ import annotations

import argparse

from surgvision.cli._common import nonneg_int
from surgvision.errors import InputError

LOOPBACK = ("127.0.0.1", "::1", "localhost")


def _port(text: str) -> int:
    v = nonneg_int(text)
    if v > 65535:
        raise argparse.ArgumentTypeError(f"expected a port 0..65535, got {v}")
    return v


def _nonneg_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not v >= 0 or v == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text}")
    return v


def _require_extra():
    try:
        import fastapi  # noqa: F401
        import httpx  # noqa: F401
        import uvicorn  # noqa: F401
    except ImportError as e:
        raise InputError(f"needs the serve extra ({e.name} is missing): pip install 'surgvision[serve]'",
                         field="serve") from None


def cmd_serve(args) -> int:
    _require_extra()
    from surgvision.log import logger
    from surgvision.serve.server import serve

    if args.host not in LOOPBACK:
        logger.warning("listening on %s: the map and the page can be read by anyone who reaches it "
                       "(writes still need the token)", args.host)
    if not 0 < args.max_body_mb <= 1024:
        raise InputError(f"expected 0 < MB <= 1024, got {args.max_body_mb}", field="--max-body-mb")
    serve(args.data, args.host, args.port, args.token_file, args.model, int(args.max_body_mb * 1024 * 1024), args.sync)
    return 0


def cmd_stream(args) -> int:
    _require_extra()
    from surgvision.client import Client, read_token, stream_capture

    token = read_token(args.token_file) if args.token_file else None
    with Client(args.server, token) as client:
        sid, acks = stream_capture(client, args.capture, args.rate, args.name, not args.no_depth, voting=args.voting)
    polys = sum(a["polygons"] for a in acks)
    print(f"streamed {len(acks)} views ({polys} polygons) of {args.capture} into {args.server.rstrip('/')}/?session={sid}")
    print(sid)
    return 0


def register(sub) -> None:
    """Add ``serve`` to the top-level subparsers ``sub``."""
    s = sub.add_parser("serve", help="the table map as an HTTP service: views, hand-over and return, live page")
    s.add_argument("--data", default="surgvision-serve",
                   help="folder of the SQLite log (and of the token file it creates); default surgvision-serve")
    s.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1: this machine only)")
    s.add_argument("--port", type=_port, default=8765, help="TCP port (default 8765; 0 picks a free one)")
    s.add_argument("--token-file", help="file holding the bearer token of write requests (default DATA/token, "
                                        "created with a random token on the first start)")
    s.add_argument("--model", help="per-view detector model ('table train') for views sent as images")
    s.add_argument("--max-body-mb", type=_nonneg_float, default=8.0, help="largest request body in MiB (default 8)")
    s.add_argument("--sync", choices=["full", "normal"], default="full",
                   help="full (default): fsync every commit, an acknowledged view survives a power cut; normal: it "
                        "survives a crash of the service, not of the machine (no fsync per view)")
    s.set_defaults(func=cmd_serve)


def register_stream(ts) -> None:
    """Add ``table stream`` to the ``table`` mode subparsers ``ts``."""
    s = ts.add_parser("stream", help="replay a capture's views into a new session of 'surgvision serve', as a "
                                     "robot would; prints the session id on its last line")
    s.add_argument("capture", help="capture folder (capture.json) with predictions")
    s.add_argument("--server", required=True, help="the service, e.g. http://127.0.0.1:8765")
    s.add_argument("--rate", type=_nonneg_float, default=2.0, help="views per second (default 2; 0 = as fast as it can)")
    s.add_argument("--token-file", help="file holding the bearer token (the server's DATA/token by default there)")
    s.add_argument("--name", help="session name shown on the page (default the capture's name)")
    s.add_argument("--no-depth", action="store_true", help="send no depth: every corner is lifted by the table plane")
    s.add_argument("--voting", choices=["paper", "soft"], default="paper",
                   help="the session's voting: the paper's class steps (default) or soft voting "
                        "('table map --voting soft')")
    s.set_defaults(func=cmd_stream)
