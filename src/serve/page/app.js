// vibc serve: the page. Gauges for the parameters and start values, and
// four views (time plots, modes, frequency response, animation) that the
// server recomputes when a gauge moves. The server's API is described in
// docs/serve.md; everything here only asks and draws.
(() => {
"use strict";

const { Plot, PALETTE, fmt, exportPlot } = window.VibPlot;
const $ = (id) => document.getElementById(id);

const state = {
  info: null,        // GET /api/model's `model`
  version: 0,
  changed: {},       // run-time values the user set: name -> number|bool
  structural: {},    // structural values the user set (recompile)
  plotted: [],       // the variables on the time plot
  run: null,         // the last good simulation
  previous: null,    // the one before it (dashed)
  view: "time",
  modes: null,
  selectedMode: 0,
};
window.vibc = state; // for the browser tests and for the curious

const timePlot = new Plot($("time-plot"), $("time-readout"), { xlabel: "t (s)" });
const freqPlot = new Plot($("freq-plot"), $("freq-readout"), { xlabel: "ω (rad/s)", logx: true });
state.timePlot = timePlot;
state.freqPlot = freqPlot;

// This page's id: its requests of one kind replace each other on the
// server (another page's do not).
const CLIENT = Math.random().toString(36).slice(2) + Date.now().toString(36);

async function api(path, body) {
  const init = body === undefined ? {} : {
    method: "POST",
    headers: { "content-type": "application/json", "x-vibc-client": CLIENT },
    body: JSON.stringify(body),
  };
  let r;
  try {
    r = await fetch(path, init);
  } catch (e) {
    return { ok: false, status: 0, error: { text: "the vibc server does not answer (is `vibc serve` still running?)" } };
  }
  const j = await r.json().catch(() => ({}));
  return Object.assign({ ok: r.ok, status: r.status }, j);
}

function showError(text) {
  $("error").hidden = !text;
  $("error-text").textContent = text || "";
}
// The compiler's and the run's warnings, as the command line prints them.
function showWarnings(text) {
  $("warnings").hidden = !text;
  $("warnings-text").textContent = text || "";
}
function status(text) { $("status").textContent = text; }

// ---------------------------------------------------------------- gauges

// The slider's range: the declared min/max, else a decade either side of
// the value (a logarithmic slider), or -1..1 around zero. A value typed in
// the box outside the range widens it.
function sliderRange(g) {
  const v = Number(g.value);
  let lo = g.min ?? (v > 0 ? v / 10 : v < 0 ? v * 10 : -1);
  let hi = g.max ?? (v > 0 ? v * 10 : v < 0 ? v / 10 : 1);
  if (g.min != null && g.max == null) hi = Math.max(hi, v > g.min ? v * 10 : g.min + 1, g.min + 1e-9);
  if (g.max != null && g.min == null) lo = Math.min(lo, v < g.max ? (v > 0 ? v / 10 : v - 1) : g.max - 1);
  if (!(hi > lo)) hi = lo + Math.max(1, Math.abs(lo));
  const log = lo > 0 && hi / lo >= 20 && g.type === "Real";
  return { lo, hi, log };
}

// Why `text` is not a value of gauge g, or null if it is.
function invalid(g, text) {
  const s = text.trim();
  if (!/^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$/.test(s)) return `“${s}” is not a number`;
  const x = Number(s);
  if (!isFinite(x)) return `“${s}” is not a finite number`;
  if (g.type === "Integer" && !Number.isInteger(x)) return `${g.name} is an Integer: ${s} is not a whole number`;
  if (g.min != null && x < g.min) return `${g.name} must be at least ${g.min} (its min); ${s} is refused`;
  if (g.max != null && x > g.max) return `${g.name} must be at most ${g.max} (its max); ${s} is refused`;
  return null;
}

function gaugeValue(g) {
  const src = g.structural ? state.structural : state.changed;
  return g.name in src ? src[g.name] : g.value;
}

function setValue(g, x) {
  if (g.structural) {
    state.structural[g.name] = x;
    recompile();
  } else {
    state.changed[g.name] = x;
    refresh();
  }
}

function gaugeElement(g) {
  const el = document.createElement("div");
  el.className = "gauge";
  el.dataset.name = g.name;
  const label = document.createElement("div");
  label.innerHTML = `<span class="name"></span> <span class="unit"></span>`;
  label.querySelector(".name").textContent = g.label || g.name;
  label.querySelector(".unit").textContent = g.unit ? `(${g.unit})` : "";
  if (g.structural) label.insertAdjacentHTML("beforeend", `<span class="badge" title="its value shapes the model: changing it recompiles">structural</span>`);
  el.appendChild(label);
  const row = document.createElement("div");
  row.className = "row";
  const err = document.createElement("div");
  err.className = "gauge-error";
  if (g.type === "Enumeration") {
    // A choice among the literals; structural, so choosing recompiles.
    const sel = document.createElement("select");
    sel.setAttribute("aria-label", g.name);
    for (const l of g.literals) sel.add(new Option(l, l));
    const current = state.structural[g.name];
    sel.value = typeof current === "string" ? current.split(".").pop() : g.literals[g.value - 1];
    sel.addEventListener("change", () => setValue(g, `${g.enumeration}.${sel.value}`));
    row.appendChild(sel);
  } else if (g.type === "Boolean") {
    const box = document.createElement("input");
    box.type = "checkbox";
    box.checked = Boolean(Number(gaugeValue(g)));
    box.setAttribute("aria-label", g.name);
    box.addEventListener("change", () => setValue(g, box.checked));
    row.appendChild(box);
  } else {
    const slider = document.createElement("input");
    slider.type = "range"; slider.min = "0"; slider.max = "1000"; slider.step = "1";
    slider.setAttribute("aria-label", g.name);
    const box = document.createElement("input");
    box.className = "number"; box.type = "text"; box.setAttribute("aria-label", g.name + " value");
    let range = sliderRange(g);
    const toSlider = (x) => {
      const f = range.log ? Math.log(x / range.lo) / Math.log(range.hi / range.lo) : (x - range.lo) / (range.hi - range.lo);
      slider.value = String(Math.round(1000 * Math.min(1, Math.max(0, f))));
    };
    const fromSlider = () => {
      const f = Number(slider.value) / 1000;
      let x = range.log ? range.lo * Math.pow(range.hi / range.lo, f) : range.lo + f * (range.hi - range.lo);
      if (g.type === "Integer") x = Math.round(x);
      else x = Number(x.toPrecision(4));
      return x;
    };
    const x0 = Number(gaugeValue(g));
    box.value = fmt(x0);
    toSlider(x0);
    slider.addEventListener("input", () => {
      const x = fromSlider();
      box.value = fmt(x); box.classList.remove("invalid"); err.textContent = "";
      if (!g.structural) setValue(g, x);
    });
    slider.addEventListener("change", () => { if (g.structural) setValue(g, fromSlider()); });
    box.addEventListener("change", () => {
      const why = invalid(g, box.value);
      if (why) {
        err.textContent = why;
        box.classList.add("invalid");
        return;
      }
      err.textContent = ""; box.classList.remove("invalid");
      const x = Number(box.value);
      if (x < range.lo || x > range.hi) range = sliderRange(Object.assign({}, g, { value: x }));
      toSlider(x);
      setValue(g, x);
    });
    row.appendChild(slider); row.appendChild(box);
  }
  el.appendChild(row);
  if (g.binding) {
    const note = document.createElement("div");
    note.className = "note";
    note.textContent = `= ${g.binding} (setting it overrides this)`;
    el.appendChild(note);
  }
  if (g.doc) el.title = g.doc;
  el.appendChild(err);
  return el;
}

function buildGauges() {
  const list = $("gauge-list");
  list.innerHTML = "";
  const info = state.info;
  const all = info.parameters.map((p) => Object.assign({}, p))
    .concat(info.starts.map((s) => Object.assign({ type: "Real", label: s.name, structural: false }, s,
      // The initialization's first guesses are rarely what one wants to
      // change: they get a group of their own, closed.
      s.role === "guess" ? { group: "initialization guesses" } : {})));
  const groups = new Map();
  for (const g of all) {
    const key = g.group || info.name;
    if (!groups.has(key)) groups.set(key, []);
    groups.get(key).push(g);
  }
  // A group's gauges are made when it is opened, and at most 200 of them
  // (those that match the filter): a model with thousands of parameters
  // (a long chain, an MSL model) opens at once.
  const open = all.length <= 40;
  for (const [name, gs] of groups) {
    const d = document.createElement("details");
    d.dataset.group = name;
    d.innerHTML = `<summary></summary>`;
    d.querySelector("summary").textContent = `${name} (${gs.length})`;
    d.gauges = gs;
    d.addEventListener("toggle", () => renderGroup(d));
    list.appendChild(d);
    d.open = (open && name !== "initialization guesses") || name === info.name;
  }
  if (!all.length) list.textContent = "This model has no parameters or start values to set.";
  applyFilter();
}

const GROUP_LIMIT = 200;
const filterHit = (name) => {
  const f = $("filter").value.trim().toLowerCase();
  return !f || name.toLowerCase().includes(f);
};

// An open group shows its gauges that match the filter (made once each).
function renderGroup(d) {
  d.querySelectorAll(".gauge, .more").forEach((e) => e.remove());
  if (!d.open) return;
  const hits = d.gauges.filter((g) => filterHit(g.name));
  for (const g of hits.slice(0, GROUP_LIMIT)) {
    g.el = g.el || gaugeElement(g);
    d.appendChild(g.el);
  }
  if (hits.length > GROUP_LIMIT) {
    const more = document.createElement("div");
    more.className = "more note";
    more.textContent = `… ${hits.length - GROUP_LIMIT} more: narrow the filter`;
    d.appendChild(more);
  }
}

// Hides the groups with no match; opens the first 20 that match a filter.
function applyFilter() {
  const filtering = $("filter").value.trim() !== "";
  let opened = 0;
  for (const d of $("gauge-list").querySelectorAll("details")) {
    const shown = d.gauges.some((g) => filterHit(g.name));
    d.hidden = !shown;
    if (filtering && shown && !d.open && opened < 20) {
      opened++;
      d.open = true; // its toggle event renders it
    } else if (d.open) {
      renderGroup(d);
    }
  }
}
$("filter").addEventListener("input", applyFilter);

// ---------------------------------------------------------------- model

async function loadModel(reply) {
  const r = reply || (await api("/api/model"));
  if (!r.ok && !r.model) { showError(r.error ? r.error.text : "cannot load the model"); return; }
  state.version = r.version;
  showError(r.error ? r.error.text : "");
  if (!r.model) { $("title").textContent = "vibc: the model does not compile"; return; }
  const first = !state.info;
  state.info = r.model;
  const info = state.info;
  document.title = `${info.name} — vibc`;
  $("title").textContent = info.name;
  $("source").textContent = info.source + (info.set.length ? `  (${info.set.join(", ")})` : "");
  // Keep what the user set where the names still exist.
  const names = new Set(info.parameters.map((p) => p.name).concat(info.starts.map((s) => s.name)));
  for (const k of Object.keys(state.changed)) if (!names.has(k)) delete state.changed[k];
  const vars = new Set(info.variables.map((v) => v.name));
  state.plotted = first ? info.plot.slice() : state.plotted.filter((v) => vars.has(v));
  if (!state.plotted.length) state.plotted = info.plot.slice();
  buildGauges();
  buildVarList();
  buildFreqControls();
  buildTraces();
  $("banner").hidden = true;
  // The last run stays drawn (and becomes the "previous" one to compare
  // with) until the new model's first run replaces it.
  refresh();
}

async function recompile() {
  status("recompiling…");
  const r = await api("/api/compile", { set: state.structural });
  if (r.error && r.status >= 400) { showError(r.error.text); status(""); return; }
  await loadModel(r);
}

async function pollStatus() {
  const r = await api("/api/status");
  if (r.ok) {
    if (r.changed.length) {
      $("banner").hidden = false;
      $("banner-text").textContent = `The model's files changed on disk (${r.changed.join(", ")}).`;
    }
    if (r.version !== state.version) await loadModel();
  }
  setTimeout(pollStatus, 1500);
}
$("reload").addEventListener("click", async () => {
  status("reloading…");
  const r = await api("/api/reload", {});
  $("banner").hidden = true;
  await loadModel(r);
});

// ---------------------------------------------------------------- views

for (const b of document.querySelectorAll("#tabs button")) {
  b.addEventListener("click", () => {
    state.view = b.dataset.view;
    for (const o of document.querySelectorAll("#tabs button")) o.classList.toggle("active", o === b);
    for (const v of document.querySelectorAll(".view")) v.hidden = v.id !== "view-" + state.view;
    refresh();
  });
}
for (const b of document.querySelectorAll("[data-export]")) {
  b.addEventListener("click", () => {
    const [which, kind] = b.dataset.export.split(":");
    exportPlot(which === "time" ? timePlot : freqPlot, `${state.info ? state.info.name : "vibc"}-${which}`, kind);
  });
}

// Every view asks again when a gauge moves; the server cancels the older
// request of the same kind, so only the newest answer is drawn.
let pending = 0;
function refresh() {
  if (!state.info) return;
  const ticket = ++pending;
  requestAnimationFrame(() => {
    if (ticket !== pending) return;
    simulate();
    if (state.view === "modes") modes();
    if (state.view === "freq") freqresp();
  });
}

function unitOf(name) {
  const v = state.info.variables.find((x) => x.name === name);
  return v ? v.unit : null;
}

async function simulate() {
  const info = state.info;
  const span = info.experiment.stop - info.experiment.start;
  // At most 4000 points come to the page; the integrator's own steps
  // (and so the accuracy) do not depend on the output interval.
  const interval = Math.max(info.experiment.interval, span / 4000);
  // The mechanism's variables come along when there are few of them, or
  // when the animation is shown (a 1,000-mass chain has 3,000).
  const mech = info.mechanism.variables.length <= 100 || state.view === "anim" ? info.mechanism.variables : [];
  const vars = Array.from(new Set(state.plotted.concat(mech)));
  const sent = performance.now();
  status("simulating…");
  const sentSet = Object.assign({}, state.changed);
  const r = await api("/api/simulate", { set: sentSet, interval, vars });
  r.sent = sentSet;
  if (r.status === 409 && r.error && r.error.code === "E0602") return; // replaced by a newer one
  if (!r.ok) { showError(r.error ? r.error.text : "the request failed"); status(""); return; }
  if (r.error) {
    // A failed run: say why, keep the last good plot.
    showError(r.error.text + (r.time.length ? `\n(the run computed up to t = ${r.time[r.time.length - 1]}; the plot shows the last complete run)` : ""));
    status("the run failed");
    return;
  }
  showError("");
  showWarnings([state.info.warnings, r.warnings].filter((w) => w).join("\n"));
  state.previous = state.run;
  state.run = r;
  drawTime();
  animation.load(r);
  const ms = performance.now() - sent;
  state.lastLatency = ms;
  state.lastDrawn = r;
  status(`${r.time.length} points, ${r.steps} steps; ${ms.toFixed(0)} ms`);
}

function drawTime() {
  const r = state.run;
  if (!r) return;
  const stacked = $("stacked").checked;
  const withPrev = $("overlay").checked && state.previous;
  const series = (run, name, i, prev) => ({
    name, unit: unitOf(name), x: run.time, y: run.series[name] || [],
    color: PALETTE[i % PALETTE.length], dash: prev ? [5, 4] : null, width: prev ? 1 : 1.6,
    label: prev ? `${name} (previous)` : name,
  });
  const names = state.plotted.filter((n) => n in r.series);
  let panels;
  if (stacked) {
    panels = names.map((n, i) => ({
      ylabel: n + (unitOf(n) ? ` (${unitOf(n)})` : ""),
      series: [series(r, n, i, false)].concat(withPrev && n in state.previous.series ? [series(state.previous, n, i, true)] : []),
    }));
  } else {
    const units = Array.from(new Set(names.map(unitOf).filter((u) => u)));
    const all = names.map((n, i) => series(r, n, i, false));
    if (withPrev) names.forEach((n, i) => { if (n in state.previous.series) all.push(series(state.previous, n, i, true)); });
    panels = names.length ? [{ ylabel: units.join(", "), series: all }] : [];
  }
  timePlot.opts.empty = "choose variables to plot on the right";
  timePlot.setPanels(panels);
}
$("stacked").addEventListener("change", drawTime);
$("overlay").addEventListener("change", drawTime);

function buildVarList() {
  const list = $("var-list");
  list.innerHTML = "";
  const q = $("var-search").value.trim().toLowerCase();
  const vars = state.info.variables.filter((v) => !q || v.name.toLowerCase().includes(q));
  for (const v of vars.slice(0, 500)) {
    const l = document.createElement("label");
    const box = document.createElement("input");
    box.type = "checkbox";
    box.checked = state.plotted.includes(v.name);
    box.dataset.name = v.name;
    box.addEventListener("change", () => {
      state.plotted = box.checked ? state.plotted.concat([v.name]) : state.plotted.filter((n) => n !== v.name);
      if (state.run && state.plotted.every((n) => n in state.run.series)) drawTime(); else refresh();
    });
    l.appendChild(box);
    l.appendChild(document.createTextNode(" " + v.name + (v.unit ? ` (${v.unit})` : "")));
    if (v.doc) l.title = v.doc;
    list.appendChild(l);
  }
  if (vars.length > 500) list.appendChild(document.createTextNode(`… ${vars.length - 500} more: search to narrow`));
}
$("var-search").addEventListener("input", buildVarList);

// ---------------------------------------------------------------- modes

async function modes() {
  const r = await api("/api/modes", { set: state.changed });
  if (r.status === 409 && r.error && r.error.code === "E0602") return;
  const body = document.querySelector("#modes-table tbody");
  body.innerHTML = "";
  if (!r.ok) { body.innerHTML = `<tr><td colspan="6"></td></tr>`; body.querySelector("td").textContent = r.error.text; state.modes = null; return; }
  state.modes = r;
  r.modes.forEach((m, i) => {
    const tr = document.createElement("tr");
    const cells = [i + 1, fmt(m.omega_n), fmt(m.freq_hz), m.zeta === null ? "—" : fmt(m.zeta), fmt(m.omega_d), m.kind];
    for (const c of cells) { const td = document.createElement("td"); td.textContent = String(c); tr.appendChild(td); }
    tr.classList.toggle("selected", i === state.selectedMode);
    tr.addEventListener("click", () => { state.selectedMode = i; modes(); });
    body.appendChild(tr);
  });
  if (state.selectedMode >= r.modes.length) state.selectedMode = 0;
}

// The selected mode's shape, animated: each position state's bar swings
// as shape·sin(2π·phase), at a steady pace whatever the frequency.
function drawMode(now) {
  const c = $("mode-canvas");
  if (state.view === "modes" && state.modes && state.modes.modes.length) {
    const m = state.modes.modes[state.selectedMode] || state.modes.modes[0];
    const ctx = c.getContext("2d"), w = c.clientWidth, h = c.clientHeight, dpr = window.devicePixelRatio || 1;
    c.width = w * dpr; c.height = h * dpr; ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.clearRect(0, 0, w, h);
    const phase = Math.sin(2 * Math.PI * (now / 1000) * 0.5);
    const mech = state.info.mechanism, shape = new Map(m.shape);
    const masses = mech.kind === "translational" ? mech.parts.filter((p) => p.kind === "mass") : [];
    if (masses.length && masses.length <= 40 && masses.every((p) => shape.has(p.at[0]))) {
      drawModeBlocks(ctx, w, h, m, mech, shape, phase);
      requestAnimationFrame(drawMode);
      return;
    }
    if (m.shape.length > 12) {
      // Many states (a chain): the shape as a line over the states, swinging.
      const n = m.shape.length, x0 = 40, x1 = w - 20, mid = h / 2 + 10, amp = (h - 60) / 2;
      ctx.strokeStyle = "#ddd"; ctx.beginPath(); ctx.moveTo(x0, mid); ctx.lineTo(x1, mid); ctx.stroke();
      ctx.strokeStyle = "#1f77b4"; ctx.lineWidth = 2; ctx.beginPath();
      m.shape.forEach(([, x], i) => {
        const px = x0 + ((x1 - x0) * i) / Math.max(1, n - 1), py = mid - x * phase * amp;
        if (i) ctx.lineTo(px, py); else ctx.moveTo(px, py);
      });
      ctx.stroke(); ctx.lineWidth = 1;
      ctx.fillStyle = "#444";
      ctx.fillText(m.shape[0][0], x0, h - 8);
      ctx.textAlign = "right"; ctx.fillText(m.shape[n - 1][0], x1, h - 8); ctx.textAlign = "left";
      requestAnimationFrame(drawMode);
      return;
    }
    const rows = m.shape, rh = Math.min(28, (h - 30) / Math.max(1, rows.length));
    const mid = w * 0.6, half = w * 0.35;
    ctx.font = "12px sans-serif"; ctx.fillStyle = "#222";
    ctx.fillText(`mode ${state.selectedMode + 1}: ωn = ${fmt(m.omega_n)} rad/s, ζ = ${m.zeta === null ? "—" : fmt(m.zeta)}`, 8, 14);
    rows.forEach(([name, x], i) => {
      const y = 26 + i * rh;
      ctx.fillStyle = "#222"; ctx.textAlign = "right"; ctx.fillText(name, mid - half - 8, y + rh / 2);
      ctx.textAlign = "left";
      ctx.fillStyle = "#ddd"; ctx.fillRect(mid - 1, y, 2, rh - 4);
      ctx.fillStyle = "#1f77b4";
      const len = x * phase * half;
      ctx.fillRect(Math.min(mid, mid + len), y + 2, Math.abs(len), rh - 8);
    });
  }
  requestAnimationFrame(drawMode);
}
requestAnimationFrame(drawMode);

// A translational chain swinging in a mode: its masses and walls evenly
// spaced (in the order of their start positions when a run is at hand),
// each mass displaced by its shape entry times the phase, the largest a
// third of the spacing; springs and dampers between neighbours.
function drawModeBlocks(ctx, w, h, m, mech, shape, phase) {
  const rest = (p) => (state.run && state.run.series[p.at[0]] ? state.run.series[p.at[0]][0] : 0);
  const objects = mech.parts.filter((p) => p.kind === "mass" || p.kind === "fixed");
  objects.sort((a, b) => rest(a) - rest(b) || wallsFirst(a, b));
  const slot = (w - 80) / Math.max(1, objects.length), y = h / 2;
  const offset = (p) => (p.kind === "mass" ? shape.get(p.at[0]) * phase : 0);
  const xOf = (p, k) => 40 + slot * (k + 0.5) + (offset(p) * slot) / 3;
  state.modeDrawn = objects.map((p) => ({ name: p.name, kind: p.kind, offset: offset(p) }));
  ctx.font = "12px sans-serif"; ctx.fillStyle = "#222";
  ctx.fillText(`mode ${state.selectedMode + 1}: ωn = ${fmt(m.omega_n)} rad/s, ζ = ${m.zeta === null ? "—" : fmt(m.zeta)}`, 8, 14);
  objects.forEach((p, k) => {
    if (k) { ctx.strokeStyle = "#2ca02c"; zigzag(ctx, [xOf(objects[k - 1], k - 1) + 24, y], [xOf(p, k) - 24, y], 6, 8); }
  });
  objects.forEach((p, k) => {
    const x = xOf(p, k);
    if (p.kind === "fixed") { ctx.fillStyle = "#888"; ctx.fillRect(x - 4, y - 40, 8, 80); return; }
    ctx.fillStyle = "#1f77b4"; ctx.fillRect(x - 24, y - 24, 48, 48);
    ctx.fillStyle = "#fff"; ctx.textAlign = "center"; ctx.fillText(p.name, x, y + 4); ctx.textAlign = "left";
  });
}

// ---------------------------------------------------------------- frequency response

function buildFreqControls() {
  const info = state.info;
  const inp = $("freq-input"), out = $("freq-output"), np = $("norm-param");
  const keep = (sel, list) => { const v = sel.value; sel.innerHTML = ""; for (const n of list) sel.add(new Option(n, n)); if (list.includes(v)) sel.value = v; };
  keep(inp, info.inputs);
  keep(out, info.variables.map((v) => v.name));
  if (!info.variables.some((v) => v.name === out.value) || !out.dataset.touched) out.value = info.plot[0] || out.value;
  keep(np, info.parameters.filter((p) => !p.structural && p.type === "Real").map((p) => p.name));
  if (!$("norm-values").value) $("norm-values").value = "";
}
$("freq-output").addEventListener("change", () => { $("freq-output").dataset.touched = "1"; freqresp(); });
for (const id of ["freq-input", "freq-db", "freq-hz", "norm-param", "norm-values"]) $(id).addEventListener("change", () => freqresp());
$("freq-norm").addEventListener("change", () => { $("norm-controls").hidden = !$("freq-norm").checked; freqresp(); });

async function freqresp() {
  const info = state.info;
  const input = $("freq-input").value, output = $("freq-output").value;
  if (!input) { freqPlot.opts.empty = "this model has no input to drive (an input connector or top-level input)"; freqPlot.setPanels([]); return; }
  const norm = $("freq-norm").checked;
  const body = { set: state.changed, input, output };
  if (norm) {
    const values = $("norm-values").value.split(/[,\s]+/).filter((s) => s).map(Number);
    const name = $("norm-param").value;
    if (name && values.length && values.every(isFinite)) body.overlay = { name, values };
  }
  const r = await api("/api/freqresp", body);
  if (r.status === 409 && r.error && r.error.code === "E0602") return;
  if (!r.ok) { showError(r.error.text); return; }
  const hz = $("freq-hz").checked, db = $("freq-db").checked;
  const mag = (m) => (db ? m.map((x) => (x > 0 ? 20 * Math.log10(x) : null)) : m);
  const yunit = (u) => (db ? "dB" : u);
  const unitOut = unitOf(output) || "", unitIn = (info.variables.find((v) => v.name === input) || {}).unit || "";
  const gunit = unitOut || unitIn ? `${unitOut || "1"}/${unitIn || "1"}` : "";
  let panels;
  if (norm) {
    freqPlot.opts.xlabel = "ω/ωn";
    const series = r.curves.map((c, i) => ({
      name: r.overlay ? `${r.overlay} = ${c.value}` : `${output}/${input}`,
      x: c.omega.map((w) => (c.omega_n ? w / c.omega_n : null)),
      y: mag(c.magnitude.map((m) => (c.dc ? m / c.dc : null))),
      color: PALETTE[i % PALETTE.length],
    }));
    panels = [{ ylabel: db ? "|G|/|G(0)| (dB)" : "|G|/|G(0)|", series }];
  } else {
    freqPlot.opts.xlabel = hz ? "f (Hz)" : "ω (rad/s)";
    const c = r.curves[0];
    const x = c.omega.map((w) => (hz ? w / (2 * Math.PI) : w));
    panels = [
      { ylabel: `|G| (${yunit(gunit)})`, series: [{ name: `|${output}/${input}|`, unit: yunit(gunit), x, y: mag(c.magnitude) }] },
      { ylabel: "phase (deg)", series: [{ name: "phase", unit: "deg", x, y: c.phase.map((p) => (p === null ? null : (p * 180) / Math.PI)) }] },
    ];
  }
  freqPlot.zoom = null;
  freqPlot.setPanels(panels);
  state.freq = r;
}

// ---------------------------------------------------------------- animation

const animation = {
  canvas: $("anim-canvas"),
  run: null,
  t: 0,       // the shown time
  playing: false,
  last: null, // the wall clock of the last frame
  traces: new Set(),
  drawn: [],  // what the last frame drew: { name, kind, points: [[x, y]] } in model coordinates
  load(run) {
    const m = state.info.mechanism;
    if (!m.variables.every((v) => v in run.series)) return; // asked for when the view is shown
    this.run = run;
    this.box = null;
    if (m.kind === "planar") {
      let x0 = Infinity, x1 = -Infinity, y0 = Infinity, y1 = -Infinity;
      for (const v of m.variables) {
        const s = run.series[v] || [];
        for (const x of s) {
          if (x === null) continue;
          if (v.endsWith(".x")) { x0 = Math.min(x0, x); x1 = Math.max(x1, x); } else { y0 = Math.min(y0, x); y1 = Math.max(y1, x); }
        }
      }
      if (isFinite(x0)) this.box = { x0, x1, y0, y1 };
    }
    if (this.t > run.time[run.time.length - 1]) this.t = run.time[0];
    this.draw();
  },
  index(t) {
    const times = this.run.time;
    let lo = 0, hi = times.length - 1;
    while (hi - lo > 1) { const mid = (lo + hi) >> 1; if (times[mid] <= t) lo = mid; else hi = mid; }
    return Math.abs(times[hi] - t) < Math.abs(times[lo] - t) ? hi : lo;
  },
  value(name, i) { const s = this.run.series[name]; return s ? s[i] : null; },
  draw() {
    const c = this.canvas, w = c.clientWidth, h = c.clientHeight, dpr = window.devicePixelRatio || 1;
    if (!w || !this.run) return;
    c.width = w * dpr; c.height = h * dpr;
    const ctx = c.getContext("2d");
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.fillStyle = "white"; ctx.fillRect(0, 0, w, h);
    const m = state.info.mechanism;
    const i = this.index(this.t);
    const run = this.run;
    $("anim-time").textContent = `t = ${fmt(run.time[i])} s`;
    $("scrub").value = String(Math.round((1000 * (run.time[i] - run.time[0])) / (run.time[run.time.length - 1] - run.time[0] || 1)));
    this.drawn = [];
    if (m.kind === "planar" && this.box) this.drawPlanar(ctx, w, h, m, i);
    else if (m.kind === "translational") this.drawTranslational(ctx, w, h, m, i);
    else { ctx.fillStyle = "#888"; ctx.font = "14px sans-serif"; ctx.fillText("No mechanism to animate: the model has no planar frames or translational masses.", 20, 30); }
  },
  drawPlanar(ctx, w, h, m, i) {
    const b = this.box, pad = 40;
    const span = Math.max(b.x1 - b.x0, b.y1 - b.y0, 1e-6);
    const scale = Math.min((w - 2 * pad) / Math.max(b.x1 - b.x0, span * 0.2), (h - 2 * pad) / Math.max(b.y1 - b.y0, span * 0.2));
    const cx = (b.x0 + b.x1) / 2, cy = (b.y0 + b.y1) / 2;
    const P = (x, y) => [w / 2 + (x - cx) * scale, h / 2 - (y - cy) * scale];
    this.toPixel = P;
    const at = (f, k) => [this.value(f + ".x", k), this.value(f + ".y", k)];
    // Traces first, under the parts.
    for (const p of m.parts) {
      if (!this.traces.has(p.name)) continue;
      ctx.strokeStyle = "rgba(214,39,40,0.6)"; ctx.lineWidth = 1; ctx.beginPath();
      for (let k = 0; k <= i; k++) { const [x, y] = P(...at(p.at[0], k)); if (k) ctx.lineTo(x, y); else ctx.moveTo(x, y); }
      ctx.stroke();
    }
    const r = Math.max(4, span * scale * 0.04);
    // Links under joints under bodies.
    const layer = { fixed: 0, rod: 1, spring: 1, slider: 1, joint: 2, body: 3 };
    const parts = m.parts.slice().sort((a, b) => layer[a.kind] - layer[b.kind]);
    for (const p of parts) {
      const pts = p.at.map((f) => at(f, i));
      this.drawn.push({ name: p.name, kind: p.kind, points: pts });
      const px = pts.map(([x, y]) => P(x, y));
      ctx.lineWidth = 2;
      if (p.kind === "rod") { ctx.strokeStyle = "#555"; ctx.lineWidth = 4; line(ctx, px[0], px[1]); }
      if (p.kind === "spring") { ctx.strokeStyle = "#2ca02c"; zigzag(ctx, px[0], px[1], 10, r * 0.8); }
      if (p.kind === "slider") { ctx.strokeStyle = "#9467bd"; ctx.lineWidth = 6; line(ctx, px[0], px[1]); }
      if (p.kind === "joint") { ctx.fillStyle = "#fff"; ctx.strokeStyle = "#222"; circle(ctx, px[0], r * 0.6, true); }
      if (p.kind === "fixed") { ground(ctx, px[0], r * 1.5); }
      if (p.kind === "body") { ctx.fillStyle = "#1f77b4"; ctx.strokeStyle = "#0d3d66"; circle(ctx, px[0], r * 1.2, true); }
    }
  },
  drawTranslational(ctx, w, h, m, i) {
    // A schematic: the masses and walls in the order of their positions at
    // the start, evenly spaced; each moves by its displacement, scaled so
    // that the largest one is a third of the spacing.
    const run = this.run;
    const objects = m.parts.filter((p) => p.kind === "mass" || p.kind === "fixed");
    const rest = (p) => this.value(p.at[0], 0);
    objects.sort((a, b) => rest(a) - rest(b) || wallsFirst(a, b));
    const slot = (w - 80) / Math.max(1, objects.length);
    let amp = 1e-12;
    for (const p of objects) for (const x of run.series[p.at[0]] || []) if (x !== null) amp = Math.max(amp, Math.abs(x - rest(p)));
    const scale = (slot / 3) / amp;
    const y = h / 2;
    const xOf = (p, k) => 40 + slot * (objects.indexOf(p) + 0.5) + (this.value(p.at[0], k) - rest(p)) * scale;
    // A flange position drawn at the object it coincides with at the start.
    const near = (v) => objects.reduce((best, p) => (Math.abs(rest(p) - this.value(v, 0)) < Math.abs(rest(best) - this.value(v, 0)) ? p : best), objects[0]);
    for (const p of m.parts.filter((q) => q.kind === "spring" || q.kind === "damper")) {
      const [a, b] = p.at.map((v) => { const o = near(v); return [xOf(o, i) + (this.value(v, i) - this.value(o.at[0], i)) * scale, y]; });
      ctx.strokeStyle = p.kind === "spring" ? "#2ca02c" : "#ff7f0e";
      zigzag(ctx, a, b, p.kind === "spring" ? 8 : 0, 10);
    }
    for (const p of objects) {
      const x = xOf(p, i);
      this.drawn.push({ name: p.name, kind: p.kind, points: [[this.value(p.at[0], i), 0]], pixel: x });
      if (p.kind === "fixed") { ctx.fillStyle = "#888"; ctx.fillRect(x - 4, y - 40, 8, 80); }
      else { ctx.fillStyle = "#1f77b4"; ctx.fillRect(x - 24, y - 24, 48, 48); ctx.fillStyle = "#fff"; ctx.font = "11px sans-serif"; ctx.textAlign = "center"; ctx.fillText(p.name, x, y + 4); ctx.textAlign = "left"; }
    }
  },
  frame(now) {
    if (this.playing && this.run) {
      const speed = Number($("speed").value);
      const dt = this.last === null ? 0 : ((now - this.last) / 1000) * speed;
      const end = this.run.time[this.run.time.length - 1];
      this.t += dt;
      if (this.t > end) this.t = this.run.time[0];
      this.draw();
    }
    this.last = now;
    requestAnimationFrame((n) => this.frame(n));
  },
};
state.animation = animation;
// Where a wall and a mass start at one place, the wall is drawn first (left).
function wallsFirst(a, b) { return (a.kind === "fixed" ? 0 : 1) - (b.kind === "fixed" ? 0 : 1); }
function line(ctx, a, b) { ctx.beginPath(); ctx.moveTo(...a); ctx.lineTo(...b); ctx.stroke(); }
function circle(ctx, c, r, fill) { ctx.beginPath(); ctx.arc(c[0], c[1], r, 0, 2 * Math.PI); if (fill) ctx.fill(); ctx.stroke(); }
function ground(ctx, c, r) {
  ctx.strokeStyle = "#444"; ctx.lineWidth = 2;
  line(ctx, [c[0] - r, c[1] - r * 0.2], [c[0] + r, c[1] - r * 0.2]);
  for (let k = -2; k <= 2; k++) line(ctx, [c[0] + (k * r) / 2, c[1] - r * 0.2], [c[0] + (k * r) / 2 - r * 0.4, c[1] - r * 0.7]);
  ctx.beginPath(); ctx.moveTo(c[0], c[1]); ctx.lineTo(c[0] - r * 0.5, c[1] - r * 0.2); ctx.lineTo(c[0] + r * 0.5, c[1] - r * 0.2); ctx.closePath(); ctx.stroke();
}
function zigzag(ctx, a, b, turns, width) {
  const dx = b[0] - a[0], dy = b[1] - a[1], len = Math.hypot(dx, dy) || 1;
  const nx = -dy / len, ny = dx / len;
  ctx.lineWidth = 1.5; ctx.beginPath(); ctx.moveTo(...a);
  if (!turns) { ctx.lineTo(...b); ctx.stroke(); return; }
  const n = turns * 2;
  for (let k = 1; k < n; k++) {
    const f = 0.15 + (0.7 * k) / n, s = k % 2 ? 1 : -1;
    ctx.lineTo(a[0] + dx * f + nx * width * s, a[1] + dy * f + ny * width * s);
  }
  ctx.lineTo(a[0] + dx * 0.85, a[1] + dy * 0.85); ctx.lineTo(...b); ctx.stroke();
}
requestAnimationFrame((n) => animation.frame(n));
$("play").addEventListener("click", () => {
  animation.playing = !animation.playing;
  $("play").textContent = animation.playing ? "Pause" : "Play";
});
$("scrub").addEventListener("input", () => {
  if (!animation.run) return;
  const t = animation.run.time;
  animation.t = t[0] + (Number($("scrub").value) / 1000) * (t[t.length - 1] - t[0]);
  animation.draw();
});
function buildTraces() {
  const list = $("trace-list");
  list.innerHTML = "";
  const m = state.info.mechanism;
  if (m.kind !== "planar") return;
  list.append("trace: ");
  for (const p of m.parts.filter((q) => q.kind === "body" || q.kind === "joint")) {
    const l = document.createElement("label");
    const box = document.createElement("input");
    box.type = "checkbox";
    box.checked = p.kind === "body";
    if (box.checked) animation.traces.add(p.name);
    box.addEventListener("change", () => { if (box.checked) animation.traces.add(p.name); else animation.traces.delete(p.name); animation.draw(); });
    l.append(box, " " + p.name + " ");
    list.appendChild(l);
  }
}
new ResizeObserver(() => animation.draw()).observe(animation.canvas);

loadModel().then(pollStatus);
})();
