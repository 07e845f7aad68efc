// The live map page: the table as SVG, the set checklist beside it, updated by server-sent events.
"use strict";
(function () {
  const SVGNS = "http://www.w3.org/2000/svg";
  const pinned = new URLSearchParams(location.search).get("session"); // else follow the newest session
  let current = null;
  let source = null;
  const $ = (id) => document.getElementById(id);
  const cssStatus = (s) => "st-" + String(s).replace(/[^a-z]+/g, "-").replace(/-$/, "");

  function setConn(state) {
    $("conn").dataset.state = state;
    $("conn").textContent = state;
  }

  function el(name, attrs, text) {
    const e = document.createElementNS(SVGNS, name);
    for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, v);
    if (text !== undefined) e.textContent = text;
    return e;
  }

  function drawMap(geo) {
    const svg = $("map");
    const feats = geo.features.filter((f) => f.geometry && f.geometry.type === "Polygon");
    const rings = feats.map((f) => f.geometry.coordinates[0].slice(0, -1).map(([x, y]) => [x, -y]));
    const all = rings.flat();
    svg.replaceChildren();
    if (!all.length) {
      svg.setAttribute("viewBox", "0 0 100 60");
      svg.appendChild(el("text", {x: 50, y: 30, class: "label", "font-size": 4}, "no instruments mapped yet"));
      return;
    }
    const xs = all.map((p) => p[0]);
    const ys = all.map((p) => p[1]);
    const x0 = Math.min(...xs), x1 = Math.max(...xs), y0 = Math.min(...ys), y1 = Math.max(...ys);
    const pad = 0.06 * Math.max(x1 - x0, y1 - y0, 50);
    svg.setAttribute("viewBox", `${x0 - pad} ${y0 - pad} ${x1 - x0 + 2 * pad} ${y1 - y0 + 2 * pad}`);
    const size = Math.max(x1 - x0, y1 - y0) / 40;
    const labels = el("g", {id: "labels"});
    feats.forEach((f, i) => {
      const p = f.properties;
      const inst = p.kind === "instrument";
      const poly = el("polygon", {points: rings[i].map((q) => q.join(",")).join(" "),
        class: inst ? "inst " + cssStatus(p.instrument_status) : "cand", "data-kind": p.kind});
      if (inst) {
        poly.dataset.class = p.class;
        poly.dataset.status = p.instrument_status;
      }
      const votes = Object.entries(p.votes).map(([k, v]) => `${k} ${v}`).join(", ");
      const head = inst ? `${p.class}: ${p.instrument_status}` : `unassigned candidate (${p.status})`;
      poly.appendChild(el("title", {}, `${head}\nvotes: ${votes}\n${p.n_polygons} polygons from ${p.views.length} views`));
      svg.appendChild(poly);
      if (inst) {
        const cx = rings[i].reduce((a, q) => a + q[0], 0) / rings[i].length;
        const cy = rings[i].reduce((a, q) => a + q[1], 0) / rings[i].length;
        labels.appendChild(el("text", {x: cx, y: cy, class: "label", "font-size": size, "data-class": p.class}, p.class));
      }
    });
    svg.appendChild(labels);
  }

  function drawChecklist(cl) {
    const body = $("checklist").tBodies[0];
    body.replaceChildren();
    for (const item of cl.instruments) {
      const tr = document.createElement("tr");
      tr.dataset.class = item.class;
      tr.dataset.status = item.status;
      const name = document.createElement("td");
      name.textContent = item.class;
      const st = document.createElement("td");
      const badge = document.createElement("span");
      badge.className = "badge " + cssStatus(item.status);
      badge.textContent = item.status;
      st.appendChild(badge);
      const views = document.createElement("td");
      views.textContent = item.views;
      tr.append(name, st, views);
      body.appendChild(tr);
    }
    const counts = ["on table", "on table, unverified", "returned, unverified", "with surgeon", "missing"]
      .map((s) => `${cl[s].length} ${s}`);
    $("counts").textContent = counts.join(" · ");
  }

  function render(doc) {
    const s = doc.session;
    document.title = `surgvision · ${s.name || s.id}`;
    document.body.dataset.session = s.id;
    document.body.dataset.version = s.version;
    const plural = (n, word) => `${n} ${word}${n === 1 ? "" : "s"}`;
    $("views").textContent = `${plural(s.n_views, "view")}, ${plural(s.n_events, "event")}`;
    $("converged").dataset.converged = String(s.converged);
    $("converged").textContent = s.converged ? "converged" : "not converged";
    drawMap(doc.map);
    drawChecklist(doc.checklist);
  }

  function open(id) {
    if (source) source.close();
    current = id;
    source = new EventSource(`/sessions/${encodeURIComponent(id)}/live`);
    source.addEventListener("map", (ev) => render(JSON.parse(ev.data)));
    source.onopen = () => setConn("live");
    source.onerror = () => setConn("reconnecting");
  }

  async function pick() {
    let list;
    try {
      const r = await fetch("/sessions", {cache: "no-store"});
      if (!r.ok) throw new Error(String(r.status));
      list = await r.json();
    } catch (e) {
      setConn("offline");
      return;
    }
    const select = $("session-select");
    if (select.options.length !== list.length) {
      select.replaceChildren(...list.map((s) => {
        const o = document.createElement("option");
        o.value = s.id;
        o.textContent = s.name ? `${s.name} (${s.id})` : s.id;
        return o;
      }));
    }
    const want = pinned || (list.length ? list[list.length - 1].id : null);
    if (!want) {
      setConn("waiting for a session");
      return;
    }
    if (want !== current) open(want);
    select.value = current;
  }

  $("session-select").addEventListener("change", (ev) => {
    const url = new URL(location.href);
    url.searchParams.set("session", ev.target.value);
    location.assign(url.toString());
  });
  pick();
  setInterval(pick, 2000);
})();
