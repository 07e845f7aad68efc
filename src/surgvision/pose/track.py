"""Tracking by detection at video rate (RPMM paper sec. 6.2: the search space reduced "based on ...
tracking").

A full-frame detection (:func:`surgvision.pose.detect.detect`) starts tracks, and runs again every
``full_every`` frames or when a track's score drops. Between them each track is searched only in a
window around its predicted centre (a constant-velocity Kalman filter), at the pyramid levels next
to its own and with shaft segments near its own orientation (:class:`surgvision.pose.detect.Window`):
the detector's own scoring on part of its search space, no second model. Tracks carry stable ids;
a track that is not found is *lost*, keeps its id for ``max_missed`` frames and is re-found by a
window search that scores as the track used to, or by a full-frame detection near its prediction.
The keypoints a track reports are smoothed over time by a One-Euro filter (speed-adaptive, so that
fast motion is not delayed). Why each choice is as it is, with its validation figures:
``docs/design/pose-learning.md`` (section 12, "Tracking by detection").

References
----------
.. [1] G. Casiez, N. Roussel and D. Vogel, "1 Euro filter: a simple speed-based low-pass filter for
       noisy input in interactive systems", CHI 2012. https://doi.org/10.1145/2207676.2208639
.. [2] A. Bewley et al., "Simple online and realtime tracking", ICIP 2016 (tracks of detections,
       Kalman prediction, Hungarian association). https://doi.org/10.1109/ICIP.2016.7533003
"""

from __future__ import annotations

import copy
import time
from dataclasses import asdict, dataclass, field, fields

import numpy as np
from scipy.optimize import linear_sum_assignment

from surgvision.errors import InputError
from surgvision.features.pyramid import feature_pyramid
from surgvision.geometry.rays import frame_box, ray_exit
from surgvision.pose.detect import NMS_RULES, ToolDetection, Window, detect, one_blas_thread, search_region
from surgvision.pose.nms import nms_oriented

SMOOTHING = ("one_euro", "kalman", "none")
# candidates per level of a window search: the best, and spares for when two tracks want the same tool
WINDOW_CANDIDATES = 4
# the cost of a track or a full-frame detection left unmatched: a gated pair costs its distance over
# the distance gate plus its turn over the orientation gate; it is matched only where that sum is
# below 1 (below leaving both unmatched), and one good match is preferred over two poor ones
UNMATCHED_COST = 0.5


@dataclass
class TrackConfig:
    """Settings of the tracker (chosen on a validation split of the LAPA training frames,
    ``docs/design/pose-learning.md`` section 12).

    Attributes
    ----------
    full_every : int
        A full-frame detection every this many frames (1: every frame, i.e. detection per frame).
    max_tracks : int
        Tools reported per frame at most (best scores first), as ``pose detect --top``.
    threshold : float
        A detection scoring below is no tool: it neither starts nor continues a track.
    overlap : float
        NMS IoU threshold, also between the detections of two tracks.
    window_px : float
        Half side of the window of a track's centre, in pixels, beyond the distance its prediction
        moved since the last frame.
    level_range : int
        Pyramid levels searched on each side of the track's level.
    angle_range_deg : float
        Shaft segments searched within this many degrees of the track's orientation.
    drop : float
        A track whose window score falls more than this below its running score triggers a
        full-frame detection of the frame.
    score_memory : float
        Weight of the newest score in the running score (exponential average), in ``(0, 1]``.
    max_missed : int
        Frames a lost track keeps its id.
    gate_px : float
        A full-frame detection farther than this from a track's prediction is not that track.
    gate_angle_deg : float
        Nor is one whose shaft orientation differs from the track's by more than this.
    smoothing : {"one_euro", "kalman", "none"}
        How the reported keypoints are smoothed: a One-Euro filter per keypoint, the Kalman filter's
        estimate of the centre (the other keypoints moved with it), or not at all.
    min_cutoff : float
        One-Euro cut-off at rest, cycles per frame.
    beta : float
        One-Euro cut-off increase per pixel per frame of speed (keypoints).
    beta_angle : float
        The same per radian per frame (the shaft's orientation).
    process_px : float
        Kalman acceleration noise, pixels per frame squared.
    measurement_px : float
        Kalman measurement noise, pixels.
    separation_px : float or None
        Two tracks' window searches may not take the same tool: with None a candidate whose box
        overlaps a track's detection by more than ``overlap`` is that track's; with a distance, one
        whose centre lies nearer than this to that track's centre (two tools whose shafts cross
        have overlapping boxes but distinct centres).
    refine_deg : float or None
        The detector's shaft refinement (:func:`surgvision.pose.detect.detect`'s ``refine_deg``):
        the axis of a band along the pooled shaft in the image, where it lies within this many
        degrees of the pooled orientation; None: the pooled orientation.
    spare_gate : float or None
        Where a window's best candidate is another track's tool, a lesser one is this track's only
        within this squared Mahalanobis distance of its Kalman prediction (9.21: 99 % of a 2-D
        normal); else the track is taken as hidden behind the other tool and coasts. None: any.
    reassign : bool
        At most ``max_tracks`` tracks (lost ones included): a full-frame detection that matches no
        track starts one only while there is room, else it is the tool of a lost track of the same
        orientation (within ``gate_angle_deg``) that scored at most ``drop`` above it (that track
        keeps its id, its motion restarts). False: every unmatched detection starts a track.
    nms : {"tool", "box"}
        The detector's NMS (:func:`surgvision.pose.detect.detect`'s ``nms``): ``"tool"`` keeps two
        tools whose boxes overlap while their end-effector windows do not (crossing shafts).
    """

    full_every: int = 5
    max_tracks: int = 2
    threshold: float = -np.inf
    overlap: float = 0.2
    window_px: float = 16.0
    level_range: int = 2
    angle_range_deg: float = 15.0
    drop: float = 0.5
    score_memory: float = 0.3
    max_missed: int = 15
    gate_px: float = 60.0
    gate_angle_deg: float = 45.0
    smoothing: str = "one_euro"
    min_cutoff: float = 0.2
    beta: float = 0.05
    beta_angle: float = 5.0
    process_px: float = 2.0
    measurement_px: float = 4.0
    refine_deg: float | None = 15.0
    separation_px: float | None = 24.0
    nms: str = "tool"
    spare_gate: float | None = 9.21
    reassign: bool = True

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        """Check every setting; raise :class:`InputError` naming the field.

        Raises
        ------
        InputError
            For a count below 1 (``full_every``, ``max_tracks``) or below 0 (``level_range``,
            ``max_missed``), a distance, angle, weight or noise that is not positive where it must be,
            an ``overlap`` outside ``[0, 1)``, a NaN ``threshold`` or an unknown ``smoothing``.
        """
        for k in ("full_every", "max_tracks"):
            v = getattr(self, k)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
                raise InputError(f"must be an integer >= 1, got {v!r}", field=k)
        for k in ("level_range", "max_missed"):
            v = getattr(self, k)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 0:
                raise InputError(f"must be an integer >= 0, got {v!r}", field=k)
        for k in ("window_px", "angle_range_deg", "gate_px", "gate_angle_deg", "min_cutoff", "process_px",
                  "measurement_px", "score_memory"):
            v = getattr(self, k)
            if not isinstance(v, (int, float)) or not np.isfinite(v) or v <= 0:
                raise InputError(f"must be a positive number, got {v!r}", field=k)
        if self.score_memory > 1:
            raise InputError(f"must be in (0, 1], got {self.score_memory}", field="score_memory")
        for k in ("drop", "beta", "beta_angle"):
            v = getattr(self, k)
            if not isinstance(v, (int, float)) or not np.isfinite(v) or v < 0:
                raise InputError(f"must be a number >= 0, got {v!r}", field=k)
        if not isinstance(self.overlap, (int, float)) or not 0 <= self.overlap < 1:
            raise InputError(f"must be in [0, 1), got {self.overlap!r}", field="overlap")
        if not isinstance(self.threshold, (int, float)) or np.isnan(self.threshold):
            raise InputError(f"must be a number, got {self.threshold!r}", field="threshold")
        if self.separation_px is not None and (isinstance(self.separation_px, bool)
                                               or not isinstance(self.separation_px, (int, float))
                                               or not self.separation_px > 0):
            raise InputError(f"must be None or a positive distance, got {self.separation_px!r}",
                             field="separation_px")
        r = self.refine_deg
        if r is not None and (isinstance(r, bool) or not isinstance(r, (int, float)) or not 0 < r <= 90):
            raise InputError(f"must be None or a number in (0, 90] degrees, got {r!r}", field="refine_deg")
        if not isinstance(self.reassign, bool):
            raise InputError(f"must be true or false, got {self.reassign!r}", field="reassign")
        if self.spare_gate is not None and (isinstance(self.spare_gate, bool)
                                            or not isinstance(self.spare_gate, (int, float))
                                            or not self.spare_gate > 0):
            raise InputError(f"must be None or a positive number, got {self.spare_gate!r}", field="spare_gate")
        if self.nms not in NMS_RULES:
            raise InputError(f"must be one of {', '.join(NMS_RULES)}, got {self.nms!r}", field="nms")
        if self.smoothing not in SMOOTHING:
            raise InputError(f"must be one of {', '.join(SMOOTHING)}, got {self.smoothing!r}", field="smoothing")

    def to_dict(self) -> dict:
        """The settings as a JSON-ready dict (``threshold`` -inf as None)."""
        d = asdict(self)
        d["threshold"] = None if not np.isfinite(self.threshold) else float(self.threshold)
        return d

    @classmethod
    def from_mapping(cls, m: dict) -> "TrackConfig":
        """Settings from a mapping (a ``None`` threshold is -inf).

        Parameters
        ----------
        m : dict
            Any subset of the fields.

        Returns
        -------
        TrackConfig

        Raises
        ------
        InputError
            For an unknown key or an invalid value.
        """
        known = {f.name for f in fields(cls)}
        bad = sorted(set(m) - known)
        if bad:
            raise InputError(f"unknown tracking settings {bad}", field=bad[0])
        m = dict(m)
        if m.get("threshold", 0) is None:
            m["threshold"] = -np.inf
        return cls(**m)


class Kalman:
    """Constant-velocity Kalman filter of a point ``(x, y)``: state ``(x, y, vx, vy)``, one step per
    frame, white-noise acceleration of ``q`` px / frame^2, measurement noise ``r`` px."""

    F = np.array([[1.0, 0, 1, 0], [0, 1, 0, 1], [0, 0, 1, 0], [0, 0, 0, 1]])
    H = np.array([[1.0, 0, 0, 0], [0, 1, 0, 0]])

    def __init__(self, xy, q: float, r: float):
        self.x = np.array([xy[0], xy[1], 0.0, 0.0])
        self.P = np.diag([r * r, r * r, 100.0, 100.0])  # speed unknown at birth: up to ~10 px / frame
        g = np.array([[0.5, 0], [0, 0.5], [1, 0], [0, 1]])
        self.Q = g @ g.T * q * q
        self.R = np.eye(2) * r * r

    def predict(self) -> np.ndarray:
        """Advance one frame; returns the predicted ``(x, y)``."""
        self.x = self.F @ self.x
        self.P = self.F @ self.P @ self.F.T + self.Q
        return self.x[:2].copy()

    def distance2(self, xy) -> float:
        """Squared Mahalanobis distance of a measured ``(x, y)`` from the prediction (under the
        innovation covariance ``H P H' + R``; chi-square with 2 degrees of freedom)."""
        y = np.asarray(xy, float) - self.H @ self.x
        S = self.H @ self.P @ self.H.T + self.R
        return float(y @ np.linalg.solve(S, y))

    def update(self, xy) -> np.ndarray:
        """Fuse a measured ``(x, y)``; returns the estimate."""
        y = np.asarray(xy, float) - self.H @ self.x
        S = self.H @ self.P @ self.H.T + self.R
        K = self.P @ self.H.T @ np.linalg.inv(S)
        self.x = self.x + K @ y
        self.P = (np.eye(4) - K @ self.H) @ self.P
        return self.x[:2].copy()


class OneEuro:
    """One-Euro filter (module reference [1]) of an array of values, one step per frame: a low-pass
    whose cut-off grows with the filtered speed, so a resting value is smoothed strongly and a fast
    one follows with little lag. NaN values pass through and restart their element.

    Parameters
    ----------
    min_cutoff : float
        Cut-off at rest, cycles per frame.
    beta : float
        Cut-off increase per unit of speed (per frame).
    d_cutoff : float
        Cut-off of the speed estimate, cycles per frame.
    """

    def __init__(self, min_cutoff: float, beta: float, d_cutoff: float = 0.3):
        self.min_cutoff, self.beta, self.d_cutoff = float(min_cutoff), float(beta), float(d_cutoff)
        self.x = None
        self.dx = None

    @staticmethod
    def _alpha(cutoff):
        tau = 1.0 / (2 * np.pi * cutoff)
        return 1.0 / (1.0 + tau)  # one frame per step

    def __call__(self, value) -> np.ndarray:
        v = np.asarray(value, float)
        if self.x is None or self.x.shape != v.shape:
            self.x, self.dx = v.copy(), np.zeros_like(v)
            return v.copy()
        fresh = ~np.isfinite(self.x) & np.isfinite(v)
        dv = np.where(np.isfinite(v) & np.isfinite(self.x), v - self.x, 0.0)
        a_d = self._alpha(self.d_cutoff)
        self.dx = a_d * dv + (1 - a_d) * self.dx
        a = self._alpha(self.min_cutoff + self.beta * np.abs(self.dx))
        out = a * v + (1 - a) * self.x
        out = np.where(fresh | ~np.isfinite(self.x), v, out)
        self.dx = np.where(fresh, 0.0, self.dx)
        self.x = out
        return out.copy()


@dataclass
class Track:
    """One tracked tool.

    Attributes
    ----------
    id : int
        The track id (1, 2, ... in order of birth), kept while the tool is tracked or lost.
    kalman : Kalman
        The centre's motion.
    detection : ToolDetection
        The last detection (as detected, not smoothed).
    score : float
        Running score (exponential average of the detections' scores).
    missed : int
        Frames since it was last found (0: found in this frame).
    age : int
        Frames since birth.
    """

    id: int
    kalman: Kalman
    detection: ToolDetection
    score: float
    missed: int = 0
    age: int = 0
    filter: OneEuro | None = None
    angle_filter: OneEuro | None = None
    predicted: np.ndarray = field(default_factory=lambda: np.zeros(2))
    step: float = 0.0


@dataclass
class TrackedTool:
    """What the tracker reports for one tool in one frame.

    Attributes
    ----------
    track_id : int
        The track's id.
    detection : ToolDetection
        The detection with smoothed keypoints, shaft ending, orientation, entry point and box.
    raw : ToolDetection
        The detection as the detector gave it.
    """

    track_id: int
    detection: ToolDetection
    raw: ToolDetection


def _centre(det, ci: int | None) -> np.ndarray:
    """The tool centre of a detection: its ``center`` keypoint (row ``ci``), else its box centre."""
    c = det.keypoints[ci] if ci is not None else np.full(2, np.nan)
    return c if np.all(np.isfinite(c)) else det.box.mean(axis=0)


def _angle_diff(a, b) -> float:
    return float(abs((a - b + np.pi) % (2 * np.pi) - np.pi))


class Tracker:
    """Tracking by detection over the frames of one video (module docstring).

    Parameters
    ----------
    model : RPMModel
        The detector's model.
    config : TrackConfig, optional
        Settings (default :class:`TrackConfig`).

    Attributes
    ----------
    stats : dict
        ``frames``, ``full`` (full-frame detections), ``triggered`` (of them, triggered by a score
        drop or a lost track), ``window`` (window searches), ``births``, ``refound``; and ``seconds``
        spent in full-frame and window searches.
    """

    def __init__(self, model, config: TrackConfig | None = None):
        self.model = model
        self.cfg = config or TrackConfig()
        self.cfg.validate()
        names = list(model.keypoint_names)
        self.ci = names.index("center") if "center" in names else None
        self.tracks: list[Track] = []
        self.next_id = 1
        self.frame = 0
        self.last_full = None
        self.shape = None
        self.stats = {"frames": 0, "full": 0, "triggered": 0, "window": 0, "births": 0, "refound": 0,
                      "reassigned": 0, "seconds_full": 0.0, "seconds_window": 0.0}
        self._restart: set[int] = set()  # tracks given a tool by elimination in this frame

    # -- the steps of one frame -------------------------------------------------------------------
    def step(self, frame) -> list[TrackedTool]:
        """Track the tools into the next frame.

        Parameters
        ----------
        frame : (H, W[, 3]) array_like
            The frame, RGB or grey, of the same size as the first.

        Returns
        -------
        list of TrackedTool
            The tools found in this frame, best running score first, at most ``max_tracks``.

        Raises
        ------
        InputError
            For a frame of another size than the first (field ``shape``).
        """
        img = np.asarray(frame)
        if self.shape is None:
            self.shape = img.shape[:2]
        elif img.shape[:2] != self.shape:
            raise InputError(f"frame is {img.shape[1]} x {img.shape[0]} px, the video's first "
                             f"{self.shape[1]} x {self.shape[0]}", field="shape")
        with one_blas_thread():  # once for the frame's searches, not once per search
            return self._step(img)

    def _step(self, img) -> list[TrackedTool]:
        cfg = self.cfg
        for t in self.tracks:
            before = t.kalman.x[:2].copy()
            t.predicted = t.kalman.predict()
            t.step = float(np.hypot(*(t.predicted - before)))
        full = (not any(t.missed == 0 for t in self.tracks) or self.last_full is None
                or self.frame - self.last_full >= cfg.full_every)
        found = {}
        if not full:
            t0 = time.perf_counter()
            found, trigger = self._window_search(img)
            self.stats["seconds_window"] += time.perf_counter() - t0
            if trigger:
                full = True
                self.stats["triggered"] += 1
        if full:
            t0 = time.perf_counter()
            found = self._full_search(img)
            self.stats["seconds_full"] += time.perf_counter() - t0
            self.stats["full"] += 1
            self.last_full = self.frame
        out = self._update(found)
        self._restart.clear()
        self.frame += 1
        self.stats["frames"] += 1
        return out

    def skip(self) -> None:
        """A frame that could not be read: time moves on (the tracks' predictions advance), nothing
        is searched or reported."""
        for t in self.tracks:
            t.kalman.predict()
        self.frame += 1

    def _window(self, t: Track) -> Window:
        cfg, m = self.cfg, self.model
        half = cfg.window_px + t.step + 2.0 * min(t.missed, 5) * cfg.window_px / 2
        c = t.predicted
        lev = t.detection.level
        levels = tuple(k for k in range(lev - cfg.level_range, lev + cfg.level_range + 1) if 0 <= k < m.n_levels)
        direction = None
        if t.detection.angle is not None:
            direction = (t.detection.angle, np.radians(cfg.angle_range_deg))
        return Window((c[0] - half, c[1] - half, c[0] + half, c[1] + half), levels, None, direction)

    def _window_search(self, img):
        """Each track in its window, best running score first; a candidate that is the tool of a
        track served before is passed over, and a lost track (or one whose window's best is another
        track's tool) takes a candidate only near its prediction (``spare_gate``). Returns
        ``(found, trigger)``."""
        cfg, m = self.cfg, self.model
        order = sorted(self.tracks, key=lambda t: -t.score)
        windows = {t.id: self._window(t) for t in order}
        pyr = window_pyramid(m, img, list(windows.values()))
        found, taken, trigger = {}, [], False
        for t in order:
            cands, _ = detect(m, img, threshold=cfg.threshold, overlap=cfg.overlap, max_per_level=WINDOW_CANDIDATES,
                              pyramid=pyr, window=windows[t.id], refine_deg=cfg.refine_deg, nms=cfg.nms)
            self.stats["window"] += 1
            best = next((d for d in cands if not self._duplicate(d, taken)), None)
            if (best is not None and (best is not cands[0] or t.missed) and cfg.spare_gate is not None
                    and t.kalman.distance2(_centre(best, self.ci)) > cfg.spare_gate):
                # the window's best is another track's tool (this one likely behind it, a crossing), or
                # the track is lost: a candidate away from its prediction is clutter, the track coasts
                best = None
            ok = best is not None and best.score >= t.score - cfg.drop
            if ok:
                found[t.id] = best
                taken.append(best)
            elif t.missed == 0:
                trigger = True  # an active track lost its tool or its score dropped: look at the whole frame
        return found, trigger

    def _duplicate(self, det, taken) -> bool:
        """Whether ``det`` is the tool of a track served before: its box overlaps one of theirs by more
        than ``overlap``, or (``separation_px`` set) its centre lies nearer than that to one of theirs."""
        sep = self.cfg.separation_px
        if sep is None:
            return _overlaps(det, taken, self.cfg.overlap)
        c = _centre(det, self.ci)
        return any(np.hypot(*(c - _centre(o, self.ci))) < sep for o in taken)

    def _full_search(self, img):
        """A full-frame detection, matched to the tracks (Hungarian on predicted-centre distance and
        orientation, gated); the unmatched detections start tracks, or (``reassign``, no room for
        more than ``max_tracks`` tracks) are the tools of the tracks left unmatched."""
        cfg = self.cfg
        dets, _ = detect(self.model, img, threshold=cfg.threshold, overlap=cfg.overlap, refine_deg=cfg.refine_deg,
                         nms=cfg.nms)
        dets = dets[:cfg.max_tracks]
        found = {}
        free = list(range(len(dets)))
        if self.tracks and dets:
            nt, nd = len(self.tracks), len(dets)
            # a pair outside the gates cannot match; leaving a track or a detection unmatched costs
            # UNMATCHED_COST, so that the assignment does not buy a second match with a poor first one
            C = np.full((nt + nd, nd + nt), 1e9)
            C[:nt, nd:] = np.where(np.eye(nt, dtype=bool), UNMATCHED_COST, 1e9)
            C[nt:, :nd] = np.where(np.eye(nd, dtype=bool), UNMATCHED_COST, 1e9)
            C[nt:, nd:] = 0.0
            for a, t in enumerate(self.tracks):
                gate = cfg.gate_px + t.step + min(t.missed, 5) * cfg.window_px
                for b, d in enumerate(dets):
                    dist = float(np.hypot(*(_centre(d, self.ci) - t.predicted)))
                    dang = 0.0
                    if d.angle is not None and t.detection.angle is not None:
                        dang = _angle_diff(d.angle, t.detection.angle)
                    if dist <= gate and dang <= np.radians(cfg.gate_angle_deg):
                        C[a, b] = dist / gate + dang / np.radians(cfg.gate_angle_deg)
            rows, cols = linear_sum_assignment(C)
            for a, b in zip(rows, cols):
                if a < nt and b < nd and C[a, b] < 1e9:
                    found[self.tracks[a].id] = dets[b]
                    free.remove(b)
        unmatched = [t for t in self.tracks if t.id not in found]
        room = cfg.max_tracks - len(self.tracks) if cfg.reassign else len(free)
        for b in free:  # best first
            d = dets[b]
            if room > 0:
                found[-(b + 1)] = d  # a birth: negative keys, ids given in _update
                room -= 1
                continue
            # the frame holds at most max_tracks tools and the other tracks have theirs: this is the
            # tool of a lost track beyond its distance gate (a long gap, a crossing) if it keeps the
            # track's orientation and scores as the track did
            c = _centre(d, self.ci)
            lost = [t for t in unmatched if (d.score > t.score or t.missed > 0 and d.score >= t.score - cfg.drop)
                    and (d.angle is None or t.detection.angle is None
                         or _angle_diff(d.angle, t.detection.angle) <= np.radians(cfg.gate_angle_deg))]
            if lost:
                t = min(lost, key=lambda t: float(np.hypot(*(c - t.predicted))))
                unmatched.remove(t)
                found[t.id] = d
                self._restart.add(t.id)
        return found

    def _update(self, found) -> list[TrackedTool]:
        cfg = self.cfg
        live = []
        for t in self.tracks:
            d = found.get(t.id)
            if d is None:
                t.missed += 1
            elif t.id in self._restart:  # reassigned: its motion and smoothing start afresh at the tool
                self.stats["reassigned"] += 1
                t.kalman = Kalman(_centre(d, self.ci), cfg.process_px, cfg.measurement_px)
                t.filter = t.angle_filter = None
                t.missed = 0
                t.detection = d
                t.score = float(d.score)
            else:
                if t.missed:
                    self.stats["refound"] += 1
                    t.filter = t.angle_filter = None  # smoothing starts afresh after a gap
                t.missed = 0
                t.detection = d
                t.kalman.update(_centre(d, self.ci))
                t.score = cfg.score_memory * d.score + (1 - cfg.score_memory) * t.score
            t.age += 1
            if t.missed <= cfg.max_missed:
                live.append(t)
        for key in sorted(k for k in found if k < 0):
            d = found[key]
            t = Track(self.next_id, Kalman(_centre(d, self.ci), cfg.process_px, cfg.measurement_px), d, float(d.score))
            self.next_id += 1
            self.stats["births"] += 1
            live.append(t)
        self.tracks = live
        active = sorted((t for t in live if t.missed == 0), key=lambda t: -t.score)[:cfg.max_tracks]
        return [TrackedTool(t.id, self._smoothed(t), t.detection) for t in active]

    def _smoothed(self, t: Track) -> ToolDetection:
        """The track's detection with its keypoints smoothed (``smoothing``); the shaft's entry point
        is recomputed from the smoothed ending and orientation, the box and skeleton move with the
        centre."""
        cfg, d = self.cfg, t.detection
        if cfg.smoothing == "none":
            return d
        raw_c = _centre(d, self.ci)
        pts = np.vstack([d.keypoints, d.shaft_end[None] if d.shaft_end is not None else np.full((1, 2), np.nan)])
        if cfg.smoothing == "kalman":
            sm = pts + (t.kalman.x[:2] - raw_c)
        else:
            if t.filter is None:
                t.filter = OneEuro(cfg.min_cutoff, cfg.beta)
            sm = t.filter(pts)
        out = copy.copy(d)
        out.keypoints = sm[:-1]
        shift = _centre(out, self.ci) - raw_c
        out.box = d.box + shift
        out.skeleton = [p + shift for p in d.skeleton]
        if d.shaft_end is not None:
            out.shaft_end = sm[-1]
            ang = d.angle
            if cfg.smoothing == "one_euro":
                if t.angle_filter is None:
                    t.angle_filter = OneEuro(cfg.min_cutoff, cfg.beta_angle)
                prev = t.angle_filter.x
                a = ang if prev is None else float(prev[0]) + np.angle(np.exp(1j * (ang - float(prev[0]))))
                ang = float(t.angle_filter(np.array([a]))[0])
            out.angle = float(np.angle(np.exp(1j * ang)))
            box = frame_box(self.shape)
            out.shaft_begin = ray_exit(out.shaft_end, out.angle, box)
            if "shaft_begin" in self.model.keypoint_names:
                out.keypoints = out.keypoints.copy()
                out.keypoints[list(self.model.keypoint_names).index("shaft_begin")] = out.shaft_begin
        return out


def window_pyramid(model, image, windows):
    """The features the window searches read: their levels only, and on each level only the cells
    :func:`surgvision.pose.detect.search_region` names (the union over the windows). FHOG runs on
    one thread: a few small crops are too little work to start threads for, and on a loaded machine
    waiting for them cost several times the work (``docs/design/pose-learning.md``).

    Parameters
    ----------
    model : RPMModel
        The model.
    image : (H, W[, 3]) array_like
        The frame.
    windows : list of Window
        The searches of this frame.

    Returns
    -------
    FeaturePyramid
        Levels not searched are None; the other cells of a searched level are 0.
    """
    img = np.asarray(image)
    regions = {}
    for w in windows:
        for k in w.levels:
            r = search_region(model, img.shape, w, k)
            if r is None:
                r = (0, 0, 0, 0)
            if k in regions:
                a = regions[k]
                r = (min(a[0], r[0]), max(a[1], r[1]), min(a[2], r[2]), max(a[3], r[3])) if r[1] > r[0] else a
            regions[k] = r
    return feature_pyramid(img, model.sbin, model.n_levels, pad=tuple(model.pad), only=sorted(regions),
                           parallel=False, regions=regions)


def _overlaps(det, taken, overlap) -> bool:
    """Whether ``det``'s box overlaps one of the ``taken`` detections' boxes by more than ``overlap``."""
    for o in taken:
        keep = nms_oriented(np.stack([o.box, det.box]), [1.0, 0.0], overlap)
        if len(keep) < 2:
            return True
    return False
