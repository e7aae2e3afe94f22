// One board's "HypoSEA Observer" block, after the seed's panel: Mode and setpoints, the
// observer's parameters (the console's belief, Load Cfg / Save Cfg / Apply), the estimated
// values, and every power term and balance as a number and a signed bar centred on zero.
//
// Mode joystick points the page's jog (web_assets/jog.js: keys, on-screen stick, gamepad,
// each with its deadman) at this board: the stick then moves its output desired position
// through the same jog lease, whose rate and range the console limits. Another mode, sent
// from any panel, gives the stick back to every board.

import { h, setText, fmtFloat, labelWithUnit } from "./dom.js";

const MODE_LABELS = {
  joystick: "joystick",
  sine_bounce: "sine bounce",
  torque: "torque",
  hold: "hold",
};
const SCALES = [["auto", "auto"], ["1", "±1 W"], ["10", "±10 W"], ["100", "±100 W"], ["1000", "±1 kW"]];
// Auto scale: the largest |term| seen, forgotten slowly (about 3 s at 25 Hz) so one spike
// does not flatten the bars for long.
const AUTO_DECAY = 0.985;
const AUTO_FLOOR_W = 0.01;
const FILE_FORMAT = "jimi-observer-params";

/** Describe a refused request (same wording as the board panel). */
function refusal(what, error) {
  const field = error.field ? `, field ${error.field}` : "";
  return `${what}: refused ${error.code}${field} — ${error.message}`;
}

export class ObserverPanel {
  constructor(schema, boardName, board) {
    this.schema = schema.observer;
    this.name = boardName;
    this.board = board; // the BoardPanel: its say(), act() and operator buttons
    this.inputs = new Map();
    this.estimateCells = new Map();
    this.bars = new Map();
    this.autoScale = AUTO_FLOOR_W;
    this.held = null; // the parameters the console's observer uses now
    this.truth = null;
    this.el = this.build();
  }

  // -- building ------------------------------------------------------------------------------

  build() {
    return h("section", { class: "observer-slot observer", dataset: { board: this.name } },
      h("h3", {}, "HypoSEA Observer"),
      h("div", { class: "observer-body" },
        h("div", { class: "obs-col" }, this.buildMode(), this.buildParams()),
        h("div", { class: "obs-col" }, this.buildEstimates()),
        h("div", { class: "obs-col power-col" }, this.buildPower())));
  }

  buildMode() {
    this.mode = h("select", { class: "obs-mode" }, this.schema.modes.map((m) =>
      h("option", { value: m }, MODE_LABELS[m] ?? m)));
    this.mode.value = "hold";
    this.qe = h("input", { type: "text", inputmode: "decimal", value: "0.00000", title: "desired deflection [rad] (torque mode without a torque)" });
    this.torque = h("input", { type: "text", inputmode: "decimal", value: "0", title: "desired spring torque [Nm] (torque mode)" });
    this.desPos = h("output", { class: "num" }, "—");
    const row = (label, el) => h("label", { class: "cfg-row" }, h("span", { class: "cfg-label" }, label), el);
    return h("div", { class: "cfg-grid obs-mode-grid" },
      row("Mode", this.mode), row("Desired q_e [rad]", this.qe), row("Desired Torque [Nm]", this.torque),
      row("Output Des-pos [counts]", this.desPos),
      h("div", { class: "button-row" },
        this.board.button("Send mode", () => this.sendMode(), { operator: true, title: "send the Mode's setpoint (MOVE first)" })));
  }

  buildParams() {
    this.fileInput = h("input", { type: "file", accept: ".json,application/json", hidden: true,
      onchange: (e) => this.loadFile(e.target.files[0]) });
    const rows = this.schema.params.map((p) => {
      const el = h("input", { type: "text", inputmode: "decimal", autocomplete: "off", spellcheck: "false",
        id: `${this.name}-obs-${p.key}`, dataset: { param: p.key } });
      el.addEventListener("input", () => this.markEdits());
      this.inputs.set(p.key, el);
      return h("label", { class: "cfg-row", for: el.id, dataset: { param: p.key } },
        h("span", { class: "cfg-label" }, labelWithUnit(p.label, p.unit)), el);
    });
    this.truthButton = this.board.button("Use emulator truth", () => this.useTruth(),
      { operator: true, title: "the embedded emulator's true parameters" });
    this.truthButton.hidden = true;
    return h("div", { class: "obs-params" },
      h("div", { class: "button-row" },
        this.board.button("Load Cfg", () => this.fileInput.click(), { title: "read observer parameters (JSON) into the editor" }),
        this.board.button("Save Cfg", () => this.saveFile(), { title: "download the edited observer parameters as JSON" })),
      h("div", { class: "cfg-grid" }, rows),
      h("div", { class: "button-row" },
        this.board.button("Apply", () => this.apply(), { operator: true, cls: "primary", title: "the observer uses the edited parameters" }),
        this.board.button("Revert", () => this.fill(this.held)), this.truthButton),
      this.fileInput);
  }

  buildEstimates() {
    const rows = this.schema.estimates.map((e) => {
      const cell = h("td", { class: "num" }, "—");
      this.estimateCells.set(e.key, cell);
      return h("tr", { dataset: { estimate: e.key } }, h("th", {}, e.label), cell, h("td", { class: "unit" }, e.unit));
    });
    this.settled = h("span", { class: "chip" }, "no estimate");
    return h("div", {}, h("h3", {}, "Estimated values ", this.settled),
      h("table", { class: "kv estimates num" }, h("tbody", {}, rows)));
  }

  buildPower() {
    this.scale = h("select", { class: "power-scale", title: "bar scale" },
      SCALES.map(([value, label]) => h("option", { value }, label)));
    this.scaleText = h("span", { class: "muted num" }, "");
    const groups = this.schema.power_groups.map((g) => h("tbody", { dataset: { group: g.name } },
      h("tr", { class: "group" }, h("th", { colspan: 3 }, g.name)),
      g.terms.map((t) => this.barRow(t))));
    const errors = h("tbody", { dataset: { group: "errors" } },
      h("tr", { class: "group" }, h("th", { colspan: 3 }, "Balance errors")),
      this.schema.errors.map((t) => this.barRow(t, t.key === "total" ? "total" : "error")));
    return h("div", {},
      h("div", { class: "power-head" }, h("h3", {}, "Power [W]"), h("div", { class: "spacer" }),
        this.scaleText, h("label", { class: "muted" }, "scale ", this.scale)),
      h("table", { class: "power" }, groups, errors),
      h("p", { class: "muted model-note" },
        "The observer's link is a single pendulum on the actuator (the bench). On JIMI's leg the "
        + "links are coupled, so the Link and Total errors also carry what that model leaves out."));
  }

  barRow(term, cls = "") {
    const fill = h("div", { class: "fill" });
    const value = h("td", { class: "num" }, "—");
    this.bars.set(term.key, { fill, value });
    return h("tr", { class: cls, dataset: { term: term.key } },
      h("th", {}, term.label), value,
      h("td", { class: "bar-cell" }, h("div", { class: "bar" }, h("div", { class: "zero" }), fill)));
  }

  // -- updates ------------------------------------------------------------------------------

  /** The telemetry tick (25 Hz): estimates, power numbers and bars, the output desired position. */
  update(state) {
    const frame = state.frame;
    setText(this.desPos, frame ? Number(frame.values.req_targ_pos).toLocaleString("en-US") : "—");
    const obs = state.observer;
    const est = obs?.estimate;
    for (const [key, cell] of this.estimateCells) setText(cell, est ? fmtFloat(est[key], 5) : "—");
    const label = obs?.fault ? "FAULT" : !est ? "no estimate" : est.settled ? "settled" : "settling";
    setText(this.settled, label);
    this.settled.className = `chip ${obs?.fault ? "fault" : est?.settled ? "ok" : ""}`;
    if (obs?.fault) this.settled.title = obs.fault;
    this.drawBars(obs?.power);
  }

  drawBars(power) {
    let peak = 0;
    if (power) for (const key of this.bars.keys()) peak = Math.max(peak, Math.abs(power[key] ?? 0));
    this.autoScale = Math.max(AUTO_FLOOR_W, peak, this.autoScale * AUTO_DECAY);
    const fixed = Number(this.scale.value);
    const scale = Number.isFinite(fixed) && fixed > 0 ? fixed : this.autoScale;
    setText(this.scaleText, `±${fmtFloat(scale, scale < 1 ? 3 : 1)} W`);
    for (const [key, { fill, value }] of this.bars) {
      const v = power ? power[key] : null;
      setText(value, fmtFloat(v, 5));
      const share = v === null || v === undefined ? 0 : Math.min(Math.abs(v) / scale, 1);
      // Half the bar is each sign: a positive value grows right from the centre line.
      fill.style.width = `${(share * 50).toFixed(2)}%`;
      fill.style.left = `${(v >= 0 ? 50 : 50 - share * 50).toFixed(2)}%`;
      fill.classList.toggle("neg", v < 0);
      fill.classList.toggle("clipped", v !== null && Math.abs(v) > scale);
    }
  }

  /** The console's belief (a reply or an ``observer_params`` broadcast). */
  setParams(result) {
    const edited = this.held !== null && this.editedKeys().length > 0;
    this.held = result.params;
    this.truth = result.truth;
    this.truthButton.hidden = !result.truth;
    if (!edited) this.fill(result.params);
    else this.markEdits();
  }

  fill(params) {
    if (!params) return;
    for (const [key, el] of this.inputs) if (key in params) el.value = String(params[key]);
    this.markEdits();
  }

  /** Parse the editor; {params} or {errors}. */
  read() {
    const params = {};
    const errors = [];
    for (const [key, el] of this.inputs) {
      const text = el.value.trim().replace(/[,_\s]/g, "");
      const value = text === "" ? NaN : Number(text);
      if (!Number.isFinite(value)) errors.push(`${key}: "${el.value}" is not a number`);
      else params[key] = value;
      el.classList.toggle("invalid", !Number.isFinite(value));
    }
    return errors.length ? { errors } : { params };
  }

  editedKeys() {
    if (!this.held) return [];
    return [...this.inputs].filter(([key, el]) => Number(el.value.replace(/[,_\s]/g, "")) !== this.held[key]).map(([key]) => key);
  }

  markEdits() {
    const edited = new Set(this.editedKeys());
    for (const [key, el] of this.inputs) el.classList.toggle("edited", edited.has(key));
  }

  // -- actions ------------------------------------------------------------------------------

  async request(type, what, fields = {}) {
    this.board.say(`${what}…`);
    const reply = await this.board.app.conn.request(type, { board: this.name, ...fields });
    if (reply.ok) this.board.say(`${what}: ok`, "ok");
    else this.board.say(refusal(what, reply.error), "error");
    return reply;
  }

  async apply() {
    const { params, errors } = this.read();
    if (errors) {
      this.board.say(`Apply: not sent — ${errors.join("; ")}`, "error");
      return;
    }
    const reply = await this.request("write_observer_params", "Apply observer parameters", { params });
    if (reply.ok) {
      this.held = null; // take the console's values as they are now
      this.setParams(reply.result);
    } else if (reply.error.field) {
      this.inputs.get(reply.error.field)?.classList.add("invalid");
    }
  }

  async useTruth() {
    const reply = await this.request("use_emulator_truth", "Use emulator truth");
    if (reply.ok) {
      this.held = null;
      this.setParams(reply.result);
    }
  }

  async sendMode() {
    const mode = this.mode.value;
    const fields = { mode };
    if (mode === "torque") {
      const torque = this.torque.value.trim();
      const qe = this.qe.value.trim();
      const value = Number(torque !== "" && Number(torque) !== 0 ? torque : qe);
      if (!Number.isFinite(value)) {
        this.board.say("Send mode: desired torque and q_e must be numbers", "error");
        return;
      }
      if (torque !== "" && Number(torque) !== 0) fields.torque_nm = value;
      else fields.q_e = value;
    }
    const reply = await this.request("observer_mode", `Mode ${MODE_LABELS[mode]}`, fields);
    const jog = this.board.app.jog;
    if (reply.ok && jog) {
      if (mode === "joystick") {
        jog.focus(this.name);
        jog.limits[this.name] = reply.result.limits;
        this.board.say(`Mode joystick: ok — hold the deadman (Shift + arrows, the stick, a gamepad shoulder) to move ${this.name}`, "ok");
      } else if (jog.only === this.name) {
        jog.focus(null);
      }
    }
    if (reply.ok && reply.result.q_e !== undefined) {
      this.qe.value = fmtFloat(reply.result.q_e, 5);
      this.torque.value = fmtFloat(reply.result.torque_nm, 3);
    }
  }

  saveFile() {
    const { params, errors } = this.read();
    if (errors) {
      this.board.say(`Save Cfg: ${errors.join("; ")}`, "error");
      return;
    }
    const file = { format: FILE_FORMAT, version: 1, board: this.name, params };
    const blob = new Blob([JSON.stringify(file, null, 2) + "\n"], { type: "application/json" });
    const link = h("a", { href: URL.createObjectURL(blob), download: `${this.name}-observer.json` });
    document.body.append(link);
    link.click();
    link.remove();
    setTimeout(() => URL.revokeObjectURL(link.href), 1000);
    this.board.say(`Save Cfg: downloaded ${this.name}-observer.json`, "ok");
  }

  async loadFile(file) {
    if (!file) return;
    this.fileInput.value = "";
    let doc;
    try {
      doc = JSON.parse(await file.text());
    } catch (err) {
      this.board.say(`Load Cfg ${file.name}: not JSON — ${err.message}`, "error");
      return;
    }
    // Our own file, or a plain object of name: number (as backend/observer writes JSON).
    const params = doc && doc.format === FILE_FORMAT ? doc.params : doc;
    const unknown = params && typeof params === "object" ? Object.keys(params).filter((k) => !this.inputs.has(k)) : ["(not an object)"];
    const bad = unknown.length ? [] : Object.entries(params).filter(([, v]) => typeof v !== "number" || !Number.isFinite(v)).map(([k]) => k);
    if (unknown.length || bad.length) {
      const why = unknown.length ? `unknown parameter(s) ${unknown.join(", ")}` : `not a number: ${bad.join(", ")}`;
      this.board.say(`Load Cfg ${file.name}: refused, ${why}; nothing changed`, "error");
      return;
    }
    this.fill(params);
    this.board.say(`Load Cfg: ${file.name} in the editor — press Apply to use it`, "ok");
  }
}
