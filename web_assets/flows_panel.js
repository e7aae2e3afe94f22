// The flows panel: rate, compute time, skips and last error of every dataflow flow.

import { h, setText, fmtFloat, fmtInt } from "./dom.js";

export class FlowsPanel {
  constructor(tbody) {
    this.tbody = tbody;
    this.rows = new Map();
  }

  update(flows) {
    const seen = new Set();
    for (const f of flows) {
      seen.add(f.name);
      let row = this.rows.get(f.name);
      if (!row) {
        row = h("tr", { dataset: { flow: f.name } },
          ...Array.from({ length: 10 }, (_, i) => h("td", { class: i >= 3 && i <= 8 ? "num" : "" })));
        this.rows.set(f.name, row);
        this.tbody.append(row);
      }
      const cells = row.children;
      const values = [f.name, f.kind, f.trigger, fmtFloat(f.rate_hz, 1), fmtFloat(f.p50_us, 1),
        fmtFloat(f.p99_us, 1), fmtInt(f.runs), fmtInt(f.skips), fmtInt(f.errors), f.last_error ?? ""];
      values.forEach((v, i) => setText(cells[i], v));
      row.classList.toggle("faulted", f.faulted);
    }
    for (const [name, row] of this.rows) {
      if (!seen.has(name)) {
        row.remove();
        this.rows.delete(name);
      }
    }
  }
}
