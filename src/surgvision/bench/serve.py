"""``surgvision bench serve``: views per second and latency of the map service on loopback.

The service runs as it does in the OR: ``surgvision serve`` in its own process (uvicorn, SQLite
log with ``synchronous=FULL``), clients sending simulated robot views over HTTP on 127.0.0.1, each
view a new request on a kept-alive connection, the time of each from send to acknowledgement.
Sessions are tables of 15 views (detector profile M1, about 18 predictions per view); the views
of a few simulated captures are replayed into as many sessions as the count needs. Cases:

- ``views_predictions_1_client_sync_S``: one robot, predictions given (no server-side detection),
  no depth (every corner lifted by the table plane): the issue's target, p99 <= 20 ms and
  >= 200 views/s.
- ``views_predictions_4_clients_sync_S``: four robots at once into four sessions (throughput).
- ``views_predictions_depth_1_client_sync_full``: as a robot would send them, with its depth PNG.
- ``views_predictions_4_robots_200_per_s_sync_S``: **the issue's target** (>= 200 views/s accepted
  with p99 <= 20 ms): four robots, each its own process, together offering 200 views/s (one view
  every 20 ms each, their schedules staggered), predictions given. Open loop: a view's latency
  runs from the moment it was due, not from when it was sent, so a late answer also delays (and
  is charged to) the views queued behind it (no coordinated omission). The rate is the views
  acknowledged within each robot's schedule (n views due every 20 ms span n x 20 ms), per second
  of it: 200 views/s when every answer comes within one interval (20 ms, the p99 target) of its
  due time, fewer when the service falls behind. (Views over the time to the last answer would
  read 199.x even then: the last answer comes a latency after the schedule's last due time, and
  the robots' staggered starts add to it.) The closed-loop cases above measure something else:
  one robot waiting for each answer before the next view cannot exceed 1 / latency (an fsync per
  commit included), and four that never pause measure saturation,
  where latency is queueing by construction (Little's law: 4 clients at 200 views/s wait 20 ms
  on average).

- ``log_commit_sync_S``: the log alone, in this process: 1000 x ``--repeats`` commits (``--quick``:
  300) of view-sized records (17 kB of JSON, 8 WAL pages with the index) one after the other,
  p50 / p99 / p99.9 / max / mean; baseline: the same commits, alternated one by one with ours, into
  a log with SQLite's default checkpoint of 1000 pages instead of
  :data:`~surgvision.serve.store.CHECKPOINT_PAGES`. The checkpoint runs inside the commit that
  triggers it, so its size is a request's worst stall. These cases have no ``views_per_s`` or
  ``meets_target``.

``S`` is the log's durability (``serve --sync``): ``full`` fsyncs every commit, ``normal`` does not.

Baseline: the same views through :class:`~surgvision.serve.service.MapService` in this process
(validation, lifting, commit, voting; no HTTP), so the ratio is what HTTP and the process hop add.
Bounded: at most ``--repeats`` x 150 views per view case (``--quick``: 32) and 60 s per case.
"""

from __future__ import annotations

import multiprocessing
import resource
import subprocess
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from surgvision.client import Client, session_body, view_bodies
from surgvision.mapping.capture import read_capture
from surgvision.serve.schema import SessionCreate, ViewCreate
from surgvision.serve.server import ensure_token, spawn, stop
from surgvision.serve.service import MapService
from surgvision.serve.store import CHECKPOINT_PAGES, Store
from surgvision.sim.detector import get_profile
from surgvision.sim.table_capture import simulate_dataset

TIME_LIMIT_S = 60.0
TARGET_P99_S = 0.020
TARGET_VIEWS_PER_S = 200.0
#: robots of the open-loop case, and the views per second they offer together
OPEN_ROBOTS = 4
SQLITE_CHECKPOINT_PAGES = 1000  # SQLite's default wal_autocheckpoint: the log cases' baseline


class _Service:
    """``surgvision serve`` in a subprocess on a free loopback port."""

    def __init__(self, data: Path, token_file: Path, sync: str):
        self.proc, self.url = spawn(data, token_file, "--sync", sync, stderr=subprocess.DEVNULL)

    def peak_rss_mb(self) -> float | None:
        try:
            for row in Path(f"/proc/{self.proc.pid}/status").read_text().splitlines():
                if row.startswith("VmHWM:"):
                    return round(int(row.split()[1]) / 1024.0, 1)
        except OSError:
            return None
        return None

    def stop(self) -> None:
        stop(self.proc)


def _captures(root: Path, n: int) -> tuple[list, list]:
    folders = simulate_dataset(root / "captures", n, 15, get_profile("M1"), seed=0, show_progress=False)
    return [read_capture(f) for f in folders], [str(f) for f in folders]


def _robot(url, token, sessions, bodies, n_views, deadline, out, start):
    """Send ``n_views`` views (15 per new session), recording each one's latency into ``out``.

    The bodies are made before ``start`` (a barrier all robots pass at once), so the rate counts
    what the service does, not the benchmark's own encoding of the captures' files.
    """
    with Client(url, token, retries=0) as c:
        c.healthz()  # the connection is open before the clock starts
        start.wait(TIME_LIMIT_S)
        k = 0
        while len(out) < n_views and time.monotonic() < deadline:
            sid = c.create_session(sessions[k % len(sessions)])
            for b in bodies[k % len(bodies)]:
                if len(out) >= n_views or time.monotonic() > deadline:
                    break
                t0 = time.perf_counter()
                c.add_view(sid, b)
                out.append(time.perf_counter() - t0)
            k += 1


def _http_case(url, token, caps, depth, n_views, clients):
    lat = [[] for _ in range(clients)]
    sessions = [session_body(c) for c in caps]
    bodies = [view_bodies(c, depth) for c in caps]
    start = threading.Barrier(clients + 1)
    deadline = time.monotonic() + TIME_LIMIT_S
    threads = [threading.Thread(target=_robot, args=(url, token, sessions[i:] + sessions[:i], bodies[i:] + bodies[:i],
                                                     n_views // clients, deadline, lat[i], start))
               for i in range(clients)]
    for t in threads:
        t.start()
    start.wait(TIME_LIMIT_S)
    t0 = time.perf_counter()
    for t in threads:
        t.join()
    wall = time.perf_counter() - t0
    all_lat = np.concatenate([np.asarray(x) for x in lat])
    return all_lat, len(all_lat) / wall


def _paced_robot(url, token, folders, n_views, rate, phase, start, queue):
    """One robot process of the open-loop case: views due every ``1 / rate`` s from the start.

    Sends views of ``folders``' captures (15 per new session) on its schedule and puts
    ``(latencies from each view's due time, views answered within the schedule's n / rate seconds)``
    on ``queue``.
    """
    caps = [read_capture(f) for f in folders]
    sessions = [session_body(c) for c in caps]
    bodies = [view_bodies(c, False) for c in caps]
    lat = []
    with Client(url, token, retries=0) as c:
        c.healthz()
        start.wait(TIME_LIMIT_S)
        t0 = time.monotonic() + phase
        k = 0
        while len(lat) < n_views and time.monotonic() < t0 + TIME_LIMIT_S:
            sid = c.create_session(sessions[k % len(sessions)])  # between views, as a robot starts a table
            for b in bodies[k % len(bodies)]:
                if len(lat) >= n_views:
                    break
                due = t0 + len(lat) / rate
                pause = due - time.monotonic()
                if pause > 0:
                    time.sleep(pause)
                c.add_view(sid, b)
                lat.append(time.monotonic() - due)
            k += 1
    queue.put((lat, answered_within_schedule(lat, rate, n_views)))


def answered_within_schedule(lat, rate: float, n_views: int) -> int:
    """Views answered by the end of a schedule of ``n_views`` due every ``1 / rate`` s.

    View ``i`` is due at ``i / rate`` and answered ``lat[i]`` later; the schedule ends at
    ``n_views / rate``, one interval after the last due time.

    Parameters
    ----------
    lat : sequence of float
        Seconds from each view's due time to its answer, in schedule order.
    rate : float
        Views per second offered.
    n_views : int
        Views in the schedule.

    Returns
    -------
    int
    """
    return sum(i / rate + x <= n_views / rate for i, x in enumerate(lat))


def _open_loop_case(url, token, folders, n_views, robots, rate):
    """``robots`` processes offering ``rate`` views/s in all; ``(latencies, acknowledged views/s)``."""
    ctx = multiprocessing.get_context("spawn")  # a fresh interpreter per robot: no state forked from ours
    start, queue = ctx.Barrier(robots + 1), ctx.Queue()
    each = rate / robots
    procs = [ctx.Process(target=_paced_robot, args=(url, token, folders[i:] + folders[:i], n_views // robots, each,
                                                    i / rate, start, queue), daemon=True) for i in range(robots)]
    for p in procs:
        p.start()
    start.wait(TIME_LIMIT_S + 60)
    got = [queue.get(timeout=2 * TIME_LIMIT_S) for _ in procs]
    for p in procs:
        p.join(10)
    lat = np.concatenate([np.asarray(g[0]) for g in got])
    return lat, sum(g[1] for g in got) * each / (n_views // robots)  # views / (n / each s), without rounding


def _in_process(root: Path, caps, depth, n_views, sync) -> np.ndarray:
    svc = MapService.open(Path(tempfile.mkdtemp(prefix="inprocess-", dir=root)), sync=sync)
    out = []
    k = 0
    while len(out) < n_views:
        cap = caps[k % len(caps)]
        sid = svc.create_session(SessionCreate.model_validate(session_body(cap)))[0]["id"]
        for b in view_bodies(cap, depth):
            if len(out) >= n_views:
                break
            t0 = time.perf_counter()
            svc.add_view(sid, ViewCreate.model_validate(b))
            out.append(time.perf_counter() - t0)
        k += 1
    svc.store.close()
    return np.asarray(out)


def _log_case(root: Path, sync: str, n: int) -> dict:
    """``n`` commits of a view-sized record into each of two new logs, alternated one by one so that
    the machine's slow spells fall on both: ours (:data:`~surgvision.serve.store.CHECKPOINT_PAGES`)
    and SQLite's default checkpoint (the baseline). At most :data:`TIME_LIMIT_S` in all."""
    logs = [Store(Path(tempfile.mkdtemp(prefix="log-", dir=root)) / "log.sqlite", sync=sync, checkpoint_pages=pages)
            for pages in (CHECKPOINT_PAGES, SQLITE_CHECKPOINT_PAGES)]
    body = {"x": np.random.default_rng(0).normal(size=1800).round(6).tolist()}  # 17 kB, a large view's record
    times = [[], []]
    t_end = time.perf_counter() + TIME_LIMIT_S
    try:
        for store in logs:
            store.add_session("s", None, "d", {})
        for i in range(n):
            if time.perf_counter() > t_end:
                break
            for store, out in zip(logs, times):
                t0 = time.perf_counter()
                store.add_record("s", "view", f"v{i}", "d", body, {"i": i})
                out.append(time.perf_counter() - t0)
    finally:
        for store in logs:
            store.close()
    ours, base = (np.asarray(t) for t in times)
    q = {k: float(np.percentile(ours, v)) for k, v in (("median_s", 50), ("p99_s", 99), ("p999_s", 99.9))}
    return {"case": f"log_commit_sync_{sync}", **q, "mean_s": float(ours.mean()), "max_s": float(ours.max()),
            "baseline": f"sqlite_checkpoint_{SQLITE_CHECKPOINT_PAGES}_pages",
            "baseline_median_s": float(np.median(base)), "baseline_mean_s": float(base.mean()),
            "baseline_p999_s": float(np.percentile(base, 99.9)), "baseline_max_s": float(base.max()),
            "target_s": None, "paper_s": None,
            # the benchmark's own process: the log runs in it
            "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1),
            "n_commits": int(len(ours)), "checkpoint_pages": CHECKPOINT_PAGES, "sync": sync}


def _case(name, lat, views_per_s, base, clients, depth, sync, rss) -> dict:
    p50, p99 = float(np.percentile(lat, 50)), float(np.percentile(lat, 99))
    return {"case": name, "median_s": p50, "p99_s": p99, "views_per_s": round(views_per_s, 1),
            "baseline": "in_process_service_no_http", "baseline_median_s": float(np.median(base)),
            "baseline_p99_s": float(np.percentile(base, 99)), "target_s": TARGET_P99_S,
            "target_views_per_s": TARGET_VIEWS_PER_S, "paper_s": None, "peak_rss_mb": rss, "n_views": int(len(lat)),
            "clients": clients, "depth": depth, "sync": sync,
            "meets_target": bool(p99 <= TARGET_P99_S and views_per_s >= TARGET_VIEWS_PER_S)}


def run_serve_bench(repeats: int = 3, quick: bool = False) -> dict:
    """Run the cases of the module docstring; returns ``{"cases": [...]}`` as DESIGN.md specifies.

    Parameters
    ----------
    repeats : int
        Views per view case, in units of 150 (``quick``: 32 views in all); commits per log case, in
        units of 1000 (``quick``: 300).
    quick : bool
        Two simulated captures and 32 views per case (smoke test).

    Returns
    -------
    dict
        ``cases``: ``median_s`` is the p50 latency of one view (or commit), ``p99_s`` its 99th
        percentile; the view cases also give ``views_per_s``, the accepted views per second, and
        ``meets_target``, both targets at once.
    """
    n_views = 32 if quick else 150 * repeats
    with tempfile.TemporaryDirectory(prefix="surgvision-bench-serve-") as tmp:
        root = Path(tmp)
        caps, folders = _captures(root, 2 if quick else 4)
        token_file = ensure_token(root / "token")
        token = token_file.read_text().strip()
        cases = []
        for sync, plan in (("full", ((1, False), (4, False), (1, True))), ("normal", ((1, False), (4, False)))):
            svc = _Service(root / f"data-{sync}", token_file, sync)
            try:
                _http_case(svc.url, token, caps, False, 15, 1)  # compile the numba kernels, open the log
                _in_process(root, caps[:1], False, 15, sync)
                for clients, depth in plan:
                    name = f"views_predictions{'_depth' if depth else ''}_{clients}_client{'s' if clients > 1 else ''}"
                    base = _in_process(root, caps, depth, min(n_views, 150), sync)
                    lat, rate = _http_case(svc.url, token, caps, depth, n_views, clients)
                    cases.append(_case(f"{name}_sync_{sync}", lat, rate, base, clients, depth, sync,
                                       svc.peak_rss_mb()))
                base = _in_process(root, caps, False, min(n_views, 150), sync)
                lat, rate = _open_loop_case(svc.url, token, folders, n_views, OPEN_ROBOTS, TARGET_VIEWS_PER_S)
                c = _case(f"views_predictions_{OPEN_ROBOTS}_robots_{TARGET_VIEWS_PER_S:.0f}_per_s_sync_{sync}", lat,
                          rate, base, OPEN_ROBOTS, False, sync, svc.peak_rss_mb())
                c["offered_views_per_s"] = TARGET_VIEWS_PER_S
                cases.append(c)
            finally:
                svc.stop()
        for sync in ("full", "normal"):
            cases.append(_log_case(root, sync, 300 if quick else 1000 * repeats))
    for c in cases:
        c["client_peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1)
    return {"cases": cases}


def format_case(c: dict) -> str:
    """One line of ``surgvision bench serve``."""
    if c["case"].startswith("log_commit"):
        return (f"{c['case']:<34} p50 {1e3 * c['median_s']:6.2f} ms  p99.9 {1e3 * c['p999_s']:6.2f} ms  max "
                f"{1e3 * c['max_s']:6.2f} ms ({c['n_commits']} commits, checkpoint every {c['checkpoint_pages']} "
                f"pages), mean {1e3 * c['mean_s']:.2f} ms; SQLite's {SQLITE_CHECKPOINT_PAGES} pages: p99.9 "
                f"{1e3 * c['baseline_p999_s']:.2f} ms, max {1e3 * c['baseline_max_s']:.2f} ms (x"
                f"{c['baseline_max_s'] / c['max_s']:.1f} ours), mean {1e3 * c['baseline_mean_s']:.2f} ms")
    ok = "meets" if c["meets_target"] else "misses"
    return (f"{c['case']:<34} p50 {1e3 * c['median_s']:6.2f} ms  p99 {1e3 * c['p99_s']:6.2f} ms  "
            f"{c['views_per_s']:6.1f} views/s ({c['n_views']} views)  {ok} p99 <= {1e3 * c['target_s']:.0f} ms and "
            f">= {c['target_views_per_s']:.0f} views/s; in-process p50 {1e3 * c['baseline_median_s']:.2f} ms, "
            f"x{c['median_s'] / c['baseline_median_s']:.1f}")
