"""The service's log: SQLite in WAL mode, one row per accepted session, view and event.

Every accepted request is committed before the service replies (``synchronous=FULL`` by default:
the commit is on disk and survives a power cut; with ``normal`` it survives a crash of the
service, not of the machine, and costs no fsync of its own: only the checkpoints fsync, every
:data:`CHECKPOINT_PAGES` pages of WAL, so a power cut loses at most those), and the service
rebuilds every session from the log when it starts, so a crash loses nothing that was
acknowledged. The log stores what the voting consumed (each view's location map, each hand-over's
retired polygons) beside what the client sent (pose, predictions, digests), so that a replay gives
the map the service had, exactly, as long as the voting's rules are those it was logged under (a
soft-voting session logged before its steps 3 and 4 became one assignment is re-voted with it;
``docs/formats.md``). Schema (format
``surgvision.serve_log``, version 1)::

    meta(key TEXT PRIMARY KEY, value TEXT)                 -- format, version
    sessions(seq INTEGER PRIMARY KEY, id TEXT UNIQUE, client_id TEXT UNIQUE,
             digest TEXT, config TEXT)                     -- config: the POST /sessions body
    records(seq INTEGER PRIMARY KEY, session TEXT, kind TEXT ('view' | 'event'),
            client_id TEXT, digest TEXT, body TEXT, ack TEXT, UNIQUE(session, client_id))
"""

from __future__ import annotations

import collections
import json
import operator
import sqlite3
import threading
import time
from pathlib import Path

import numpy as np
import pydantic_core

from surgvision.errors import InputError
from surgvision.mapping.locmap import ViewMap

FORMAT = "surgvision.serve_log"
VERSION = 1
FILENAME = "surgvision.sqlite"
SYNC = ("full", "normal")
CHECKPOINT_PAGES = 64  # the WAL size (4 kB pages) at which a commit checkpoints: about 10 views; see Store
#: commits over which :attr:`Store.commit_s` takes its median: about three checkpoints' worth (one every
#: ~10 commits), so that their longer commits do not move it
COMMIT_WINDOW = 32

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS sessions (
    seq INTEGER PRIMARY KEY AUTOINCREMENT, id TEXT NOT NULL UNIQUE, client_id TEXT UNIQUE,
    digest TEXT NOT NULL, config TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS records (
    seq INTEGER PRIMARY KEY AUTOINCREMENT, session TEXT NOT NULL REFERENCES sessions(id),
    kind TEXT NOT NULL CHECK (kind IN ('view', 'event')), client_id TEXT NOT NULL, digest TEXT NOT NULL,
    body TEXT NOT NULL, ack TEXT NOT NULL, UNIQUE (session, client_id));
"""


def dumps(value) -> str:
    """JSON text of a record body: what ``json.dumps(value, allow_nan=False)`` writes, read back.

    The same values (floats bit for bit: the shortest text that reads back as the same double)
    by pydantic's serializer, which takes a quarter of ``json.dumps``'s time on a view's 15 kB of
    floats; the text itself may differ (separators, ``1e-07`` as ``1e-7``, UTF-8 unescaped). A
    NaN or infinity is refused as ``json.dumps`` refuses it: the log holds standard JSON only.

    Parameters
    ----------
    value : dict
        JSON-able: dicts with str keys, lists, str, int, float, bool, None.

    Returns
    -------
    str

    Raises
    ------
    ValueError
        A float that is NaN or infinite.
    """
    text = pydantic_core.to_json(value, inf_nan_mode="constants")
    if b"NaN" in text or b"Infinity" in text:  # or a string holding the word: json.dumps decides
        return json.dumps(value, allow_nan=False)
    return text.decode()


def viewmap_to_dict(vm: ViewMap) -> dict:
    """A view's location map as JSON (floats keep every bit: JSON writes their shortest repr).

    Parameters
    ----------
    vm : ViewMap

    Returns
    -------
    dict
        ``view_id``, ``corners`` (N x 4 x 2, mm), ``class_ids``, ``scores``, ``det_index``,
        ``rejected``, ``class_scores`` (N rows of K probabilities or null, or null) and
        ``footprint`` (4 x 2, mm, or null): the last two are what soft voting reads.
    """
    dist = None
    if vm.class_scores is not None:  # a row of NaN (no class_scores) as null: JSON has no NaN
        given = np.isfinite(vm.class_scores).all(axis=1).tolist()
        dist = [row if ok else None for row, ok in zip(vm.class_scores.tolist(), given)]
    return {"view_id": int(vm.view_id), "corners": vm.corners.tolist(), "class_ids": vm.class_ids.tolist(),
            "scores": vm.scores.tolist(), "det_index": vm.det_index.tolist(), "rejected": vm.rejected,
            "class_scores": dist, "footprint": None if vm.footprint is None else vm.footprint.tolist()}


def viewmap_from_dict(d, n_classes: int, source=None, field: str = "viewmap") -> ViewMap:
    """Read back :func:`viewmap_to_dict`, every field checked.

    Parameters
    ----------
    d : dict
    n_classes : int
        Size of the session's class set.
    source : str or Path, optional
        The log file, named in errors.
    field : str
        Where ``d`` is in the log, named in errors.

    Returns
    -------
    ViewMap

    Raises
    ------
    InputError
        A missing key, a wrong shape, a non-finite coordinate, or a class id outside the set.
    """
    try:
        corners = np.asarray(d["corners"], dtype=float).reshape(-1, 4, 2)
        cls = np.asarray(d["class_ids"], dtype=np.int64).reshape(-1)
        scores = np.asarray(d["scores"], dtype=float).reshape(-1)
        det = np.asarray(d["det_index"], dtype=np.int64).reshape(-1)
        vid, rejected = int(d["view_id"]), list(d["rejected"])
        dist = d.get("class_scores")
        if dist is not None:
            rows = [[np.nan] * n_classes if r is None else r for r in dist]
            dist = np.array(rows, dtype=float).reshape(-1, n_classes)
        foot = d.get("footprint")
        foot = None if foot is None else np.asarray(foot, dtype=float).reshape(4, 2)
    except (KeyError, TypeError, ValueError) as e:
        raise InputError(f"unreadable view map: {e}", source, field) from None
    if dist is not None and (len(dist) != len(corners) or (dist[np.isfinite(dist)] < 0).any()):
        raise InputError("class_scores disagree with the polygons or hold negative values", source,
                         f"{field}.class_scores")
    if foot is not None and not np.all(np.isfinite(foot)):
        raise InputError("non-finite footprint", source, f"{field}.footprint")
    if not (len(corners) == len(cls) == len(scores) == len(det)) or not np.all(np.isfinite(corners)):
        raise InputError("view map arrays disagree in length or hold non-finite corners", source, field)
    if len(cls) and (cls.min() < 0 or cls.max() >= n_classes):
        raise InputError(f"class id outside 0..{n_classes - 1}", source, f"{field}.class_ids")
    for i, r in enumerate(rejected):
        if not isinstance(r, dict) or not {"det_index", "class_id", "score", "reason"} <= set(r):
            raise InputError("expected det_index, class_id, score and reason", source, f"{field}.rejected[{i}]")
        if not isinstance(r["class_id"], int) or not 0 <= r["class_id"] < n_classes:
            raise InputError("class id outside the set", source, f"{field}.rejected[{i}].class_id")
    return ViewMap(vid, corners, cls, scores, det, rejected, class_scores=dist, footprint=foot)


class _Pending:
    """A row waiting for the group commit of :meth:`Store._commit`."""

    __slots__ = ("sql", "args", "done", "error")

    def __init__(self, sql: str, args: tuple):
        self.sql, self.args, self.done, self.error = sql, args, False, None


class Store:
    """The SQLite log of one service (``DATA/surgvision.sqlite``).

    Parameters
    ----------
    path : str or Path
        The database file; created with its folder when missing.
    sync : {"full", "normal"}
        SQLite's ``synchronous`` in WAL mode: ``full`` fsyncs every commit (an acknowledged request
        survives a power cut); ``normal`` leaves the WAL to the operating system (it survives a
        crash or kill of the service, not of the machine).
    checkpoint_pages : int, optional
        The WAL size in pages at which a commit checkpoints it (SQLite's ``wal_autocheckpoint``);
        None: :data:`CHECKPOINT_PAGES`. The checkpoint runs inside that commit's request, and its
        cost grows with the pages it copies: 64 pages (about 10 views; a view's record and index
        take 5-8 pages) bound it at 2-3.5 ms, where SQLite's default of 1000 took 7-11 ms, at the
        price of a mean commit about 0.1 ms dearer (``surgvision bench serve``, ``log_commit``
        cases).

    Raises
    ------
    InputError
        The file is not an SQLite database, a log of another format or version, or
        ``checkpoint_pages`` not an integer in 1 .. 2**31 - 1.
    """

    def __init__(self, path, sync: str = "full", checkpoint_pages: int | None = None):
        if sync not in SYNC:
            raise InputError(f"expected one of {', '.join(SYNC)}, got {sync!r}", field="sync")
        try:  # SQLite reads a number beyond 2**31 - 1 as 0: no automatic checkpoint at all
            pages = CHECKPOINT_PAGES if checkpoint_pages is None else operator.index(checkpoint_pages)
        except TypeError:
            pages = 0
        if isinstance(checkpoint_pages, bool) or not 1 <= pages <= 2**31 - 1:
            raise InputError(f"expected a positive number of pages up to 2**31 - 1, got {checkpoint_pages!r}",
                             field="checkpoint_pages")
        self.path = Path(path)
        self.sync = sync
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()  # the connection: one transaction at a time
        self._durations: collections.deque = collections.deque(maxlen=COMMIT_WINDOW)
        self._commit_s = 0.0  # their median, updated under _lock: read by the event loop without it
        self._queue_lock = threading.Lock()  # rows waiting for the next group commit
        self._queue: list = []
        try:
            self._db = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False)
            mode = self._db.execute("PRAGMA journal_mode=WAL").fetchone()[0]
            self._db.execute(f"PRAGMA synchronous={sync.upper()}")
            got = self._db.execute(f"PRAGMA wal_autocheckpoint={int(pages)}").fetchone()[0]
            self._db.execute("PRAGMA foreign_keys=ON")
            self._db.executescript(_SCHEMA)
            meta = dict(self._db.execute("SELECT key, value FROM meta").fetchall())
        except sqlite3.DatabaseError as e:
            raise InputError(f"not a surgvision log: {e}", source=self.path) from None
        if mode != "wal":
            raise InputError(f"cannot switch the log to WAL mode (journal_mode is {mode!r})", source=self.path)
        if got != pages:
            raise InputError(f"SQLite set wal_autocheckpoint to {got}, not {pages}", source=self.path,
                             field="checkpoint_pages")
        if not meta:
            with self._lock:
                self._db.execute("BEGIN IMMEDIATE")
                self._db.executemany("INSERT INTO meta VALUES (?, ?)", [("format", FORMAT), ("version", str(VERSION))])
                self._db.execute("COMMIT")
        elif meta.get("format") != FORMAT or meta.get("version") != str(VERSION):
            raise InputError(f"expected format {FORMAT} version {VERSION}, got {meta.get('format')!r} "
                             f"version {meta.get('version')!r}", self.path, "meta")

    def _commit(self, sql: str, args: tuple) -> None:
        """Insert one row and return once it is committed; concurrent callers share one commit.

        Group commit: with ``synchronous=FULL`` each commit costs an fsync (milliseconds), so
        requests of other sessions that arrive while one commit is on its way to disk queue up, and
        whichever caller takes the lock next commits every queued row in one transaction, one fsync.
        Each row has its own savepoint: a row that fails is rolled back alone and its caller gets the
        error; the others are committed. No caller returns before its row is on disk.
        """
        mine = _Pending(sql, args)
        with self._queue_lock:
            self._queue.append(mine)
        with self._lock:
            if not mine.done:
                with self._queue_lock:
                    batch, self._queue = self._queue, []
                self._write(batch)
        if mine.error is not None:
            raise mine.error

    @property
    def commit_s(self) -> float:
        """Seconds a commit of this log takes of late: the median of the last :data:`COMMIT_WINDOW`
        (0 before the first). What a request that commits on the server's event loop blocks it for."""
        return self._commit_s

    def _write(self, batch: list) -> None:
        db = self._db
        t0 = time.perf_counter()
        try:
            db.execute("BEGIN IMMEDIATE")
            for p in batch:
                db.execute("SAVEPOINT row")
                try:
                    db.execute(p.sql, p.args)
                except sqlite3.Error as e:
                    db.execute("ROLLBACK TO row")
                    p.error = e
                db.execute("RELEASE row")
            db.execute("COMMIT")
        except BaseException as e:
            if db.in_transaction:
                db.execute("ROLLBACK")
            for p in batch:
                p.error = p.error or e
        finally:
            self._durations.append(time.perf_counter() - t0)
            d = sorted(self._durations)
            self._commit_s = d[len(d) // 2]
            for p in batch:
                p.done = True

    def add_session(self, sid: str, client_id: str | None, digest: str, config: dict) -> None:
        """Commit a new session (returns once it is on disk).

        Parameters
        ----------
        sid : str
            Session id.
        client_id : str or None
            Its idempotency key.
        digest : str
            SHA-256 of the request body.
        config : dict
            The ``POST /sessions`` body as validated.
        """
        self._commit("INSERT INTO sessions (id, client_id, digest, config) VALUES (?, ?, ?, ?)",
                     (sid, client_id, digest, json.dumps(config, allow_nan=False)))

    def add_record(self, sid: str, kind: str, client_id: str, digest: str, body: dict, ack: dict) -> None:
        """Commit an accepted view or event (returns once it is on disk).

        Parameters
        ----------
        sid : str
            Session id.
        kind : {"view", "event"}
        client_id : str
            The request's idempotency key.
        digest : str
            SHA-256 of the request body.
        body : dict
            What the replay applies (see the module docstring).
        ack : dict
            The reply, given again to a retry.
        """
        self._commit("INSERT INTO records (session, kind, client_id, digest, body, ack) VALUES (?, ?, ?, ?, ?, ?)",
                     (sid, kind, client_id, digest, dumps(body), json.dumps(ack)))

    def read(self):
        """Every session and record, in the order committed.

        Returns
        -------
        sessions : list of tuple
            ``(id, client_id, digest, config dict)``.
        records : list of tuple
            ``(seq, session id, kind, client_id, digest, body dict, ack dict)``.

        Raises
        ------
        InputError
            A row whose JSON does not parse (the field names the row).
        """
        with self._lock:
            srows = self._db.execute("SELECT id, client_id, digest, config FROM sessions ORDER BY seq").fetchall()
            rrows = self._db.execute("SELECT seq, session, kind, client_id, digest, body, ack FROM records "
                                     "ORDER BY seq").fetchall()
        sessions, records = [], []
        for sid, cid, dig, cfg in srows:
            sessions.append((sid, cid, dig, self._json(cfg, f"sessions[id={sid}].config")))
        for seq, sid, kind, cid, dig, body, ack in rrows:
            records.append((seq, sid, kind, cid, dig, self._json(body, f"records[seq={seq}].body"),
                            self._json(ack, f"records[seq={seq}].ack")))
        return sessions, records

    def _json(self, text, field):
        try:
            d = json.loads(text)
        except (TypeError, ValueError) as e:
            raise InputError(f"corrupt JSON: {e}", self.path, field) from None
        if not isinstance(d, dict):
            raise InputError("expected a JSON object", self.path, field)
        return d

    def close(self) -> None:
        """Close the database (a checkpoint folds the WAL back into the file)."""
        with self._lock:
            self._db.close()
