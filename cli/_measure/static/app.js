// flatport measure: the page. Talks to the local server's JSON endpoints only (no external assets).
"use strict";

const $ = (id) => document.getElementById(id);
const S = {
  info: null, frame: 0, pending: null, curve: null, selected: null, firstOfLength: null,
  lastCurveMs: null, lastSnapMs: null, busy: false,
};

function makeView(name) {
  const canvas = $(name);
  return { name, canvas, ctx: canvas.getContext("2d"), img: new Image(), key: null, ok: false,
           zoom: 1, px: 0, py: 0, fitted: false, drag: null };
}
const V = { left: makeView("left"), right: makeView("right") };

async function api(path, body) {
  const opt = body === undefined ? {} :
    { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body) };
  const r = await fetch(path, opt);
  const j = await r.json();
  if (!r.ok) throw new Error(j.error || r.statusText);
  return j;
}

function say(msg, bad) {
  const el = $("status");
  el.textContent = msg;
  el.style.color = bad ? "#ff7b7b" : "#ffd27a";
}

async function guarded(fn) {
  try { await fn(); } catch (e) { say(e.message, true); }
}

// ------------------------------------------------------------------ geometry of the views

const size = () => S.info.image_size;
const rightFrame = () => S.frame + S.info.state.offset;

function toCanvas(v, u, w) { return [(u + 0.5) * v.zoom + v.px, (w + 0.5) * v.zoom + v.py]; }
function toImage(v, x, y) { return [(x - v.px) / v.zoom - 0.5, (y - v.py) / v.zoom - 0.5]; }

function resize(v) {
  const r = v.canvas.getBoundingClientRect();
  const dpr = window.devicePixelRatio || 1;
  v.canvas.width = Math.max(1, Math.round(r.width * dpr));
  v.canvas.height = Math.max(1, Math.round(r.height * dpr));
  v.cw = r.width; v.ch = r.height;
  if (!v.fitted) fit(v);
}

function fit(v) {
  const [W, H] = size();
  v.zoom = Math.min(v.cw / W, v.ch / H);
  v.px = (v.cw - W * v.zoom) / 2;
  v.py = (v.ch - H * v.zoom) / 2;
  v.fitted = true;
}

function zoomAt(v, x, y, zoom) {
  const z = Math.min(64, Math.max(0.05, zoom));
  v.px = x - (x - v.px) * (z / v.zoom);
  v.py = y - (y - v.py) * (z / v.zoom);
  v.zoom = z;
}

// ------------------------------------------------------------------ drawing

function pointsHere() { return S.info.state.points.filter((p) => p.frame_left === S.frame); }

function uvOf(p, view) { return view === "left" ? p.uv_left : p.uv_right; }

function draw(v) {
  const ctx = v.ctx;
  const dpr = window.devicePixelRatio || 1;
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  ctx.fillStyle = "#000";
  ctx.fillRect(0, 0, v.canvas.width, v.canvas.height);
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  if (!S.info) return;
  const [W, H] = size();
  if (v.ok) {
    ctx.imageSmoothingEnabled = v.zoom < 3; // zoomed in: the pixels as they are
    ctx.drawImage(v.img, v.px, v.py, W * v.zoom, H * v.zoom);
  } else {
    ctx.fillStyle = "#888";
    ctx.fillText("no frame " + (v.name === "left" ? S.frame : rightFrame()), 10, 20);
  }
  const pts = pointsHere();
  const byId = Object.fromEntries(pts.map((p) => [p.id, p]));
  ctx.lineWidth = 1.5;
  for (const ln of S.info.state.lengths) {
    const a = byId[ln.a], b = byId[ln.b];
    if (!a || !b) continue;
    const [x0, y0] = toCanvas(v, ...uvOf(a, v.name));
    const [x1, y1] = toCanvas(v, ...uvOf(b, v.name));
    ctx.strokeStyle = ln.rules.passes ? "#7ddc7d" : "#ff7b7b";
    ctx.beginPath(); ctx.moveTo(x0, y0); ctx.lineTo(x1, y1); ctx.stroke();
  }
  for (const p of pts) {
    let uv = uvOf(p, v.name);
    if (v.drag && v.drag.point === p.id && v.drag.uv) uv = v.drag.uv;
    const [x, y] = toCanvas(v, ...uv);
    ctx.strokeStyle = p.id === S.selected ? "#ffd27a" : "#4fc3ff";
    ctx.beginPath(); ctx.arc(x, y, 6, 0, 2 * Math.PI); ctx.stroke();
    ctx.beginPath(); ctx.moveTo(x - 9, y); ctx.lineTo(x - 3, y); ctx.moveTo(x + 3, y); ctx.lineTo(x + 9, y);
    ctx.moveTo(x, y - 9); ctx.lineTo(x, y - 3); ctx.moveTo(x, y + 3); ctx.lineTo(x, y + 9); ctx.stroke();
    ctx.fillStyle = ctx.strokeStyle;
    ctx.fillText(String(p.id) + (p.label ? " " + p.label : ""), x + 8, y - 8);
  }
  if (S.pending && v.name === "left") {
    const [x, y] = toCanvas(v, ...S.pending.uv_left);
    ctx.strokeStyle = "#ff4fd8";
    ctx.beginPath(); ctx.moveTo(x - 10, y); ctx.lineTo(x + 10, y); ctx.moveTo(x, y - 10); ctx.lineTo(x, y + 10); ctx.stroke();
  }
  if (S.pending && v.name === "right" && S.curve && S.curve.length) {
    ctx.strokeStyle = "#ff4fd8";
    ctx.beginPath();
    S.curve.forEach((c, i) => { const [x, y] = toCanvas(v, c[0], c[1]); i ? ctx.lineTo(x, y) : ctx.moveTo(x, y); });
    ctx.stroke();
  }
}

function drawAll() { draw(V.left); draw(V.right); }

function loadFrames() {
  for (const v of [V.left, V.right]) {
    const n = S.info.videos[v.name].frames;
    const idx = v.name === "left" ? S.frame : rightFrame();
    const key = v.name + ":" + idx;
    if (v.key === key) continue;
    v.key = key;
    if (idx < 0 || idx >= n) { v.ok = false; draw(v); continue; }
    const img = new Image();
    img.onload = () => { if (v.key === key) { v.img = img; v.ok = true; draw(v); } };
    img.onerror = () => { if (v.key === key) { v.ok = false; draw(v); } };
    img.src = `/api/frame?view=${v.name}&index=${idx}`;
  }
  $("lframe").textContent = S.frame;
  $("rframe").textContent = rightFrame();
}

// ------------------------------------------------------------------ tables and panels

const mm = (x, d = 1) => (x === null || x === undefined ? "—" : (1000 * x).toFixed(d));
const fx = (x, d = 3) => (x === null || x === undefined ? "—" : x.toFixed(d));
const esc = (s) => String(s).replace(/[&<>"]/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" }[c]));

function flag(v, name) {
  if (v === null || v === undefined) return "";
  return `<span class="${v ? "pass" : "fail"}" title="${name}">${v ? "✓" : "✗"}${name}</span> `;
}

function renderTables() {
  const st = S.info.state;
  const pts = Object.fromEntries(st.points.map((p) => [p.id, p]));
  const lb = $("lengths").querySelector("tbody");
  lb.innerHTML = st.lengths.map((ln) => {
    const r = ln.result, v = ln.rules, a = pts[ln.a];
    return `<tr data-id="${ln.id}"><td>${ln.id}</td><td>${a ? a.frame_left : ""}</td>` +
      `<td class="len-mm ${v.passes ? "pass" : "fail"}" data-id="${ln.id}">${mm(r.length)}</td>` +
      `<td class="sigma-mm">${mm(r.sigma, 2)}</td><td>${mm(r.rms, 1)}</td><td>${fx(r.range, 2)}</td>` +
      `<td>${fx(r.direction_deg, 1)}</td>` +
      `<td class="txt">${flag(v.range, "R")}${flag(v.rms, "RMS")}${flag(v.precision_ratio, "σ/L")}${flag(v.direction, "dir")}${flag(v.precision, "σ")}</td>` +
      `<td class="txt"><input class="ln-label" data-id="${ln.id}" value="${esc(ln.label)}"></td>` +
      `<td class="txt"><input class="ln-comment" data-id="${ln.id}" value="${esc(ln.comment)}"></td>` +
      `<td><button class="ln-del" data-id="${ln.id}" title="delete this length">✕</button></td></tr>`;
  }).join("");
  $("nlengths").textContent = `(${st.lengths.length})`;
  const pb = $("points").querySelector("tbody");
  pb.innerHTML = st.points.map((p) => {
    const r = p.result;
    const xyz = r.valid ? r.xyz.map((x) => x.toFixed(3)).join(", ") : "invalid";
    const ax = r.valid ? r.sigma_axes.map((x) => (1000 * x).toFixed(1)).join(" / ") : "—";
    const rep = r.valid ? `${r.err_left_px.toFixed(2)} / ${r.err_right_px.toFixed(2)}` : "—";
    return `<tr data-id="${p.id}" class="${p.id === S.selected ? "sel" : ""}"><td>${p.id}</td><td>${p.frame_left}</td>` +
      `<td class="txt"><input class="pt-label" data-id="${p.id}" value="${esc(p.label)}"></td>` +
      `<td>${xyz}</td><td>${ax}</td><td>${rep}</td><td>${fx(r.range, 2)}</td>` +
      `<td><button class="pt-go" data-id="${p.id}" title="go to its frame">↦</button>` +
      `<button class="pt-del" data-id="${p.id}" title="delete this point">✕</button></td></tr>`;
  }).join("");
  $("npoints").textContent = `(${st.points.length})`;
  renderPointInfo();
  const ru = st.rules;
  $("r_range").value = ru.max_range_m; $("r_rms").value = 1000 * ru.max_rms_m;
  $("r_prec").value = 100 * ru.max_precision_ratio; $("r_dir").value = ru.max_direction_deg;
  $("r_use_dir").checked = ru.use_direction; $("r_precmm").value = 1000 * ru.max_precision_m;
  $("r_use_precmm").checked = ru.use_precision;
  if (document.activeElement !== $("species")) $("species").value = st.species;
  if (document.activeElement !== $("offset")) $("offset").value = st.offset;
  $("undo").disabled = !S.info.can_undo;
}

function renderPointInfo() {
  const p = S.info.state.points.find((q) => q.id === S.selected);
  const el = $("pointinfo");
  if (!p) { el.textContent = "—"; return; }
  const r = p.result;
  if (!r.valid) { el.innerHTML = `<div>point ${p.id}: the rays do not meet (invalid)</div>`; return; }
  el.innerHTML = [
    `<div>point <b>${p.id}</b> ${esc(p.label)} · frame ${p.frame_left} / ${p.frame_right}</div>`,
    `<div>x, y, z = <span id="pt-xyz">${r.xyz.map((x) => x.toFixed(4)).join(", ")}</span> m</div>`,
    `<div>σ axes = ${r.sigma_axes.map((x) => (1000 * x).toFixed(2)).join(" / ")} mm</div>`,
    `<div>reprojection = ${r.err_left_px.toFixed(3)} / ${r.err_right_px.toFixed(3)} px</div>`,
    `<div>RMS = ${(1000 * r.rms).toFixed(2)} mm · range = ${r.range.toFixed(3)} m · dir ${r.direction_deg.toFixed(1)}°</div>`,
    `<div>left ${p.uv_left.map((x) => x.toFixed(2)).join(", ")} · right ${p.uv_right.map((x) => x.toFixed(2)).join(", ")}</div>`,
  ].join("");
}

async function refresh() {
  S.info = await api("/api/session");
  renderTables();
  drawAll();
}

// ------------------------------------------------------------------ actions

async function setFrame(f) {
  const n = S.info.videos.left.frames;
  f = Math.max(0, Math.min(n - 1, Math.round(f)));
  if (f === S.frame) return;
  S.frame = f;
  S.pending = null; S.curve = null; S.firstOfLength = null;
  $("frame").value = f; $("slider").value = f;
  loadFrames();
  drawAll();
  clearTimeout(S.frameTimer);
  S.frameTimer = setTimeout(() => guarded(() => api("/api/settings", { frame: S.frame })), 400);
}

async function clickLeft(uv) {
  S.pending = { uv_left: uv, frame_left: S.frame, frame_right: rightFrame() };
  S.curve = null;
  drawAll();
  const t0 = performance.now();
  const c = await api("/api/curve", { uv_left: uv });
  S.curve = c.curve;
  S.lastCurveMs = performance.now() - t0;
  drawAll();
  say(`epipolar curve in ${S.lastCurveMs.toFixed(0)} ms (server ${c.ms.toFixed(0)} ms): click the match on the right, or press S to snap`);
}

async function createPoint(uvRight) {
  const pend = S.pending;
  const p = await api("/api/point", { ...pend, uv_right: uvRight });
  S.pending = null; S.curve = null;
  S.selected = p.id;
  let msg = `point ${p.id}` + (p.result.valid ? ` at range ${p.result.range.toFixed(2)} m` : " invalid: the rays do not meet");
  if ($("mode").value === "length") {
    const first = S.info.state.points.find((q) => q.id === S.firstOfLength);
    if (first && first.frame_left === p.frame_left) {
      const ln = await api("/api/length", { a: first.id, b: p.id });
      S.firstOfLength = null;
      msg = `length ${ln.id}: ${mm(ln.result.length)} ± ${mm(ln.result.sigma, 2)} mm` + (ln.rules.passes ? " (passes the rules)" : " (fails a rule)");
    } else {
      S.firstOfLength = p.id;
      msg += ": now the other end";
    }
  }
  await refresh();
  say(msg);
}

async function snap() {
  if (!S.pending) { say("click a point in the left view first", true); return; }
  const t0 = performance.now();
  const r = await api("/api/snap", S.pending);
  S.lastSnapMs = performance.now() - t0;
  await createPoint(r.uv_right);
  say($("status").textContent + ` · snapped (ZNCC ${r.score.toFixed(2)}, ${S.lastSnapMs.toFixed(0)} ms)`);
}

async function deleteSelected() {
  if (S.selected === null) { say("click a point to select it first", true); return; }
  await api("/api/point/delete", { id: S.selected });
  say(`point ${S.selected} deleted`);
  S.selected = null;
  await refresh();
}

async function relabelSelected() {
  const p = S.info.state.points.find((q) => q.id === S.selected);
  if (!p) { say("click a point to select it first", true); return; }
  const label = window.prompt(`label of point ${p.id}`, p.label);
  if (label === null) return;
  await api("/api/point/update", { id: p.id, label });
  await refresh();
}

async function undo() {
  S.info = await api("/api/undo", {});
  S.pending = null; S.curve = null; S.firstOfLength = null;
  renderTables(); drawAll();
  say("undone");
}

async function exportFiles() {
  const r = await api("/api/export", {});
  say("exported: " + r.files.map((f) => f.split("/").pop()).join(", "));
  S.lastExport = r.files;
}

async function setRules() {
  const rules = {
    max_range_m: +$("r_range").value, max_rms_m: $("r_rms").value / 1000,
    max_precision_ratio: $("r_prec").value / 100, max_direction_deg: +$("r_dir").value,
    use_direction: $("r_use_dir").checked, max_precision_m: $("r_precmm").value / 1000,
    use_precision: $("r_use_precmm").checked,
  };
  S.info = await api("/api/settings", { rules });
  renderTables(); drawAll();
}

async function setOffset(k) {
  S.info = await api("/api/settings", { offset: k });
  S.pending = null; S.curve = null;
  renderTables(); loadFrames(); drawAll();
  say(`sync offset ${k}: right frame = left frame ${k >= 0 ? "+" : "−"} ${Math.abs(k)}`);
}

// ------------------------------------------------------------------ mouse and keys

function hitPoint(v, x, y) {
  let best = null, bd = 8;
  for (const p of pointsHere()) {
    const [px, py] = toCanvas(v, ...uvOf(p, v.name));
    const d = Math.hypot(px - x, py - y);
    if (d < bd) { bd = d; best = p; }
  }
  return best;
}

function local(v, e) {
  const r = v.canvas.getBoundingClientRect();
  return [e.clientX - r.left, e.clientY - r.top];
}

for (const v of [V.left, V.right]) {
  v.canvas.addEventListener("mousedown", (e) => {
    const [x, y] = local(v, e);
    const hit = e.button === 0 ? hitPoint(v, x, y) : null;
    v.drag = { x0: x, y0: y, x, y, px0: v.px, py0: v.py, point: hit ? hit.id : null, moved: false, uv: null };
    e.preventDefault();
  });
  v.canvas.addEventListener("wheel", (e) => {
    e.preventDefault();
    const [x, y] = local(v, e);
    zoomAt(v, x, y, v.zoom * Math.exp(-e.deltaY * 0.0015));
    draw(v);
  }, { passive: false });
  v.canvas.addEventListener("contextmenu", (e) => e.preventDefault());
}

window.addEventListener("mousemove", (e) => {
  for (const v of [V.left, V.right]) {
    const d = v.drag;
    if (!d) continue;
    const [x, y] = local(v, e);
    if (Math.hypot(x - d.x0, y - d.y0) > 3) d.moved = true;
    if (!d.moved) continue;
    if (d.point !== null) d.uv = toImage(v, x, y);
    else { v.px = d.px0 + (x - d.x0); v.py = d.py0 + (y - d.y0); }
    draw(v);
  }
});

window.addEventListener("mouseup", (e) => {
  for (const v of [V.left, V.right]) {
    const d = v.drag;
    if (!d) continue;
    v.drag = null;
    const [x, y] = local(v, e);
    if (d.point !== null && d.moved) {
      const body = { id: d.point };
      body[v.name === "left" ? "uv_left" : "uv_right"] = toImage(v, x, y);
      guarded(async () => { await api("/api/point/update", body); S.selected = d.point; await refresh(); say(`point ${d.point} moved`); });
    } else if (!d.moved && e.button === 0) {
      if (d.point !== null && !S.pending) { S.selected = d.point; renderTables(); drawAll(); continue; }
      const uv = toImage(v, x, y);
      guarded(() => (v.name === "left" ? clickLeft(uv) : S.pending ? createPoint(uv) : Promise.reject(new Error("click a point in the left view first"))));
    } else {
      draw(v);
    }
  }
});

document.addEventListener("keydown", (e) => {
  if (e.target.tagName === "INPUT" || e.target.tagName === "SELECT" || !S.info) return;
  const k = e.key;
  const step = e.ctrlKey ? 100 : e.shiftKey ? 10 : 1;
  if (k === "ArrowRight" || k === ".") { setFrame(S.frame + step); }
  else if (k === "ArrowLeft" || k === ",") { setFrame(S.frame - step); }
  else if (k === "s" || k === "S") { guarded(snap); }
  else if (k === "Escape") { S.pending = null; S.curve = null; S.firstOfLength = null; drawAll(); say("cancelled"); }
  else if (k === "Delete" || k === "Backspace") { guarded(deleteSelected); }
  else if (k === "l" || k === "L") { guarded(relabelSelected); }
  else if (k === "[") { guarded(() => setOffset(S.info.state.offset - 1)); }
  else if (k === "]") { guarded(() => setOffset(S.info.state.offset + 1)); }
  else if (k === "0") { fit(V.left); fit(V.right); drawAll(); }
  else if (k === "m" || k === "M") { $("mode").value = $("mode").value === "length" ? "point" : "length"; S.firstOfLength = null; say(`mode: ${$("mode").value}`); }
  else if ((k === "z" && (e.ctrlKey || e.metaKey)) || k === "u" || k === "U") { guarded(undo); }
  else if (k === "e" || k === "E") { guarded(exportFiles); }
  else if (k === "?") { $("keys").classList.toggle("hidden"); }
  else return;
  e.preventDefault();
});

// ------------------------------------------------------------------ controls

$("slider").addEventListener("input", (e) => setFrame(+e.target.value));
$("frame").addEventListener("change", (e) => setFrame(+e.target.value));
$("offset").addEventListener("change", (e) => guarded(() => setOffset(Math.round(+e.target.value))));
$("species").addEventListener("change", (e) => guarded(async () => { S.info = await api("/api/settings", { species: e.target.value }); renderTables(); }));
for (const id of ["r_range", "r_rms", "r_prec", "r_dir", "r_use_dir", "r_precmm", "r_use_precmm"]) {
  $(id).addEventListener("change", () => guarded(setRules));
}
$("undo").addEventListener("click", () => guarded(undo));
$("export").addEventListener("click", () => guarded(exportFiles));
$("help").addEventListener("click", () => $("keys").classList.toggle("hidden"));
$("keysclose").addEventListener("click", () => $("keys").classList.add("hidden"));

document.addEventListener("change", (e) => {
  const t = e.target, id = +t.dataset.id;
  if (t.classList.contains("ln-label")) guarded(async () => { await api("/api/length/update", { id, label: t.value }); await refresh(); });
  if (t.classList.contains("ln-comment")) guarded(async () => { await api("/api/length/update", { id, comment: t.value }); await refresh(); });
  if (t.classList.contains("pt-label")) guarded(async () => { await api("/api/point/update", { id, label: t.value }); await refresh(); });
});
document.addEventListener("click", (e) => {
  const t = e.target, id = +t.dataset.id;
  if (t.classList.contains("ln-del")) guarded(async () => { await api("/api/length/delete", { id }); await refresh(); say(`length ${id} deleted`); });
  if (t.classList.contains("pt-del")) guarded(async () => { await api("/api/point/delete", { id }); await refresh(); say(`point ${id} deleted`); });
  if (t.classList.contains("pt-go")) {
    const p = S.info.state.points.find((q) => q.id === id);
    if (p) { setFrame(p.frame_left); S.selected = id; renderTables(); drawAll(); }
  }
});

window.addEventListener("resize", () => { resize(V.left); resize(V.right); drawAll(); });

// The page's own handles, for scripts that drive it (the browser test): pixel <-> viewport coordinates.
window.flatportMeasure = {
  ready: false,
  clientPoint(view, u, w) {
    const v = V[view], r = v.canvas.getBoundingClientRect();
    const [x, y] = toCanvas(v, u, w);
    return { x: r.left + x, y: r.top + y };
  },
  zoomAt(view, u, w, zoom) { // centre image pixel (u, w) in the view at `zoom` screen px per image px
    const v = V[view];
    v.zoom = zoom;
    v.px = v.cw / 2 - (u + 0.5) * zoom;
    v.py = v.ch / 2 - (w + 0.5) * zoom;
    draw(v);
  },
  timings: () => ({ curve_ms: S.lastCurveMs, snap_ms: S.lastSnapMs }),
  pending: () => (S.pending ? S.pending.uv_left : null),
  state: () => S.info,
};

(async function start() {
  await guarded(async () => {
    S.info = await api("/api/session");
    const st = S.info.state, vl = S.info.videos;
    S.frame = Math.min(st.frame, vl.left.frames - 1);
    $("slider").max = vl.left.frames - 1;
    $("slider").value = S.frame; $("frame").value = S.frame; $("frame").max = vl.left.frames - 1;
    $("framecount").textContent = `/ ${vl.left.frames - 1}`;
    $("lname").textContent = vl.left.name; $("rname").textContent = vl.right.name;
    resize(V.left); resize(V.right);
    renderTables();
    loadFrames();
    drawAll();
    window.flatportMeasure.ready = true;
  });
})();
