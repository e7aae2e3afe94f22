// A small strip chart for the hop panel: a few named series against time on one canvas,
// the last `windowS` seconds, y scaled to what is shown. The colours are the scope's.

import { COLORS, formatValue } from "./scope_plot.js";

/** Most points kept per series (60 s at the panel's 100 Hz). */
const MAX_POINTS = 6000;

export class StripChart {
  constructor(title, unit, series, { windowS = 6, bars = false } = {}) {
    this.title = title;
    this.unit = unit;
    this.series = series.map((s, i) => ({ ...s, color: COLORS[i % COLORS.length], t: [], y: [] }));
    this.windowS = windowS;
    this.bars = bars;
    this.canvas = document.createElement("canvas");
    this.canvas.className = "hop-canvas";
    this.canvas.width = 460;
    this.canvas.height = 150;
    this.drawn = 0;
  }

  /** Append samples: `t` and one array per series key (same lengths). */
  push(t, columns) {
    for (const s of this.series) {
      const ys = columns[s.key];
      if (!ys) continue;
      s.t.push(...t);
      s.y.push(...ys);
      if (s.t.length > MAX_POINTS) {
        s.t.splice(0, s.t.length - MAX_POINTS);
        s.y.splice(0, s.y.length - MAX_POINTS);
      }
    }
  }

  clear() {
    for (const s of this.series) {
      s.t = [];
      s.y = [];
    }
    this.draw();
  }

  /** Points of every series. */
  count() {
    return this.series.reduce((n, s) => n + s.t.length, 0);
  }

  draw() {
    const { canvas } = this;
    const ctx = canvas.getContext("2d");
    const w = canvas.width, h = canvas.height, left = 52, right = 8, top = 18, bottom = 16;
    ctx.fillStyle = "#12161b";
    ctx.fillRect(0, 0, w, h);
    let tMax = -Infinity;
    for (const s of this.series) if (s.t.length) tMax = Math.max(tMax, s.t[s.t.length - 1]);
    ctx.font = "11px monospace";
    ctx.fillStyle = "#7d8896";
    ctx.fillText(`${this.title} [${this.unit}]`, left, 12);
    if (!Number.isFinite(tMax)) return;
    const tMin = this.bars ? Math.min(...this.series.map((s) => s.t[0] ?? tMax)) : tMax - this.windowS;
    let lo = Infinity, hi = -Infinity;
    for (const s of this.series) {
      for (let i = 0; i < s.t.length; i++) {
        if (s.t[i] < tMin) continue;
        lo = Math.min(lo, s.y[i]);
        hi = Math.max(hi, s.y[i]);
      }
    }
    if (this.bars) lo = Math.min(lo, 0);
    if (!(hi > lo)) { hi = lo + 1; lo -= 1; }
    const pad = 0.05 * (hi - lo);
    lo -= pad; hi += pad;
    const span = Math.max(tMax - tMin, 1e-6);
    const x = (t) => left + ((t - tMin) / span) * (w - left - right);
    const y = (v) => top + (1 - (v - lo) / (hi - lo)) * (h - top - bottom);
    ctx.strokeStyle = "#2a313b";
    ctx.beginPath();
    ctx.moveTo(left, top); ctx.lineTo(left, h - bottom); ctx.lineTo(w - right, h - bottom);
    ctx.stroke();
    ctx.fillText(formatValue(hi), 2, top + 8);
    ctx.fillText(formatValue(lo), 2, h - bottom);
    ctx.fillText(`${formatValue(tMin)} … ${formatValue(tMax)} s`, left + 4, h - 3);
    let legend = left + 190;
    this.series.forEach((s, k) => {
      ctx.fillStyle = s.color;
      ctx.fillText(s.label, legend, 12);
      legend += ctx.measureText(s.label).width + 12;
      if (this.bars) {
        const n = this.series.length, width = Math.max(2, (w - left - right) / Math.max(s.t.length, 1) / (n + 1));
        for (let i = 0; i < s.t.length; i++) {
          const x0 = x(s.t[i]) - (n / 2 - k) * width;
          ctx.fillRect(x0, y(s.y[i]), width, y(Math.max(lo, 0)) - y(s.y[i]));
        }
        return;
      }
      ctx.strokeStyle = s.color;
      ctx.beginPath();
      let started = false;
      for (let i = 0; i < s.t.length; i++) {
        if (s.t[i] < tMin) continue;
        if (started) ctx.lineTo(x(s.t[i]), y(s.y[i]));
        else { ctx.moveTo(x(s.t[i]), y(s.y[i])); started = true; }
      }
      ctx.stroke();
    });
    this.drawn += 1;
  }
}
