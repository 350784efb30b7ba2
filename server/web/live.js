// scenekb live view: the page's script (no build step). Talks to scenekbd
// over one WebSocket (/ws): updates (the KB state and its changes, from
// holds/3 and state_at/2), frames (overlay JSON + JPEG), answers of goals
// run in the read role. See server/src/http_live.h for the messages.
"use strict";

const $ = (id) => document.getElementById(id);
const RELATIONS = ["on", "on_table", "on_ground", "clear", "near", "stable"];

// ---- Prolog terms as MQI JSON: atom/string -> string, number, list ->
// array, compound -> {functor, args}.
function termText(t) {
  if (Array.isArray(t)) return "[" + t.map(termText).join(", ") + "]";
  if (t !== null && typeof t === "object") {
    if (t.functor === "=" && t.args.length === 2) return termText(t.args[0]) + " = " + termText(t.args[1]);
    return t.functor + "(" + t.args.map(termText).join(", ") + ")";
  }
  if (typeof t === "number") return String(t);
  return String(t);
}
function isCompound(t) { return t !== null && typeof t === "object" && !Array.isArray(t); }
function fmtNum(x) { return typeof x === "number" ? (Math.round(x * 1000) / 1000).toString() : String(x); }

// An MQI reply: {ok, solutions: [{Name: value}], error}.
function parseReply(reply) {
  if (isCompound(reply) && reply.functor === "true") {
    const sols = reply.args[0].map((sol) => {
      const b = {};
      for (const eq of sol) b[eq.args[0]] = eq.args[1];
      return b;
    });
    return { ok: true, solutions: sols };
  }
  if (reply === "false" || (isCompound(reply) && reply.functor === "false")) return { ok: true, solutions: [] };
  if (isCompound(reply) && reply.functor === "exception") return { ok: false, error: termText(reply.args[0]) };
  return { ok: false, error: termText(reply) };
}

// ---- page state
const state = {
  now: -1, stamp: 0, first: -1,
  liveFacts: [],          // current facts (MQI JSON terms)
  viewStep: null,         // null = live; else the step shown from state_at/2
  pastFacts: null,
  changes: new Map(),     // step -> {added: Map(text -> true), removed: Map}
  frames: false, frameCount: 0,
  lastOverlay: null,
};
let ws = null, nextId = 1;
const pending = new Map();   // id -> callback

function send(msg, cb) {
  if (!ws || ws.readyState !== WebSocket.OPEN) return false;
  msg.id = nextId++;
  if (cb) pending.set(msg.id, cb);
  ws.send(JSON.stringify(msg));
  return true;
}

// ---- beliefs: table, relations, support graph
function model(facts) {
  const objs = new Map();
  const rels = [];
  const obj = (id) => {
    if (!objs.has(id)) objs.set(id, { id, type: "", shape: "", color: "", material: "", size: null,
      position: null, confidence: null, known: null });
    return objs.get(id);
  };
  for (const f of facts) {
    if (!isCompound(f)) continue;
    const a = f.args;
    switch (f.functor) {
      case "object": obj(a[0]); break;
      case "type": case "shape": case "color": case "material": obj(a[0])[f.functor] = a[1]; break;
      case "size": obj(a[0]).size = a.slice(1); break;
      case "position": obj(a[0]).position = a.slice(1); break;
      case "confidence": obj(a[0]).confidence = a[1]; break;
      case "known": obj(a[0]).known = true; break;
      case "unknown": obj(a[0]).known = false; break;
      default:
        if (RELATIONS.includes(f.functor)) rels.push({ name: f.functor, args: a });
    }
  }
  return { objs, rels };
}

function cell(tr, cls, text) {
  const td = document.createElement("td");
  td.className = cls;
  td.textContent = text;
  tr.appendChild(td);
}

function renderBeliefs() {
  const past = state.viewStep !== null && state.pastFacts !== null;
  const facts = past ? state.pastFacts : state.liveFacts;
  const m = model(facts);
  const tbody = $("beliefs").tBodies[0];
  tbody.textContent = "";
  for (const o of [...m.objs.values()].sort((x, y) => x.id.localeCompare(y.id))) {
    const tr = document.createElement("tr");
    tr.dataset.object = o.id;
    cell(tr, "object", o.id);
    cell(tr, "type", o.type);
    cell(tr, "shape", o.shape);
    cell(tr, "color", o.color);
    cell(tr, "material", o.material);
    cell(tr, "size", o.size ? o.size.map(fmtNum).join(" × ") : "");
    cell(tr, "position", o.position ? o.position.map(fmtNum).join(", ") : "");
    cell(tr, "confidence", o.confidence === null ? "" : fmtNum(o.confidence));
    cell(tr, o.known === false ? "known known-unknown" : "known",
         o.known === null ? "" : o.known ? "known" : "unknown");
    tbody.appendChild(tr);
  }
  const ul = $("relations");
  ul.textContent = "";
  const order = (r) => RELATIONS.indexOf(r.name);
  for (const r of m.rels.sort((a, b) => order(a) - order(b) || termText(a.args).localeCompare(termText(b.args)))) {
    const li = document.createElement("li");
    li.dataset.rel = r.name;
    li.dataset.args = r.args.join(",");
    li.textContent = r.name + "(" + r.args.join(", ") + ")";
    ul.appendChild(li);
  }
  renderGraph(m);
  const step = past ? state.viewStep : state.now;
  $("view-step").textContent = step;
  document.body.dataset.viewStep = step;
  $("mode").textContent = past ? "past (state_at)" : "live";
  $("mode").className = past ? "mode-past" : "mode-live";
  document.body.classList.toggle("past", past);
  $("past-note").hidden = !(past && state.frames);
  $("past-step").textContent = step;
}

// A small support graph: objects on the table/ground in a row (by x),
// each on(A, B) above B, an arrow from A to what holds it.
function renderGraph(m) {
  const svg = $("graph");
  const NS = "http://www.w3.org/2000/svg";
  svg.textContent = "";
  const below = new Map();
  for (const r of m.rels) if (r.name === "on") below.set(r.args[0], r.args[1]);
  const level = (id, seen = new Set()) => {
    if (!below.has(id) || seen.has(id)) return 0;
    seen.add(id);
    return 1 + level(below.get(id), seen);
  };
  const ids = [...m.objs.keys()];
  const base = (id) => { let b = id; const seen = new Set(); while (below.has(b) && !seen.has(b)) { seen.add(b); b = below.get(b); } return b; };
  const x = (id) => { const p = m.objs.get(id); return p && p.position ? p.position[0] : 0; };
  const bases = [...new Set(ids.map(base))].sort((a, b) => x(a) - x(b) || a.localeCompare(b));
  const colOf = new Map(bases.map((b, i) => [b, i]));
  const maxLevel = Math.max(0, ...ids.map((id) => level(id)));
  const W = 360, rowH = 34, H = Math.max(120, 40 + (maxLevel + 1) * rowH + 20);
  svg.setAttribute("height", H);
  svg.setAttribute("viewBox", `0 0 ${W} ${H}`);
  const colW = W / Math.max(1, bases.length);
  const groundY = H - 22;
  const ground = m.rels.some((r) => r.name === "on_ground") ? "ground" : "table";
  const add = (tag, attrs, text) => {
    const e = document.createElementNS(NS, tag);
    for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
    if (text !== undefined) e.textContent = text;
    svg.appendChild(e);
    return e;
  };
  add("line", { x1: 4, y1: groundY, x2: W - 4, y2: groundY, stroke: "#8a6d3b", "stroke-width": 3 });
  add("text", { x: 6, y: groundY + 15, fill: "#8a6d3b" }, ground);
  const pos = new Map();
  const perCol = new Map();
  for (const id of ids.sort((a, b) => level(a) - level(b))) {
    const c = colOf.get(base(id));
    const k = perCol.get(c + ":" + level(id)) || 0;
    perCol.set(c + ":" + level(id), k + 1);
    pos.set(id, { x: colW * (c + 0.5) + k * 14, y: groundY - 16 - level(id) * rowH });
  }
  for (const [a, b] of below) {
    if (!pos.has(a) || !pos.has(b)) continue;
    add("line", { x1: pos.get(a).x, y1: pos.get(a).y + 11, x2: pos.get(b).x, y2: pos.get(b).y - 11,
      stroke: "#1f6feb", "stroke-width": 2, "data-on": a + "," + b });
  }
  for (const [id, p] of pos) {
    const clear = m.rels.some((r) => r.name === "clear" && r.args[0] === id);
    const wdt = Math.max(44, id.length * 7 + 12);
    add("rect", { x: p.x - wdt / 2, y: p.y - 11, width: wdt, height: 22, rx: 4,
      fill: colorOf(id), "fill-opacity": 0.25, stroke: colorOf(id), "stroke-width": clear ? 1 : 2 });
    add("text", { x: p.x, y: p.y + 4, "text-anchor": "middle", "data-node": id }, id);
  }
}

// ---- timeline (changes per step, from holds/3)
function addChanges(changes) {
  for (const c of changes) {
    const [fact, from, to] = c.args;
    const text = termText(fact);
    const at = (step) => {
      if (!state.changes.has(step)) state.changes.set(step, { added: new Map(), removed: new Map() });
      return state.changes.get(step);
    };
    at(from).added.set(text, true);
    if (typeof to === "number") at(to + 1).removed.set(text, true);
  }
}

function renderTimeline() {
  const ol = $("timeline");
  ol.textContent = "";
  const steps = [...state.changes.keys()].filter((s) => s <= state.now).sort((a, b) => b - a).slice(0, 100);
  const shown = state.viewStep === null ? state.now : state.viewStep;
  let current = null;
  for (const s of steps) if (s <= shown && (current === null || s > current)) current = s;
  for (const s of steps) {
    const ch = state.changes.get(s);
    const li = document.createElement("li");
    li.value = s;
    li.dataset.step = s;
    if (s === current) li.className = "current";
    const head = document.createElement("b");
    head.textContent = "step " + s + ": ";
    li.appendChild(head);
    const part = (cls, sign, m) => {
      for (const t of m.keys()) {
        const span = document.createElement("span");
        span.className = cls;
        span.textContent = sign + t + " ";
        li.appendChild(span);
      }
    };
    part("add", "+", ch.added);
    part("del", "\u2212", ch.removed);
    li.addEventListener("click", () => showStep(s));
    ol.appendChild(li);
  }
  let oldest = state.now;
  for (const k of state.changes.keys()) if (k < oldest) oldest = k;
  $("timeline-note").textContent = state.first >= 0
    ? `${state.changes.size} steps with changes since step ${oldest} (the KB's history starts at step ${state.first}; the latest ${steps.length} listed); click one to see it.`
    : "no step committed yet";
}

function renderSlider() {
  const sl = $("slider");
  sl.min = Math.max(0, state.first);
  sl.max = Math.max(0, state.now);
  if (state.viewStep === null) sl.value = sl.max;
  $("slider-label").textContent = state.viewStep === null ? `step ${state.now} (live)` : `step ${state.viewStep} of ${state.now}`;
}

function showStep(step) {
  if (step >= state.now) return goLive();
  state.viewStep = step;
  $("slider").value = step;
  send({ op: "state_at", step }, (msg) => {
    if (state.viewStep !== step) return;
    const r = parseReply(msg.reply);
    if (!r.ok || r.solutions.length === 0) {
      state.pastFacts = [];
      $("slider-label").textContent = `step ${step}: ${r.ok ? "no state" : r.error}`;
    } else {
      state.pastFacts = r.solutions[0].Facts;
    }
    renderBeliefs();
    renderTimeline();
    renderSlider();
  });
  renderSlider();
}

function goLive() {
  state.viewStep = null;
  state.pastFacts = null;
  renderBeliefs();
  renderTimeline();
  renderSlider();
}

function onUpdate(msg) {
  let last = null;
  for (const reply of msg.replies) {
    const r = parseReply(reply);
    if (!r.ok || r.solutions.length === 0) continue;
    const b = r.solutions[0];
    addChanges(b.Changes);
    last = b;
  }
  if (!last) return;
  state.now = last.T;
  state.stamp = last.S;
  state.first = last.F0;
  state.liveFacts = last.Facts;
  // Old steps go (the slider still reaches them through state_at/2).
  if (state.changes.size > 5000) {
    const keep = [...state.changes.keys()].sort((a, b) => b - a).slice(0, 4000);
    const kept = new Map(keep.map((k) => [k, state.changes.get(k)]));
    state.changes = kept;
  }
  scheduleRender();
}

// Rendering follows the updates at most every 50 ms: a fast perception
// source commits 30 times a second, and re-drawing the tables that often
// would keep the page busy and its frames waiting.
let renderTimer = null, lastRender = 0;
function scheduleRender() {
  if (renderTimer !== null) return;
  const wait = Math.max(0, lastRender + 50 - performance.now());
  renderTimer = setTimeout(() => {
    renderTimer = null;
    lastRender = performance.now();
    $("now-step").textContent = state.now;
    $("now-stamp").textContent = `(t = ${fmtNum(state.stamp)} s)`;
    if (state.viewStep === null) renderBeliefs();
    renderTimeline();
    renderSlider();
    document.body.dataset.now = state.now;
  }, wait);
}

// ---- frames
const canvas = $("frame");
const ctx = canvas.getContext("2d");
let decoding = false, waitingFrame = null;

// A stable colour per KB id; ids that differ in one character (cube_1,
// cube_2) get hues far apart (golden angle).
function colorOf(id) {
  let h = 0;
  for (const ch of id) h = (h * 31 + ch.charCodeAt(0)) % 100003;
  return `hsl(${Math.round((h * 137.508) % 360)}, 85%, 55%)`;
}

function onFrame(buf) {
  if (decoding) { waitingFrame = buf; return; }
  decoding = true;
  const view = new DataView(buf);
  const n = view.getUint32(0);
  const meta = JSON.parse(new TextDecoder().decode(new Uint8Array(buf, 4, n)));
  const blob = new Blob([new Uint8Array(buf, 4 + n)], { type: "image/jpeg" });
  createImageBitmap(blob).then((img) => {
    if (canvas.width !== img.width || canvas.height !== img.height) {
      canvas.width = img.width;
      canvas.height = img.height;
    }
    ctx.drawImage(img, 0, 0);
    drawOverlay(meta);
    state.frameCount++;
    document.body.dataset.frames = state.frameCount;
    $("frame-step").textContent = "(frame of step " + meta.step + ")";
  }).catch(() => {}).finally(() => {
    decoding = false;
    if (waitingFrame) { const b = waitingFrame; waitingFrame = null; onFrame(b); }
  });
}

function path(points) {
  ctx.beginPath();
  points.forEach(([x, y], i) => (i ? ctx.lineTo(x, y) : ctx.moveTo(x, y)));
  ctx.closePath();
}

// A label above (x, y), moved up past the labels already placed in this frame.
let placed = [];
function label(x, y, text, color) {
  ctx.font = "bold 13px system-ui, sans-serif";
  const w = ctx.measureText(text).width + 8, h = 17;
  let ty = Math.max(h, y);
  const hits = (t) => placed.some((r) => x < r.x + r.w && r.x < x + w && t - h < r.y && r.y - h < t);
  for (let i = 0; i < 20 && hits(ty); i++) ty -= h;
  if (ty < h) ty = Math.max(h, y);
  placed.push({ x, y: ty, w });
  ctx.fillStyle = "rgba(0,0,0,.7)";
  ctx.fillRect(x, ty - h + 1, w, h);
  ctx.fillStyle = color;
  ctx.fillText(text, x + 4, ty - 3);
}

function drawOverlay(meta) {
  placed = [];
  const ul = $("overlay-labels");
  ul.textContent = "";
  ctx.lineWidth = 2;
  for (const s of meta.segments) {
    ctx.setLineDash([6, 4]);
    ctx.strokeStyle = "#bbbbbb";
    if (s.outline && s.outline.length > 2) path(s.outline); else { ctx.beginPath(); ctx.rect(...s.box); }
    ctx.stroke();
    ctx.setLineDash([]);
    label(s.box[0], s.box[1] - 2, "segment (not believed)", "#dddddd");
  }
  for (const o of meta.objects) {
    const color = colorOf(o.id);
    const text = `${o.id} ${o.type || "?"} ${o.color || "?"} ${o.confidence.toFixed(2)}`;
    const li = document.createElement("li");
    li.dataset.id = o.id;
    li.textContent = text + (o.seen ? "" : " (not segmented in this frame)");
    ul.appendChild(li);
    if (!o.box) continue;
    ctx.strokeStyle = color;
    ctx.setLineDash(o.seen ? [] : [2, 3]);
    if (o.seen && o.outline && o.outline.length > 2) path(o.outline); else { ctx.beginPath(); ctx.rect(...o.box); }
    ctx.stroke();
    ctx.setLineDash([]);
    label(o.box[0], o.box[1] - 2, text, color);
  }
  if (meta.segments.length) {
    const li = document.createElement("li");
    li.textContent = `${meta.segments.length} segment(s) not (yet) believed`;
    ul.appendChild(li);
  }
}

// ---- query box
function runQuery(goal) {
  const out = $("answers");
  const head = "?- " + goal.replace(/\.\s*$/, "") + ".\n";
  const ok = send({ op: "query", goal }, (msg) => {
    let text;
    if (msg.type === "error") {
      text = "ERROR: " + msg.error;
    } else {
      const r = parseReply(msg.reply);
      if (!r.ok) text = "ERROR: " + r.error;
      else if (r.solutions.length === 0) text = "false.";
      else text = r.solutions.map((b) => {
        const parts = Object.entries(b).filter(([k]) => !k.startsWith("_")).map(([k, v]) => k + " = " + termText(v));
        return parts.length ? parts.join(",\n") : "true";
      }).join(" ;\n") + ".";
    }
    out.textContent = head + text + "\n\n" + out.textContent;
  });
  if (!ok) out.textContent = head + "ERROR: not connected\n\n" + out.textContent;
}

// ---- connection
function setConn(text, cls) { $("conn").textContent = text; $("conn").className = cls; document.body.dataset.conn = cls; }

function connect() {
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  ws = new WebSocket(`${proto}//${location.host}/ws`);
  ws.binaryType = "arraybuffer";
  ws.onopen = () => setConn("connected", "conn-ok");
  ws.onmessage = (ev) => {
    if (typeof ev.data !== "string") return onFrame(ev.data);
    const msg = JSON.parse(ev.data);
    if (msg.type === "hello") {
      state.frames = msg.frames;
      $("source").textContent = msg.source;
      $("no-frame").hidden = msg.frames;
      return;
    }
    if (msg.type === "update") return onUpdate(msg);
    const cb = msg.id !== undefined && msg.id !== null ? pending.get(msg.id) : undefined;
    if (cb) { pending.delete(msg.id); cb(msg); return; }
    if (msg.type === "error") console.warn("scenekbd:", msg.error);
  };
  ws.onclose = () => {
    setConn("disconnected, retrying", "conn-bad");
    pending.clear();
    // A session that expired (or a restarted daemon) needs the login again.
    fetch("/", { credentials: "same-origin" }).then((r) => r.text()).then((t) => {
      if (t.includes('id="login"')) location.reload(); else setTimeout(connect, 1000);
    }).catch(() => setTimeout(connect, 2000));
  };
}

$("slider").addEventListener("input", (e) => showStep(Number(e.target.value)));
$("live-button").addEventListener("click", goLive);
$("query-form").addEventListener("submit", (e) => { e.preventDefault(); runQuery($("goal").value); });
connect();
