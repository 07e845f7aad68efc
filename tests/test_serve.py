"""The map service for real: uvicorn in a subprocess on a loopback port, SQLite on disk, httpx.

Maps are checked against the library's own path (``table map`` / ``fuse`` over the lifted views,
no HTTP, no log), which the service must reproduce exactly.
"""

import json
import re
import shutil
import threading

import numpy as np
import pytest

pytest.importorskip("fastapi", reason="the serve extra is not installed: pip install 'surgvision[serve]'")
httpx = pytest.importorskip("httpx", reason="the serve extra is not installed: pip install 'surgvision[serve]'")

from serving import TOKEN, Server, wait_until, write_token  # noqa: E402

from surgvision.bench.serve import format_case  # noqa: E402
from surgvision.cli import main  # noqa: E402
from surgvision.client import Client, ServiceError, session_body, stream_capture, view_bodies  # noqa: E402
from surgvision.errors import InputError  # noqa: E402
from surgvision.io.geojson import location_map_geojson  # noqa: E402
from surgvision.mapping import MultiViewMap, ViewMap, lift_capture, map_job, read_capture  # noqa: E402
from surgvision.serve.store import CHECKPOINT_PAGES, Store  # noqa: E402


def strip(geo):
    """The features as ``table map`` writes them (the service adds each instrument's status)."""
    out = []
    for f in geo["features"]:
        f = json.loads(json.dumps(f))
        f["properties"].pop("instrument_status", None)
        out.append(f)
    return out


def library_map(cap_path, n=None, retired=()):
    """The map of the first ``n`` views by the library alone, without the polygons ``retired``."""
    cap = read_capture(cap_path)
    vms = lift_capture(cap)[:n]
    m = MultiViewMap(len(cap.classes))
    for vm in vms:
        keep = np.array([(vm.view_id, int(d)) not in set(retired) for d in vm.det_index], bool)
        m.add_view(ViewMap(vm.view_id, vm.corners[keep], vm.class_ids[keep], vm.scores[keep], vm.det_index[keep]))
    rejected = [dict(r, view_id=vm.view_id) for vm in vms for r in vm.rejected]
    return location_map_geojson(m.result(), cap.classes, cap.plane(), rejected), m


def canonical(geo):
    """Features without their candidate index, sorted: what does not depend on the order of the views."""
    out = []
    for f in strip(geo):
        f["properties"].pop("candidate")
        out.append(json.dumps(f, sort_keys=True))
    return sorted(out)


@pytest.fixture(scope="module")
def token(tmp_path_factory):
    return write_token(tmp_path_factory.mktemp("token") / "token")


@pytest.fixture(scope="module")
def server(tmp_path_factory, token):
    s = Server(tmp_path_factory.mktemp("serve") / "data", token, "--max-body-mb", "1")
    yield s
    s.stop()


@pytest.fixture
def client(server):
    with Client(server.url, TOKEN, retries=0) as c:
        yield c


def test_table_stream_gives_the_map_table_map_writes(server, token, sim_dataset, tmp_path, capsys):
    cap = sim_dataset / "arr_00"
    assert main(["table", "stream", str(cap), "--server", server.url, "--rate", "0", "--token-file", str(token)]) == 0
    sid = capsys.readouterr().out.strip().splitlines()[-1]
    with Client(server.url) as c:
        geo, checklist = c.map(sid), c.checklist(sid)
    summary = map_job(cap, tmp_path / "run", plot=False)
    assert strip(geo) == json.loads((tmp_path / "run" / "location_map.geojson").read_text())["features"]
    # converged over the last four views <=> MNVC over every view exists (candidates only merge)
    assert geo["properties"]["converged"] == (summary["mnvc"] is not None)
    assert geo["properties"]["n_views"] == 8 and checklist["n_views"] == 8
    mapped = {f["properties"]["class"] for f in geo["features"] if f["properties"]["kind"] == "instrument"}
    assert set(checklist["on table"]) | set(checklist["on table, unverified"]) == mapped
    assert set(checklist["missing"]) == set(read_capture(cap).classes) - mapped
    for item in checklist["instruments"]:
        assert (item["status"] == "on table") == (item["views"] >= 2)


def test_handover_retires_the_instrument_and_return_waits_for_views(client, sim_dataset):
    cap = sim_dataset / "arr_01"
    sid, _ = stream_capture(client, cap, rate=0)
    before = client.map(sid)
    ref, m = library_map(cap)
    assert strip(before) == strip(ref)
    res = m.result()
    holder = max(res.assigned, key=lambda c: len(c.members))
    name = read_capture(cap).classes[holder.class_id]
    retired = {(int(m.view_ids[i]), int(m.det_index[i])) for i in holder.members}

    ack = client.event(sid, "handover", name, client_id="h1")
    assert ack["status"] == "with surgeon" and ack["retired"] == len(retired)
    after = client.map(sid)
    assert strip(after) == strip(library_map(cap, retired=retired)[0])
    assert name in client.checklist(sid)["with surgeon"]
    assert not after["properties"]["converged"]  # an event starts the count of unchanged views again
    with pytest.raises(ServiceError) as e:
        client.event(sid, "handover", name)
    assert e.value.status == 409

    assert client.event(sid, "return", name, client_id="r1")["status"] == "returned, unverified"
    assert name in client.checklist(sid)["returned, unverified"]
    # the robot looks again: the same views, taken after the return (new view and client ids)
    again = view_bodies(read_capture(cap))
    seen = 0
    for body in again:
        body = dict(body, view_id=body["view_id"] + 100, client_id=body["client_id"] + "-again")
        client.add_view(sid, body)
        st = {x["class"]: x for x in client.checklist(sid)["instruments"]}[name]
        seen = st["views"]
        assert st["status"] == ("on table" if seen >= 2 else "returned, unverified")
    assert seen >= 2
    events = client.events(sid)
    assert [(e["kind"], e["class"], e["at_view"]) for e in events] == [("handover", name, 8), ("return", name, 8)]


def test_retries_are_acknowledged_once_and_counted_once(client, server, sim_dataset):
    cap = read_capture(sim_dataset / "arr_02")
    sid = client.create_session(dict(session_body(cap), client_id="table-7"))
    assert client.create_session(dict(session_body(cap), client_id="table-7")) == sid
    bodies = view_bodies(cap, depth=False)
    first = client.add_view(sid, bodies[0])
    r = httpx.post(f"{server.url}/sessions/{sid}/views", json=bodies[0], headers={"Authorization": f"Bearer {TOKEN}"})
    assert r.status_code == 200 and r.json() == first  # the retry: same reply, not counted again
    assert client.session(sid)["n_views"] == 1
    client.event(sid, "handover", cap.classes[0], client_id="e1")
    client.event(sid, "handover", cap.classes[0], client_id="e1")
    assert len(client.events(sid)) == 1


def bad_requests(sid, body, accepted, cap):
    """(what, method, path, kwargs, status): at least 30 malformed requests, each of another kind."""
    auth = {"Authorization": f"Bearer {TOKEN}"}
    views = f"/sessions/{sid}/views"
    events = f"/sessions/{sid}/events"

    def view(**change):
        d = json.loads(json.dumps(body))
        d.update(change)
        return {"json": {k: v for k, v in d.items() if v is not None}, "headers": auth}

    def pred(**change):
        p = json.loads(json.dumps(body["predictions"][0]))
        p.update(change)
        return view(predictions=[p] + body["predictions"][1:])

    def raw(text):
        return {"content": text, "headers": dict(auth, **{"Content-Type": "application/json"})}

    T = np.array(body["ee2base"])
    session = session_body(cap)

    def sess(**change):
        d = json.loads(json.dumps(session))
        d.update(change)
        return {"json": {k: v for k, v in d.items() if v is not None}, "headers": auth}

    big = "A" * (1024 * 1024 + 10)
    return [
        ("no token", "POST", views, {"json": body}, 401),
        ("wrong token", "POST", views, {"json": body, "headers": {"Authorization": "Bearer wrong-token-123456789"}}, 401),
        ("basic auth", "POST", views, {"json": body, "headers": {"Authorization": "Basic dXNlcjpwYXNz"}}, 401),
        ("no token, session", "POST", "/sessions", {"json": session}, 401),
        ("no token, event", "POST", events, {"json": {"client_id": "x", "kind": "handover", "class": "C00"}}, 401),
        ("oversized body", "POST", views, view(depth=big), 413),
        ("oversized chunked body", "POST", views,
         {"content": iter([b'{"client_id": "', big.encode(), b'"}']), "headers": auth}, 413),
        ("bad JSON", "POST", views, raw('{"client_id": "x", "view_id": '), 400),
        ("JSON not an object", "POST", views, raw("[1, 2, 3]"), 422),
        ("empty body", "POST", views, raw(""), 422),
        ("unknown session, view", "POST", "/sessions/nosuchsession/views", view(), 404),
        ("unknown session, event", "POST", "/sessions/nosuchsession/events",
         {"json": {"client_id": "x", "kind": "handover", "class": "C00"}, "headers": auth}, 404),
        ("unknown session, map", "GET", "/sessions/nosuchsession/map", {}, 404),
        ("NaN pose", "POST", views, raw(json.dumps(dict(view(ee2base=None, pose=[500, 0, 650, 0, 0, 0])["json"]))
                                        .replace("650", "NaN")), 422),
        ("infinite pose", "POST", views, raw(json.dumps(view(ee2base=None, pose=[500, 0, 650, 0, 0, 0])["json"])
                                             .replace("650", "Infinity")), 422),
        ("pose of 5 numbers", "POST", views, view(ee2base=None, pose=[1, 2, 3, 4, 5]), 422),
        ("pose as strings", "POST", views, view(ee2base=None, pose=["1", "2", "3", "4", "5", "6"]), 422),
        ("non-rotation", "POST", views, view(ee2base=(T @ np.diag([1.1, 1, 1, 1])).tolist()), 422),
        ("reflection", "POST", views, view(ee2base=(T @ np.diag([-1.0, 1, 1, 1])).tolist()), 422),
        ("pose and ee2base", "POST", views, view(pose=[500, 0, 650, 0, 0, 0]), 422),
        ("no predictions, no image", "POST", views, view(predictions=None), 422),
        ("predictions of another image size", "POST", views,
         pred(segmentation={"size": [240, 320], "counts": "0" + "1" * 10}), 422),
        ("unknown class", "POST", views, pred(category_id=len(cap.classes) + 1), 422),
        ("category id 0", "POST", views, pred(category_id=0), 422),
        ("score above 1", "POST", views, pred(score=1.5), 422),
        ("corrupt RLE", "POST", views, pred(segmentation={"size": [480, 640], "counts": "\x7f\x7f"}), 422),
        ("RLE of the wrong total", "POST", views, pred(segmentation={"size": [480, 640], "counts": [100, 5]}), 422),
        ("zero-area mask", "POST", views, pred(segmentation={"size": [480, 640], "counts": [480 * 640]}), 422),
        ("image_id of another view", "POST", views, pred(image_id=body["view_id"] + 1), 422),
        ("duplicate view id with other content", "POST", views, view(view_id=accepted["view_id"]), 409),
        ("client id reused with other content", "POST", views, view(client_id=accepted["client_id"]), 409),
        ("unknown field", "POST", views, view(colour="red"), 422),
        ("bad client id", "POST", views, view(client_id="spaces are not allowed"), 422),
        ("negative view id", "POST", views, view(client_id="neg", view_id=-1), 422),
        ("boolean view id", "POST", views, view(client_id="bool", view_id=True), 422),
        ("image without a detector", "POST", views, view(client_id="img", view_id=77, predictions=None,
                                                         image="iVBORw0KGgo="), 422),
        ("depth not base64", "POST", views, view(client_id="d1", view_id=78, depth="@@@@"), 422),
        ("depth not a PNG", "POST", views, view(client_id="d2", view_id=79, depth="AAAAAAAAAAAA"), 422),
        ("event of an unknown class", "POST", events,
         {"json": {"client_id": "e1", "kind": "handover", "class": "scalpel-9"}, "headers": auth}, 422),
        ("event of an unknown kind", "POST", events,
         {"json": {"client_id": "e2", "kind": "drop", "class": cap.classes[0]}, "headers": auth}, 422),
        ("return without a hand-over", "POST", events,
         {"json": {"client_id": "e3", "kind": "return", "class": cap.classes[0]}, "headers": auth}, 409),
        ("session: cam2ee not a rotation", "POST", "/sessions", sess(cam2ee=np.diag([2.0, 1, 1, 1]).tolist()), 422),
        ("session: both cam2ee and ee2cam", "POST", "/sessions", sess(ee2cam=np.eye(4).tolist()), 422),
        ("session: duplicate class names", "POST", "/sessions", sess(classes=["a", "a"]), 422),
        ("session: vertical table", "POST", "/sessions", sess(table_plane={"normal": [1, 0, 0], "offset": 3}), 422),
        ("session: negative focal length", "POST", "/sessions",
         sess(intrinsics=dict(session["intrinsics"], fx=-1.0)), 422),
        # capture.json's ranges (issue 22) hold for the service too: no junk map from absurd magnitudes
        ("session: focal length 1e308", "POST", "/sessions",
         sess(intrinsics=dict(session["intrinsics"], fx=1e308)), 422),
        ("session: principal point 1e9", "POST", "/sessions",
         sess(intrinsics=dict(session["intrinsics"], cx=1e9)), 422),
        ("session: depth scale of 500 mm", "POST", "/sessions", sess(depth_scale_mm=500.0), 422),
        ("pose X of 1e300 mm", "POST", views, view(ee2base=None, pose=[1e300, 0, 650, 0, 0, 0]), 422),
        ("pose angles in degrees", "POST", views, view(ee2base=None, pose=[500, 0, 650, 180.0, 0, 0]), 422),
        ("ee2base moved 1e300 mm", "POST", views, view(ee2base=(T + np.pad([[0, 0, 0, 1e300]], ((0, 3), (0, 0))))
                                                      .tolist()), 422),
        ("wrong method", "DELETE", f"/sessions/{sid}", {"headers": auth}, 405),
    ]


@pytest.mark.parametrize("depth", [True, False], ids=["with depth", "predictions alone"])
def test_views_fast_path_answers_as_the_fastapi_route_it_shadows(sim_dataset, tmp_path, depth, monkeypatch):
    """``POST /sessions/{id}/views`` is answered below FastAPI (the robot's hot path); the FastAPI
    route stays for /docs. Both must give the same acknowledgements, statuses and error fields, for
    views that the fast path accepts on its worker threads (with depth) and on its event loop."""
    import asyncio

    from surgvision.serve.app import WriteGuard, create_app
    from surgvision.serve.service import MapService

    cap = read_capture(sim_dataset / "arr_00")
    bodies = view_bodies(cap, depth)
    auth = {"Authorization": f"Bearer {TOKEN}"}
    # views without depth take the event loop whatever this machine's disk: a fast log, pinned
    monkeypatch.setattr(Store, "commit_s", property(lambda self: 0.0))

    async def answers(fast: bool):
        svc = MapService.open(tmp_path / f"data-{fast}", sync="normal")
        app = create_app(svc, TOKEN, max_body=1024 * 1024)
        target = app.state.asgi if fast else WriteGuard(app, TOKEN, 1024 * 1024)
        assert (target.fast != {}) == fast
        out = []
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=target), base_url="http://t") as c:
            sid = (await c.post("/sessions", json=session_body(cap), headers=auth)).json()["id"]
            for b in bodies[:3] + bodies[:1]:  # three views and a retry
                r = await c.post(f"/sessions/{sid}/views", json=b, headers=auth)
                out.append((r.status_code, {k: v for k, v in r.json().items() if k != "session"}))
            for what, method, path, kw, status in bad_requests(sid, bodies[3], bodies[2], cap):
                if not path.endswith("/views") or not isinstance(kw.get("content", ""), str):
                    continue  # the FastAPI routes of the others are the same in both; a chunked body needs a server
                r = await c.request(method, path, **kw)
                out.append((what, r.status_code, r.json()["error"].split(":")[0].replace(sid, "SID")))
        svc.store.close()
        return out

    fast, route = asyncio.run(answers(True)), asyncio.run(answers(False))
    assert len(fast) > 25 and fast == route
    assert [a[0] for a in fast[:4]] == [201, 201, 201, 200]


def test_malformed_requests_get_a_4xx_and_change_nothing(server, client, sim_dataset, tmp_path, token):
    cap = read_capture(sim_dataset / "arr_00")
    sid = client.create_session(session_body(cap))
    bodies = view_bodies(cap)
    for b in bodies[:3]:
        client.add_view(sid, b)

    def state():
        return (client.map(sid), client.checklist(sid), client.events(sid), client.session(sid),
                [s["id"] for s in client.sessions()])

    before = state()
    cases = bad_requests(sid, bodies[3], bodies[2], cap)
    assert len(cases) >= 30 and len({c[0] for c in cases}) == len(cases)
    with httpx.Client(base_url=server.url, timeout=30) as http:
        for what, method, path, kw, status in cases:
            r = http.request(method, path, **kw)
            assert r.status_code == status, (what, r.status_code, r.text)
            assert r.text.count("\n") == 0 and set(r.json()) == {"error"} and r.json()["error"], (what, r.text)
            assert client.healthz()["status"] == "ok", what
    assert state() == before
    # nothing reached the log either: the service over a copy of its data rebuilds the same state
    shutil.copytree(server.data, tmp_path / "copy")
    s2 = Server(tmp_path / "copy", token)
    try:
        with Client(s2.url, TOKEN) as c2:
            assert c2.map(sid) == before[0] and c2.checklist(sid) == before[1] and c2.events(sid) == before[2]
    finally:
        s2.stop()


def test_kill_9_while_streaming_loses_nothing_acknowledged_and_counts_nothing_twice(tmp_path, token, sim_dataset):
    cap_a, cap_b = sim_dataset / "arr_01", sim_dataset / "arr_02"
    data = tmp_path / "data"
    srv = Server(data, token)
    with Client(srv.url, TOKEN, retries=0) as c:
        done_sid, _ = stream_capture(c, cap_a, rate=0)
        name = read_capture(cap_a).classes[3]
        c.event(done_sid, "handover", name)
        c.event(done_sid, "return", name)
        done = (c.map(done_sid), c.checklist(done_sid), c.events(done_sid))
        cap = read_capture(cap_b)
        sid = c.create_session(session_body(cap))
    bodies = view_bodies(cap)
    acked, failed = [], []

    def robot():
        with Client(srv.url, TOKEN, retries=0) as rc:
            for b in bodies:
                try:
                    acked.append(rc.add_view(sid, b))
                except ServiceError as e:
                    failed.append((b["view_id"], e))
                    return

    t = threading.Thread(target=robot)
    t.start()
    wait_until(lambda: len(acked) >= 3)
    srv.kill()
    t.join(30)
    assert failed and len(acked) < len(bodies)  # the stream was cut
    srv = Server(data, token)
    try:
        with Client(srv.url, TOKEN, retries=0) as c:
            n = c.session(sid)["n_views"]
            # every acknowledged view is there; the one in flight may or may not have been committed
            assert len(acked) <= n <= len(acked) + 1
            assert strip(c.map(sid)) == strip(library_map(cap_b, n)[0])
            assert (c.map(done_sid), c.checklist(done_sid), c.events(done_sid)) == done
            # the robot resends everything with the same client ids: acknowledged ones again, counted once
            acks = [c.add_view(sid, b) for b in bodies]
            assert acks[:len(acked)] == acked
            assert [a["n_views"] for a in acks] == list(range(1, len(bodies) + 1))
            final = c.map(sid)
            assert c.session(sid)["n_views"] == len(bodies)
            assert strip(final) == strip(library_map(cap_b)[0])
    finally:
        srv.stop()


@pytest.mark.parametrize("depth", [True, False], ids=["with depth", "predictions alone"])
def test_four_clients_into_two_sessions_give_the_sequential_maps(server, sim_dataset, depth):
    caps = [read_capture(sim_dataset / "arr_00"), read_capture(sim_dataset / "arr_02")]
    with Client(server.url, TOKEN) as c:
        seq = []
        for cap in caps:
            sid = c.create_session(session_body(cap))
            for b in view_bodies(cap, depth):
                c.add_view(sid, b)
            seq.append(c.map(sid))
        sids = [c.create_session(session_body(cap)) for cap in caps]
    jobs = [(sids[i], view_bodies(caps[i], depth)[j::2]) for i in range(2) for j in range(2)]
    errors = []
    go = threading.Barrier(len(jobs))

    def worker(sid, bodies):
        try:
            with Client(server.url, TOKEN, retries=0) as wc:
                go.wait()
                for b in bodies:
                    wc.add_view(sid, b)
        except Exception as e:  # noqa: BLE001 - reported below
            errors.append(e)

    threads = [threading.Thread(target=worker, args=j) for j in jobs]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert not errors
    with Client(server.url) as c:
        for sid, ref, cap in zip(sids, seq, caps):
            got = c.map(sid)
            assert got["properties"]["n_views"] == len(cap.views)
            assert canonical(got) == canonical(ref)


def test_client_errors_are_one_line(tmp_path, sim_dataset, capsys, server):
    rc = main(["table", "stream", str(sim_dataset / "arr_00"), "--server", "http://127.0.0.1:9", "--rate", "0"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("surgvision: error: ") and "no answer" in err[0]
    rc = main(["table", "stream", str(sim_dataset / "arr_00"), "--server", server.url, "--rate", "0"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "401" in err[0] and "bearer token" in err[0]
    bad = tmp_path / "short"
    bad.write_text("abc")
    rc = main(["serve", "--data", str(tmp_path / "d"), "--token-file", str(bad)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "short" in err[0] and "16" in err[0]


def test_default_token_file_is_private(tmp_path):
    import os
    import stat

    from surgvision.serve.server import ensure_token

    old = os.umask(0o022)  # outputs get the umask's mode (issue 22), the token must not
    try:
        path = ensure_token(tmp_path / "d")
        (tmp_path / "d" / "other.json").write_text("{}")
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600 and len(path.read_text().strip()) >= 32
    assert stat.S_IMODE((tmp_path / "d" / "other.json").stat().st_mode) == 0o644  # the umask was in force
    assert ensure_token(tmp_path / "d").read_text() == path.read_text()


def test_pages_load_nothing_from_outside(server):
    for path in ("/", "/docs", "/static/app.js", "/static/docs.js", "/static/app.css"):
        r = httpx.get(server.url + path)
        assert r.status_code == 200 and "default-src 'self'" in r.headers["content-security-policy"]
        refs = re.findall(r'(?:src|href)="([^"]+)"', r.text) + re.findall(r"fetch\(\s*[\"'`]([^\"'`]+)", r.text)
        assert all(u.startswith("/") for u in refs), (path, refs)
        text = r.text.replace("http://www.w3.org/2000/svg", "")  # the SVG namespace is a name, not a fetch
        assert "http://" not in text and "https://" not in text, path
    spec = httpx.get(server.url + "/openapi.json").json()
    for path in ("/healthz", "/sessions", "/sessions/{sid}/views", "/sessions/{sid}/map", "/sessions/{sid}/events",
                 "/sessions/{sid}/checklist"):
        assert path in spec["paths"], path


def test_views_sent_as_images_go_through_the_servers_detector(tmp_path, token, trained):
    """``serve --model M``: the image's predictions, lifted and voted, equal the library's own."""
    import base64

    from surgvision.geometry.camera import PinholeCamera
    from surgvision.geometry.plane import Plane
    from surgvision.io.images import read_rgb
    from surgvision.mapping import fuse, view_map
    from surgvision.sim.singles import write_labelled

    det, model = trained
    images = write_labelled(tmp_path / "views")
    H, W = read_rgb(images / "im_1.png").shape[:2]
    cam = PinholeCamera(300.0, 300.0, W / 2, H / 2, W, H)
    ee2base = np.diag([1.0, -1.0, -1.0, 1.0])  # looking straight down from 500 mm above the table
    ee2base[2, 3] = 500.0
    plane = Plane.horizontal(0.0)
    session = {"intrinsics": cam.to_dict(), "cam2ee": np.eye(4).tolist(), "classes": det.class_names,
               "table_plane": plane.to_dict()}
    vms = []
    for k in (1, 2):
        img = read_rgb(images / f"im_{k}.png")
        inst = det.predict(img, top=1)
        vms.append(view_map(k, inst.masks, inst.class_ids - 1, inst.scores, cam, ee2base, np.eye(4), plane))
    ref = location_map_geojson(fuse(vms, len(det.class_names)), det.class_names, plane)
    srv = Server(tmp_path / "data", token, "--model", str(model))
    try:
        with Client(srv.url, TOKEN) as c:
            sid = c.create_session(session)
            for k in (1, 2):
                png = base64.b64encode((images / f"im_{k}.png").read_bytes()).decode()
                ack = c.add_view(sid, {"client_id": f"v{k}", "view_id": k, "ee2base": ee2base.tolist(), "image": png})
                assert ack["polygons"] == len(vms[k - 1].corners) > 0
            assert strip(c.map(sid)) == strip(ref)
            with pytest.raises(ServiceError, match="image is"):
                c.add_view(sid, {"client_id": "v9", "view_id": 9, "ee2base": ee2base.tolist(),
                                 "image": base64.b64encode(cv2_png(np.zeros((H + 1, W, 3), np.uint8))).decode()})
    finally:
        srv.stop()


def cv2_png(img):
    import cv2

    return cv2.imencode(".png", img)[1].tobytes()


def test_bench_serve_json_schema(capsys):
    assert main(["bench", "serve", "--quick", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert [c["case"] for c in doc["cases"]] == [
        "views_predictions_1_client_sync_full", "views_predictions_4_clients_sync_full",
        "views_predictions_depth_1_client_sync_full", "views_predictions_4_robots_200_per_s_sync_full",
        "views_predictions_1_client_sync_normal", "views_predictions_4_clients_sync_normal",
        "views_predictions_4_robots_200_per_s_sync_normal", "log_commit_sync_full", "log_commit_sync_normal"]
    for c in doc["cases"]:
        assert {"case", "median_s", "baseline", "baseline_median_s", "target_s", "paper_s", "peak_rss_mb"} <= set(c)
        if c["case"].startswith("log_commit"):  # 300 commits: 2400 pages, two checkpoints of SQLite's default
            assert 0 < c["median_s"] <= c["p99_s"] <= c["p999_s"] <= c["max_s"] and c["n_commits"] == 300
            assert c["checkpoint_pages"] == 64 and 0 < c["baseline_median_s"] <= c["baseline_max_s"]
            continue
        assert 0 < c["median_s"] <= c["p99_s"] and c["n_views"] == 32
        if "offered_views_per_s" in c:  # open loop: the views answered within the schedule, per second of it
            assert 0 <= c["views_per_s"] <= c["offered_views_per_s"]
        else:
            assert c["views_per_s"] > 0
        assert c["meets_target"] == (c["p99_s"] <= 0.020 and c["views_per_s"] >= 200)



def test_open_loop_rate_counts_the_answers_within_the_schedule():
    from surgvision.bench.serve import answered_within_schedule

    # 50 views/s, 10 views: due at 0, 20, ..., 180 ms, the schedule ends at 200 ms
    assert answered_within_schedule([0.005] * 10, 50.0, 10) == 10
    assert answered_within_schedule([0.005] * 9 + [0.021], 50.0, 10) == 9  # the last one after 200 ms
    # a service 30 ms behind from view 5 on: views 5..8 still land before 200 ms, view 9 not
    assert answered_within_schedule([0.005] * 5 + [0.030] * 5, 50.0, 10) == 9
    assert answered_within_schedule([0.5] * 10, 50.0, 10) == 0
    assert answered_within_schedule([0.005] * 7, 50.0, 10) == 7  # the run stopped early


def test_record_bodies_read_back_bit_for_bit_as_json_dumps_wrote_them(rng):
    from surgvision.serve.store import dumps

    x = rng.standard_normal(3000) * 10.0 ** rng.integers(-320, 308, 3000)
    x = np.concatenate([x, [5e-324, -0.0, 1e-5, 0.1, 1 / 3, 2.0 ** 53 + 2, 1.7976931348623157e308]])
    body = {"f": x.tolist(), "s": 'a "b" \\ \n \u00fc \U0001f600', "i": [0, -2 ** 62, 2 ** 63 - 1], "n": None,
            "t": True, "nested": [{"corners": [[1.5, -2.25]], "rejected": []}]}
    back = json.loads(dumps(body))
    assert back == json.loads(json.dumps(body))
    assert np.array_equal(np.array(back["f"]).view(np.int64), x.view(np.int64))  # every bit, signed zero too
    assert json.loads(dumps({"counts": "0NaN1Infinity2"})) == {"counts": "0NaN1Infinity2"}  # words, not numbers
    for bad in (float("nan"), float("inf"), -float("inf")):
        with pytest.raises(ValueError):  # the log holds standard JSON only, as json.dumps(allow_nan=False)
            dumps({"scores": [0.5, bad]})


def test_warm_up_maps_its_instrument_in_both_votings():
    from surgvision.serve.service import warm_up

    for final in warm_up():  # a view that maps nothing would leave the voting's kernels cold
        assert final.n_views == 2 and [(c.class_id, len(c.members)) for c in final.assigned] == [(0, 2)]


@pytest.mark.parametrize("sync", ["normal", "full"])
def test_the_log_checkpoints_in_small_steps_and_keeps_every_record(tmp_path, sync):
    """Each commit that fills the WAL to CHECKPOINT_PAGES folds it back, so a request pays for at
    most that many pages of checkpoint (SQLite's 1000 took 7-11 ms): over 300 view-sized records
    (5 MB) the WAL never grows past a few checkpoints' worth (SQLite's default reaches 4 MB), and
    a reopened log reads them all."""
    store = Store(tmp_path / "log.sqlite", sync=sync)
    assert store._db.execute("PRAGMA wal_autocheckpoint").fetchone()[0] == CHECKPOINT_PAGES == 64
    store.add_session("s", None, "d", {"n": 1})
    body = {"x": np.random.default_rng(0).normal(size=1800).round(6).tolist()}  # 17 kB, a large view's record
    wal = 0
    for i in range(300):
        store.add_record("s", "view", f"v{i}", "d", {**body, "i": i}, {"ok": i})
        wal = max(wal, (tmp_path / "log.sqlite-wal").stat().st_size)
    assert wal < 4 * 4096 * CHECKPOINT_PAGES  # a checkpoint and a record or two beyond it
    store.close()
    again = Store(tmp_path / "log.sqlite", sync=sync)
    _, records = again.read()
    assert [r[5]["i"] for r in records] == list(range(300)) and records[-1][5]["x"] == body["x"]
    again.close()
    for bad in (0, -5, True, 2.5, "64", 2**31, 2**40):  # SQLite would read 2**31 and above as 0: never
        with pytest.raises(InputError, match="positive number of pages"):
            Store(tmp_path / "other.sqlite", checkpoint_pages=bad)
    assert not (tmp_path / "other.sqlite").exists()
    Store(tmp_path / "np.sqlite", checkpoint_pages=np.int64(32)).close()


def test_the_log_cases_print_their_stalls_against_sqlite_s_default():
    case = {"case": "log_commit_sync_full", "median_s": 0.0005, "p99_s": 0.001, "p999_s": 0.002, "max_s": 0.0025,
            "mean_s": 0.0006, "baseline_p999_s": 0.007, "baseline_max_s": 0.0075, "baseline_mean_s": 0.0005,
            "n_commits": 3000, "checkpoint_pages": 64}
    line = format_case(case)
    assert "max   2.50 ms" in line and "max 7.50 ms (x3.0 ours)" in line and "mean 0.60 ms" in line


def test_concurrent_commits_share_one_transaction_and_a_bad_row_fails_alone(tmp_path):
    """Group commit: rows of other sessions queued while a commit is on disk go in one transaction
    (one fsync); a row the log refuses (a client id already used in its session) fails alone."""
    import sqlite3

    from surgvision.serve.store import Store

    store = Store(tmp_path / "log.sqlite")
    for sid in ("a", "b"):
        store.add_session(sid, None, "d", {"n": sid})
    store.add_record("a", "event", "dup", "d", {"k": 0}, {})
    commits = []
    store._db.set_trace_callback(lambda sql: commits.append(sql) if sql.strip().upper() == "COMMIT" else None)
    rows = [("a", "v1"), ("b", "v1"), ("a", "dup"), ("b", "v2"), ("a", "v2")]
    errors = {}

    def add(sid, cid):
        try:
            store.add_record(sid, "view", cid, "d", {"cid": cid}, {"ok": cid})
        except sqlite3.IntegrityError as e:
            errors[(sid, cid)] = e

    with store._lock:  # a commit in flight: everything arriving now waits for the next one
        threads = [threading.Thread(target=add, args=r) for r in rows]
        for t in threads:
            t.start()
        wait_until(lambda: len(store._queue) == len(rows))
    for t in threads:
        t.join(30)
    assert len(commits) == 1 and list(errors) == [("a", "dup")]
    _, records = store.read()
    assert sorted((r[1], r[3]) for r in records) == sorted([("a", "dup")] + [r for r in rows if r[1] != "dup"])
    store.close()


def test_soft_voting_session_gives_the_library_soft_map_and_survives_a_restart(tmp_path, token, sim_dataset):
    from surgvision.mapping.soft_voting import SoftVoting

    cap_path = sim_dataset / "arr_01"
    cap = read_capture(cap_path)
    vms = lift_capture(cap)
    assert any(vm.class_scores is not None for vm in vms)  # the simulated detector gives class_scores
    rejected = [dict(r, view_id=vm.view_id) for vm in vms for r in vm.rejected]
    refs, maps = {}, {}
    for name, soft in (("paper", None), ("soft", SoftVoting())):
        m = maps[name] = MultiViewMap(len(cap.classes), soft=soft)
        for vm in vms:
            m.add_view(vm)
        refs[name] = strip(location_map_geojson(m.result(), cap.classes, cap.plane(), rejected))
    assert refs["soft"] != refs["paper"]  # else this test could not tell the two apart
    srv = Server(tmp_path / "data", token)
    try:
        with Client(srv.url, TOKEN, retries=0) as c:
            sid, _ = stream_capture(c, cap_path, rate=0, voting="soft")
            got = c.map(sid)
            assert got["properties"]["voting"] == "soft" and strip(got) == refs["soft"]
            with pytest.raises(ServiceError, match=r"predictions\[0\]\.class_scores"):
                b = view_bodies(cap)[0]
                b["predictions"][0]["class_scores"] = [0.5] * len(cap.classes)  # sums to 9, not 1
                c.add_view(sid, dict(b, client_id="bad", view_id=99))
    finally:
        srv.stop()
    srv = Server(tmp_path / "data", token)  # rebuilt from the log: class scores and footprints kept
    try:
        with Client(srv.url, TOKEN) as c:
            assert strip(c.map(sid)) == refs["soft"]
            # an instrument with the surgeon is not on the table: soft voting's complete-set step
            # must not place its class on another candidate
            holder = max(maps["soft"].result().assigned, key=lambda q: len(q.members))
            name = cap.classes[holder.class_id]
            c.event(sid, "handover", name, client_id="h-soft")
            placed = [f["properties"].get("class") for f in c.map(sid)["features"]
                      if f["properties"].get("kind") == "instrument"]
            assert placed and name not in placed
    finally:
        srv.stop()


def test_views_of_other_sessions_compute_one_at_a_time_but_overlap_the_commit(tmp_path, sim_dataset, monkeypatch):
    """The lifting of a view runs for one request at a time across sessions (threads sharing the
    GIL only slow each other), while another request's commit is on its way to disk (group commit
    still gathers); the maps equal those of sequential streaming."""
    import time

    from surgvision.serve import service as service_mod
    from surgvision.serve.schema import SessionCreate, ViewCreate
    from surgvision.serve.service import MapService
    from surgvision.serve.store import Store

    caps = [read_capture(sim_dataset / f"arr_0{k}") for k in range(3)]
    state = {"lifting": 0, "most": 0, "committing": 0, "overlap": 0}
    guard = threading.Lock()
    lift, commit = service_mod.view_from_request, Store.add_record

    def slow_lift(*a, **k):
        with guard:
            state["lifting"] += 1
            state["most"] = max(state["most"], state["lifting"])
            state["overlap"] += state["committing"] > 0
        time.sleep(0.004)
        try:
            return lift(*a, **k)
        finally:
            with guard:
                state["lifting"] -= 1

    def slow_commit(self, *a, **k):
        with guard:
            state["committing"] += 1
        time.sleep(0.004)  # the disk
        try:
            return commit(self, *a, **k)
        finally:
            with guard:
                state["committing"] -= 1

    def stream(svc, threads):
        sids = [svc.create_session(SessionCreate.model_validate(session_body(c)))[0]["id"] for c in caps]

        def send(i):
            for b in view_bodies(caps[i]):
                svc.add_view(sids[i], ViewCreate.model_validate(b))

        if threads:
            errors = []

            def guarded(i):
                try:
                    send(i)
                except Exception as e:  # surfaced below, not lost in the thread
                    errors.append(e)

            ts = [threading.Thread(target=guarded, args=(i,)) for i in range(len(caps))]
            for t in ts:
                t.start()
            for t in ts:
                t.join(60)
            assert not any(t.is_alive() for t in ts) and not errors
        else:
            for i in range(len(caps)):
                send(i)
        out = [strip(svc.get(s).geojson()) for s in sids]
        svc.store.close()
        return out

    ref = stream(MapService.open(tmp_path / "seq", sync="normal"), threads=False)
    monkeypatch.setattr(service_mod, "view_from_request", slow_lift)
    monkeypatch.setattr(Store, "add_record", slow_commit)
    got = stream(MapService.open(tmp_path / "par", sync="normal"), threads=True)
    assert state["most"] == 1 and state["overlap"] > 0
    assert got == ref


def test_a_session_logged_before_a_soft_voting_setting_is_rebuilt_as_it_was_voted(tmp_path, sim_dataset):
    """A log written before ``fill_views``, ``label_noise``, ``cut_weight`` and ``view_matching``
    existed holds soft sessions without them; after a restart such a session is voted as it was then
    (step 4 off, no label noise, cut polygons counted whole, each view's class scores as given), not
    with today's defaults, which give a different map for this capture."""
    import sqlite3

    from surgvision.mapping.soft_voting import SoftVoting
    from surgvision.serve.schema import SessionCreate, ViewCreate
    from surgvision.serve.service import MapService

    cap_path = sim_dataset / "arr_01"
    cap = read_capture(cap_path)
    svc = MapService.open(tmp_path / "data", sync="normal")
    sid = svc.create_session(SessionCreate.model_validate(dict(session_body(cap), voting="soft")))[0]["id"]
    for b in view_bodies(cap):
        svc.add_view(sid, ViewCreate.model_validate(b))
    today = strip(svc.get(sid).geojson())
    svc.store.close()
    db = sqlite3.connect(tmp_path / "data" / "surgvision.sqlite")
    cfg = json.loads(db.execute("SELECT config FROM sessions WHERE id = ?", (sid,)).fetchone()[0])
    later = ("fill_views", "label_noise", "cut_weight", "view_matching")
    assert {k: cfg[k] for k in later} == {k: getattr(SoftVoting, k) for k in later}
    for k in later:
        del cfg[k]
    db.execute("UPDATE sessions SET config = ? WHERE id = ?", (json.dumps(cfg), sid))
    db.commit()
    db.close()
    old = MapService.open(tmp_path / "data", sync="normal")
    vms = lift_capture(cap)
    rejected = [dict(r, view_id=vm.view_id) for vm in vms for r in vm.rejected]
    want = {}
    then = SoftVoting(fill_views=0, label_noise=0.0, cut_weight=1.0, view_matching=False)
    for name, soft in (("then", then), ("today", SoftVoting())):
        m = MultiViewMap(len(cap.classes), soft=soft)
        for vm in vms:
            m.add_view(vm)
        want[name] = strip(location_map_geojson(m.result(), cap.classes, cap.plane(), rejected))
    assert want["then"] != want["today"] == today
    assert strip(old.get(sid).geojson()) == want["then"]
    old.store.close()


def test_a_view_with_predictions_runs_on_the_event_loop_while_commits_are_fast(sim_dataset, tmp_path, monkeypatch):
    """A view of predictions alone is all Python work under the GIL: handing it to a worker thread
    only adds the hand-offs (docs/benchmarks.md, "the robot's views on the event loop"). Once the
    log's commits are slow (a slow disk's fsync) it runs on a worker, where its commit can join
    other requests' group commit, and so does a view that brings its depth PNG. Every one is
    accepted (201)."""
    import asyncio

    from surgvision.serve.app import INLINE_COMMIT_S, create_app
    from surgvision.serve.service import MapService

    cap = read_capture(sim_dataset / "arr_00")
    plain, with_depth = view_bodies(cap, depth=False), view_bodies(cap, depth=True)
    assert "depth" in with_depth[2] and "depth" not in plain[0]
    auth = {"Authorization": f"Bearer {TOKEN}"}
    seen = []
    add_view = MapService.add_view

    def spy(self, sid, req):
        seen.append(threading.current_thread().name)
        return add_view(self, sid, req)

    monkeypatch.setattr(MapService, "add_view", spy)
    disk = {"commit_s": 0.0}
    monkeypatch.setattr(Store, "commit_s", property(lambda self: disk["commit_s"]))

    async def send():
        svc = MapService.open(tmp_path / "data", sync="normal")
        app = create_app(svc, TOKEN, max_body=8 * 1024 * 1024)
        codes = []
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=app.state.asgi), base_url="http://t") as c:
            sid = (await c.post("/sessions", json=session_body(cap), headers=auth)).json()["id"]
            for body, commit_s in ((plain[0], 0.0), (plain[1], 2 * INLINE_COMMIT_S), (with_depth[2], 0.0)):
                disk["commit_s"] = commit_s
                codes.append((await c.post(f"/sessions/{sid}/views", json=body, headers=auth)).status_code)
        svc.store.close()
        return threading.current_thread().name, codes

    loop, codes = asyncio.run(send())
    assert codes == [201, 201, 201]
    assert seen[0] == loop
    assert seen[1].startswith("surgvision-views") and seen[2].startswith("surgvision-views")


def test_the_log_s_commit_estimate_is_the_median_of_its_recent_commits(tmp_path, monkeypatch):
    """``Store.commit_s`` is the median duration of the last ``COMMIT_WINDOW`` commits: a checkpoint's
    longer commit (about every tenth) does not move it, a run of slow commits (a slow disk) does, and
    it follows the disk back once more than half the window is fast again."""
    import types

    from surgvision.serve import store as store_mod

    log = Store(tmp_path / "log.sqlite", sync="normal")
    clock = {"t": 0.0, "calls": 0, "steps": [0.0004]}  # the first step: the session's commit

    def fake():  # _write reads the clock twice: before and after the commit, which takes the next step
        clock["calls"] += 1
        if clock["calls"] % 2 == 0:
            clock["t"] += clock["steps"].pop(0)
        return clock["t"]

    monkeypatch.setattr(store_mod, "time", types.SimpleNamespace(perf_counter=fake))
    log.add_session("s", None, "d", {})
    n = store_mod.COMMIT_WINDOW
    got = []

    def commits(steps):
        for dt in steps:
            clock["steps"].append(dt)
            log.add_record("s", "view", f"c{len(got)}", "d", {"i": len(got)}, {})
            got.append(log.commit_s)

    commits([0.003 if i % 10 == 9 else 0.0004 for i in range(2 * n)])  # a checkpoint every tenth commit
    assert max(got) == pytest.approx(0.0004)
    commits([0.005] * n)
    assert got[-1] == pytest.approx(0.005)
    commits([0.0001] * (n // 2))
    assert got[-1] == pytest.approx(0.005)  # half the window fast: the median is still the slow half's
    commits([0.0001])
    assert got[-1] == pytest.approx(0.0001)
    log.close()
