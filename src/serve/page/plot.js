// vibc serve: line plots on a canvas, the project's own code (no plotting
// library: see docs/serve.md). One Plot draws one or more panels (stacked
// or one axis), with zoom (drag a box over x; the wheel; double-click
// resets), a hover readout of every drawn series at the nearest sample,
// and export of what is shown as CSV, PNG or SVG.
//
// The drawing goes through a small "painter" interface implemented twice,
// for the canvas and for SVG text, so the exported SVG is the same picture.
(() => {
"use strict";

const PALETTE = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf"];

// Round tick positions between lo and hi, about n of them.
function ticks(lo, hi, n) {
  if (!(hi > lo)) return [lo];
  const raw = (hi - lo) / Math.max(1, n);
  const mag = Math.pow(10, Math.floor(Math.log10(raw)));
  const step = [1, 2, 2.5, 5, 10].map((m) => m * mag).find((s) => s >= raw) || raw;
  const out = [];
  for (let t = Math.ceil(lo / step) * step; t <= hi + step * 1e-9; t += step) out.push(Math.abs(t) < step * 1e-9 ? 0 : t);
  return out;
}

// Decade ticks for a log axis.
function logTicks(lo, hi) {
  const out = [];
  for (let e = Math.floor(Math.log10(lo)); e <= Math.ceil(Math.log10(hi)); e++) {
    const v = Math.pow(10, e);
    if (v >= lo * (1 - 1e-9) && v <= hi * (1 + 1e-9)) out.push(v);
  }
  return out.length >= 2 ? out : ticks(lo, hi, 5);
}

function fmt(x) {
  if (x === null || x === undefined || !isFinite(x)) return "—";
  const a = Math.abs(x);
  if (a !== 0 && (a < 1e-3 || a >= 1e5)) return x.toExponential(3);
  return Number(x.toPrecision(6)).toString();
}

class CanvasPainter {
  constructor(ctx) { this.ctx = ctx; }
  line(pts, color, width, dash) {
    const c = this.ctx;
    c.save();
    c.strokeStyle = color; c.lineWidth = width; c.setLineDash(dash || []);
    c.beginPath();
    let pen = false;
    for (const [x, y] of pts) {
      if (x === null || y === null || !isFinite(y)) { pen = false; continue; }
      if (pen) c.lineTo(x, y); else c.moveTo(x, y);
      pen = true;
    }
    c.stroke();
    c.restore();
  }
  rect(x, y, w, h, stroke, fill) {
    const c = this.ctx;
    if (fill) { c.fillStyle = fill; c.fillRect(x, y, w, h); }
    if (stroke) { c.strokeStyle = stroke; c.lineWidth = 1; c.strokeRect(x, y, w, h); }
  }
  text(x, y, s, align, color, rotate) {
    const c = this.ctx;
    c.save();
    c.fillStyle = color || "#222"; c.font = "12px sans-serif";
    c.textAlign = align || "left"; c.textBaseline = "middle";
    c.translate(x, y);
    if (rotate) c.rotate(-Math.PI / 2);
    c.fillText(s, 0, 0);
    c.restore();
  }
}

class SvgPainter {
  constructor(w, h) { this.parts = []; this.w = w; this.h = h; }
  static esc(s) { return String(s).replace(/[&<>"]/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" })[c]); }
  line(pts, color, width, dash) {
    let d = "", pen = false;
    for (const [x, y] of pts) {
      if (x === null || y === null || !isFinite(y)) { pen = false; continue; }
      d += (pen ? "L" : "M") + x.toFixed(2) + " " + y.toFixed(2);
      pen = true;
    }
    if (d) this.parts.push(`<path d="${d}" fill="none" stroke="${color}" stroke-width="${width}"${dash ? ` stroke-dasharray="${dash.join(" ")}"` : ""}/>`);
  }
  rect(x, y, w, h, stroke, fill) {
    this.parts.push(`<rect x="${x}" y="${y}" width="${w}" height="${h}" fill="${fill || "none"}" stroke="${stroke || "none"}"/>`);
  }
  text(x, y, s, align, color, rotate) {
    const anchor = { left: "start", center: "middle", right: "end" }[align || "left"];
    const tr = rotate ? ` transform="rotate(-90 ${x} ${y})"` : "";
    this.parts.push(`<text x="${x}" y="${y}" font-family="sans-serif" font-size="12" fill="${color || "#222"}" text-anchor="${anchor}" dominant-baseline="middle"${tr}>${SvgPainter.esc(s)}</text>`);
  }
  toString() {
    return `<svg xmlns="http://www.w3.org/2000/svg" width="${this.w}" height="${this.h}" viewBox="0 0 ${this.w} ${this.h}"><rect width="100%" height="100%" fill="white"/>${this.parts.join("")}</svg>`;
  }
}

// A plot. `panels` is a list of { ylabel, series: [{ name, unit, x, y,
// color, dash, label }] }; every panel shares the x axis.
class Plot {
  constructor(canvas, readout, opts) {
    this.canvas = canvas;
    this.readout = readout;
    this.opts = Object.assign({ xlabel: "t (s)", logx: false }, opts || {});
    this.panels = [];
    this.zoom = null; // [x0, x1] or null for all
    this.drag = null;
    this.hoverX = null;
    canvas.addEventListener("mousedown", (e) => { this.drag = { from: this.eventX(e), to: this.eventX(e) }; });
    canvas.addEventListener("mousemove", (e) => {
      if (this.drag) this.drag.to = this.eventX(e);
      this.hoverX = this.eventX(e);
      this.draw();
      this.showReadout();
    });
    canvas.addEventListener("mouseleave", () => { this.hoverX = null; this.draw(); });
    window.addEventListener("mouseup", () => {
      if (!this.drag) return;
      const [a, b] = [this.drag.from, this.drag.to].sort((p, q) => p - q);
      this.drag = null;
      if (b - a > 4) this.zoom = [this.unx(a), this.unx(b)];
      this.draw();
    });
    canvas.addEventListener("dblclick", () => { this.zoom = null; this.draw(); });
    canvas.addEventListener("wheel", (e) => {
      e.preventDefault();
      const [x0, x1] = this.xRange();
      const at = this.unx(this.eventX(e));
      const k = e.deltaY > 0 ? 1.25 : 0.8;
      this.zoom = this.opts.logx
        ? [at / Math.pow(at / x0, k), at * Math.pow(x1 / at, k)]
        : [at - (at - x0) * k, at + (x1 - at) * k];
      this.draw();
    }, { passive: false });
    new ResizeObserver(() => this.draw()).observe(canvas);
  }

  eventX(e) { return e.clientX - this.canvas.getBoundingClientRect().left; }

  setPanels(panels) { this.panels = panels; this.draw(); }

  // The full x range of the data.
  dataRange() {
    let lo = Infinity, hi = -Infinity;
    for (const p of this.panels) for (const s of p.series) for (const x of s.x) {
      if (x === null || (this.opts.logx && x <= 0)) continue;
      if (x < lo) lo = x; if (x > hi) hi = x;
    }
    return isFinite(lo) ? [lo, hi > lo ? hi : lo + 1] : [0, 1];
  }
  xRange() { return this.zoom || this.dataRange(); }

  // The layout and x range of the current picture, worked out once per
  // drawing (the data range is a pass over every point).
  frame() {
    if (!this.cached) this.cached = { L: this.layout(), xr: this.xRange() };
    return this.cached;
  }

  layout() {
    const w = this.canvas.clientWidth || 800, h = this.canvas.clientHeight || 400;
    const left = 78, right = 16, top = 26, bottom = 40, gap = 18;
    const n = Math.max(1, this.panels.length);
    const ph = (h - top - bottom - gap * (n - 1)) / n;
    return { w, h, left, right, top, bottom, gap, ph, pw: w - left - right };
  }
  // Pixel of x and back.
  px(x) {
    const { L, xr: [x0, x1] } = this.frame();
    const f = this.opts.logx ? Math.log(x / x0) / Math.log(x1 / x0) : (x - x0) / (x1 - x0);
    return L.left + f * L.pw;
  }
  unx(p) {
    const { L, xr: [x0, x1] } = this.frame();
    const f = (p - L.left) / L.pw;
    return this.opts.logx ? x0 * Math.pow(x1 / x0, f) : x0 + f * (x1 - x0);
  }
  // Where x is on the screen (for tests and for the page's own markers).
  clientPointOf(x, panel) {
    const r = this.canvas.getBoundingClientRect(), { L } = this.frame();
    return { x: r.left + this.px(x), y: r.top + L.top + (panel || 0) * (L.ph + L.gap) + L.ph / 2 };
  }

  yRange(panel, x0, x1) {
    let lo = Infinity, hi = -Infinity;
    for (const s of panel.series) s.x.forEach((x, i) => {
      const y = s.y[i];
      if (x === null || y === null || !isFinite(y) || x < x0 || x > x1) return;
      if (y < lo) lo = y; if (y > hi) hi = y;
    });
    if (!isFinite(lo)) return [-1, 1];
    if (hi - lo < 1e-12 * Math.max(1, Math.abs(hi))) { const d = Math.abs(hi) * 0.1 || 1; return [lo - d, hi + d]; }
    const pad = (hi - lo) * 0.06;
    return [lo - pad, hi + pad];
  }

  draw() {
    this.cached = null;
    const c = this.canvas, dpr = window.devicePixelRatio || 1, { L } = this.frame();
    if (c.width !== Math.round(L.w * dpr) || c.height !== Math.round(L.h * dpr)) {
      c.width = Math.round(L.w * dpr); c.height = Math.round(L.h * dpr);
    }
    const ctx = c.getContext("2d");
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    ctx.clearRect(0, 0, L.w, L.h);
    ctx.fillStyle = "white"; ctx.fillRect(0, 0, L.w, L.h);
    this.paint(new CanvasPainter(ctx), L);
    if (this.drag) {
      const [a, b] = [this.drag.from, this.drag.to].sort((p, q) => p - q);
      ctx.fillStyle = "rgba(31,119,180,0.15)";
      ctx.fillRect(a, L.top, b - a, L.h - L.top - L.bottom);
    }
    if (this.hoverX !== null && this.hoverX > L.left && this.hoverX < L.w - L.right) {
      ctx.strokeStyle = "#888"; ctx.setLineDash([3, 3]);
      ctx.beginPath(); ctx.moveTo(this.hoverX, L.top); ctx.lineTo(this.hoverX, L.h - L.bottom); ctx.stroke();
      ctx.setLineDash([]);
    }
  }

  // Everything but the interaction marks, on any painter.
  paint(P, L) {
    const [x0, x1] = this.frame().xr;
    this.drawn = [];
    if (!this.panels.length) { P.text(L.w / 2, L.h / 2, this.opts.empty || "nothing to show", "center", "#888"); return; }
    this.panels.forEach((panel, k) => {
      const top = L.top + k * (L.ph + L.gap);
      const [y0, y1] = panel.yrange || this.yRange(panel, x0, x1);
      const py = (y) => top + L.ph - ((y - y0) / (y1 - y0)) * L.ph;
      P.rect(L.left, top, L.pw, L.ph, "#bbb", null);
      for (const t of ticks(y0, y1, Math.max(2, Math.floor(L.ph / 40)))) {
        P.line([[L.left, py(t)], [L.left + L.pw, py(t)]], "#eee", 1);
        P.text(L.left - 6, py(t), fmt(t), "right", "#444");
      }
      const xt = this.opts.logx ? logTicks(x0, x1) : ticks(x0, x1, Math.max(2, Math.floor(L.pw / 90)));
      for (const t of xt) {
        P.line([[this.px(t), top], [this.px(t), top + L.ph]], "#eee", 1);
        if (k === this.panels.length - 1) P.text(this.px(t), top + L.ph + 14, fmt(t), "center", "#444");
      }
      P.text(16, top + L.ph / 2, panel.ylabel || "", "center", "#222", true);
      panel.series.forEach((s, i) => {
        const color = s.color || PALETTE[i % PALETTE.length];
        const pts = [];
        s.x.forEach((x, j) => {
          if (x === null || x < x0 || x > x1) return;
          const y = s.y[j];
          pts.push([this.px(x), y === null ? null : py(Math.min(Math.max(y, y0 - (y1 - y0)), y1 + (y1 - y0)))]);
        });
        P.line(pts, color, s.width || 1.6, s.dash);
        this.drawn.push({ panel: k, name: s.label || s.name, unit: s.unit, color, x: s.x, y: s.y, dashed: !!s.dash });
      });
      // The legend, top right inside the panel.
      let lx = L.left + L.pw - 8;
      panel.series.slice().reverse().forEach((s, r) => {
        const i = panel.series.length - 1 - r;
        const label = s.label || s.name;
        const w = 10 + 7 * label.length;
        P.line([[lx - w, top + 10], [lx - w + 16, top + 10]], s.color || PALETTE[i % PALETTE.length], 2, s.dash);
        P.text(lx - w + 20, top + 10, label, "left", "#222");
        lx -= w + 14;
      });
    });
    P.text(L.left + L.pw / 2, L.h - 10, this.opts.xlabel, "center", "#222");
  }

  // The value of every drawn series at the sample nearest x.
  valuesAt(x) {
    return (this.drawn || []).map((s) => {
      let best = -1, dist = Infinity;
      s.x.forEach((v, j) => { const d = Math.abs(v - x); if (d < dist) { dist = d; best = j; } });
      return { name: s.name, unit: s.unit, x: best >= 0 ? s.x[best] : null, y: best >= 0 ? s.y[best] : null, dashed: s.dashed };
    });
  }

  showReadout() {
    if (!this.readout || this.hoverX === null) return;
    const x = this.unx(this.hoverX);
    const vals = this.valuesAt(x);
    if (!vals.length) { this.readout.textContent = ""; return; }
    const xs = vals[0].x;
    const label = this.opts.xlabel.split(" ")[0];
    this.readout.textContent = `${label} = ${fmt(xs)}   ` +
      vals.map((v) => `${v.name} = ${fmt(v.y)}${v.unit ? " " + v.unit : ""}`).join("   ");
    this.readout.dataset.x = String(xs);
    this.readout.dataset.values = JSON.stringify(vals.map((v) => [v.name, v.y]));
  }

  // The shown data as CSV: x, then every series (resampled on the first
  // series' x where they differ).
  toCSV() {
    const s = this.drawn || [];
    if (!s.length) return "";
    const [x0, x1] = this.frame().xr;
    const head = [this.opts.xlabel.split(" ")[0]].concat(s.map((d) => d.name + (d.unit ? ` (${d.unit})` : "")));
    const rows = [head.map((h) => `"${h.replace(/"/g, '""')}"`).join(",")];
    s[0].x.forEach((x, j) => {
      if (x < x0 || x > x1) return;
      const row = [x];
      for (const d of s) row.push(d.x === s[0].x || d.x[j] === x ? d.y[j] : this.interp(d, x));
      rows.push(row.map((v) => (v === null || v === undefined ? "" : String(v))).join(","));
    });
    return rows.join("\n") + "\n";
  }
  interp(d, x) {
    const v = this.valuesAt.call({ drawn: [d] }, x)[0];
    return v ? v.y : null;
  }

  toSVG() {
    const { L } = this.frame();
    const P = new SvgPainter(L.w, L.h);
    this.paint(P, L);
    return P.toString();
  }
}

function download(name, blob) {
  const a = document.createElement("a");
  a.href = URL.createObjectURL(blob);
  a.download = name;
  document.body.appendChild(a);
  a.click();
  setTimeout(() => { URL.revokeObjectURL(a.href); a.remove(); }, 1000);
}

function exportPlot(plot, base, kind) {
  if (kind === "csv") download(base + ".csv", new Blob([plot.toCSV()], { type: "text/csv" }));
  if (kind === "svg") download(base + ".svg", new Blob([plot.toSVG()], { type: "image/svg+xml" }));
  if (kind === "png") plot.canvas.toBlob((b) => download(base + ".png", b), "image/png");
}

window.VibPlot = { Plot, PALETTE, fmt, exportPlot, ticks };
})();
