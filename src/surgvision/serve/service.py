"""The map service without HTTP: sessions, idempotent views and events, committed before applied.

Every write goes the same way: validate (nothing changes on bad input), then under the session's
lock check the client id (a retry with the same content gets the first reply again and is counted
once; with other content it is refused), commit the record to the log, and only then apply it to
the in-memory map. A crash between commit and reply loses no acknowledged request, and the retry
the client then sends is recognised by its client id. :meth:`MapService.open` replays the log.

The Python work of a view sent with its predictions (its digest, lifting and vote) runs for one
request at a time, across sessions: worker threads that share the GIL only slow each other down
(4 threads feeding 4 sessions took 6.2-8.1 ms of CPU per view without this lock, 3.7-4.8 ms with
it; docs/benchmarks.md, "Map service"). The commit stays outside it, so one request's wait for
the disk lets the next one compute and join the following group commit. (The HTTP app runs a view
of predictions alone on its event loop while the log's commits are fast, where no two of them wait
for the disk at once: :func:`~surgvision.serve.app.views_fast_path`.)
"""

from __future__ import annotations

import contextlib
import hashlib
import secrets
import threading
from pathlib import Path

import numpy as np

from surgvision.errors import InputError, SurgvisionError
from surgvision.geometry.camera import PinholeCamera
from surgvision.geometry.plane import Plane
from surgvision.geometry.poses import matrix_from_xyzabc
from surgvision.io.coco import encode_mask, rle_column_extents
from surgvision.log import logger
from surgvision.mapping.locmap import extents_rectangle, rectangles_view_map
from surgvision.mapping.soft_voting import SoftVoting
from surgvision.mapping.voting import MultiViewMap
from surgvision.serve.ingest import request_cloud, view_from_request
from surgvision.serve.schema import EventCreate, SessionCreate
from surgvision.serve.session import RETURNED, WITH_SURGEON, Conflict, MapSession, SessionConfig
from surgvision.serve.store import FILENAME, Store, dumps, viewmap_from_dict, viewmap_to_dict


#: soft-voting settings added after the log's format was fixed, and how sessions logged before them voted
_BEFORE_SETTING = {"fill_views": 0, "label_noise": 0.0, "cut_weight": 1.0, "view_matching": False}


class NotFound(SurgvisionError):
    """No session of that id (HTTP 404)."""


def digest(req) -> str:
    """SHA-256 of a validated request body (the content a retry must repeat).

    Parameters
    ----------
    req : pydantic.BaseModel
        A request model of :mod:`surgvision.serve.schema`.

    Returns
    -------
    str
        64 hex digits.
    """
    return hashlib.sha256(req.model_dump_json(by_alias=True).encode()).hexdigest()


def warm_up() -> list:
    """Run two synthetic views through lifting, both votings and the log's serializer, in no session.

    Each numba kernel is loaded from its cache on its first call, and the first soft vote imports
    what it needs: hundreds of milliseconds that the first robot's view would otherwise wait for.
    ``surgvision serve`` calls this before it freezes its start-up objects out of the garbage
    collector's way (:func:`surgvision.serve.server.serve`), so what they leave is frozen too.

    Returns
    -------
    list of FinalMap
        The paper's and the soft vote over the two views: one instrument of class 0 each (a vote
        that maps nothing would leave the voting's kernels cold).
    """
    cam = PinholeCamera(600.0, 600.0, 159.5, 119.5, 320, 240)
    ee2base = matrix_from_xyzabc([0.0, 0.0, 500.0, 0.0, 0.0, np.pi])  # 500 mm above the table, looking down
    mask = np.zeros((240, 320), np.uint8)
    mask[100:140, 60:260] = 1
    rect = extents_rectangle(*rle_column_extents(encode_mask(mask)))
    out = []
    for soft in (None, SoftVoting()):
        votes = MultiViewMap(2, soft=soft)
        for view_id in (1, 2):
            vm = rectangles_view_map(view_id, [rect], np.array([0]), np.array([0.9]), cam, ee2base, np.eye(4),
                                     Plane.horizontal(0.0), class_scores=np.array([[0.9, 0.1]]))
            votes.add_view(vm)
        final = votes.result()
        final.class_layout()
        out.append(final)
    dumps(viewmap_to_dict(vm))
    return out


def _retry(acks: dict, client_id: str, dig: str, what: str):
    """The first reply to ``client_id`` when this is a retry of it, else None."""
    if client_id not in acks:
        return None
    first, ack = acks[client_id]
    if first != dig:
        raise Conflict(f"client id {client_id!r} was already used for a {what} with other content")
    return ack


class MapService:
    """Sessions over one log; the HTTP app (:mod:`surgvision.serve.app`) and the benchmark use it.

    Parameters
    ----------
    store : Store
        The log; the sessions in it are rebuilt (:meth:`open` does this from a data folder).
    detector : surgvision.detection.Detector, optional
        Per-view detector for views sent as images.

    Raises
    ------
    InputError
        A log row that does not validate (the field names the row).
    """

    def __init__(self, store: Store, detector=None):
        self.store = store
        self.detector = detector
        self.sessions: dict[str, MapSession] = {}
        self._session_acks: dict = {}
        self._create = threading.Lock()
        # lock order: a session's lock, then this one; never the other way round
        self._compute = threading.Lock()
        try:
            self._replay()
        except BaseException:  # a log that does not replay: nothing is served from it, nothing left open
            store.close()
            raise

    @classmethod
    def open(cls, data, detector=None, sync: str = "full") -> MapService:
        """The service over ``DATA/surgvision.sqlite``, its sessions rebuilt from the log.

        Parameters
        ----------
        data : str or Path
            The data folder (created when missing).
        detector : surgvision.detection.Detector, optional
        sync : {"full", "normal"}
            Durability of each commit (:class:`~surgvision.serve.store.Store`).

        Returns
        -------
        MapService
        """
        return cls(Store(Path(data) / FILENAME, sync), detector)

    def get(self, sid: str) -> MapSession:
        """The session ``sid``; :class:`NotFound` when there is none."""
        s = self.sessions.get(sid)
        if s is None:
            raise NotFound(f"no session {sid!r}")
        return s

    def create_session(self, req: SessionCreate):
        """Create a session (``POST /sessions``).

        Parameters
        ----------
        req : SessionCreate

        Returns
        -------
        ack : dict
            ``{"id": ..., "client_id": ...}``.
        created : bool
            False for a retry of an earlier request with the same ``client_id``.

        Raises
        ------
        InputError
            A hand-eye matrix that is not a rigid transform, or a bad plane.
        Conflict
            ``client_id`` reused with other content.
        """
        cfg = SessionConfig.from_request(req)
        dig = digest(req)
        with self._create:
            if req.client_id is not None:
                ack = _retry(self._session_acks, req.client_id, dig, "session")
                if ack is not None:
                    return ack, False
            sid = secrets.token_hex(8)
            ack = {"id": sid, "client_id": req.client_id}
            self.store.add_session(sid, req.client_id, dig, req.model_dump(mode="json", by_alias=True))
            self.sessions[sid] = MapSession(sid, cfg)
            if req.client_id is not None:
                self._session_acks[req.client_id] = (dig, ack)
        return ack, True

    def add_view(self, sid: str, req):
        """Accept a view (``POST /sessions/{id}/views``): lift, commit, vote.

        Parameters
        ----------
        sid : str
        req : surgvision.serve.schema.ViewCreate

        Returns
        -------
        ack : dict
            ``session``, ``client_id``, ``view_id``, ``n_views`` (views after it), ``polygons``,
            ``rejected``.
        created : bool
            False for a retry, which changes nothing.

        Raises
        ------
        NotFound, InputError, Conflict
            Unknown session; bad content (see :func:`~surgvision.serve.ingest.view_from_request`);
            a view id already in the session, or a client id reused with other content.
        """
        s = self.get(sid)
        with self._compute:
            dig = digest(req)
        with s.lock:
            ack = _retry(s.acks, req.client_id, dig, "view")
        if ack is not None:  # a retry: no lifting
            return ack, False
        # a view's depth PNG or cloud is decoded before the lock, and a view sent as an image is mostly
        # its detection (OpenCV and torch release the GIL while they work): those run beside the other
        # requests (and beside the server's event loop, which may be lifting a view under the lock),
        # not behind them
        cloud = request_cloud(req, s.config)
        with self._compute if req.predictions is not None else contextlib.nullcontext():
            vm, preds, ee2base = view_from_request(req, s.config, cloud, self.detector)
        with s.lock:
            ack = _retry(s.acks, req.client_id, dig, "view")
            if ack is not None:
                return ack, False
            if req.view_id in s.view_ids:
                raise Conflict(f"view id {req.view_id} is already in session {sid}")
            ack = {"session": sid, "client_id": req.client_id, "view_id": req.view_id, "n_views": s.n_views + 1,
                   "polygons": int(len(vm.corners)), "rejected": len(vm.rejected)}
            body = {"view_id": req.view_id, "ee2base": ee2base.tolist(), "predictions": preds,
                    "source": "predictions" if req.predictions is not None else "detector",
                    "viewmap": viewmap_to_dict(vm)}
            self.store.add_record(sid, "view", req.client_id, dig, body, ack)
            with self._compute:
                s.apply_view(vm)
            s.acks[req.client_id] = (dig, ack)
        return ack, True

    def add_event(self, sid: str, req: EventCreate):
        """Accept a hand-over or return (``POST /sessions/{id}/events``).

        Parameters
        ----------
        sid : str
        req : EventCreate

        Returns
        -------
        ack : dict
            ``session``, ``client_id``, ``kind``, ``class``, ``status`` (the class's status after it),
            ``retired`` (polygons that left the voting).
        created : bool
            False for a retry.

        Raises
        ------
        NotFound, InputError, Conflict
            Unknown session or class; an event the state does not allow (see
            :meth:`~surgvision.serve.session.MapSession.plan_event`), or a reused client id.
        """
        s = self.get(sid)
        dig = digest(req)
        with s.lock:
            ack = _retry(s.acks, req.client_id, dig, "event")
            if ack is not None:
                return ack, False
            body = s.plan_event(req.kind, req.class_name)
            ack = {"session": sid, "client_id": req.client_id, "kind": req.kind, "class": req.class_name,
                   "status": WITH_SURGEON if req.kind == "handover" else RETURNED,
                   "retired": len(body.get("retired", []))}
            self.store.add_record(sid, "event", req.client_id, dig, body, ack)
            s.apply_event(body)
            s.acks[req.client_id] = (dig, ack)
        return ack, True

    def _replay(self) -> None:
        sessions, records = self.store.read()
        src = self.store.path
        for sid, cid, dig, cfg in sessions:
            if isinstance(cfg, dict):
                # a session logged before a soft-voting setting existed is rebuilt as it was voted when it
                # was created, not with today's default for that setting (a server of the versions in
                # between rebuilt it with their defaults)
                cfg = {**_BEFORE_SETTING, **cfg}
            try:
                req = SessionCreate.model_validate(cfg)
            except ValueError as e:
                raise InputError(f"invalid session config: {e.errors()[0]['msg']}", src, f"sessions[id={sid}]") from None
            self.sessions[sid] = MapSession(sid, SessionConfig.from_request(req, src))
            if cid is not None:
                self._session_acks[cid] = (dig, {"id": sid, "client_id": cid})
        # class layouts are needed only after the last four views that follow each session's last event
        tracked, seen = set(), {}
        for seq, sid, kind, *_ in reversed(records):
            if seen.get(sid, 0) < 4 and kind == "view":
                tracked.add(seq)
                seen[sid] = seen.get(sid, 0) + 1
            elif kind == "event":
                seen[sid] = 4
        for seq, sid, kind, cid, dig, body, ack in records:
            s = self.sessions.get(sid)
            fld = f"records[seq={seq}]"
            if s is None:
                raise InputError(f"record of an unknown session {sid!r}", src, fld)
            if kind == "view":
                vm = viewmap_from_dict(body.get("viewmap"), len(s.config.classes), src, f"{fld}.body.viewmap")
                s.apply_view(vm, track=seq in tracked)
            else:
                retired = body.get("retired", [])
                if (body.get("kind") not in ("handover", "return") or body.get("class") not in s.config.classes
                        or not isinstance(retired, list)
                        or not all(isinstance(r, list) and len(r) == 2 and all(type(v) is int for v in r)
                                   for r in retired)):
                    raise InputError("expected an event: kind handover or return, a class of the set, retired "
                                     "[view_id, det_index] pairs", src, f"{fld}.body")
                s.apply_event(body)
            s.acks[cid] = (dig, ack)
        if records:
            logger.info("rebuilt %d sessions from %d records of %s", len(sessions), len(records), src)
