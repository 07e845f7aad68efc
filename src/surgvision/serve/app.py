"""The HTTP face of the map service (FastAPI): the contract a robot controller codes against.

``GET /healthz``; ``POST /sessions`` -> ``{"id": ...}``; ``GET /sessions``; ``GET /sessions/{id}``;
``POST /sessions/{id}/views``; ``GET /sessions/{id}/map`` (GeoJSON as ``table map`` writes it);
``POST /sessions/{id}/events``; ``GET /sessions/{id}/events``; ``GET /sessions/{id}/checklist``;
``GET /sessions/{id}/live`` (server-sent events: the map and checklist whenever they change); the
live page at ``/`` and the API description at ``/docs`` (both self-contained: the OR network is
offline) and ``/openapi.json``.

Write requests (every ``POST``) need ``Authorization: Bearer <token>``, compared in constant time,
and a body of at most ``max_body`` bytes; both are checked before the body is parsed. Every error is
a 4xx (or 500) with one line of JSON, ``{"error": "<field>: <what>"}``, and changes nothing.
"""

from __future__ import annotations

import asyncio
import hmac
import json
import re
from concurrent.futures import ThreadPoolExecutor
from importlib import resources

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response, StreamingResponse
from pydantic import ValidationError
from starlette.concurrency import run_in_threadpool
from starlette.exceptions import HTTPException

from surgvision import __version__
from surgvision.errors import InputError, SurgvisionError
from surgvision.log import logger
from surgvision.serve.schema import EventCreate, SessionCreate, ViewCreate
from surgvision.serve.service import MapService, NotFound
from surgvision.serve.session import Conflict, MapSession

MAX_BODY = 8 * 1024 * 1024
#: the page's assets, by URL
PAGES = {"/": ("index.html", "text/html; charset=utf-8"), "/docs": ("docs.html", "text/html; charset=utf-8"),
         "/static/app.js": ("app.js", "text/javascript; charset=utf-8"),
         "/static/docs.js": ("docs.js", "text/javascript; charset=utf-8"),
         "/static/app.css": ("app.css", "text/css; charset=utf-8")}
_PAGE_HEADERS = {"Content-Security-Policy": "default-src 'self'; img-src 'self' data:; style-src 'self'; "
                                            "script-src 'self'; connect-src 'self'; frame-ancestors 'none'",
                 "X-Content-Type-Options": "nosniff", "Referrer-Policy": "no-referrer", "Cache-Control": "no-store"}
_WRITE = {"POST", "PUT", "PATCH", "DELETE"}


def _error_body(message: str) -> bytes:
    return json.dumps({"error": " ".join(str(message).split())}).encode()


class WriteGuard:
    """ASGI middleware: bearer token and body size of write requests, before anything else runs.

    Parameters
    ----------
    app : ASGI app
    token : str
        The bearer token.
    max_body : int
        Largest accepted body in bytes; a longer one (declared or streamed) gets 413.
    fast : dict, optional
        ``{(method, compiled path pattern): handler}``: a write request whose path matches is
        answered by ``await handler(match, body, send)`` instead of ``app`` (after the token and
        size checks, which hold for it too).
    """

    def __init__(self, app, token: str, max_body: int = MAX_BODY, fast=None):
        self.app = app
        self.token = token.encode()
        self.max_body = int(max_body)
        self.fast = dict(fast or {})

    async def _refuse(self, send, status: int, message: str, extra=()) -> None:
        body = _error_body(message)
        headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()), *extra]
        await send({"type": "http.response.start", "status": status, "headers": headers})
        await send({"type": "http.response.body", "body": body})

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or scope["method"] not in _WRITE:
            await self.app(scope, receive, send)
            return
        headers = dict(scope["headers"])
        auth = headers.get(b"authorization", b"")
        challenge = [(b"www-authenticate", b"Bearer")]
        if not auth.startswith(b"Bearer "):
            await self._refuse(send, 401, "write requests need a bearer token: Authorization: Bearer <the token "
                                          "in the server's token file>", challenge)
            return
        if not hmac.compare_digest(auth[7:].strip(), self.token):
            await self._refuse(send, 401, "wrong bearer token", challenge)
            return
        declared = headers.get(b"content-length")
        if declared is not None and (not declared.isdigit() or int(declared) > self.max_body):
            await self._refuse(send, 413, f"body larger than {self.max_body} bytes")
            return
        chunks, n = [], 0
        while True:
            msg = await receive()
            if msg["type"] == "http.disconnect":
                return
            chunk = msg.get("body", b"")
            n += len(chunk)
            if n > self.max_body:
                await self._refuse(send, 413, f"body larger than {self.max_body} bytes")
                return
            chunks.append(chunk)
            if not msg.get("more_body"):
                break
        body, given = b"".join(chunks), False
        for (method, pattern), handler in self.fast.items():
            m = pattern.match(scope["path"]) if scope["method"] == method else None
            if m is not None:
                await handler(m, body, send)
                return

        async def replay():
            nonlocal given
            if not given:
                given = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)


def _where(loc) -> str:
    out = ""
    for part in loc[1:] if loc and loc[0] == "body" else loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "body"


def _validation_message(exc: RequestValidationError) -> tuple[int, str]:
    errs = exc.errors()
    e = errs[0]
    if e.get("type") == "json_invalid":
        return 400, f"body is not valid JSON: {e.get('ctx', {}).get('error', e.get('msg'))}"
    msg = str(e.get("msg", "invalid")).removeprefix("Value error, ")
    more = f" (and {len(errs) - 1} more)" if len(errs) > 1 else ""
    return 422, f"{_where(e.get('loc', ()))}: {msg}{more}"


def error_status(exc: SurgvisionError) -> int:
    """The HTTP status of one of our errors: 404 unknown session, 409 conflict, else 422."""
    return 404 if isinstance(exc, NotFound) else 409 if isinstance(exc, Conflict) else 422


async def _send_json(send, status: int, body: bytes) -> None:
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]})
    await send({"type": "http.response.body", "body": body})


#: the longest commit (the log's recent median, seconds) that a view may wait for on the event loop. At 200
#: views/s the loop has 5 ms per view and a view's Python work takes 2-2.5 ms on a 2-core machine, so a
#: longer wait would saturate it; this project's disk commits in 0.4-0.8 ms with an fsync, a disk with
#: 5 ms fsyncs needs the group commit (docs/benchmarks.md, "the robot's views on the event loop")
INLINE_COMMIT_S = 0.002


def views_fast_path(service: MapService, workers: int = 8):
    """``POST /sessions/{id}/views`` answered below FastAPI: the robot's hot path.

    The same contract as the FastAPI route it shadows (which stays, for ``/docs`` and the OpenAPI
    schema): the body validated by :class:`~surgvision.serve.schema.ViewCreate` straight from its
    JSON bytes (pydantic's parser, no ``json.loads`` first), the view accepted by
    :meth:`~surgvision.serve.service.MapService.add_view`, and the same replies and one-line
    errors. Measured with the app called in-process (no socket), FastAPI's routing, dependency
    solving, ``json.loads`` and middleware stack cost 0.45 ms of CPU per view over this path (3.27
    against 2.81 ms, 14 %), which a two-core machine meant to take 200 views/s cannot spare.

    A view of predictions alone (no depth, no cloud) is accepted on the event loop itself while the
    log's commits are fast (:attr:`~surgvision.serve.store.Store.commit_s` at most
    :data:`INLINE_COMMIT_S`). Its lifting and vote are Python under the GIL, so a worker thread
    cannot run them beside the loop, and handing them over cost the wake-ups and GIL hand-offs of
    two threads on every view: 0.8 ms of server CPU per view with four robots offering 200 views/s
    (docs/benchmarks.md, "the robot's views on the event loop"). Views on the loop never share a
    commit, so where the disk is slow (fsyncs of milliseconds) the loop would wait out each one
    alone; there, as for a view with its depth PNG, cloud or image (decoding and detection release
    the GIL), the view runs on this path's own pool of ``workers`` threads
    (``loop.run_in_executor``, cheaper per call than anyio's thread hop), whose commits gather in
    the log's group commit.
    """
    pool = ThreadPoolExecutor(workers, thread_name_prefix="surgvision-views")

    async def handle(match, body: bytes, send) -> None:
        try:
            if not body.strip():  # as FastAPI answers an empty body: a required body is missing
                raise RequestValidationError([{"type": "missing", "loc": ("body",), "msg": "Field required"}])
            try:
                req = ViewCreate.model_validate_json(body)
            except ValidationError as e:
                raise RequestValidationError(e.errors(include_url=False, include_input=False)) from None
            if req.predictions is not None and req.depth is None and req.xyz is None \
                    and service.store.commit_s <= INLINE_COMMIT_S:
                ack, created = service.add_view(match.group(1), req)  # the GIL's work and a short commit
            else:
                loop = asyncio.get_running_loop()
                ack, created = await loop.run_in_executor(pool, service.add_view, match.group(1), req)
            await _send_json(send, 201 if created else 200, json.dumps(ack).encode())
        except RequestValidationError as e:
            status, msg = _validation_message(e)
            await _send_json(send, status, _error_body(msg))
        except SurgvisionError as e:
            if not isinstance(e, (NotFound, Conflict, InputError)):
                logger.warning("POST /sessions/%s/views: %s", match.group(1), e)
            await _send_json(send, error_status(e), _error_body(e))
        except Exception as e:  # a bug: logged with its traceback, one line to the client
            logger.exception("POST /sessions/%s/views failed", match.group(1))
            await _send_json(send, 500, _error_body(f"internal error: {type(e).__name__}"))

    return {("POST", re.compile(r"^/sessions/([^/]+)/views$")): handle}


def _answer(ack: dict, created: bool) -> JSONResponse:
    """201 for a new resource, 200 for a retry that changed nothing."""
    return JSONResponse(ack, 201 if created else 200)


def _asset(name: str) -> bytes:
    return resources.files("surgvision.serve").joinpath("static", name).read_bytes()


def create_app(service: MapService, token: str, max_body: int = MAX_BODY, live_interval: float = 0.1) -> FastAPI:
    """The FastAPI app over a :class:`~surgvision.serve.service.MapService`.

    Parameters
    ----------
    service : MapService
        Sessions and their log.
    token : str
        Bearer token of write requests.
    max_body : int
        Largest accepted request body, bytes.
    live_interval : float
        Seconds between checks for changes on a live stream (changes in between are coalesced).

    Returns
    -------
    FastAPI
        Wrapped by :class:`WriteGuard` when served: use ``app.state.asgi``.
    """
    app = FastAPI(title="surgvision map service", version=__version__, docs_url=None, redoc_url=None,
                  description="The scrub nurse's location map (MVVS) as a service: views, hand-over and return, "
                              "a set checklist, a live page. Write requests need a bearer token.")

    @app.exception_handler(RequestValidationError)
    async def _invalid(request, exc):
        status, msg = _validation_message(exc)
        return Response(_error_body(msg), status, media_type="application/json")

    @app.exception_handler(HTTPException)
    async def _http(request, exc):
        return Response(_error_body(exc.detail), exc.status_code, media_type="application/json")

    @app.exception_handler(SurgvisionError)
    async def _ours(request, exc):
        status = error_status(exc)
        if not isinstance(exc, (NotFound, Conflict, InputError)):
            logger.warning("%s %s: %s", request.method, request.url.path, exc)
        return Response(_error_body(exc), status, media_type="application/json")

    @app.exception_handler(Exception)
    async def _bug(request, exc):
        logger.exception("%s %s failed", request.method, request.url.path)
        return Response(_error_body(f"internal error: {type(exc).__name__}"), 500, media_type="application/json")

    def page(path):
        name, ctype = PAGES[path]
        data = _asset(name)
        return lambda: Response(data, media_type=ctype, headers=_PAGE_HEADERS)

    for path in PAGES:
        app.add_api_route(path, page(path), methods=["GET"], include_in_schema=False)

    @app.get("/healthz", summary="Liveness: the service answers")
    def healthz():
        return {"status": "ok", "version": __version__, "sessions": len(service.sessions)}

    @app.post("/sessions", status_code=201, summary="Create a session for one table")
    def create_session(body: SessionCreate):
        return _answer(*service.create_session(body))

    @app.get("/sessions", summary="Every session, oldest first")
    def list_sessions():
        out = []
        for s in list(service.sessions.values()):
            with s.lock:
                out.append(s.summary())
        return out

    def locked(sid: str, read):
        s = service.get(sid)
        with s.lock:
            return read(s)

    @app.get("/sessions/{sid}", summary="One session's summary")
    def get_session(sid: str):
        return locked(sid, MapSession.summary)

    @app.post("/sessions/{sid}/views", status_code=201, summary="Add a view: robot pose + predictions or image")
    def add_view(sid: str, body: ViewCreate):
        return _answer(*service.add_view(sid, body))

    @app.get("/sessions/{sid}/map", summary="The current location map (GeoJSON, robot base frame, mm)")
    def get_map(sid: str):
        text = locked(sid, lambda s: json.dumps(s.geojson(), allow_nan=False))
        return Response(text, media_type="application/geo+json")

    @app.post("/sessions/{sid}/events", status_code=201, summary="An instrument handed over or returned")
    def add_event(sid: str, body: EventCreate):
        return _answer(*service.add_event(sid, body))

    @app.get("/sessions/{sid}/events", summary="The session's events, in order")
    def list_events(sid: str):
        return locked(sid, lambda s: list(s.events))

    @app.get("/sessions/{sid}/checklist", summary="The set checklist: on the table, with the surgeon, missing")
    def checklist(sid: str):
        return locked(sid, MapSession.checklist)

    def snapshot(s):
        with s.lock:
            return s.version, s.snapshot_json()

    @app.get("/sessions/{sid}/live", summary="Server-sent events: the map and checklist whenever they change")
    async def live(sid: str, request: Request):
        s = service.get(sid)

        async def stream():
            last, quiet = -1, 0.0
            while not await request.is_disconnected():
                if s.version != last:
                    last, text = await run_in_threadpool(snapshot, s)
                    yield f"id: {last}\nevent: map\ndata: {text}\n\n"
                    quiet = 0.0
                elif quiet >= 15.0:
                    yield ": keep-alive\n\n"
                    quiet = 0.0
                await asyncio.sleep(live_interval)
                quiet += live_interval

        return StreamingResponse(stream(), media_type="text/event-stream",
                                 headers={"Cache-Control": "no-store", "X-Accel-Buffering": "no"})

    app.state.asgi = WriteGuard(app, token, max_body, fast=views_fast_path(service))
    return app
