// robolethe viewer: the page. Plain JS, no libraries, nothing from the network but this app.
"use strict";

const COLOURS = {
  kept: "#4a6fa5", none: "#4a6fa5", frequency: "#e6a23c", similarity: "#d9534f",
  sightings: "#27ae60", out_of_order: "#8e44ad", decay: "#16a085", latent: "#2f80ed", budget: "#a0522d", tier: "#bb6bd9",
  encoded: "#f2c94c", latent_only: "#f2994a", lossy: "#bb6bd9", bytes: "#2e7d32",
  sleep: "#16a085", cursor: "#c0392b", answer: "#2e7d32", reference: "#1d2430",
};
const FALLBACK = ["#7f8c8d", "#95a5a6", "#34495e", "#c0392b"];
let ROW_H = 64;           // one entity's row (kept band on top, forgotten band below)
const TOP_H = 34;         // sleep runs and bytes held
const AXIS_H = 22;

const state = {
  summary: null, view: null, bins: null, cursor: null, selected: null,
  answer: null, map: null, visionEntity: null, drag: null, fetchSeq: 0,
};

// --- helpers ------------------------------------------------------------------------------

function api(path, params) {
  const q = new URLSearchParams();
  for (const [k, v] of Object.entries(params || {})) q.set(k, String(v));
  return fetch("api/" + path + (params ? "?" + q : "")).then(async (r) => {
    const body = await r.json().catch(() => ({ error: r.statusText }));
    if (!r.ok) throw new Error(body.error || r.statusText);
    return body;
  });
}
function imageUrl(entity, t, opts) {
  const q = new URLSearchParams({ entity, t: String(t), size: "full", source: "stored", ...opts });
  return "api/image?" + q;
}
const el = (id) => document.getElementById(id);
function h(tag, attrs, ...kids) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (k === "class") e.className = v; else if (k.startsWith("on")) e.addEventListener(k.slice(2), v);
    else if (v !== null && v !== undefined) e.setAttribute(k, v);
  }
  for (const k of kids) if (k !== null && k !== undefined) e.append(k);
  return e;
}
// --- time ---------------------------------------------------------------------------------
// Every time is integer nanoseconds, carried as the server's decimal text or as a BigInt and
// sent back as it came: a Number (float64) holds epoch nanoseconds (≈ 1.7e18) only to 256 ns.
// Only drawing uses Numbers, as offsets from the memory's first time (exact for 104 days),
// and an offset turned back into a time (a click) is only ever a question, never an identity.
const NS = 1000000000n;
let ORIGIN = 0n;     // summary.start_ns
let WALL = false;    // summary.clock === "wall": epoch times, shown as UTC dates and times
function big(t) {
  if (typeof t === "bigint") return t;
  if (typeof t === "number") return BigInt(Math.round(t));
  return BigInt(String(t));
}
const off = (t) => Number(big(t) - ORIGIN);                  // ns after the origin, to draw
function timeAt(offset) {                                    // an offset as a time (text)
  const t = ORIGIN + BigInt(Math.round(offset));
  return (t < 0n ? 0n : t).toString();
}
function decimal(ns, digits) {                               // BigInt ns as seconds, rounded
  const neg = ns < 0n;
  let a = neg ? -ns : ns;
  if (digits < 9) a += 5n * 10n ** BigInt(8 - digits);
  const frac = (a % NS).toString().padStart(9, "0").slice(0, digits);
  return (neg ? "-" : "") + (a / NS).toString() + (digits ? "." + frac : "");
}
function utc(t) { return new Date(Number(big(t) / NS) * 1000).toISOString(); }  // whole seconds
// A time as the page shows it: the UTC time of day (ms) for wall-clock memories, else seconds.
function secs(t) {
  if (!WALL) return decimal(big(t), 3) + " s";
  const ms = ((big(t) % NS) / 1000000n).toString().padStart(3, "0");
  return utc(t).slice(11, 19) + "." + ms;
}
// ...to the nanosecond, with the date (wall clock) and the time since the memory's start.
function fullTime(t) {
  if (!WALL) return decimal(big(t), 9).replace(/0{1,6}$/, "") + " s";
  const frac = (big(t) % NS).toString().padStart(9, "0");
  return utc(t).slice(0, 10) + " " + utc(t).slice(11, 19) + "." + frac + " UTC (+" +
    decimal(big(t) - ORIGIN, 3) + " s)";
}
function span(a, b) { return decimal(big(b) - big(a), 3) + " s"; }   // b − a, seconds
// What the "as of" box accepts: seconds on the memory's clock (wall-clock memories: seconds
// after its start), +seconds after its start, or an ISO 8601 date and time (UTC without an
// offset), as an exact time (BigInt).
function parseTime(text) {
  const s = String(text).trim().replace(/\s*s$/, "");
  const dec = (d) => {
    const m = /^(\d+)(?:\.(\d*))?$/.exec(d);
    if (!m) return null;
    return BigInt(m[1]) * NS + BigInt((m[2] || "").slice(0, 9).padEnd(9, "0"));
  };
  const relative = s.startsWith("+");
  const v = dec(relative ? s.slice(1) : s);
  if (v !== null) return relative || WALL ? ORIGIN + v : v;
  const m = /^(\d{4}-\d\d-\d\d)[T ](\d\d:\d\d(?::\d\d)?)(?:\.(\d+))?(Z|[+-]\d\d:?\d\d)?$/.exec(s);
  if (m) {
    const ms = Date.parse(m[1] + "T" + m[2] + (m[4] || "Z"));
    if (Number.isFinite(ms) && ms >= 0) {
      return BigInt(ms) * 1000000n + BigInt((m[3] || "").slice(0, 9).padEnd(9, "0"));
    }
  }
  throw new Error(WALL ? "as of t: give seconds after the start (12.5) or a UTC time "
    + "(2025-12-06T05:46:40.5Z)" : "as of t: give seconds, e.g. 12.5");
}
function asOfText(t) {
  if (!WALL) return decimal(big(t), 3);
  return utc(t).slice(0, 19) + "." + (big(t) % NS).toString().padStart(9, "0").slice(0, 3) + "Z";
}
function bytes(n) {
  const u = ["B", "KB", "MB", "GB"]; let i = 0;
  while (Math.abs(n) >= 1024 && i < u.length - 1) { n /= 1024; i++; }
  return (i ? n.toFixed(1) : n.toFixed(0)) + " " + u[i];
}
function colour(mech) {
  if (COLOURS[mech]) return COLOURS[mech];
  const i = state.summary.mechanisms.indexOf(mech);
  return FALLBACK[Math.max(0, i) % FALLBACK.length];
}
function showError(err) {
  const box = el("error");
  box.textContent = String(err.message || err);
  box.hidden = false;
  clearTimeout(showError.timer);
  showError.timer = setTimeout(() => { box.hidden = true; }, 6000);
}
function fmt(x) { return x === null || x === undefined ? "none" : Number(x).toPrecision(4); }

// --- layout -------------------------------------------------------------------------------

function canvasGeom() {
  const c = el("tl");
  const w = c.clientWidth;
  const n = state.summary.entities.length;
  const hgt = TOP_H + n * ROW_H + AXIS_H;
  return { c, w, hgt, n };
}
// state.view: the window shown, as offsets (ns, Numbers) from ORIGIN
function xAt(offset) {
  const { w } = canvasGeom();
  const [a, b] = state.view;
  return ((offset - a) / (b - a)) * w;
}
const xOf = (t) => xAt(off(t));
function offsetAt(x) {
  const { w } = canvasGeom();
  const [a, b] = state.view;
  return a + (x / w) * (b - a);
}
const tOf = (x) => timeAt(offsetAt(x));   // the time under pixel x (text)

function layoutRows() {
  const labels = el("labels");
  labels.innerHTML = "";
  const top = h("div", { class: "row-label", style: `top:0;height:${TOP_H}px` },
    h("span", { class: "counts", title: "solid: the bytes it held at each time (what a later sleep deleted at the entity's mean size); dashed: what it holds now, by the snapshots' time" }, "sleep runs · bytes held then (solid) and now (dashed)"));
  labels.append(top);
  state.summary.entities.forEach((e, i) => {
    const forgotten = Object.entries(e.forgotten_by).map(([m, c]) => `${m} ${c}`).join(", ");
    const row = h("div", {
      class: "row-label entity-row", "data-entity": e.id,
      style: `top:${TOP_H + i * ROW_H}px;height:${ROW_H}px`,
    },
    h("div", { class: "name" }, e.id),
    h("div", { class: "counts" }, "kept ", h("b", { class: "kept-count" }, String(e.stored)),
      " · forgotten ", h("b", { class: "forgotten-count" }, String(e.forgotten)),
      e.forgotten_unlogged ? ` (+${e.forgotten_unlogged} unlogged)` : ""),
    h("div", { class: "counts by-mechanism" }, forgotten || "nothing forgotten"),
    budgetLine(e));
    labels.append(row);
  });
  const { c, hgt } = canvasGeom();
  c.style.height = hgt + "px";
  labels.style.height = hgt + "px";
}

function budgetLine(e) {
  const b = state.summary.budget && state.summary.budget.entities[e.id];
  if (!b) return null;
  const kept = b.kept_bytes_per_hour !== null ? `; kept ${bytes(b.kept_bytes_per_hour)}/h` : "";
  return h("div", { class: "counts budget", title: b.describe }, "budget: " + b.describe + kept);
}

function legend() {
  const box = el("legend");
  box.innerHTML = "";
  const item = (name, col) => h("span", {}, h("span", { class: "swatch", style: `background:${col}` }), name);
  box.append(item("kept", COLOURS.kept));
  for (const m of state.summary.mechanisms) {
    if (m === "none") continue;
    if (state.summary.entities.some((e) => e.forgotten_by[m])) box.append(item("forgotten: " + m, colour(m)));
  }
  if (state.summary.entities.some((e) => e.encoded)) box.append(item("encoded (latent)", COLOURS.encoded));
  if (state.summary.entities.some((e) => e.latent_only)) box.append(item("latent only", COLOURS.latent_only));
  if (state.summary.entities.some((e) => e.lossy)) box.append(item("lossy tier", COLOURS.lossy));
  box.append(item("bytes held", COLOURS.bytes), item("sleep run", COLOURS.sleep), item("cursor", COLOURS.cursor));
}

// --- the timeline -------------------------------------------------------------------------

function fetchBins() {
  const seq = ++state.fetchSeq;
  const { w } = canvasGeom();
  const bins = Math.max(50, Math.min(4000, Math.floor(w / 2)));
  const [a, b] = state.view;
  return api("timeline", { start: timeAt(Math.floor(a)), end: timeAt(Math.ceil(b)), bins })
    .then((data) => { if (seq === state.fetchSeq) { state.bins = data; draw(); } })
    .catch(showError);
}
let fetchTimer = null;
function refetchSoon() {
  draw();
  clearTimeout(fetchTimer);
  fetchTimer = setTimeout(fetchBins, 80);
}

function draw() {
  const { c, w, hgt } = canvasGeom();
  const dpr = window.devicePixelRatio || 1;
  if (c.width !== Math.round(w * dpr) || c.height !== Math.round(hgt * dpr)) {
    c.width = Math.round(w * dpr); c.height = Math.round(hgt * dpr);
  }
  const g = c.getContext("2d");
  g.setTransform(dpr, 0, 0, dpr, 0, 0);
  g.clearRect(0, 0, w, hgt);
  g.fillStyle = "#fff"; g.fillRect(0, 0, w, hgt);
  const data = state.bins;
  if (data && data.start_ns !== undefined) {
    const a = off(data.start_ns), b = off(data.end_ns), n = data.bins;
    const bx = (i) => xAt(a + ((b - a) * i) / n);
    // bytes held (all entities), scaled to the band
    const held = data.bytes_held, then = data.bytes_held_then || held;
    const budget = state.summary.budget && state.summary.budget.target_bytes;
    const maxHeld = Math.max(1, ...held, ...then, budget || 0);
    if (budget) {
      const yb = TOP_H - 4 - (budget / maxHeld) * (TOP_H - 10);
      g.strokeStyle = COLOURS.accent || "#c0392b"; g.setLineDash([5, 3]); g.lineWidth = 1;
      g.beginPath(); g.moveTo(0, yb); g.lineTo(w, yb); g.stroke(); g.setLineDash([]);
      g.fillStyle = "#c0392b"; g.font = "10px sans-serif";
      const label = "budget " + (state.summary.budget.estimated ? "≈ " : "") + bytes(budget);
      g.fillText(label, w - g.measureText(label).width - 4, Math.max(10, yb - 2));
    }
    const line = (vals, dash, width, alpha) => {
      g.strokeStyle = COLOURS.bytes; g.globalAlpha = alpha; g.setLineDash(dash); g.lineWidth = width;
      g.beginPath();
      vals.forEach((v, i) => {
        const x = bx(i + 1), y = TOP_H - 4 - (v / maxHeld) * (TOP_H - 10);
        if (i === 0) g.moveTo(bx(0), y); g.lineTo(x, y);
      });
      g.stroke(); g.setLineDash([]); g.globalAlpha = 1;
    };
    line(held, [3, 3], 1, 0.6);     // what it holds now, by snapshot time
    line(then, [], 1.5, 1);         // what it held at each time (deleted ones at mean size)
    g.fillStyle = COLOURS.bytes; g.font = "10px sans-serif";
    g.fillText(bytes(maxHeld) + " scale", 4, 10);
    // sleep runs: when they ran (memory time) and what they judged
    for (const r of state.summary.sleep_runs) {
      const x0 = xOf(r.judged_from_ns), x1 = xOf(r.judged_to_ns);
      g.fillStyle = "rgba(22,160,133,0.35)"; g.fillRect(x0, TOP_H - 5, Math.max(1, x1 - x0), 3);
      if (r.after_ns !== null) {
        const x = xOf(r.after_ns);
        g.fillStyle = COLOURS.sleep;
        g.beginPath(); g.moveTo(x, 2); g.lineTo(x - 5, 12); g.lineTo(x + 5, 12); g.fill();
        const label = "sleep " + r.number, lw = g.measureText(label).width;
        g.fillText(label, x + 6 + lw > w ? x - 6 - lw : x + 6, 12);
      }
    }
    state.summary.entities.forEach((e, row) => {
      const y0 = TOP_H + row * ROW_H;
      const mid = y0 + ROW_H / 2;
      g.strokeStyle = "#dde1e6"; g.beginPath(); g.moveTo(0, y0 + 0.5); g.lineTo(w, y0 + 0.5); g.stroke();
      g.strokeStyle = "#eef0f3"; g.beginPath(); g.moveTo(0, mid + 0.5); g.lineTo(w, mid + 0.5); g.stroke();
      const d = data.entities[e.id];
      if (!d) return;
      const band = ROW_H / 2 - 6;
      const maxKept = Math.max(1, ...d.stored);
      let maxGone = 1;
      const mechs = Object.keys(d.forgotten);
      for (let i = 0; i < n; i++) {
        let s = 0; for (const m of mechs) s += d.forgotten[m][i];
        if (s > maxGone) maxGone = s;
      }
      for (let i = 0; i < n; i++) {
        const x = bx(i), bw = Math.max(1, bx(i + 1) - x);
        if (d.stored[i]) {
          const hh = Math.max(2, Math.sqrt(d.stored[i] / maxKept) * band);
          g.fillStyle = COLOURS.kept; g.fillRect(x, mid - 2 - hh, bw, hh);
          if (d.latent_only[i]) {
            g.fillStyle = COLOURS.latent_only;
            g.fillRect(x, mid - 2 - hh, bw, Math.max(1, hh * d.latent_only[i] / d.stored[i]));
          } else if (d.lossy && d.lossy[i]) {
            g.fillStyle = COLOURS.lossy;
            g.fillRect(x, mid - 2 - hh, bw, Math.max(1, hh * d.lossy[i] / d.stored[i]));
          }
        }
        if (d.encoded[i]) { g.fillStyle = COLOURS.encoded; g.fillRect(x, y0 + 2, bw, 2); }
        let y = mid + 2;
        let total = 0; for (const m of mechs) total += d.forgotten[m][i];
        if (!total) continue;
        const hh = Math.max(2, Math.sqrt(total / maxGone) * band);
        for (const m of mechs) {
          const c = d.forgotten[m][i];
          if (!c) continue;
          const part = (hh * c) / total;
          g.fillStyle = colour(m); g.fillRect(x, y, bw, Math.max(1, part)); y += part;
        }
      }
    });
  }
  // time axis
  const [a, b] = state.view;
  const yAxis = hgt - AXIS_H;
  g.strokeStyle = "#9aa3ad"; g.beginPath(); g.moveTo(0, yAxis + 0.5); g.lineTo(w, yAxis + 0.5); g.stroke();
  const seconds = (b - a) / 1e9;
  const steps = [1e-3, 2e-3, 5e-3, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1, 2, 5, 10, 20, 30, 60, 120, 300, 600, 1800, 3600, 7200, 21600, 43200, 86400, 172800, 604800];
  const room = WALL ? 120 : 90;  // pixels a label needs
  const step = steps.find((x) => seconds / x <= Math.max(2, w / room)) || 604800;
  const stepNs = BigInt(Math.round(step * 1e9));
  g.fillStyle = "#4b5563"; g.font = "11px sans-serif";
  // ticks at whole multiples of the step on the memory's clock (wall: UTC seconds, minutes...)
  const lo = ORIGIN + BigInt(Math.ceil(a)), hi = ORIGIN + BigInt(Math.floor(b));
  let t = lo < 0n ? (lo / stepNs) * stepNs : ((lo + stepNs - 1n) / stepNs) * stepNs;
  for (; t <= hi; t += stepNs) {
    if (WALL && t < 0n) continue;
    const x = xOf(t);
    g.fillRect(x, yAxis, 1, 5);
    g.fillText(axisLabel(t, step), x + 2, yAxis + 15);
  }
  // answer markers
  if (state.answer) {
    const marks = [["answer", state.answer.time_ns, COLOURS.answer, "last seen " + state.answer.object, 4]];
    if (state.answer.reference) marks.push(["reference", state.answer.reference.time_ns, COLOURS.reference, "without forgetting", 16]);
    g.font = "11px sans-serif";
    for (const [, t, col, label, dy] of marks) {
      if (t === null || t === undefined) continue;
      const x = xOf(t);
      if (x < 0 || x > canvasGeom().w) continue;
      g.strokeStyle = col; g.setLineDash([4, 3]); g.lineWidth = 1.5;
      g.beginPath(); g.moveTo(x, 0); g.lineTo(x, yAxis); g.stroke(); g.setLineDash([]);
      const wText = g.measureText(label).width;
      const tx = x + 3 + wText > canvasGeom().w ? x - 3 - wText : x + 3;
      g.fillStyle = "rgba(255,255,255,0.85)"; g.fillRect(tx - 1, yAxis - dy - 10, wText + 2, 12);
      g.fillStyle = col; g.fillText(label, tx, yAxis - dy);
    }
  }
  if (state.cursor !== null) {
    const x = xOf(state.cursor);
    g.strokeStyle = COLOURS.cursor; g.lineWidth = 1.5;
    g.beginPath(); g.moveTo(x, 0); g.lineTo(x, yAxis); g.stroke();
  }
  if (state.selected) {
    const row = state.summary.entities.findIndex((e) => e.id === state.selected.entity);
    if (row >= 0) {
      const x = xOf(state.selected.t), y = TOP_H + row * ROW_H + (state.selected.kind === "forgotten" ? ROW_H * 0.75 : ROW_H * 0.25);
      g.strokeStyle = "#111"; g.lineWidth = 2; g.beginPath(); g.arc(x, y, 6, 0, 2 * Math.PI); g.stroke();
    }
  }
  const [va, vb] = state.view;
  const [ta, tb] = [timeAt(va), timeAt(vb)];
  el("window").textContent = WALL ? `showing ${utc(ta).slice(0, 10)} ${secs(ta)} – ` +
    `${utc(tb).slice(0, 10) === utc(ta).slice(0, 10) ? "" : utc(tb).slice(0, 10) + " "}${secs(tb)} UTC`
    : `showing ${secs(ta)} – ${secs(tb)}`;
}

// A tick's label: UTC time of day (the date where a tick is a whole day) on a wall clock, seconds
// on a recording's own clock.
function axisLabel(t, step) {
  if (!WALL) return step < 1 ? decimal(t, 3) + " s" : decimal(t, 0) + " s";
  const iso = utc(t);
  if (step >= 86400) return iso.slice(0, 10);
  if (step >= 60) return iso.slice(11, 16);
  if (step >= 1) return iso.slice(11, 19);
  return iso.slice(14, 19) + "." + ((t % NS) / 1000000n).toString().padStart(3, "0");
}

// --- interaction --------------------------------------------------------------------------

// a window (offsets) kept within the memory's span and at least 1 ms wide
function clampView(a, b) {
  const [lo, hi] = [off(state.summary.start_ns), off(state.summary.end_ns)];
  const pad = (hi - lo) * 0.02;
  const minSpan = 1e6;  // 1 ms
  let span = Math.max(minSpan, Math.min(b - a, hi - lo + 2 * pad));
  a = Math.max(lo - pad, Math.min(a, hi + pad - span));
  return [a, a + span];
}

function setupTimeline() {
  const c = el("tl");
  c.addEventListener("wheel", (ev) => {
    ev.preventDefault();
    const rect = c.getBoundingClientRect();
    const t = offsetAt(ev.clientX - rect.left);
    const k = Math.exp(ev.deltaY * 0.0015);
    const [a, b] = state.view;
    state.view = clampView(t - (t - a) * k, t + (b - t) * k);
    refetchSoon();
  }, { passive: false });
  c.addEventListener("mousedown", (ev) => {
    state.drag = { x: ev.clientX, view: state.view.slice(), moved: false };
  });
  window.addEventListener("mousemove", (ev) => {
    if (!state.drag) return;
    const dx = ev.clientX - state.drag.x;
    if (Math.abs(dx) > 3) state.drag.moved = true;
    if (!state.drag.moved) return;
    const { w } = canvasGeom();
    const [a, b] = state.drag.view;
    const dt = (dx / w) * (b - a);
    state.view = clampView(a - dt, b - dt);
    refetchSoon();
  });
  window.addEventListener("mouseup", (ev) => {
    if (!state.drag) return;
    const moved = state.drag.moved;
    state.drag = null;
    if (!moved && ev.target === c) clickAt(ev);
  });
  c.addEventListener("dblclick", () => resetZoom());
  // keys: ← → previous / next kept snapshot of the selected entity, + − zoom around the cursor
  document.addEventListener("keydown", (ev) => {
    if (ev.target instanceof HTMLInputElement || ev.target instanceof HTMLSelectElement) return;
    const sel = state.lastShown;
    if ((ev.key === "ArrowLeft" || ev.key === "ArrowRight") && sel) {
      const t = ev.key === "ArrowLeft" ? sel.previous : sel.next;
      if (t !== null && t !== undefined) { ev.preventDefault(); setCursor(t); select(sel.entity, t, "kept"); }
    } else if (ev.key === "+" || ev.key === "-") {
      const [a, b] = state.view;
      const t = state.cursor !== null ? off(state.cursor) : (a + b) / 2;
      const k = ev.key === "+" ? 0.5 : 2;
      state.view = clampView(t - (t - a) * k, t + (b - t) * k);
      refetchSoon();
    }
  });
  window.addEventListener("resize", () => { draw(); refetchSoon(); });
}

function resetZoom() {
  state.view = clampView(off(state.summary.start_ns), off(state.summary.end_ns));
  refetchSoon();
}

// show halfSpanNs either side of time t (text or BigInt), the cursor at t
function zoomTo(t, halfSpanNs) {
  state.view = clampView(off(t) - halfSpanNs, off(t) + halfSpanNs);
  setCursor(t);
  refetchSoon();
}

function clickAt(ev) {
  const rect = el("tl").getBoundingClientRect();
  const x = ev.clientX - rect.left, y = ev.clientY - rect.top;
  const t = tOf(x);
  setCursor(t);
  const row = Math.floor((y - TOP_H) / ROW_H);
  if (y < TOP_H || row >= state.summary.entities.length) return;
  const entity = state.summary.entities[row].id;
  const kind = (y - TOP_H - row * ROW_H) < ROW_H / 2 ? "kept" : "forgotten";
  api("pick", { entity, t, kind }).then((p) => select(entity, p.t, kind)).catch(showError);
}

function setCursor(t) {
  const at = big(t);
  state.cursor = (at < 0n ? 0n : at).toString();
  el("asof").value = asOfText(state.cursor);
  draw();
  loadStrip();
  drawMap();
}

// --- the strip ----------------------------------------------------------------------------

let stripSeq = 0;
function loadStrip() {
  const entity = state.visionEntity;
  if (!entity || state.cursor === null) return;
  const seq = ++stripSeq;
  api("frames", { entity, t: state.cursor, n: 12 }).then((data) => {
    if (seq !== stripSeq) return;
    const strip = el("strip");
    strip.innerHTML = "";
    const current = data.frames.filter((f) => big(f.t) <= big(state.cursor)).pop();
    for (const f of data.frames) {
      const fig = h("figure", {
        class: current && f.t === current.t ? "current" : "", "data-t": f.t,
        title: f.latent_only ? "recalled from its latent (the raw image was dropped)" : "kept frame",
        onclick: () => { select(entity, f.t, "kept"); },
      },
      h("img", { loading: "lazy", alt: "frame at " + secs(f.t),
        src: imageUrl(entity, f.t, { size: "thumb" }) }),
      h("figcaption", {}, secs(f.t) + (f.latent_only ? " (latent)" : "")));
      strip.append(fig);
    }
    if (!data.frames.length) strip.append(h("p", { class: "muted" }, "no kept frames"));
  }).catch(showError);
}

// --- the detail panel ---------------------------------------------------------------------

function select(entity, t, kind) {
  state.selected = { entity, t, kind };
  draw();
  return api("snapshot", { entity, t }).then(showSnapshot).catch(showError);
}

function sparkline(values) {
  const c = h("canvas", { class: "spark", width: "400", height: "60" });
  const g = c.getContext("2d");
  const vs = values.filter((v) => v !== null);
  const lo = Math.min(...vs), hi = Math.max(...vs);
  g.strokeStyle = COLOURS.kept; g.beginPath();
  values.forEach((v, i) => {
    if (v === null) return;
    const x = (i / Math.max(1, values.length - 1)) * 398 + 1;
    const y = 58 - ((v - lo) / (hi - lo || 1)) * 56;
    if (i === 0) g.moveTo(x, y); else g.lineTo(x, y);
  });
  g.stroke();
  return c;
}

function fieldView(s, name, f) {
  const box = h("div", { class: "field" },
    h("span", { class: "fname" }, name + " "),
    h("span", { class: "meta" }, `${f.kind}${f.dtype ? " " + f.dtype : ""}${f.shape && f.shape.length ? " [" + f.shape.join("×") + "]" : ""} `),
    h("span", { class: "fidelity " + f.fidelity }, f.fidelity));
  if (f.image) {
    const small = f.shape && f.shape.length >= 2 && f.shape[1] < 200;
    const tiny = f.shape && f.shape.length >= 2 && Math.max(f.shape[0], f.shape[1]) <= 128;
    const img = h("img", { class: "full" + (small ? " pixelated" : "") + (tiny ? " small" : ""), alt: name, src: imageUrl(s.entity, s.t, { field: name }) });
    box.append(h("div", {}, img));
    if (f.fidelity === "latent") box.append(h("div", { class: "muted" }, "reconstructed: only its latent vector is kept; the decoder made this image"));
    if (s.has_latent && f.fidelity !== "latent") {
      const b = h("button", { type: "button", onclick: () => {
        box.append(h("div", { class: "muted" }, "recalled from its latent vector:"),
          h("img", { class: "full recalled", alt: name + " from latent",
            src: imageUrl(s.entity, s.t, { field: name, source: "latent" }) }));
        b.remove();
      } }, "recall from latent");
      box.append(b);
    }
  } else if (f.values) {
    const tbl = h("table", {});
    const row = h("tr", {});
    f.values.forEach((v, i) => { row.append(h("td", { title: "[" + i + "]" }, v === null ? "NaN" : Number(v).toPrecision(6))); });
    tbl.append(row);
    box.append(h("div", { style: "overflow-x:auto" }, tbl));
  } else if (f.plot) {
    box.append(sparkline(f.plot), h("div", { class: "muted" },
      `every ${f.plot_step}th value; min ${fmt(f.stats && f.stats.min)}, max ${fmt(f.stats && f.stats.max)}, mean ${fmt(f.stats && f.stats.mean)}`));
  } else if ("value" in f) {
    box.append(h("div", { class: "value" }, String(f.value)));
  }
  return box;
}

// --- the other streams: a scan, a cloud, a calibration... (viewer/streams.py) ---------------

const VIEW_TITLES = { scan: "Laser scan (top-down)", cloud: "Point cloud (top-down)",
  camera_info: "Camera calibration", detections: "Detections", diagnostics: "Diagnostics" };

function num(v, digits) {
  if (v === null || v === undefined) return "–";
  return typeof v === "number" ? String(+v.toFixed(digits === undefined ? 4 : digits)) : String(v);
}
function table(header, rows, cls) {
  const t = h("table", { class: "view-table " + (cls || "") });
  if (header) t.append(h("tr", {}, ...header.map((c) => h("th", {}, c))));
  for (const r of rows) t.append(h("tr", {}, ...r.map((c) => c instanceof Node ? h("td", {}, c) : h("td", {}, num(c)))));
  return t;
}
function niceStep(x) {
  const p = 10 ** Math.floor(Math.log10(x));
  return [1, 2, 5, 10].map((k) => k * p).find((s) => x / s <= 5);
}
// a top-down plot, x forward (up) and y left (left), as ROS frames are drawn; rings every
// so many metres around the sensor
function topDown(xs, ys, colourOf, reach) {
  const S = 400, c = h("canvas", { class: "topdown", width: String(S), height: String(S) });
  const g = c.getContext("2d");
  const half = S / 2 - 8, sc = half / reach;
  const px = (y) => S / 2 - y * sc, py = (x) => S / 2 - x * sc;
  g.fillStyle = "#fff"; g.fillRect(0, 0, S, S);
  const ring = niceStep(reach);
  g.strokeStyle = "#e3e6ea"; g.fillStyle = "#9aa3ad"; g.font = "10px sans-serif";
  for (let r = ring; r <= reach * 1.42; r += ring) {
    g.beginPath(); g.arc(S / 2, S / 2, r * sc, 0, 2 * Math.PI); g.stroke();
    g.fillText(num(r, 2) + " m", S / 2 + 2, S / 2 - r * sc - 2);
  }
  g.beginPath(); g.moveTo(S / 2, 0); g.lineTo(S / 2, S); g.moveTo(0, S / 2); g.lineTo(S, S / 2); g.stroke();
  for (let i = 0; i < xs.length; i++) {
    if (xs[i] === null || ys[i] === null) continue;
    g.fillStyle = colourOf(i);
    g.fillRect(px(ys[i]) - 1.5, py(xs[i]) - 1.5, 3, 3);
  }
  g.fillStyle = COLOURS.cursor;  // the sensor, facing +x
  g.beginPath(); g.moveTo(S / 2, S / 2 - 8); g.lineTo(S / 2 - 5, S / 2 + 5); g.lineTo(S / 2 + 5, S / 2 + 5); g.fill();
  g.fillStyle = "#4b5563"; g.fillText("x ↑  y ←", 6, S - 6);
  return c;
}
function reachOf(xs, ys, fallback) {
  let m = 0;
  for (let i = 0; i < xs.length; i++) if (xs[i] !== null && ys[i] !== null) m = Math.max(m, Math.abs(xs[i]), Math.abs(ys[i]));
  return m > 0 ? m * 1.05 : (fallback || 1);
}

function streamView(v) {
  const box = h("div", { class: "view", "data-kind": v.kind });
  if (v.kind === "scan") {
    const col = v.intensity ? (i) => `hsl(${220 - 220 * v.intensity[i]}, 75%, 45%)` : () => COLOURS.kept;
    box.append(topDown(v.x, v.y, col, reachOf(v.x, v.y, v.range_max)),
      h("div", { class: "muted" }, `${v.valid} of ${v.beams} beams valid (finite, within ${num(v.range_min, 2)}–${num(v.range_max, 2)} m)` +
        `, nearest ${num(v.nearest, 3)} m; angles ${num(v.angle_min * 180 / Math.PI, 1)}° to ${num(v.angle_max * 180 / Math.PI, 1)}°` +
        (v.intensity ? "; colour: intensity, blue → red" : "") + (v.x.length < v.valid ? `; ${v.x.length} drawn` : "")));
  } else if (v.kind === "cloud") {
    const [z0, z1] = v.z_range || [0, 1];
    const col = (i) => `hsl(${220 - 220 * ((v.z[i] - z0) / ((z1 - z0) || 1))}, 75%, 45%)`;
    box.append(topDown(v.x, v.y, col, Math.max(v.extent || 0, reachOf(v.x, v.y, 1))),
      h("div", { class: "muted" }, `${v.points} points` + (v.shown < v.points ? ` (${v.shown} drawn)` : "") +
        (v.z_range ? `; colour: height ${num(z0, 2)} m (blue) to ${num(z1, 2)} m (red)` : "") +
        (v.extent ? `; square of half-side ${num(v.extent, 2)} m (the occupancy summary's)` : "")));
  } else if (v.kind === "camera_info") {
    box.append(
      table(null, [["image", `${v.width} × ${v.height} px`], ["fx, fy", `${num(v.fx, 3)}, ${num(v.fy, 3)} px`],
        ["cx, cy", `${num(v.cx, 3)}, ${num(v.cy, 3)} px`],
        ["field of view", `${num(v.fov_deg[0], 2)}° × ${num(v.fov_deg[1], 2)}°`],
        ["distortion", `${v.distortion_model}: ${v.d.map((x) => num(x, 6)).join(", ") || "none"}`],
        ["binning, ROI", `${v.binning.join(" × ")}; ${v.roi.join(", ")}`]], "pairs"),
      h("div", { class: "muted" }, "K (intrinsics)"), table(null, v.k, "matrix"),
      h("div", { class: "muted" }, "R (rectification)"), table(null, v.r, "matrix"),
      h("div", { class: "muted" }, "P (projection)"), table(null, v.p, "matrix"));
  } else if (v.kind === "table") {
    box.append(table(null, v.rows.map(([k, vals]) => [k, vals.map((x) => num(x)).join(", ")]), "pairs"));
  } else if (v.kind === "detections") {
    box.append(table(["id", "class", "score", "box: " + v.box],
      v.rows.map((r) => [r.id, r.class === null ? "–" : r.class, r.score,
        r.bbox.map((x) => num(x, 2)).join(", ")])));
    if (!v.rows.length) box.append(h("div", { class: "muted" }, "nothing detected"));
  } else if (v.kind === "diagnostics") {
    box.append(table(["level", "name", "message", "values"], v.rows.map((r) => [
      h("span", { class: "level level-" + r.level }, r.level), r.name + (r.hardware_id ? ` (${r.hardware_id})` : ""),
      r.message, r.values.map(([k, x]) => `${k} = ${x}`).join("; ")])));
  } else if (v.kind === "note") {
    box.append(h("div", { class: "muted" }, v.text));
  }
  return box;
}

function showSnapshot(s) {
  state.lastShown = s;
  const box = el("detail");
  box.innerHTML = "";
  box.append(h("h2", {}, "Snapshot ", h("span", { class: "state " + s.state }, s.state)),
    h("div", { class: "id" }, s.id), h("div", { class: "muted when" }, "t = " + fullTime(s.t)));
  if (s.forgotten) {
    const f = s.forgotten;
    const why = h("div", { class: "why", "data-mechanism": f.mechanism },
      h("div", { class: "reason" }, "Forgotten by " + f.mechanism),
      h("div", {}, f.reason),
      h("div", {}, `score ${fmt(f.score)} · threshold ${fmt(f.threshold)}`),
      h("div", {}, "decided " + f.decided));
    if (f.stand_in !== null) {
      why.append(h("div", {}, "stands in for it: ",
        h("span", { class: "link stand-in", onclick: () => select(s.entity, f.stand_in, "kept") },
          secs(f.stand_in)), ` (${span(f.stand_in, s.t)} older; ${f.stand_in_note})`));
      const ent = state.summary.entities.find((e) => e.id === s.entity);
      if (ent && ent.image_field) why.append(h("img", { class: "full stand-in-image", alt: "stand-in", src: imageUrl(s.entity, f.stand_in, { field: ent.image_field }) }));
    } else {
      why.append(h("div", {}, f.stand_in_note));
    }
    box.append(why);
  } else {
    box.append(h("div", {}, `stored ${bytes(s.stored_bytes || 0)}` + (s.has_latent ? " · has a latent vector" : "")));
  }
  if (s.ledger.length) {
    box.append(h("h2", {}, "Ledger"));
    for (const r of s.ledger) {
      box.append(h("div", { class: "ledger-row" }, h("span", { class: "swatch", style: `background:${colour(r.mechanism)}` }), r.reason));
    }
  }
  if (s.view) box.append(h("h2", {}, VIEW_TITLES[s.view.kind] || s.view.title || "View"), streamView(s.view));
  if (s.fields) {
    box.append(h("h2", {}, "Fields"));
    for (const [name, f] of Object.entries(s.fields)) box.append(fieldView(s, name, f));
  }
  const nav = h("div", {});
  if (s.previous !== null) nav.append(h("button", { type: "button", onclick: () => select(s.entity, s.previous, "kept") }, "◀ previous kept"));
  if (s.next !== null) nav.append(h("button", { type: "button", onclick: () => select(s.entity, s.next, "kept") }, "next kept ▶"));
  box.append(nav);
}

// --- as of t, where did I last see --------------------------------------------------------

function asOf() {
  let t;
  try { t = parseTime(el("asof").value); } catch (e) { showError(e); return; }
  setCursor(t);
  api("asof", { t }).then((data) => {
    const box = el("asof-result");
    box.innerHTML = "";
    box.append(h("b", {}, "As of " + secs(t) + ": newest kept snapshot at or before it"));
    for (const [name, r] of Object.entries(data.entities)) {
      const line = h("div", { class: "asof-row", "data-entity": name }, name + ": ");
      if (r.t === null) line.append("nothing kept yet");
      else line.append(h("span", { class: "link", onclick: () => select(name, r.t, "kept") }, secs(r.t)),
        ` (${r.age_s.toFixed(3)} s old; ${r.stored_up_to_t} kept, ${r.forgotten_up_to_t} forgotten up to t)`);
      box.append(line);
    }
    box.hidden = false;
  }).catch(showError);
}

function whereLastSeen() {
  const object = el("where-object").value;
  const t = state.cursor !== null ? state.cursor : state.summary.end_ns;
  el("where-go").disabled = true;
  api("where", { object, t }).then((a) => {
    state.answer = a;
    if (a.source === "names") { showNamedAnswer(a, t); return; }
    const box = el("answer");
    box.innerHTML = "";
    box.className = "answer" + (a.correct === false || a.time_ns === null ? " wrong" : "");
    const pos = (p) => p ? `(${p[0].toFixed(2)}, ${p[1].toFixed(2)}) m` : "unknown";
    box.append(h("b", {}, `Where did I last see ${object}? (as of ${secs(t)})`));
    if (a.time_ns === null) box.append(h("div", {}, a.complete ? "Not in any kept frame." : `No answer yet: the detector ran on ${a.frames_detected} frames within the time limit; ask again to search further back (detections are remembered).`));
    else box.append(h("div", {}, "Memory: at ", h("span", { class: "link", onclick: () => select(state.visionEntity, a.time_ns, "kept") }, secs(a.time_ns)),
      `, robot at ${pos(a.position)}` + (a.reconstructed ? " (seen in a reconstructed frame)" : "")));
    if (a.reference) box.append(h("div", {}, `Without forgetting (every raw frame): ${a.reference.time_ns === null ? "never seen" : secs(a.reference.time_ns) + ", robot at " + pos(a.reference.position)}`));
    if (a.ground_truth) box.append(h("div", {}, `Ground truth (renderer): last visible ${a.ground_truth.time_ns === null ? "never" : "at " + secs(a.ground_truth.time_ns) + ", robot at " + pos(a.ground_truth.position)}; the object was at ${pos(a.ground_truth.object_position)}`));
    if (a.error_m !== undefined) box.append(h("div", {}, `${a.correct ? "correct" : "wrong"}: ${a.error_m.toFixed(2)} m from the ${a.compared_with === "reference" ? "no-forgetting answer" : "ground truth"} (tolerance 0.5 m)`));
    box.append(h("div", { class: "muted" }, `${a.frames_kept_before} kept frames up to t; ${a.from_cache} answered from the episode's detection cache, ${a.frames_detected} detected now`));
    box.hidden = false;
    draw(); drawMap();
  }).catch(showError).finally(() => { el("where-go").disabled = false; });
}

// the answer from the names the kept frames carry (a real robot's perception)
function showNamedAnswer(a, t) {
  const box = el("answer");
  box.innerHTML = "";
  box.className = "answer" + (a.time_ns === null ? " wrong" : "");
  box.append(h("b", {}, `Where did I last see ${a.object}? (as of ${secs(t)})`));
  if (a.time_ns === null) {
    box.append(h("div", {}, "Not in any kept frame up to then."));
  } else {
    const pos = a.position ? `(${a.position[0].toFixed(2)}, ${a.position[1].toFixed(2)}) m` : "unknown";
    const from = !a.pose ? "" : a.pose.tf ? ` (TF ${a.pose.tf[1]} in ${a.pose.tf[0]})`
      : ` (${a.pose.entity} at ${secs(a.pose.time_ns)})`;
    box.append(h("div", {}, "Last seen at ",
      h("span", { class: "link", onclick: () => select(a.camera, a.time_ns, "kept") }, secs(a.time_ns)),
      ` in ${a.camera}, robot at ${pos}${from}`),
    h("div", { class: "muted" }, "the frame names: " + a.names.join(", ")));
  }
  box.hidden = false;
  draw(); drawMap();
}

// --- the map ------------------------------------------------------------------------------

function drawMap() {
  const m = state.map;
  if (!m) return;
  const c = el("map"), g = c.getContext("2d");
  const W = c.width, H = c.height;
  g.clearRect(0, 0, W, H);
  const pts = (m.poses && m.poses.xy) || [];
  let xs = pts.map((p) => p[0]), ys = pts.map((p) => p[1]);
  if (m.true_path) { xs = xs.concat(m.true_path.map((p) => p[0])); ys = ys.concat(m.true_path.map((p) => p[1])); }
  let [x0, x1, y0, y1] = [Math.min(...xs, 0), Math.max(...xs, 1), Math.min(...ys, 0), Math.max(...ys, 1)];
  if (m.room && m.room.x_m) { [x0, x1] = m.room.x_m; [y0, y1] = m.room.y_m; }
  const s = Math.min((W - 20) / (x1 - x0 || 1), (H - 20) / (y1 - y0 || 1));
  const px = (x) => 10 + (x - x0) * s, py = (y) => H - 10 - (y - y0) * s;
  g.strokeStyle = "#9aa3ad"; g.strokeRect(px(x0), py(y1), (x1 - x0) * s, (y1 - y0) * s);
  if (m.true_path) {
    g.strokeStyle = "rgba(0,0,0,0.15)"; g.beginPath();
    m.true_path.forEach((p, i) => (i ? g.lineTo(px(p[0]), py(p[1])) : g.moveTo(px(p[0]), py(p[1]))));
    g.stroke();
  }
  for (const p of m.places || []) {
    g.fillStyle = "#6b7480"; g.fillRect(px(p.x) - 2, py(p.y) - 2, 4, 4);
    g.font = "10px sans-serif"; g.fillText(p.name, px(p.x) + 4, py(p.y) - 3);
  }
  const times = (m.poses && m.poses.times) || [];
  const [a, b] = [off(state.summary.start_ns), off(state.summary.end_ns)];
  pts.forEach((p, i) => {
    const f = (off(times[i]) - a) / (b - a || 1);
    g.fillStyle = `hsl(${220 - 200 * f}, 70%, 45%)`;
    g.fillRect(px(p[0]) - 1, py(p[1]) - 1, 2, 2);
  });
  if (state.cursor !== null && times.length) {
    const cursor = big(state.cursor);
    let i = -1; for (let k = 0; k < times.length; k++) { if (big(times[k]) <= cursor) i = k; else break; }
    if (i >= 0) {
      g.strokeStyle = COLOURS.cursor; g.lineWidth = 2;
      g.beginPath(); g.arc(px(pts[i][0]), py(pts[i][1]), 6, 0, 2 * Math.PI); g.stroke(); g.lineWidth = 1;
    }
  }
  const a2 = state.answer;
  const mark = (p, col, label) => {
    if (!p) return;
    g.fillStyle = col; g.beginPath(); g.arc(px(p[0]), py(p[1]), 5, 0, 2 * Math.PI); g.fill();
    g.font = "11px sans-serif"; g.fillText(label, px(p[0]) + 7, py(p[1]) + 4);
  };
  if (a2) {
    if (a2.reference) mark(a2.reference.position, COLOURS.reference, "");
    mark(a2.position, COLOURS.answer, "last seen " + a2.object);
    if (a2.ground_truth) mark(a2.ground_truth.object_position, "#e6a23c", a2.object);
  }
  el("map-legend").textContent = `${m.poses ? m.poses.total : 0} kept poses (colour: time, blue → red)` +
    (m.true_path ? "; grey: the whole recorded path" : "") + "; red circle: the robot at the cursor";
}

// --- start --------------------------------------------------------------------------------

function showSleeps() {
  const runs = state.summary.sleep_runs;
  if (!runs.length) return;
  const box = el("sleeps");
  for (const r of runs) {
    const gone = Object.entries(r.forgotten).map(([m, c]) => `${m} ${c}`).join(", ") || "nothing";
    box.append(h("div", { class: "sleep" }, `run ${r.number}`,
      r.after_ns !== null ? ` after ${secs(r.after_ns)}` : "",
      `: judged ${secs(r.judged_from_ns)} – ${secs(r.judged_to_ns)}, forgot ${gone}, kept ${r.kept}`));
  }
  el("sleeps-panel").hidden = false;
}

function showTotals() {
  const s = state.summary;
  const stored = s.entities.reduce((n, e) => n + e.stored, 0);
  const forgotten = s.entities.reduce((n, e) => n + e.forgotten, 0);
  const when = WALL ? `${utc(s.start_ns).slice(0, 10)} ${secs(s.start_ns)} – ${secs(s.end_ns)} UTC (${span(s.start_ns, s.end_ns)})`
    : `${secs(s.start_ns)} – ${secs(s.end_ns)}`;
  el("totals").textContent = `${s.entities.length} entities · ${stored} kept · ${forgotten} forgotten · ${bytes(s.file_bytes)} on disk · ${when}`;
  el("totals").dataset.kept = String(stored);
  el("totals").dataset.forgotten = String(forgotten);
}

async function start() {
  const s = await api("summary");
  state.summary = s;
  ORIGIN = big(s.start_ns);
  WALL = s.clock === "wall";
  el("asof").placeholder = WALL ? "+seconds or UTC" : "seconds";
  if (s.budget) ROW_H = 80;  // room for the budget line under each label
  el("title").textContent = s.title + (s.live ? " (live)" : "") + (s.policy ? " · policy " + s.policy : "");
  showTotals();
  // the strip follows the camera with the most kept frames (the head camera of an episode)
  const vision = s.entities.filter((e) => e.image_field)
    .sort((a, b) => (b.id === "Vision/ImageRGB/head_camera/rgb") - (a.id === "Vision/ImageRGB/head_camera/rgb") || b.stored - a.stored)[0];
  state.visionEntity = vision ? vision.id : null;
  el("strip-entity").textContent = vision ? vision.id : "(no image entity)";
  layoutRows(); legend(); showSleeps();
  state.view = clampView(off(s.start_ns), off(s.end_ns));
  setupTimeline();
  el("zoom-reset").addEventListener("click", resetZoom);
  el("asof-go").addEventListener("click", asOf);
  el("asof").addEventListener("keydown", (ev) => { if (ev.key === "Enter") asOf(); });
  // where did I last see X: an episode's objects, or the names a real robot's frames carry
  const askable = s.episode && s.episode.objects.length ? s.episode.objects : (s.names || []);
  if (askable.length) {
    const sel = el("where-object");
    for (const o of askable) sel.append(h("option", { value: o }, o));
    el("where-box").hidden = false;
    el("where-go").addEventListener("click", whereLastSeen);
  }
  await fetchBins();
  setCursor(s.end_ns);
  if (s.has_map || s.episode) {
    api("map").then((m) => { state.map = m; el("map-panel").hidden = false; drawMap(); }).catch(() => {});
  }
  document.body.dataset.ready = "1";
  if (s.live) setInterval(followLive, 5000);
}

// a memory still being written: counts, rows and the window follow it
function followLive() {
  api("summary").then((s) => {
    const old = state.summary;
    const following = state.view[1] >= off(old.end_ns);
    state.summary = s;
    layoutRows(); legend(); showTotals();
    const grew = off(s.end_ns) - off(old.end_ns);
    if (following && grew > 0) {
      // the whole memory stays the whole memory; a zoomed window slides with the newest
      state.view = state.view[0] <= off(old.start_ns) ? clampView(off(s.start_ns), off(s.end_ns))
        : clampView(state.view[0] + grew, state.view[1] + grew);
    }
    refetchSoon();
  }).catch(showError);
}

// for tests and the console: times in and out as text (or BigInt), never Numbers
window.viewer = { state, xOf, tOf, select, setCursor, zoomTo, secs, fullTime, parseTime,
  rowTop: (i) => TOP_H + i * ROW_H, get ROW_H() { return ROW_H; }, TOP_H };
start().catch(showError);
