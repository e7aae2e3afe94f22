// The oscilloscope page: binary samples (scope_stream.js) into one ring per channel
// (ring.js, 60 s at 2 kHz), drawn on requestAnimationFrame by every plot (scope_plot.js).
// The view is live (newest sample at the right edge), held by a trigger, or frozen by
// pause or zoom; the rings keep filling whatever the view does.

import { Ring } from "./ring.js";
import { Plot, formatValue } from "./scope_plot.js";
import { ScopeStream } from "./scope_stream.js";
import { Trigger } from "./scope_trigger.js";
import { CalcPanel } from "./scope_calc.js";
import { Profile } from "./scope_profile.js";

const BUFFER_S = 60;
const MAX_RATE_HZ = 2000;
const TIMEBASES_MS = [0.1, 0.2, 0.5, 1, 2, 5, 10, 20, 50, 100, 200, 500, 1000, 2000, 5000];
const $ = (sel) => document.querySelector(sel);

class Scope {
  constructor(catalog) {
    this.catalog = catalog;
    this.byName = new Map(catalog.map((c) => [c.name, c]));
    this.rings = new Map();
    this.plots = [];
    this.nextPlot = 1;
    this.frozen = null; // {t0, t1, ref} while paused or zoomed
    this.frozenBy = null; // "pause" | "zoom" | "trigger"
    this.lastView = null;
    this.cursors = { a: null, b: null };
    this.trigger = new Trigger();
    this.drawMs = 0;
    this.profile = new Profile();
    this.stats = { at: performance.now(), samples: 0, rate: 0 };
    this.stream = new ScopeStream({
      onSamples: (name, t, v, dropped) => this.samples(name, t, v, dropped),
      onState: (state, why) => this.linkState(state, why),
      onReply: (msg) => this.reply(msg),
    });
    this.controls();
    this.calc = new CalcPanel(this);
  }

  /** Take a new channel list (a derived channel came or went): selects follow it. */
  setCatalog(catalog) {
    this.catalog = catalog;
    this.byName = new Map(catalog.map((c) => [c.name, c]));
    if (this.trigger.channel && !this.byName.has(this.trigger.channel)) this.trigger.channel = "";
    for (const plot of this.plots) {
      for (const name of plot.channels) if (!this.byName.has(name)) plot.remove(name);
      plot.fillSelect();
    }
    this.channelsChanged();
    this.calc?.fill();
  }

  async reloadCatalog() {
    const response = await fetch("/api/scope/channels", { cache: "no-store" });
    if (response.ok) this.setCatalog((await response.json()).channels);
  }

  channelInfo(name) {
    return this.byName.get(name);
  }

  get timebaseMs() {
    return Number($("#timebase").value);
  }

  get span() {
    return (this.timebaseMs * 10) / 1000;
  }

  addPlot(channels = []) {
    const plot = new Plot(this, this.nextPlot++);
    $("#plots").append(plot.root);
    this.plots.push(plot);
    for (const name of channels) plot.add(name);
    return plot;
  }

  removePlot(plot) {
    this.plots = this.plots.filter((p) => p !== plot);
    plot.root.remove();
    this.channelsChanged();
  }

  /** Every channel shown (plots, then the trigger's), without repeats. */
  shownChannels() {
    return [...new Set(this.plots.flatMap((p) => p.channels))];
  }

  channelsChanged() {
    const wanted = new Set(this.shownChannels());
    if (this.trigger.channel) wanted.add(this.trigger.channel);
    for (const name of this.rings.keys()) if (!wanted.has(name)) this.rings.delete(name);
    for (const name of wanted) {
      if (!this.rings.has(name)) this.rings.set(name, new Ring(BUFFER_S * MAX_RATE_HZ));
    }
    this.stream.subscribe([...wanted]);
    this.fillTriggerChannels();
  }

  samples(name, times, values, dropped) {
    const ring = this.rings.get(name);
    if (!ring) return;
    ring.push(times, values);
    ring.dropped += dropped;
    this.stats.samples += times.length;
  }

  reply(msg) {
    if (msg.type !== "error") return;
    this.status(`refused: ${msg.code}: ${msg.message}`);
    // A derived channel was removed elsewhere: drop it and subscribe to the rest.
    if (msg.code === "UNKNOWN_CHANNEL") this.reloadCatalog();
  }

  linkState(state, why) {
    // Whatever arrives after a dropped link is not joined to what came before it.
    if (state !== "live") for (const ring of this.rings.values()) ring.markGap();
    const chip = $("#link-state");
    chip.textContent = state;
    chip.className = `chip ${state === "live" ? "ok" : "fault"}`;
    chip.title = why;
  }

  status(text) {
    $("#scope-message").textContent = text;
  }

  // -- view --------------------------------------------------------------------------------

  newest() {
    let t = -Infinity;
    for (const name of this.shownChannels()) {
      const ring = this.rings.get(name);
      if (ring && ring.n) t = Math.max(t, ring.lastTime());
    }
    return t === -Infinity ? 0 : t;
  }

  view() {
    const span = this.span;
    const trig = this.trigger;
    let v;
    if (this.frozen) v = { ...this.frozen };
    else if (trig.mode === "normal" && trig.time !== null) v = { ...trig.window(span), ref: trig.time };
    else {
      const t1 = this.newest();
      v = { t0: t1 - span, t1, ref: t1 };
    }
    v.cursors = this.cursors;
    v.trigger = trig.mode !== "off" && trig.time !== null
      ? { time: trig.time, level: trig.level, channel: trig.channel } : null;
    return v;
  }

  freeze(by, range) {
    this.frozen = range;
    this.frozenBy = by;
    this.syncButtons();
  }

  pause() {
    if (this.frozen) this.resume();
    else this.freeze("pause", { ...(this.lastView || this.view()) });
  }

  resume() {
    this.frozen = null;
    this.frozenBy = null;
    if (this.trigger.state === "fired") this.trigger.arm(this.rings.get(this.trigger.channel));
    this.syncButtons();
  }

  zoomAt(t, factor) {
    const v = this.lastView || this.view();
    const span = Math.min(BUFFER_S, Math.max(2e-4, (v.t1 - v.t0) * factor));
    const f = (t - v.t0) / (v.t1 - v.t0);
    this.freeze("zoom", { t0: t - f * span, t1: t - f * span + span, ref: v.ref });
  }

  zoomTo(t0, t1) {
    if (t1 - t0 < 2e-4) return;
    const v = this.lastView || this.view();
    this.freeze("zoom", { t0, t1, ref: v.ref });
  }

  setCursor(which, t) {
    this.cursors[which] = t;
  }

  syncButtons() {
    $("#pause").textContent = this.frozen ? "Resume" : "Pause";
    $("#pause").classList.toggle("primary", !!this.frozen);
    const mode = this.frozen ? (this.frozenBy === "zoom" ? "zoomed" : this.frozenBy) : "live";
    $("#view-state").textContent = mode;
  }

  frame() {
    const { profile, trigger: trig } = this;
    const started = performance.now();
    profile.add("receive", this.stream.receiveMs);
    this.stream.receiveMs = 0;
    if (trig.mode !== "off" && trig.update(this.rings.get(trig.channel), this.span)) {
      if (trig.mode === "single") this.freeze("trigger", { ...trig.window(this.span), ref: trig.time });
    }
    const view = this.view();
    this.lastView = view;
    profile.add("trigger", performance.now() - started);
    for (const plot of this.plots) plot.draw(view, profile);
    const now = performance.now();
    this.drawMs = this.drawMs * 0.9 + (now - started) * 0.1;
    if (now - this.stats.at >= 500) {
      this.stats.rate = (this.stats.samples * 1000) / (now - this.stats.at);
      this.stats = { at: now, samples: 0, rate: this.stats.rate };
      this.readouts(view);
      profile.add("readouts", performance.now() - now);
    }
    profile.endFrame();
    requestAnimationFrame(() => this.frame());
  }

  readouts(view) {
    const trig = this.trigger;
    $("#trig-state").textContent = trig.mode === "off" ? "off" : `${trig.state} (${trig.count})`;
    $("#trig-state").className = `chip ${trig.state === "armed" ? "mode" : trig.state === "fired" ? "ok" : ""}`;
    let dropped = 0;
    let held = 0;
    let seconds = 0;
    for (const ring of this.rings.values()) {
      dropped += ring.dropped;
      held = Math.max(held, ring.length);
      if (ring.n) seconds = Math.max(seconds, ring.lastTime() - ring.time(ring.first));
    }
    $("#scope-status").textContent =
      `${Math.round(this.stats.rate)} samples/s · ${this.stream.frames} frames · ` +
      `buffer ${held} samples, ${seconds.toFixed(1)} s (of ${BUFFER_S} s at 2 kHz) · ` +
      `dropped ${dropped} · draw ${this.drawMs.toFixed(2)} ms`;
    this.cursorTable(view);
  }

  cursorTable(view) {
    const { a, b } = this.cursors;
    const ms = (t) => (t === null ? "–" : `${((t - view.ref) * 1000).toFixed(3)} ms`);
    const dt = a !== null && b !== null ? b - a : null;
    $("#cursor-times").textContent =
      `A ${ms(a)} · B ${ms(b)} · Δt ${dt === null ? "–" : `${(dt * 1000).toFixed(3)} ms`}` +
      (dt ? ` · 1/Δt ${formatValue(1 / Math.abs(dt))} Hz` : "");
    const at = (ring, t) => (t === null || !ring || !ring.n ? NaN : ring.value(ring.nearest(t)));
    const rows = this.shownChannels().map((name) => {
      const ring = this.rings.get(name);
      const va = at(ring, a);
      const vb = at(ring, b);
      const tr = document.createElement("tr");
      tr.dataset.channel = name;
      for (const text of [name, formatValue(va), formatValue(vb), formatValue(vb - va)]) {
        const td = document.createElement("td");
        td.textContent = text;
        tr.append(td);
      }
      return tr;
    });
    $("#cursor-table tbody").replaceChildren(...rows);
  }

  // -- export ------------------------------------------------------------------------------

  /** The visible window as CSV: one row per board time, one column per channel. */
  csv() {
    const view = this.lastView || this.view();
    const names = this.shownChannels().filter((n) => this.rings.has(n));
    const rings = names.map((n) => this.rings.get(n));
    const idx = rings.map((r) => r.lowerBound(view.t0));
    const end = rings.map((r) => r.lowerBound(view.t1));
    const lines = [["time_s", ...names].join(",")];
    // Channels of one board share time stamps; other boards' samples get rows of their own.
    for (;;) {
      let t = Infinity;
      for (let k = 0; k < rings.length; k++) if (idx[k] < end[k]) t = Math.min(t, rings[k].time(idx[k]));
      if (t === Infinity) break;
      const row = [String(t)];
      let values = 0;
      for (let k = 0; k < rings.length; k++) {
        const v = idx[k] < end[k] && rings[k].time(idx[k]) === t ? rings[k].value(idx[k]++) : NaN;
        // A gap marker (NaN) is no sample: an empty cell, and no row when all are gaps.
        row.push(v === v ? String(v) : "");
        if (v === v) values++;
      }
      if (values) lines.push(row.join(","));
    }
    return `${lines.join("\n")}\n`;
  }

  exportCsv() {
    const blob = new Blob([this.csv()], { type: "text/csv" });
    const a = document.createElement("a");
    a.href = URL.createObjectURL(blob);
    a.download = `scope-${new Date().toISOString().replace(/[:.]/g, "-")}.csv`;
    document.body.append(a);
    a.click();
    a.remove();
    setTimeout(() => URL.revokeObjectURL(a.href), 1000);
  }

  // -- controls ----------------------------------------------------------------------------

  fillTriggerChannels() {
    const select = $("#trig-channel");
    const current = this.trigger.channel;
    const names = [...new Set([...this.shownChannels(), ...(current ? [current] : [])])];
    select.replaceChildren(...names.map((n) => new Option(n, n, false, n === current)));
    if (!current && names.length) {
      this.trigger.channel = names[0];
      select.value = names[0];
    }
  }

  controls() {
    const tb = $("#timebase");
    tb.replaceChildren(...TIMEBASES_MS.map((ms) => new Option(`${ms} ms/div`, String(ms), false, ms === 100)));
    tb.addEventListener("change", () => {
      if (this.frozen) {
        const mid = (this.frozen.t0 + this.frozen.t1) / 2;
        this.frozen = { ...this.frozen, t0: mid - this.span / 2, t1: mid + this.span / 2 };
      }
    });
    $("#add-plot").addEventListener("click", () => this.addPlot());
    $("#pause").addEventListener("click", () => this.pause());
    $("#export").addEventListener("click", () => this.exportCsv());
    $("#clear-cursors").addEventListener("click", () => (this.cursors = { a: null, b: null }));
    const trig = this.trigger;
    const sync = () => {
      trig.mode = $("#trig-mode").value;
      trig.slope = $("#trig-slope").value;
      const level = Number($("#trig-level").value);
      trig.level = Number.isFinite(level) ? level : 0;
      const pre = Number($("#trig-pre").value);
      trig.pre = Number.isFinite(pre) ? Math.min(1, Math.max(0, pre / 100)) : 0.25;
      const channel = $("#trig-channel").value;
      const changed = channel !== trig.channel;
      trig.channel = channel;
      if (changed) this.channelsChanged();
      if (this.frozenBy === "trigger") this.resume();
      trig.arm(this.rings.get(trig.channel));
    };
    for (const id of ["#trig-mode", "#trig-slope", "#trig-level", "#trig-pre", "#trig-channel"]) {
      $(id).addEventListener("change", sync);
    }
    $("#trig-arm").addEventListener("click", sync);
    window.addEventListener("keydown", (e) => {
      if (e.target.closest("input, select, textarea")) return;
      if (e.key === "p") this.pause();
    });
    this.syncButtons();
  }
}

async function main() {
  const response = await fetch("/api/scope/channels", { cache: "no-store" });
  if (!response.ok) {
    $("#scope-message").textContent = `channel list refused (${response.status}): open the console's URL with its token`;
    return;
  }
  const body = await response.json();
  const scope = new Scope(body.channels);
  const asked = new URLSearchParams(location.search).get("channels");
  const first = body.channels.find((c) => c.key === "position");
  scope.addPlot(asked ? asked.split(",").filter((n) => scope.channelInfo(n)) : first ? [first.name] : []);
  // A handle for debugging from the browser console (and for the page's tests).
  window.jimiScope = scope;
  requestAnimationFrame(() => scope.frame());
}

main();
