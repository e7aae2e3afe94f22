// One board's panel, after the seed's "Motor Board Viewer": identity, MOVE/STOP, config
// editor with file and flash actions, live telemetry, derived flows, faults, link counters,
// and the HypoSEA observer (observer_panel.js).

import { h, setText, fmtInt, fmtFloat, labelWithUnit } from "./dom.js";
import { ConfigForm } from "./config_form.js";
import { ObserverPanel } from "./observer_panel.js";

const COUNTERS = [
  ["telemetry_hz", "Telemetry", "Hz", (v) => fmtFloat(v, 1)],
  ["frames", "Frames", "", fmtInt],
  ["lost", "Lost", "", fmtInt],
  ["duplicates", "Duplicates", "", fmtInt],
  ["reordered", "Reordered", "", fmtInt],
  ["malformed", "Malformed", "", fmtInt],
  ["retries", "Retries", "", fmtInt],
  ["timeouts", "Timeouts", "", fmtInt],
  ["refused", "Refused", "", fmtInt],
  ["rtt_p50_us", "RTT p50", "µs", (v) => fmtFloat(v, 0)],
  ["rtt_p99_us", "RTT p99", "µs", (v) => fmtFloat(v, 0)],
];

/** Text of a refused request: the code and field exactly as the board (or console) said. */
export function describeError(what, error) {
  const source = error.source === "board" ? "board refused" : "refused";
  const field = error.field ? `, field ${error.field}` : "";
  return `${what}: ${source} ${error.code}${field} — ${error.message}`;
}

export class BoardPanel {
  constructor(schema, board, app) {
    this.schema = schema;
    this.name = board.name;
    this.app = app;
    this.form = new ConfigForm(schema, board.name);
    this.cells = new Map();
    this.faultCells = new Map();
    this.counterCells = new Map();
    this.derivedCells = new Map();
    this.operatorButtons = [];
    this.el = this.build(board);
    if (board.config) this.form.setBoardConfig(board.config, { replaceEdits: true });
  }

  // -- building ----------------------------------------------------------------------------

  button(label, onclick, { operator = false, cls = "", title = "" } = {}) {
    const el = h("button", { type: "button", class: cls, title, onclick }, label);
    if (operator) this.operatorButtons.push(el);
    return el;
  }

  build(board) {
    const slug = this.name.replace(/[^A-Za-z0-9_-]/g, "_");
    this.status = h("div", { class: "status", role: "status" });
    this.chips = h("div", { class: "chips" });
    this.moveButton = this.button("MOVE", () => this.act("move", "MOVE"), {
      operator: true, cls: "move big", title: "arm the board and hold it (operator only)",
    });
    const stop = this.button("STOP", () => this.stop(), {
      cls: "stop big", title: "emergency stop this board (anyone; Space/Esc stops all)",
    });
    return h("article", { class: "board card", id: `board-${slug}`, dataset: { board: this.name } },
      h("header", { class: "board-head" },
        h("h2", {}, "Motor Board Viewer: ", h("span", { class: "board-name" }, this.name)),
        this.chips, h("div", { class: "spacer" }), this.moveButton, stop),
      this.status,
      h("div", { class: "board-body" },
        this.buildConfig(board), this.buildTelemetry(), this.buildSide()),
      this.buildObserver());
  }

  buildObserver() {
    this.observer = new ObserverPanel(this.schema, this.name, this);
    return this.observer.el;
  }

  buildConfig(board) {
    const fields = this.schema.config_fields;
    const header = fields.filter((f) => f.header !== null).sort((a, b) => a.header - b.header);
    const rest = fields.filter((f) => f.header === null);
    this.cells.set("hyposea_pos", h("output", { class: "num" }, "—"));
    this.fileInput = h("input", { type: "file", accept: ".json,application/json", hidden: true,
      onchange: (e) => this.loadFile(e.target.files[0]) });
    this.diffBox = h("div", { class: "config-diff", hidden: true });
    return h("section", { class: "col config" },
      h("dl", { class: "identity" },
        h("dt", {}, "IP address"), h("dd", { class: "num" }, `${board.host}:${board.port}`),
        h("dt", {}, "Board name"), h("dd", {}, this.name),
        h("dt", {}, "Firmware"), this.firmware = h("dd", { class: "num firmware" }, board.firmware_version ?? "no answer")),
      h("div", { class: "cfg-grid header-fields" }, header.map((f) => this.form.row(f)),
        h("label", { class: "cfg-row" }, h("span", { class: "cfg-label" }, "HypoSEA Pos. [counts]"),
          this.cells.get("hyposea_pos"))),
      h("h3", {}, "Configuration"),
      h("div", { class: "cfg-grid" }, rest.map((f) => this.form.row(f))),
      h("div", { class: "button-row" },
        this.button("Send Config", () => this.sendConfig(), { operator: true, cls: "primary" }),
        this.button("Request Cfg", () => this.requestConfig()),
        this.button("Display Config", () => this.toggleDiff())),
      h("div", { class: "button-row" },
        this.button("Load Config", () => this.fileInput.click(), { title: "read a JSON config file into the editor" }),
        this.button("Save Config", () => this.saveFile(), { title: "download the edited config as JSON" }),
        this.button("Save to flash", () => this.act("save_flash", "Save to flash"), { operator: true }),
        this.button("Load from flash", () => this.loadFlash(), { operator: true })),
      this.fileInput, this.diffBox);
  }

  buildTelemetry() {
    const rows = this.schema.telemetry_fields.map((f) => {
      const cell = h("td", { class: "num" }, "—");
      this.cells.set(f.name, cell);
      return h("tr", { dataset: { field: f.name } }, h("th", {}, labelWithUnit(f.label, f.unit)), cell);
    });
    const derived = this.schema.derived.map((d) => {
      const cell = h("td", { class: "num" }, "—");
      this.derivedCells.set(d.key, cell);
      return h("tr", { dataset: { field: d.key } }, h("th", {}, labelWithUnit(d.label, d.unit)), cell);
    });
    return h("section", { class: "col telemetry" },
      h("h3", {}, "Telemetry"), h("table", { class: "kv telemetry-table" }, h("tbody", {}, rows)),
      h("h3", {}, "Derived flows"), h("table", { class: "kv derived-table" }, h("tbody", {}, derived)));
  }

  buildSide() {
    const faults = this.schema.faults.map((f) => {
      const lamp = h("span", { class: "lamp" }, "0");
      this.faultCells.set(f.name, lamp);
      return h("li", { dataset: { fault: f.name } }, h("span", {}, `${f.label}?`), lamp);
    });
    const counters = COUNTERS.map(([key, label, unit]) => {
      const cell = h("td", { class: "num" }, "—");
      this.counterCells.set(key, cell);
      return h("tr", {}, h("th", {}, labelWithUnit(label, unit)), cell);
    });
    this.cmd = {
      mode: h("select", {}, this.schema.input_modes.map((m) => h("option", { value: m.name }, m.label))),
      position: h("input", { type: "text", inputmode: "numeric", value: "0", title: "position [counts]" }),
      torque: h("input", { type: "text", inputmode: "decimal", value: "0", title: "torque [Nm]" }),
      pwm: h("input", { type: "text", inputmode: "numeric", value: "0", title: "PWM offset [1e-4 duty]" }),
    };
    return h("section", { class: "col side" },
      h("div", { class: "faults-head" }, h("h3", {}, "Faults"),
        this.button("Clear", () => this.act("clear_faults", "Clear faults"), { operator: true })),
      h("ul", { class: "faults" }, faults),
      h("h3", {}, "Link"), h("table", { class: "kv counters" }, h("tbody", {}, counters)),
      h("h3", {}, "Setpoint"),
      h("div", { class: "cfg-grid command" },
        h("label", { class: "cfg-row" }, h("span", { class: "cfg-label" }, "Mode"), this.cmd.mode),
        h("label", { class: "cfg-row" }, h("span", { class: "cfg-label" }, "Position [counts]"), this.cmd.position),
        h("label", { class: "cfg-row" }, h("span", { class: "cfg-label" }, "Torque [Nm]"), this.cmd.torque),
        h("label", { class: "cfg-row" }, h("span", { class: "cfg-label" }, "PWM Offset [1e-4 duty]"), this.cmd.pwm)),
      h("div", { class: "button-row" },
        this.button("Send setpoint", () => this.sendCommand(), { operator: true })));
  }

  // -- updates from the server ---------------------------------------------------------------

  setOperator(isOperator) {
    for (const el of this.operatorButtons) {
      el.disabled = !isOperator;
      el.title = isOperator ? "" : "take control first";
    }
  }

  setConfig(config, opts) {
    this.form.setBoardConfig(config, opts);
    if (!this.diffBox.hidden) this.renderDiff();
  }

  updateTelemetry(state) {
    const frame = state.frame;
    if (frame) {
      const v = frame.values;
      for (const f of this.schema.telemetry_fields) {
        const value = v[f.name];
        const text = f.name === "temp_c" ? fmtFloat(value, 1)
          : f.unit === "bits" ? `0x${Number(value).toString(16).padStart(4, "0")}` : fmtInt(value);
        setText(this.cells.get(f.name), text);
      }
      setText(this.cells.get("hyposea_pos"), fmtInt(v.position));
      const active = new Set(frame.faults);
      for (const [name, lamp] of this.faultCells) {
        const on = active.has(name);
        setText(lamp, on ? "1" : "0");
        lamp.classList.toggle("on", on);
      }
    }
    if (state.online !== this.online) {
      this.setOnline(state.online);
      this.online = state.online;
    }
    this.renderChips(frame, state);
    for (const [key, cell] of this.derivedCells) {
      const value = state.derived[key];
      setText(cell, key === "latency_us" ? fmtFloat(value, 0) : fmtFloat(value, 5));
    }
    for (const [key, , , fmt] of COUNTERS) setText(this.counterCells.get(key), fmt(state.counters[key]));
    this.observer.update(state);
  }

  /** The board went quiet or came back: back, it may be another firmware (or the first answer). */
  async setOnline(online) {
    this.el.classList.toggle("offline", !online);
    if (!online || this.online === undefined) return;
    const reply = await fetch(`/api/boards/${encodeURIComponent(this.name)}`).then((r) => r.json()).catch(() => null);
    if (reply?.firmware_version !== undefined) setText(this.firmware, reply.firmware_version ?? "no answer");
  }

  renderChips(frame, state) {
    if (state.online === false) {
      // Nothing heard for a second: whatever the last frame said is not the board's state now.
      this.chips.dataset.key = "offline";
      this.chips.replaceChildren(h("span", { class: "chip fault offline" }, "OFFLINE"));
      return;
    }
    if (!frame) {
      this.chips.replaceChildren(h("span", { class: "chip fault" }, "NO TELEMETRY"));
      return;
    }
    const chips = [[frame.mode, "mode"]];
    for (const s of frame.state) chips.push([s, s === "ARMED" ? "armed" : ""]);
    if (state.holding) chips.push(["CONSOLE HOLDS", "armed"]);
    if (frame.faults.length) chips.push(["FAULT", "fault"]);
    // Telemetry older than half a second: Enable Bcast off, or the board went quiet.
    if (state.age_ms > 500) chips.push([`STALE ${(state.age_ms / 1000).toFixed(1)} s`, "fault"]);
    const key = chips.map((c) => c.join(":")).join("|");
    if (this.chips.dataset.key === key) return;
    this.chips.dataset.key = key;
    this.chips.replaceChildren(...chips.map(([text, cls]) => h("span", { class: `chip ${cls}` }, text)));
  }

  // -- actions -----------------------------------------------------------------------------

  say(text, level = "info") {
    this.status.textContent = text;
    this.status.dataset.level = level;
  }

  async act(type, what, fields = {}) {
    this.say(`${what}…`);
    const reply = await this.app.conn.request(type, { board: this.name, ...fields });
    if (reply.ok) this.say(`${what}: ok`, "ok");
    else this.say(describeError(what, reply.error), "error");
    return reply;
  }

  stop() {
    return this.act("stop", "STOP");
  }

  async sendConfig() {
    const { config, errors } = this.form.read();
    if (errors) {
      this.say(`Send Config: not sent — ${errors.map((e) => e.message).join("; ")}`, "error");
      return;
    }
    const reply = await this.act("write_config", "Send Config", { config });
    if (reply.ok) this.setConfig(reply.result.config, { replaceEdits: true });
  }

  async requestConfig() {
    const reply = await this.act("request_config", "Request Cfg");
    if (reply.ok) this.setConfig(reply.result.config, { replaceEdits: true });
  }

  async loadFlash() {
    const reply = await this.act("load_flash", "Load from flash");
    if (reply.ok) this.setConfig(reply.result.config, { replaceEdits: true });
  }

  async sendCommand() {
    const position = Number(this.cmd.position.value.replace(/[,_\s]/g, ""));
    const torque = Number(this.cmd.torque.value);
    const pwm = Number(this.cmd.pwm.value.replace(/[,_\s]/g, ""));
    if (!Number.isInteger(position) || !Number.isFinite(torque) || !Number.isInteger(pwm)) {
      this.say("Send setpoint: position and PWM must be integers, torque a number", "error");
      return;
    }
    await this.act("command", "Send setpoint",
      { mode: this.cmd.mode.value, position, torque_nm: torque, pwm_offset: pwm });
  }

  toggleDiff() {
    this.diffBox.hidden = !this.diffBox.hidden;
    if (!this.diffBox.hidden) this.renderDiff();
  }

  renderDiff() {
    const rows = this.form.diff();
    const changed = rows.filter((r) => r.differs).length;
    this.diffBox.replaceChildren(
      h("div", { class: "diff-title" }, this.form.boardConfig
        ? `board vs editor: ${changed} field(s) differ` : "the board has not reported its config yet"),
      h("table", { class: "grid diff" },
        h("thead", {}, h("tr", {}, h("th", {}, "field"), h("th", {}, "board"), h("th", {}, "editor"))),
        h("tbody", {}, rows.map((r) => h("tr", { class: r.differs ? "differs" : "", dataset: { field: r.field.name } },
          h("th", {}, r.field.label),
          h("td", { class: "num" }, r.held === undefined ? "—" : fmtInt(r.held)),
          h("td", { class: "num" }, r.mine === undefined ? "invalid" : fmtInt(r.mine)))))));
  }

  saveFile() {
    const { config, errors } = this.form.read();
    if (errors) {
      this.say(`Save Config: ${errors.map((e) => e.message).join("; ")}`, "error");
      return;
    }
    const file = { ...this.schema.config_file, board: this.name, config };
    const blob = new Blob([JSON.stringify(file, null, 2) + "\n"], { type: "application/json" });
    const link = h("a", { href: URL.createObjectURL(blob), download: `${this.name}-config.json` });
    document.body.append(link);
    link.click();
    link.remove();
    setTimeout(() => URL.revokeObjectURL(link.href), 1000);
    this.say(`Save Config: downloaded ${this.name}-config.json`, "ok");
  }

  async loadFile(file) {
    if (!file) return;
    this.fileInput.value = "";
    const response = await fetch("/api/config/check", { method: "POST", body: await file.text() });
    const body = await response.json().catch(() => ({ error: { code: "BAD_FILE", message: "unreadable reply" } }));
    if (!response.ok) {
      this.say(describeError(`Load Config ${file.name}`, body.error), "error");
      return;
    }
    this.form.fill(body.config);
    this.form.dirty = true;
    this.form.markDiffs();
    if (!this.diffBox.hidden) this.renderDiff();
    this.say(`Load Config: ${file.name} in the editor — press Send Config to write it`, "ok");
  }
}
