// The API page: /openapi.json rendered without anything from outside (the OR network is offline).
"use strict";
(async function () {
  const root = document.getElementById("api");
  const spec = await (await fetch("/openapi.json")).json();
  const schemas = (spec.components || {}).schemas || {};
  const add = (parent, tag, text, cls) => {
    const e = document.createElement(tag);
    if (text !== undefined) e.textContent = text;
    if (cls) e.className = cls;
    parent.appendChild(e);
    return e;
  };
  const deref = (s) => (s && s.$ref ? schemas[s.$ref.split("/").pop()] : s) || {};
  const typeOf = (s) => {
    s = s || {};
    if (s.$ref) return s.$ref.split("/").pop();
    if (s.anyOf) return s.anyOf.map(typeOf).join(" | ");
    if (s.type === "array") return `array of ${typeOf(s.items)}`;
    const lim = ["minimum", "exclusiveMinimum", "maximum", "exclusiveMaximum", "minLength", "maxLength", "minItems",
      "maxItems", "pattern"].filter((k) => k in s).map((k) => `${k} ${s[k]}`);
    return (s.type || (s.enum ? "enum " + s.enum.join("|") : s.const !== undefined ? `"${s.const}"` : "any")) +
      (lim.length ? ` (${lim.join(", ")})` : "");
  };
  const table = (parent, schema) => {
    const s = deref(schema);
    if (!s.properties) return;
    const t = add(parent, "table");
    const head = add(t, "tr");
    ["field", "type", "required", "default"].forEach((h) => add(head, "th", h));
    for (const [name, p] of Object.entries(s.properties)) {
      const r = add(t, "tr");
      add(r, "td", name);
      add(r, "td", typeOf(p));
      add(r, "td", (s.required || []).includes(name) ? "yes" : "");
      add(r, "td", p.default === undefined ? "" : JSON.stringify(p.default));
    }
    for (const p of Object.values(s.properties)) {
      for (const sub of [p, p.items || {}, ...(p.anyOf || [])]) {
        if (sub.$ref && !parent.querySelector(`[data-schema="${sub.$ref}"]`)) {
          const h = add(parent, "h4", sub.$ref.split("/").pop());
          h.dataset.schema = sub.$ref;
          table(parent, sub);
        }
      }
    }
  };
  root.replaceChildren();
  add(root, "p", spec.info.description || "");
  for (const [path, ops] of Object.entries(spec.paths)) {
    for (const [method, op] of Object.entries(ops)) {
      const sec = add(root, "section", undefined, "op");
      add(sec, "h3", `${method.toUpperCase()} ${path}`);
      add(sec, "p", (op.summary || "") + (method === "post" ? " — needs Authorization: Bearer <token>" : ""));
      const body = op.requestBody && op.requestBody.content["application/json"];
      if (body) table(sec, body.schema);
    }
  }
})();
