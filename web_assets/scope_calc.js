// Derived channels added at run time (console/scope_flows.py): the sum, difference or
// product of two channels, or one channel, times a scale. Each is a flow the server adds to
// its running graph (POST /api/scope/derived) and removes again (DELETE), so every scope and
// the flows panel see it. A new one is added to the first plot.

const $ = (sel) => document.querySelector(sel);

export class CalcPanel {
  constructor(scope) {
    this.scope = scope;
    this.a = $("#calc-a");
    this.b = $("#calc-b");
    this.op = $("#calc-op");
    this.scale = $("#calc-scale");
    this.name = $("#calc-name");
    this.list = $("#calc-list");
    $("#calc-add").addEventListener("click", () => this.add());
    this.op.addEventListener("change", () => (this.b.disabled = this.op.value === "scale"));
    this.fill();
  }

  /** Channel choices from the scope's catalog, keeping the present selection. */
  fill() {
    for (const select of [this.a, this.b]) {
      const keep = select.value;
      select.replaceChildren(...this.scope.catalog.map((c) => new Option(c.name, c.name, false, c.name === keep)));
    }
    const calcs = this.scope.catalog.filter((c) => c.kind === "calc");
    this.list.replaceChildren(...calcs.map((c) => {
      const chip = document.createElement("span");
      chip.className = "chan";
      chip.dataset.channel = c.name;
      chip.title = c.label;
      const x = document.createElement("button");
      x.type = "button";
      x.className = "chip-x";
      x.title = `remove ${c.name}`;
      x.textContent = "×";
      x.addEventListener("click", () => this.remove(c.key));
      chip.append(c.name, x);
      return chip;
    }));
  }

  async add() {
    const scale = Number(this.scale.value);
    if (!Number.isFinite(scale)) {
      this.scope.status("derived channel: scale must be a number");
      return;
    }
    const body = { name: this.name.value.trim(), op: this.op.value, a: this.a.value, scale };
    if (body.op !== "scale") body.b = this.b.value;
    const reply = await fetch("/api/scope/derived", { method: "POST", body: JSON.stringify(body) });
    const result = await reply.json().catch(() => ({ error: { code: "BAD_REPLY", message: "unreadable reply" } }));
    if (!reply.ok) {
      this.scope.status(`derived channel refused: ${result.error.code}: ${result.error.message}`);
      return;
    }
    await this.scope.reloadCatalog();
    this.scope.plots[0]?.add(result.channel.name);
    this.scope.status(`added ${result.channel.name} = ${result.channel.label}`);
  }

  async remove(key) {
    const reply = await fetch(`/api/scope/derived/${encodeURIComponent(key)}`, { method: "DELETE" });
    const result = await reply.json().catch(() => ({ error: { code: "BAD_REPLY", message: "unreadable reply" } }));
    if (!reply.ok) {
      this.scope.status(`cannot remove calc.${key}: ${result.error.code}: ${result.error.message}`);
      return;
    }
    for (const plot of this.scope.plots) plot.remove(`calc.${key}`);
    await this.scope.reloadCatalog();
    this.scope.status(`removed calc.${key}`);
  }
}
