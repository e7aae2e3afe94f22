// The config editor of one board: inputs built from /api/schema's config_fields, checked
// against the limits the server sent (drivers.messages.CONFIG_LIMITS), never typed here.

import { h, fmtInt, labelWithUnit } from "./dom.js";

/** Parse an integer as typed: "12,000", "12_000" and "-3 000 000" are accepted. */
export function parseInteger(text) {
  const cleaned = String(text).trim().replace(/[,_\s]/g, "");
  if (!/^[-+]?\d+$/.test(cleaned)) return null;
  const value = Number(cleaned);
  return Number.isSafeInteger(value) ? value : null;
}

export class ConfigForm {
  constructor(schema, boardName) {
    this.fields = schema.config_fields;
    this.modes = schema.input_modes;
    this.board = boardName;
    this.inputs = new Map();
    this.boardConfig = null; // what the board holds (last reported or acknowledged)
    this.dirty = false; // edits not yet sent
  }

  /** The input element of one field (select for the mode, checkbox for Enable Bcast). */
  input(field) {
    const id = `${this.board}-cfg-${field.name}`;
    let el;
    if (field.name === "input_mode") {
      el = h("select", { id }, this.modes.map((m) => h("option", { value: m.value }, m.label)));
    } else if (field.name === "enable_bcast") {
      el = h("input", { id, type: "checkbox" });
    } else {
      el = h("input", {
        id, type: "text", inputmode: "numeric", autocomplete: "off", spellcheck: "false",
        title: `${field.doc}: ${fmtInt(field.low)} … ${fmtInt(field.high)} ${field.unit}`,
      });
    }
    el.dataset.field = field.name;
    el.addEventListener("input", () => {
      this.dirty = true;
      this.markDiffs();
      this.checkOne(field);
    });
    el.addEventListener("change", () => {
      this.dirty = true;
      this.markDiffs();
    });
    this.inputs.set(field.name, el);
    return el;
  }

  /** A labelled row for the form grid. */
  row(field) {
    const el = this.input(field);
    return h("label", { class: "cfg-row", for: el.id, dataset: { field: field.name } },
      h("span", { class: "cfg-label" }, labelWithUnit(field.label, field.unit)), el);
  }

  /** Fill the editor with ``config`` (a board's config or a loaded file). */
  fill(config) {
    for (const field of this.fields) {
      const el = this.inputs.get(field.name);
      if (!el) continue;
      const value = config[field.name];
      if (el.type === "checkbox") el.checked = Boolean(value);
      else el.value = String(value);
      el.classList.remove("invalid");
    }
    this.markDiffs();
  }

  /** The board reported its config: show it unless the operator is mid-edit. */
  setBoardConfig(config, { replaceEdits = false } = {}) {
    this.boardConfig = config;
    if (replaceEdits || !this.dirty) {
      this.fill(config);
      this.dirty = false;
    }
    this.markDiffs();
  }

  /** Value of one input, or an error text. */
  readOne(field) {
    const el = this.inputs.get(field.name);
    if (el.type === "checkbox") return { value: el.checked ? 1 : 0 };
    const value = el.tagName === "SELECT" ? Number(el.value) : parseInteger(el.value);
    if (value === null) return { error: `${field.label}: "${el.value}" is not an integer` };
    if (value < field.low || value > field.high) {
      return {
        error: `${field.label}: ${fmtInt(value)} is outside ${fmtInt(field.low)} … ${fmtInt(field.high)}` +
          (field.unit ? ` ${field.unit}` : ""),
      };
    }
    return { value };
  }

  checkOne(field) {
    const el = this.inputs.get(field.name);
    el.classList.toggle("invalid", Boolean(this.readOne(field).error));
  }

  /** The edited config, or the list of what is wrong with it (each range from the schema). */
  read() {
    const config = {};
    const errors = [];
    for (const field of this.fields) {
      const { value, error } = this.readOne(field);
      this.inputs.get(field.name).classList.toggle("invalid", Boolean(error));
      if (error) errors.push({ field: field.name, message: error });
      else config[field.name] = value;
    }
    return errors.length ? { errors } : { config };
  }

  /** Fields whose edited value differs from the board's. */
  diff() {
    const rows = [];
    const edited = {};
    for (const field of this.fields) edited[field.name] = this.readOne(field).value;
    for (const field of this.fields) {
      const held = this.boardConfig ? this.boardConfig[field.name] : undefined;
      const mine = edited[field.name];
      rows.push({ field, held, mine, differs: held !== mine });
    }
    return rows;
  }

  markDiffs() {
    if (!this.boardConfig) return;
    for (const { field, differs } of this.diff()) {
      this.inputs.get(field.name).classList.toggle("edited", differs);
    }
  }
}
