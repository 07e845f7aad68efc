"""One table's map as it lives during surgery: views, hand-over and return, the set checklist.

The MVVS paper's conclusion: the map is built once at the start, then "modified after every
instrument movement" as the robot hands instruments to the surgeon and takes them back, and
re-verified in the robot's idle time. Our reading, in four rules:

1. **Views** go into the incremental voting (:class:`~surgvision.mapping.voting.MultiViewMap`)
   in the order they were accepted; the map is its final map (matching, Eq. 2, class steps 1-4).
2. **Hand-over** of class k: the instrument leaves the table, so the polygons of the candidate
   that holds k at that moment (every member, whatever its vote: they are that instrument's
   footprint) are retired from the voting, which is redone over the remaining polygons. Its status
   is "with surgeon" until it is returned. Polygons of k seen later elsewhere do not change that.
3. **Return** of class k: status "returned, unverified" until the map assigns k to a candidate
   with polygons from at least ``confirm_views`` distinct views accepted after the return; then
   "on table". The same rule verifies the first sighting: an assigned class is "on table" once
   ``confirm_views`` views support it, "on table, unverified" before. A class of the set that is
   neither on the table nor with the surgeon is "missing".
4. **Converged**: the MNVC rule (:func:`~surgvision.mapping.convergence.mnvc`, three more views
   change no class) over the views since the last event; an event starts the count again.
"""

from __future__ import annotations

import json
import threading
from dataclasses import dataclass

import numpy as np

from surgvision.errors import InputError, SurgvisionError
from surgvision.geometry.camera import PinholeCamera
from surgvision.geometry.plane import Plane
from surgvision.io.geojson import location_map_geojson
from surgvision.mapping.capture import hand_eye_from_dict
from surgvision.mapping.convergence import mnvc
from surgvision.mapping.locmap import ViewMap
from surgvision.mapping.soft_voting import SoftVoting
from surgvision.mapping.voting import FinalMap, MultiViewMap

ON_TABLE = "on table"
UNVERIFIED = "on table, unverified"
RETURNED = "returned, unverified"
WITH_SURGEON = "with surgeon"
MISSING = "missing"
#: every status of the checklist, in the order the page lists them
STATUSES = (ON_TABLE, UNVERIFIED, RETURNED, WITH_SURGEON, MISSING)
#: class layouts kept: the last view and the three that must confirm it (MNVC's min_extra = 3)
_HISTORY = 4


class Conflict(SurgvisionError):
    """A request that contradicts the session's state (HTTP 409): a duplicate view id, a client id
    retried with other content, a return without a hand-over."""


@dataclass(frozen=True)
class SessionConfig:
    """What stays fixed over one table's session.

    Attributes
    ----------
    name : str
        Shown on the page.
    camera : PinholeCamera
        Intrinsics of the eye-in-hand camera.
    cam2ee : (4, 4) ndarray
        Hand-eye transform, the paper's ``X^-1`` (Eq. 1).
    classes : tuple of str
        The instrument set: class id ``k`` (0-based) is ``classes[k]``, COCO category id ``k + 1``.
    plane : Plane
        The table plane in the robot base frame.
    depth_scale_mm : float
        Millimetres per unit of the views' depth PNGs.
    match_iou : float
        Matching threshold of the voting (paper: 0.3).
    assign_first : bool
        Tie order of :func:`~surgvision.mapping.voting.assign_classes`.
    radius : int
        Pixels searched around invalid depth.
    confirm_views : int
        Views that must support a class before it is verified (rule 3 of the module docstring).
    soft : SoftVoting or None
        Soft voting (:mod:`surgvision.mapping.soft_voting`) instead of the paper's class steps.
    """

    name: str
    camera: PinholeCamera
    cam2ee: np.ndarray
    classes: tuple
    plane: Plane
    depth_scale_mm: float = 1.0
    match_iou: float = 0.3
    assign_first: bool = True
    radius: int = 4
    confirm_views: int = 2
    soft: SoftVoting | None = None

    @classmethod
    def from_request(cls, req, source=None) -> SessionConfig:
        """Build and check the configuration of a validated ``POST /sessions`` body.

        Parameters
        ----------
        req : surgvision.serve.schema.SessionCreate
            The request body, its shapes already validated.
        source : str, optional
            Where the body came from (the log file when it is read back), named in errors.

        Returns
        -------
        SessionConfig

        Raises
        ------
        InputError
            Intrinsics out of ``capture.json``'s ranges (focal lengths 10-100,000 px, principal
            point within the image's size of it), a hand-eye matrix that is not a rigid transform
            (or moves more than 100 m), or a vertical or zero table normal.
        """
        he = {"cam2ee": req.cam2ee} if req.cam2ee is not None else {"ee2cam": req.ee2cam}
        cam2ee = hand_eye_from_dict(he, source)
        plane = Plane.from_dict(req.table_plane.model_dump(), source, "table_plane")
        camera = PinholeCamera.from_dict(req.intrinsics.model_dump(), source)  # capture.json's ranges
        soft = (SoftVoting(req.min_evidence, miss_rate=req.miss_rate, fill_views=req.fill_views,
                           label_noise=req.label_noise, cut_weight=req.cut_weight, view_matching=req.view_matching)
                if req.voting == "soft" else None)
        return cls(req.name, camera, cam2ee, tuple(req.classes), plane,
                   req.depth_scale_mm, req.match_iou, req.assign_first, req.radius_px, req.confirm_views, soft)

    def class_id(self, name: str, field: str = "class") -> int:
        """The 0-based id of a class name of the set.

        Parameters
        ----------
        name : str
            A class name.
        field : str
            Named in the error.

        Returns
        -------
        int

        Raises
        ------
        InputError
            ``name`` is not in the set.
        """
        try:
            return self.classes.index(name)
        except ValueError:
            raise InputError(f"unknown class {name!r} (the set has {len(self.classes)} classes: "
                             f"{', '.join(self.classes[:5])}{', ...' if len(self.classes) > 5 else ''})",
                             field=field) from None


def _subset(vm: ViewMap, keep: np.ndarray) -> ViewMap:
    dist = None if vm.class_scores is None else vm.class_scores[keep]
    return ViewMap(vm.view_id, vm.corners[keep], vm.class_ids[keep], vm.scores[keep], vm.det_index[keep],
                   class_scores=dist, footprint=vm.footprint)


class MapSession:
    """The live map of one table: the four rules of the module docstring.

    Not thread-safe by itself: callers hold :attr:`lock` around a check and the change it guards
    (:class:`~surgvision.serve.service.MapService` does).

    Parameters
    ----------
    sid : str
        Session id.
    config : SessionConfig

    Attributes
    ----------
    lock : threading.Lock
    acks : dict
        Client id -> ``(digest, ack)`` of every accepted view and event (idempotent retries).
    view_ids : set of int
        Ids of the views accepted.
    events : list of dict
        Accepted events in order: ``kind``, ``class``, ``at_view`` (views before it), ``retired``.
    version : int
        Changes with every accepted view or event.
    """

    def __init__(self, sid: str, config: SessionConfig):
        self.id = sid
        self.config = config
        self.lock = threading.Lock()
        self.acks: dict = {}
        self.view_ids: set = set()
        self.events: list = []
        self.version = 0
        self._views: list[ViewMap] = []
        self._pos: dict = {}  # view id -> 1-based position among the accepted views
        self._retired: set = set()  # (view id, det_index) of polygons that left the table
        self._state: dict = {}  # class id -> (WITH_SURGEON | RETURNED, views accepted before the event)
        self._mvm = self._new_map()
        self._history: list = []
        self._final: FinalMap | None = None
        self._snapshot = (-1, "")

    def _new_map(self) -> MultiViewMap:
        return MultiViewMap(len(self.config.classes), self.config.match_iou, self.config.assign_first, self.config.soft)

    @property
    def n_views(self) -> int:
        """Views accepted so far."""
        return len(self._views)

    @property
    def final(self) -> FinalMap:
        """The final location map over the polygons still on the table."""
        if self._final is None:
            # the instruments with the surgeon are not on the table: soft voting must not place them
            self._final = self._mvm.result(absent=[k for k, (st, _) in self._state.items() if st == WITH_SURGEON])
        return self._final

    @property
    def converged(self) -> bool:
        """Rule 4: three views since the last event and after the last class change changed no class."""
        return len(self._history) == _HISTORY and mnvc(self._history) is not None

    def _active(self, vm: ViewMap) -> ViewMap:
        if not self._retired:
            return vm
        keep = np.array([(vm.view_id, int(d)) not in self._retired for d in vm.det_index], bool)
        return vm if keep.all() else _subset(vm, keep)

    def apply_view(self, vm: ViewMap, track: bool = True) -> None:
        """Add an accepted view to the voting (rule 1).

        Parameters
        ----------
        vm : ViewMap
            The view's location map.
        track : bool
            Record the class layout after it for :attr:`converged`; a replay of the log skips the
            views that cannot be among the last four.
        """
        self._views.append(vm)
        self._pos[vm.view_id] = len(self._views)
        self.view_ids.add(vm.view_id)
        self._mvm.add_view(self._active(vm))
        self._final = None
        if track:
            self._history = (self._history + [self.final.class_layout()])[-_HISTORY:]
        self.version += 1

    def plan_event(self, kind: str, class_name: str) -> dict:
        """Check an event against the state and say what it will do, without doing it.

        Parameters
        ----------
        kind : {"handover", "return"}
        class_name : str
            One of the set's classes.

        Returns
        -------
        dict
            The event's log body: ``kind``, ``class``, ``at_view`` and for a hand-over ``retired``,
            the ``[view_id, det_index]`` of every polygon of the candidate holding the class.

        Raises
        ------
        InputError
            An unknown class.
        Conflict
            A hand-over of an instrument already with the surgeon, or a return of one that is not.
        """
        k = self.config.class_id(class_name)
        status = self._state.get(k, (None,))[0]
        body = {"kind": kind, "class": class_name, "at_view": self.n_views}
        if kind == "handover":
            if status == WITH_SURGEON:
                raise Conflict(f"{class_name} is already with the surgeon")
            holder = [c for c in self.final.assigned if c.class_id == k]
            members = holder[0].members if holder else np.zeros(0, np.int64)
            body["retired"] = sorted([int(self._mvm.view_ids[m]), int(self._mvm.det_index[m])] for m in members)
        elif status != WITH_SURGEON:
            raise Conflict(f"{class_name} is not with the surgeon; a return follows a handover")
        return body

    def apply_event(self, body: dict) -> None:
        """Apply an event body of :meth:`plan_event` (rules 2 and 3); the convergence count restarts.

        Parameters
        ----------
        body : dict
            As :meth:`plan_event` returns it (or as read back from the log).
        """
        k = self.config.class_id(body["class"])
        if body["kind"] == "handover":
            self._retired |= {(int(v), int(d)) for v, d in body.get("retired", [])}
            self._mvm = self._new_map()
            for vm in self._views:
                self._mvm.add_view(self._active(vm))
            self._state[k] = (WITH_SURGEON, self.n_views)
        else:
            self._state[k] = (RETURNED, self.n_views)
        self.events.append({"kind": body["kind"], "class": body["class"], "at_view": self.n_views,
                            "retired": len(body.get("retired", []))})
        self._final = None
        self._history = []
        self.version += 1

    def statuses(self) -> list:
        """The status of every class of the set (rules 2 and 3 of the module docstring).

        Returns
        -------
        list of dict
            Per class, in set order: ``class``, ``status`` (one of :data:`STATUSES`) and ``views``,
            the number of distinct views supporting it since its last return (0 when not on the map).
        """
        final = self.final
        holder = {c.class_id: c for c in final.assigned}
        out = []
        for k, name in enumerate(self.config.classes):
            state, since = self._state.get(k, (None, 0))
            c = holder.get(k)
            views = 0
            if c is not None:
                views = len({v for v in final.view_ids[c.members].tolist() if self._pos[v] > since})
            if state == WITH_SURGEON:
                status = WITH_SURGEON
            elif views >= self.config.confirm_views:
                status = ON_TABLE
            elif state == RETURNED:
                status = RETURNED
            else:
                status = UNVERIFIED if c is not None else MISSING
            out.append({"class": name, "status": status, "views": views})
        return out

    def summary(self) -> dict:
        """``id``, ``name``, ``classes``, ``n_views``, ``n_events``, ``converged``, ``version``."""
        return {"id": self.id, "name": self.config.name, "classes": list(self.config.classes),
                "n_views": self.n_views, "n_events": len(self.events), "converged": self.converged,
                "version": self.version}

    def checklist(self) -> dict:
        """The set checklist: each status with its classes, and every class with its status.

        Returns
        -------
        dict
            ``session``, ``n_views``, ``converged``, one key per status of :data:`STATUSES` (class
            names, set order) and ``instruments`` (:meth:`statuses`).
        """
        st = self.statuses()
        doc = {"session": self.id, "n_views": self.n_views, "converged": self.converged}
        for s in STATUSES:
            doc[s] = [x["class"] for x in st if x["status"] == s]
        doc["instruments"] = st
        return doc

    def geojson(self) -> dict:
        """The map as ``table map`` writes it, each instrument with its ``instrument_status``.

        Returns
        -------
        dict
            :func:`~surgvision.io.geojson.location_map_geojson` of the final map and of every view's
            rejected instances; collection properties add ``session``, ``name``, ``match_iou``,
            ``assign_first``, ``voting``, ``converged`` and ``n_events``.
        """
        classes = list(self.config.classes)
        rejected = [dict(r, view_id=vm.view_id) for vm in self._views for r in vm.rejected]
        meta = {"session": self.id, "name": self.config.name, "match_iou": self.config.match_iou,
                "assign_first": self.config.assign_first, "voting": "soft" if self.config.soft else "paper",
                "converged": self.converged, "n_events": len(self.events)}
        geo = location_map_geojson(self.final, classes, self.config.plane, rejected, meta=meta)
        status = {x["class"]: x["status"] for x in self.statuses()}
        for f in geo["features"]:
            if f["properties"]["kind"] == "instrument":
                f["properties"]["instrument_status"] = status[f["properties"]["class"]]
        return geo

    def snapshot_json(self) -> str:
        """Summary, map and checklist as one JSON text, computed once per :attr:`version`.

        Returns
        -------
        str
            ``{"session": summary, "map": geojson, "checklist": checklist}``: what the live page gets.
        """
        if self._snapshot[0] != self.version:
            doc = {"session": self.summary(), "map": self.geojson(), "checklist": self.checklist()}
            self._snapshot = (self.version, json.dumps(doc, allow_nan=False))
        return self._snapshot[1]
