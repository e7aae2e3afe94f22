// One plot of the scope: its channels, y scale, and a canvas drawn from the channels' rings.
// Mouse: wheel zooms the time axis about the pointer, a drag zooms to the dragged span, a
// click places cursor A (shift-click or right-click: cursor B).

import { Columns } from "./columns.js";
import { drawTrace, rangeOf } from "./decimate.js";
import { TraceLayer } from "./trace_layer.js";

export const COLORS = ["#4ea1ff", "#3fb37f", "#e0a33a", "#e5534b", "#b07cff", "#4fd1c5", "#f78fb3", "#c8c8c8"];
const LEFT = 64;
const BOTTOM = 18;
const XDIV = 10;
const YDIV = 8;

function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "class") node.className = v;
    else if (k === "text") node.textContent = v;
    else node.setAttribute(k, v);
  }
  node.append(...children);
  return node;
}

export function formatValue(x) {
  if (x !== x) return "–";
  const a = Math.abs(x);
  if (a !== 0 && (a >= 1e6 || a < 1e-3)) return x.toExponential(3);
  const text = x.toPrecision(6);
  // Trailing zeros go only after a decimal point: 192070 has none to lose.
  return text.includes(".") ? text.replace(/\.?0+$/, "") : text;
}

export class Plot {
  constructor(scope, id) {
    this.scope = scope;
    this.id = id;
    this.channels = [];
    this.columns = new Map(); // channel -> its column summaries, kept across frames
    this.drawn = new Map(); // channel -> what drawTrace drew last frame (the page's hook)
    this.layer = new TraceLayer();
    this.drag = null;
    this.yRange = [-1, 1];
    this.chips = el("span", { class: "chans" });
    this.select = el("select", { class: "add-channel", title: "add a channel to this plot" });
    this.yAuto = el("input", { type: "checkbox", class: "y-auto", checked: "" });
    this.yMin = el("input", { type: "text", class: "y-min", size: "9", value: "-1" });
    this.yMax = el("input", { type: "text", class: "y-max", size: "9", value: "1" });
    const remove = el("button", { type: "button", class: "remove-plot", text: "Remove plot" });
    this.canvas = el("canvas", { class: "plot-canvas" });
    this.root = el(
      "section",
      { class: "plot card", "data-plot": String(id) },
      el("div", { class: "plot-bar" }, this.chips, this.select,
        el("label", {}, this.yAuto, " auto y"), this.yMin, el("span", { text: "…" }), this.yMax,
        remove),
      this.canvas,
    );
    this.fillSelect();
    this.select.addEventListener("change", () => {
      if (this.select.value) this.add(this.select.value);
      this.select.value = "";
    });
    remove.addEventListener("click", () => scope.removePlot(this));
    this.yAuto.addEventListener("change", () => this.syncY());
    for (const input of [this.yMin, this.yMax]) input.addEventListener("input", () => this.checkY());
    this.syncY();
    this.listen();
  }

  fillSelect() {
    const { select } = this;
    select.replaceChildren(el("option", { value: "", text: "+ channel…" }));
    const groups = new Map();
    for (const ch of this.scope.catalog) {
      const key = `${ch.board} ${ch.kind}`;
      if (!groups.has(key)) groups.set(key, el("optgroup", { label: key }));
      const unit = ch.unit ? ` [${ch.unit}]` : "";
      groups.get(key).append(el("option", { value: ch.name, text: `${ch.name} — ${ch.label}${unit}` }));
    }
    select.append(...groups.values());
  }

  add(name) {
    if (this.channels.includes(name) || !this.scope.channelInfo(name)) return;
    this.channels.push(name);
    this.renderChips();
    this.scope.channelsChanged();
  }

  remove(name) {
    this.channels = this.channels.filter((c) => c !== name);
    this.columns.delete(name);
    this.drawn.delete(name);
    this.renderChips();
    this.scope.channelsChanged();
  }

  color(name) {
    return COLORS[this.channels.indexOf(name) % COLORS.length];
  }

  renderChips() {
    this.chips.replaceChildren(
      ...this.channels.map((name) => {
        const x = el("button", { type: "button", class: "chip-x", title: `remove ${name}`, text: "×" });
        x.addEventListener("click", () => this.remove(name));
        const swatch = el("span", { class: "swatch" });
        swatch.style.background = this.color(name);
        return el("span", { class: "chan", "data-channel": name }, swatch, name, x);
      }),
    );
  }

  syncY() {
    const fixed = !this.yAuto.checked;
    if (fixed && this.lastView) {
      // Fixing the scale keeps what is on screen (as a scope's "stop auto" does), ready to edit.
      this.yMin.value = formatValue(this.yRange[0]);
      this.yMax.value = formatValue(this.yRange[1]);
    }
    this.yMin.disabled = !fixed;
    this.yMax.disabled = !fixed;
    this.checkY();
  }

  /** Mark the fixed range's fields when they do not make a range (the last good one stays). */
  checkY() {
    const lo = Number(this.yMin.value);
    const hi = Number(this.yMax.value);
    const bad = !this.yAuto.checked && !(Number.isFinite(lo) && Number.isFinite(hi) && hi > lo);
    this.yMin.classList.toggle("invalid", bad);
    this.yMax.classList.toggle("invalid", bad);
  }

  listen() {
    const c = this.canvas;
    const tOf = (clientX) => {
      const r = c.getBoundingClientRect();
      const v = this.lastView;
      const f = (clientX - r.left - LEFT) / Math.max(1, r.width - LEFT);
      return v.t0 + Math.min(1, Math.max(0, f)) * (v.t1 - v.t0);
    };
    c.addEventListener("contextmenu", (e) => e.preventDefault());
    c.addEventListener("wheel", (e) => {
      if (!this.lastView) return;
      e.preventDefault();
      this.scope.zoomAt(tOf(e.clientX), e.deltaY > 0 ? 1.25 : 0.8);
    }, { passive: false });
    c.addEventListener("pointerdown", (e) => {
      if (!this.lastView) return;
      c.setPointerCapture(e.pointerId);
      this.drag = { x0: e.clientX, x1: e.clientX, t0: tOf(e.clientX), button: e.button, shift: e.shiftKey };
    });
    c.addEventListener("pointermove", (e) => {
      if (this.drag) this.drag.x1 = e.clientX;
    });
    c.addEventListener("pointerup", (e) => {
      const d = this.drag;
      this.drag = null;
      if (!d) return;
      const t1 = tOf(e.clientX);
      if (Math.abs(e.clientX - d.x0) > 4) this.scope.zoomTo(Math.min(d.t0, t1), Math.max(d.t0, t1));
      else this.scope.setCursor(d.button === 2 || d.shift ? "b" : "a", t1);
    });
  }

  /** The y range of this plot for view [t0, t1): fixed, or the data's with a margin. */
  range(t0, t1) {
    if (!this.yAuto.checked) {
      const lo = Number(this.yMin.value);
      const hi = Number(this.yMax.value);
      if (Number.isFinite(lo) && Number.isFinite(hi) && hi > lo) return [lo, hi];
      return this.yRange;
    }
    let lo = Infinity;
    let hi = -Infinity;
    for (const name of this.channels) {
      const ring = this.scope.rings.get(name);
      if (!ring) continue;
      const [a, b] = rangeOf(ring, t0, t1);
      if (a < lo) lo = a;
      if (b > hi) hi = b;
    }
    if (!(hi >= lo)) return [-1, 1];
    const pad = hi > lo ? (hi - lo) * 0.06 : Math.max(1e-6, Math.abs(hi) * 0.05) || 1;
    return [lo - pad, hi + pad];
  }

  draw(view, profile) {
    let mark = performance.now();
    const lap = (stage) => {
      const now = performance.now();
      profile.add(stage, now - mark);
      mark = now;
    };
    this.lastView = view;
    const c = this.canvas;
    const dpr = window.devicePixelRatio || 1;
    const W = Math.max(100, Math.floor(c.clientWidth * dpr));
    const H = Math.max(60, Math.floor(c.clientHeight * dpr));
    if (c.width !== W || c.height !== H) {
      c.width = W;
      c.height = H;
    }
    const ctx = c.getContext("2d");
    ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
    const w = W / dpr - LEFT;
    const h = H / dpr - BOTTOM;
    const { t0, t1 } = view;
    const [lo, hi] = (this.yRange = this.range(t0, t1));
    const yOf = (y) => h - ((y - lo) / (hi - lo)) * h;
    const xOf = (t) => LEFT + ((t - t0) / (t1 - t0)) * w;
    lap("range");
    ctx.clearRect(0, 0, W, H);
    this.grid(ctx, view, w, h, lo, hi);
    lap("grid");
    ctx.save();
    ctx.beginPath();
    ctx.rect(LEFT, 0, w, h);
    ctx.clip();
    ctx.lineWidth = 1;
    this.layer.begin(Math.max(1, Math.floor(w * dpr)), Math.max(1, Math.floor(h * dpr)));
    for (const name of this.channels) {
      const ring = this.scope.rings.get(name);
      if (!ring || ring.n === 0) continue;
      let cols = this.columns.get(name);
      if (!cols) this.columns.set(name, (cols = new Columns()));
      this.drawn.set(name, drawTrace(ctx, this.layer, ring, t0, t1, LEFT, w, yOf, this.color(name), cols, dpr));
    }
    this.layer.end(ctx, LEFT * dpr, 0);
    lap("traces");
    const trig = view.trigger;
    if (trig && trig.time !== null) {
      ctx.strokeStyle = "#ffb347";
      ctx.setLineDash([4, 4]);
      ctx.beginPath();
      ctx.moveTo(xOf(trig.time), 0);
      ctx.lineTo(xOf(trig.time), h);
      if (this.channels.includes(trig.channel)) {
        ctx.moveTo(LEFT, yOf(trig.level));
        ctx.lineTo(LEFT + w, yOf(trig.level));
      }
      ctx.stroke();
      ctx.setLineDash([]);
    }
    for (const [key, color] of [["a", "#ffffff"], ["b", "#ff7ad9"]]) {
      const t = view.cursors[key];
      if (t === null || t < t0 || t > t1) continue;
      ctx.strokeStyle = color;
      ctx.beginPath();
      ctx.moveTo(xOf(t), 0);
      ctx.lineTo(xOf(t), h);
      ctx.stroke();
      ctx.fillStyle = color;
      ctx.fillText(key.toUpperCase(), xOf(t) + 3, 11);
    }
    if (this.drag && Math.abs(this.drag.x1 - this.drag.x0) > 4) {
      const r = c.getBoundingClientRect();
      ctx.fillStyle = "rgba(78,161,255,0.18)";
      const xa = this.drag.x0 - r.left;
      ctx.fillRect(Math.min(xa, this.drag.x1 - r.left), 0, Math.abs(this.drag.x1 - this.drag.x0), h);
    }
    ctx.restore();
    lap("cursors");
  }

  grid(ctx, view, w, h, lo, hi) {
    ctx.strokeStyle = "#26303a";
    ctx.lineWidth = 1;
    ctx.beginPath();
    for (let i = 0; i <= XDIV; i++) {
      const x = Math.round(LEFT + (i * w) / XDIV) + 0.5;
      ctx.moveTo(x, 0);
      ctx.lineTo(x, h);
    }
    for (let j = 0; j <= YDIV; j++) {
      const y = Math.round((j * h) / YDIV) + 0.5;
      ctx.moveTo(LEFT, y);
      ctx.lineTo(LEFT + w, y);
    }
    ctx.stroke();
    ctx.fillStyle = "#7d8896";
    ctx.font = "10px ui-monospace, monospace";
    for (let j = 0; j <= YDIV; j += 2) {
      const y = (j * h) / YDIV;
      ctx.fillText(formatValue(hi - ((hi - lo) * j) / YDIV), 2, Math.min(h - 2, Math.max(10, y + 3)));
    }
    // Time labels in ms relative to the view's reference (trigger, or the newest sample).
    const span = view.t1 - view.t0;
    for (let i = 0; i <= XDIV; i += 2) {
      const t = view.t0 + (span * i) / XDIV - view.ref;
      const x = LEFT + (i * w) / XDIV;
      const label = `${(t * 1000).toFixed(span < 0.02 ? 2 : span < 2 ? 1 : 0)}${i === 0 ? " ms" : ""}`;
      ctx.fillText(label, Math.min(LEFT + w - 30, x + 2), h + 13);
    }
  }
}
