"""Python client of the map service (``surgvision serve``), and the capture replay of ``table stream``.

Needs the ``serve`` extra (httpx, imported when a :class:`Client` is made). Every write carries a
client id, so the client retries a request that may not have arrived (a dropped connection, a
restarted service, a 5xx) without the service counting it twice.

Example::

    from surgvision.client import Client, read_token, stream_capture
    with Client("http://127.0.0.1:8765", token=read_token("surgvision-serve/token")) as c:
        sid, acks = stream_capture(c, "captures/arr_00", rate=0)
        print(c.checklist(sid)["missing"])
"""

from __future__ import annotations

import base64
import socket
import time
import uuid
from pathlib import Path

from surgvision.errors import InputError, SurgvisionError
from surgvision.mapping.capture import Capture, predictions_by_view, read_capture

MIN_TOKEN = 16


class ServiceError(SurgvisionError):
    """The service refused a request (``status`` 4xx or 5xx) or could not be reached (``status`` None).

    Parameters
    ----------
    message : str
        The service's one-line error, or why it could not be reached.
    status : int, optional
        The HTTP status.
    """

    def __init__(self, message: str, status: int | None = None):
        self.status = status
        super().__init__(message)


def read_token(path) -> str:
    """The bearer token in a token file (surrounding whitespace dropped).

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    str

    Raises
    ------
    InputError
        No such file, or a token shorter than 16 characters or with spaces or control characters.
    """
    path = Path(path)
    try:
        token = path.read_text(encoding="utf-8").strip()
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"cannot read the token: {e.strerror if isinstance(e, OSError) else e}", source=path) from None
    if len(token) < MIN_TOKEN or not token.isprintable() or any(c.isspace() for c in token):
        raise InputError(f"a token is one word of at least {MIN_TOKEN} printable characters", source=path)
    return token


class Client:
    """A connection to the map service.

    Parameters
    ----------
    url : str
        The service, e.g. ``http://127.0.0.1:8765``.
    token : str, optional
        Bearer token for writes (:func:`read_token`).
    timeout : float
        Seconds per request.
    retries : int
        Further tries of a request that got no answer or a 5xx (writes are idempotent by client id).
    backoff : float
        Seconds before the first retry, doubled after each.
    """

    def __init__(self, url: str, token: str | None = None, timeout: float = 30.0, retries: int = 3,
                 backoff: float = 0.2):
        import httpx  # deferred: the optional serve extra

        self._httpx = httpx
        self.url = url.rstrip("/")
        self.retries = int(retries)
        self.backoff = float(backoff)
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        # no Nagle: a request's headers and body leave at once instead of waiting for a delayed ACK (40 ms)
        transport = httpx.HTTPTransport(socket_options=[(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)])
        self._http = httpx.Client(base_url=self.url, headers=headers, timeout=timeout, transport=transport)

    def close(self) -> None:
        """Close the connection pool."""
        self._http.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def request(self, method: str, path: str, body=None):
        """One request, retried on no answer or a 5xx; the decoded JSON answer.

        Parameters
        ----------
        method : str
        path : str
            E.g. ``/sessions``.
        body : optional
            JSON body.

        Returns
        -------
        object
            The decoded JSON.

        Raises
        ------
        ServiceError
            A 4xx (its one-line error), a 5xx or no answer after the retries.
        """
        for attempt in range(self.retries + 1):
            last = attempt == self.retries
            try:
                r = self._http.request(method, path, json=body)
            except self._httpx.TransportError as e:
                if last:
                    raise ServiceError(f"{self.url}{path}: no answer from the service ({type(e).__name__}: {e})") from None
                time.sleep(self.backoff * 2 ** attempt)
                continue
            if r.status_code >= 500 and not last:
                time.sleep(self.backoff * 2 ** attempt)
                continue
            if r.status_code >= 400:
                try:
                    msg = r.json()["error"]
                except (ValueError, KeyError, TypeError):
                    msg = r.text[:200]
                raise ServiceError(f"{method} {path}: {r.status_code}: {msg}", r.status_code)
            return r.json()

    def healthz(self) -> dict:
        """``GET /healthz``."""
        return self.request("GET", "/healthz")

    def create_session(self, config: dict) -> str:
        """``POST /sessions``; a client id is added when ``config`` has none (so a retry is safe).

        Parameters
        ----------
        config : dict
            The session body (docs/formats.md): intrinsics, cam2ee or ee2cam, classes, table_plane, ...

        Returns
        -------
        str
            The session id.
        """
        body = dict(config)
        body.setdefault("client_id", f"session-{uuid.uuid4().hex}")
        return self.request("POST", "/sessions", body)["id"]

    def add_view(self, sid: str, view: dict) -> dict:
        """``POST /sessions/{sid}/views``; returns the acknowledgement."""
        return self.request("POST", f"/sessions/{sid}/views", view)

    def event(self, sid: str, kind: str, class_name: str, client_id: str | None = None) -> dict:
        """``POST /sessions/{sid}/events``: ``kind`` ``handover`` or ``return`` of one class.

        Parameters
        ----------
        sid : str
        kind : {"handover", "return"}
        class_name : str
        client_id : str, optional
            Idempotency key; a random one by default.

        Returns
        -------
        dict
            The acknowledgement, with the class's new ``status``.
        """
        body = {"client_id": client_id or f"event-{uuid.uuid4().hex}", "kind": kind, "class": class_name}
        return self.request("POST", f"/sessions/{sid}/events", body)

    def sessions(self) -> list:
        """``GET /sessions``."""
        return self.request("GET", "/sessions")

    def session(self, sid: str) -> dict:
        """``GET /sessions/{sid}``."""
        return self.request("GET", f"/sessions/{sid}")

    def map(self, sid: str) -> dict:
        """``GET /sessions/{sid}/map``: the GeoJSON location map."""
        return self.request("GET", f"/sessions/{sid}/map")

    def checklist(self, sid: str) -> dict:
        """``GET /sessions/{sid}/checklist``."""
        return self.request("GET", f"/sessions/{sid}/checklist")

    def events(self, sid: str) -> list:
        """``GET /sessions/{sid}/events``."""
        return self.request("GET", f"/sessions/{sid}/events")


def session_body(cap: Capture, name: str | None = None, match_iou: float = 0.3, assign_first: bool = True,
                 voting: str = "paper") -> dict:
    """The ``POST /sessions`` body of a capture: its camera, hand-eye, classes and table plane.

    Parameters
    ----------
    cap : Capture
    name : str, optional
        Shown on the page; default the capture's name.
    match_iou : float
    assign_first : bool
    voting : {"paper", "soft"}
        The paper's class steps or soft voting (with its default ``min_evidence`` and ``miss_rate``).

    Returns
    -------
    dict

    Raises
    ------
    InputError
        No table plane and no clouds to fit one on.
    """
    return {"name": name or cap.name, "intrinsics": cap.camera.to_dict(), "cam2ee": cap.cam2ee.tolist(),
            "classes": list(cap.classes), "table_plane": cap.plane().to_dict(), "depth_scale_mm": cap.depth_scale_mm,
            "match_iou": match_iou, "assign_first": assign_first, "voting": voting}


def view_bodies(cap: Capture, depth: bool = True) -> list[dict]:
    """The ``POST .../views`` bodies of a capture's views, in capture order, as a robot sends them.

    Parameters
    ----------
    cap : Capture
        With predictions.
    depth : bool
        Send each view's depth PNG or ``.npy`` cloud (the files' bytes, base64) when it has one.

    Returns
    -------
    list of dict
        ``client_id`` (``view-<id>``), ``view_id``, ``ee2base``, ``predictions`` (with their
        ``class_scores`` where the capture has them) and ``depth`` or ``xyz``.

    Raises
    ------
    InputError
        No or unreadable predictions.
    """
    preds = predictions_by_view(cap)
    out = []
    for v in cap.views:
        recs = [{k: r[k] for k in ("category_id", "segmentation", "score", "class_scores") if k in r}
                for r in preds[v.id]]
        body = {"client_id": f"view-{v.id}", "view_id": v.id, "ee2base": v.ee2base.tolist(), "predictions": recs}
        for key, path in (("depth", v.depth), ("xyz", v.xyz)):
            if depth and path is not None:
                try:
                    body[key] = base64.b64encode(Path(path).read_bytes()).decode("ascii")
                except OSError as e:
                    raise InputError(f"cannot read: {e.strerror}", source=path) from None
        out.append(body)
    return out


def stream_capture(client: Client, capture, rate: float = 2.0, name: str | None = None, depth: bool = True,
                   on_ack=None, voting: str = "paper"):
    """Replay a capture's views into a new session, as the robot would send them.

    Parameters
    ----------
    client : Client
    capture : Capture or str or Path
        A capture folder (``capture.json``) with predictions.
    rate : float
        Views per second (the robot's speed); 0 sends them as fast as the service takes them.
    name : str, optional
        Session name; default the capture's.
    depth : bool
        Send depth (see :func:`view_bodies`).
    on_ack : callable, optional
        Called with each view's acknowledgement.
    voting : {"paper", "soft"}
        The session's voting (:func:`session_body`).

    Returns
    -------
    sid : str
        The new session's id.
    acks : list of dict
        One acknowledgement per view.

    Raises
    ------
    InputError
        A bad capture or a negative rate.
    ServiceError
        The service refused a request or could not be reached.
    """
    if not rate >= 0:
        raise InputError(f"must be >= 0 views per second, got {rate}", field="rate")
    cap = capture if isinstance(capture, Capture) else read_capture(capture)
    sid = client.create_session(session_body(cap, name, voting=voting))
    acks, t0 = [], time.monotonic()
    for i, body in enumerate(view_bodies(cap, depth)):
        if rate > 0:
            time.sleep(max(0.0, t0 + i / rate - time.monotonic()))
        acks.append(client.add_view(sid, body))
        if on_ack is not None:
            on_ack(acks[-1])
    return sid, acks
