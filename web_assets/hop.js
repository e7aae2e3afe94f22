// The hop panel: start and stop the balance controller (operator only, checked again on the
// server: console/hop_panel.py) and watch its run: vertical and horizontal GRF, CoM height,
// forward position and speed, and energy per hop, from the `hop` messages (30 a second), then
// the final report (`hop_report`, the `jimi hop` keys). Everyone sees the plots.

import { h, setText, fmtFloat } from "./dom.js";
import { describeError } from "./board_panel.js";
import { StripChart } from "./hop_plot.js";

/** The report keys shown first (the `jimi hop` contract), then everything else. */
const REPORT_KEYS = ["fell", "hop_hz", "stance_fraction", "peak_grf_bw", "mean_speed_mps",
  "apex_height_m", "peak_torque_nm", "peak_speed_rad_s", "rotor_energy_j_per_hop",
  "spring_energy_j_per_hop", "electrical_energy_j_per_m", "ended"];

export class HopPanel {
  constructor(app, status) {
    this.app = app;
    this.status = status;
    this.running = false;
    this.starting = false;
    this.charts = {
      grf: new StripChart("GRF", "N", [
        { key: "grf_z", label: "vertical" }, { key: "grf_x", label: "horizontal" },
        { key: "grf_z_des", label: "vertical desired" }]),
      height: new StripChart("CoM height", "m", [{ key: "com_z", label: "z" }]),
      forward: new StripChart("CoM forward", "m, m/s", [
        { key: "com_x", label: "position" }, { key: "com_vx", label: "speed" }]),
      energy: new StripChart("energy per hop", "J", [
        { key: "rotor_j", label: "rotor" }, { key: "spring_j", label: "spring" },
        { key: "electrical_j", label: "electrical" }], { bars: true }),
    };
    this.el = this.build();
    this.dirty = false;
    this.setRunning(status.running);
    if (status.last_report) this.showReport(status.last_report, "last run");
    this.timer = setInterval(() => this.redraw(), 50);
  }

  build() {
    const lim = this.status.limits;
    const input = (name, value, [lo, hi], step) => h("input", {
      type: "number", name, value, min: lo, max: hi, step, class: "num", size: 6 });
    this.speed = input("speed_mps", 0, lim.speed_mps, 0.1);
    this.seconds = input("seconds", 20, lim.seconds, 1);
    this.startBtn = h("button", { type: "button", class: "move", onclick: () => this.start() }, "Start hop");
    this.stopBtn = h("button", { type: "button", class: "stop", onclick: () => this.stop() }, "Stop hop");
    this.state = h("span", { class: "hop-state chip" }, "idle");
    const mocap = this.status.mocap ? `motion capture ${this.status.mocap}` : "no motion capture";
    this.mocapText = h("span", { class: this.status.mocap ? "muted" : "hop-warn" }, mocap);
    this.report = h("table", { class: "grid hop-report" });
    const scenario = this.status.scenario ?? "none (the console's mount cannot hop)";
    return h("section", { id: "hop-panel", class: "card hop" },
      h("h2", {}, "Hop ", h("span", { class: "muted" }, `scenario ${scenario} · `), this.mocapText),
      h("div", { class: "hop-bar" },
        h("label", {}, "speed [m/s] ", this.speed), h("label", {}, "seconds ", this.seconds),
        this.startBtn, this.stopBtn, this.state),
      h("div", { class: "hop-plots" }, ...Object.values(this.charts).map((c) => c.canvas)),
      this.report);
  }

  onMessage(msg) {
    if (msg.type === "hop") {
      if (msg.started) for (const chart of Object.values(this.charts)) chart.clear();
      const p = msg.plot;
      if (p && p.t.length) {
        for (const key of ["grf", "height", "forward"]) this.charts[key].push(p.t, p);
      }
      const e = msg.energy;
      if (e && e.t.length) this.charts.energy.push(e.t, e);
      this.dirty = true;
      this.setRunning(msg.running);
    } else if (msg.type === "hop_report") {
      this.setRunning(false);
      this.showReport(msg.report, msg.reason);
    } else if (msg.type === "control") {
      this.setRunning(this.running);
    }
  }

  setRunning(running) {
    this.running = running;
    const operator = this.app.isOperator;
    const busy = running || this.starting;
    this.startBtn.disabled = busy || !operator || !this.status.mocap || !this.status.scenario;
    this.stopBtn.disabled = !running || !operator;
    setText(this.state, running ? "hopping" : this.starting ? "starting…" : "idle");
    this.state.classList.toggle("armed", running);
    this.el.dataset.state = running ? "running" : "idle";
  }

  async start() {
    const speed = Number(this.speed.value), seconds = Number(this.seconds.value);
    // The controller's process takes about a second to hold the boards: say so meanwhile
    // (every redraw of the state keeps saying it until the reply).
    this.starting = true;
    this.setRunning(this.running);
    const reply = await this.app.conn.request("hop_start", { speed_mps: speed, seconds });
    this.starting = false;
    this.setRunning(this.running || reply.ok);
    if (!reply.ok) this.app.notice("error", describeError("Start hop", reply.error));
    else {
      this.report.replaceChildren();
      this.app.notice("info", `hop run started: ${reply.result.scenario}, ${seconds} s at ${speed} m/s`);
    }
  }

  async stop() {
    const reply = await this.app.conn.request("hop_stop");
    if (!reply.ok) this.app.notice("error", describeError("Stop hop", reply.error));
    else this.app.notice("info", `hop run stopped; STOP sent to ${reply.result.stopped.join(", ")}`);
  }

  showReport(report, reason) {
    const cell = (v) => {
      if (v === null || v === undefined) return "—";
      if (typeof v === "number") return fmtFloat(v, 3);
      if (typeof v === "object") return Object.entries(v).map(([k, x]) => `${k} ${cell(x)}`).join(", ");
      return String(v);
    };
    const keys = [...REPORT_KEYS.filter((k) => k in report), ...("error" in report ? ["error"] : [])];
    this.report.replaceChildren(
      h("caption", {}, `report (${reason ?? "ended"})`),
      ...keys.map((k) => h("tr", { dataset: { key: k } }, h("th", {}, k), h("td", { class: "num" }, cell(report[k])))));
  }

  redraw() {
    if (!this.dirty) return;
    this.dirty = false;
    for (const chart of Object.values(this.charts)) chart.draw();
  }

  /** Points held by each chart (tests read it). */
  counts() {
    return Object.fromEntries(Object.entries(this.charts).map(([k, c]) => [k, c.count()]));
  }
}

/** Build the panel once the console page is up (app.js exposes it as window.jimiConsole). */
async function start() {
  const app = window.jimiConsole;
  const slot = document.getElementById("hop");
  if (!app || !app.conn || !slot) {
    setTimeout(start, 50);
    return;
  }
  const reply = await fetch("/api/hop");
  if (!reply.ok) {
    slot.replaceWith(h("div", { class: "notice error" }, `hop panel: HTTP ${reply.status}`));
    return;
  }
  const panel = new HopPanel(app, await reply.json());
  const conn = app.conn;
  const onMessage = conn.onMessage;
  conn.onMessage = (msg) => {
    onMessage(msg);
    panel.onMessage(msg);
  };
  slot.replaceWith(panel.el);
  window.jimiHop = panel;
}

start();
