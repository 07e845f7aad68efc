"""The live map page in headless Chromium (Debian's ``chromium``), driven over the DevTools protocol.

After a simulated capture is streamed, the page must show every mapped instrument with its class
(read from the DOM, compared with ``GET /map``); a hand-over must change the same page without a
reload. Screenshots are written for a person to look at (their paths are printed; set
``SURGVISION_SCREENSHOTS=DIR`` to keep them).
"""

import json
import os
import shutil

import pytest

pytest.importorskip("fastapi", reason="the serve extra is not installed: pip install 'surgvision[serve]'")
pytest.importorskip("httpx", reason="the serve extra is not installed: pip install 'surgvision[serve]'")

from chromium import Browser, find_chromium  # noqa: E402
from serving import TOKEN, Server, write_token  # noqa: E402

from surgvision.client import Client, stream_capture  # noqa: E402

EXE = find_chromium()
pytestmark = pytest.mark.skipif(EXE is None, reason="headless Chromium not found on PATH (Debian: apt-get install "
                                                    "chromium; .ci/run installs it)")


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    root = tmp_path_factory.mktemp("page")
    srv = Server(root / "data", write_token(root / "token"))
    try:
        browser = Browser(EXE)
        try:
            yield srv, browser
        finally:
            browser.close()
    finally:
        srv.stop()


def keep(path):
    dest = os.environ.get("SURGVISION_SCREENSHOTS")
    if dest:
        os.makedirs(dest, exist_ok=True)
        shutil.copy(path, dest)
    print(f"screenshot: {path}")


DOM = """(() => ({
  polygons: [...document.querySelectorAll('#map polygon.inst')].map(p => [p.dataset.class, p.dataset.status]),
  labels: [...document.querySelectorAll('#map text.label')].map(t => t.textContent),
  titles: [...document.querySelectorAll('#map polygon.inst title')].map(t => t.textContent),
  rows: [...document.querySelectorAll('#checklist tbody tr')].map(r => [r.dataset.class, r.dataset.status,
                                                                       r.cells[1].textContent]),
  views: document.getElementById('views').textContent,
  version: document.body.dataset.version,
  marker: window.__sameDocument || null,
}))()"""


def instruments(geo):
    return sorted((f["properties"]["class"], f["properties"]["instrument_status"]) for f in geo["features"]
                  if f["properties"]["kind"] == "instrument")


def test_page_shows_the_streamed_map_and_follows_a_handover_without_reload(served, sim_dataset, tmp_path):
    srv, browser = served
    with Client(srv.url, TOKEN) as c:
        sid, _ = stream_capture(c, sim_dataset / "arr_00", rate=0)
        geo, checklist = c.map(sid), c.checklist(sid)
        page = browser.new_page(f"{srv.url}/?session={sid}")
        n = sum(f["properties"]["kind"] == "instrument" for f in geo["features"])
        page.wait_for(f"document.querySelectorAll('#map polygon.inst').length === {n} && "
                      f"document.body.dataset.version === '{c.session(sid)['version']}'")
        dom = page.evaluate(DOM)
        mapped = sorted(f["properties"]["class"] for f in geo["features"] if f["properties"]["kind"] == "instrument")
        assert sorted(k for k, _ in dom["polygons"]) == mapped and sorted(dom["labels"]) == mapped
        assert sorted(map(tuple, dom["polygons"])) == instruments(geo)
        votes = {f["properties"]["class"]: ", ".join(f"{k} {v}" for k, v in f["properties"]["votes"].items())
                 for f in geo["features"] if f["properties"]["kind"] == "instrument"}
        assert all(f"votes: {votes[k]}\n" in t for (k, _), t in zip(dom["polygons"], dom["titles"]))  # on hover
        assert [r[:2] for r in dom["rows"]] == [[x["class"], x["status"]] for x in checklist["instruments"]]
        assert dom["views"].startswith("8 views")
        shot = tmp_path / "page_streamed.png"
        page.screenshot(shot)
        assert shot.stat().st_size > 20_000
        keep(shot)

        page.evaluate("window.__sameDocument = 'before the handover'")
        name = mapped[0]
        c.event(sid, "handover", name)
        row = f"document.querySelector('#checklist tr[data-class=\"{name}\"]')"
        page.wait_for(f"{row} && {row}.dataset.status === 'with surgeon'")
        dom = page.evaluate(DOM)
        assert dom["marker"] == "before the handover"  # the same document: no reload
        after = c.map(sid)
        assert sorted(map(tuple, dom["polygons"])) == instruments(after)
        assert instruments(after) != instruments(geo)  # the handed-over instrument's footprint left the map
        assert dom["views"] == "8 views, 1 event"
        shot = tmp_path / "page_after_handover.png"
        page.screenshot(shot)
        keep(shot)


def test_docs_page_renders_the_api_offline(served):
    srv, browser = served
    page = browser.new_page(f"{srv.url}/docs")
    heads = json.loads(page.wait_for("document.querySelectorAll('h3').length > 5 && "
                                     "JSON.stringify([...document.querySelectorAll('h3')].map(h => h.textContent))"))
    for h in ("GET /healthz", "POST /sessions", "POST /sessions/{sid}/views", "GET /sessions/{sid}/map",
              "POST /sessions/{sid}/events", "GET /sessions/{sid}/checklist"):
        assert h in heads
