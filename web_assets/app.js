// The console page: schema and boards from the HTTP API, then everything live over the
// websocket. Space or Esc stops every board, whoever is the operator (stop.js).

import { h, setText } from "./dom.js";
import { Connection } from "./connection.js";
import { BoardPanel, describeError } from "./board_panel.js";
import { FlowsPanel } from "./flows_panel.js";
import { bindStop, stopAll } from "./stop.js";

class ConsoleApp {
  constructor(schema, boards) {
    this.schema = schema;
    this.session = null;
    this.isOperator = false;
    this.panels = new Map();
    const container = document.getElementById("boards");
    for (const board of boards) {
      const panel = new BoardPanel(schema, board, this);
      this.panels.set(board.name, panel);
      container.append(panel.el);
      panel.setOperator(false);
    }
    this.flows = new FlowsPanel(document.querySelector("#flows-table tbody"));
    document.getElementById("description").textContent = schema.description;
    bindStop(document.getElementById("stop-all"), () => this.stopAll());
    document.getElementById("take-control").addEventListener("click", () => this.takeControl());
    document.getElementById("release-control").addEventListener("click", () => this.conn.request("release_control"));
    this.conn = new Connection((msg) => this.onMessage(msg), (state, why) => this.onLink(state, why));
  }

  async stopAll() {
    const { level, text } = await stopAll(this.conn);
    this.notice(level, text);
  }

  /** The telemetry ticks the server skipped for this page (it sends the latest only). */
  showSkipped(skipped) {
    setText(document.getElementById("telemetry-skipped"), `${skipped} skipped`);
  }

  async takeControl() {
    const force = this.operator !== null && this.operator !== undefined && !this.isOperator;
    const reply = await this.conn.request("take_control", { force });
    if (!reply.ok) this.notice("error", describeError("Take control", reply.error));
  }

  onLink(state, why) {
    const el = document.getElementById("link-state");
    el.textContent = state === "open" ? "live" : `${state}${why ? ": " + why : ""}`;
    el.className = `chip ${state === "open" ? "ok" : "fault"}`;
    if (state === "refused") this.notice("error", why);
  }

  onMessage(msg) {
    switch (msg.type) {
      case "welcome":
        this.session = msg.session;
        for (const b of msg.boards) if (b.config) this.panels.get(b.name)?.setConfig(b.config);
        this.loadObserverParams();
        break;
      case "observer_params":
        this.panels.get(msg.board)?.observer.setParams(msg);
        break;
      case "control":
        this.setControl(msg);
        break;
      case "telemetry":
        for (const [name, state] of Object.entries(msg.boards)) this.panels.get(name)?.updateTelemetry(state);
        this.showSkipped(msg.skipped);
        break;
      case "config":
        this.panels.get(msg.board)?.setConfig(msg.config);
        break;
      case "flows":
        this.flows.update(msg.flows);
        break;
      case "notice":
        this.notice(msg.level, msg.message);
        break;
      case "reply":
        if (!msg.ok) this.notice("error", describeError(msg.request ?? "message", msg.error));
        break;
    }
  }

  /** The observer's belief of every board (after each connect: it may have changed). */
  async loadObserverParams() {
    for (const [name, panel] of this.panels) {
      const reply = await this.conn.request("observer_params", { board: name });
      if (reply.ok) panel.observer.setParams(reply.result);
    }
  }

  setControl(msg) {
    const wasOperator = this.isOperator;
    this.operator = msg.operator;
    this.isOperator = msg.you_are_operator;
    const text = document.getElementById("control-text");
    const who = msg.operator === null ? "nobody" : msg.you_are_operator ? `you (${msg.you})` : msg.operator;
    text.textContent = `you are ${msg.you} · operator: ${who}`;
    document.body.classList.toggle("operator", this.isOperator);
    const take = document.getElementById("take-control");
    take.hidden = this.isOperator;
    take.textContent = msg.operator === null ? "Take control" : `Take over from ${msg.operator}`;
    document.getElementById("release-control").hidden = !this.isOperator;
    for (const panel of this.panels.values()) panel.setOperator(this.isOperator);
    if (wasOperator && !this.isOperator) this.notice("warning", `you lost control: ${msg.reason}`);
    else if (msg.reason) this.notice("info", msg.reason);
  }

  notice(level, text) {
    const box = document.getElementById("notices");
    const time = new Date().toLocaleTimeString();
    box.prepend(h("div", { class: `notice ${level}` }, h("span", { class: "muted" }, time), " ", text));
    while (box.children.length > 4) box.lastChild.remove();
  }
}

async function main() {
  if (new URLSearchParams(location.search).has("token")) {
    // The cookie now carries the token; keep it out of the address bar and screenshots.
    history.replaceState(null, "", location.pathname);
  }
  const [schema, boards] = await Promise.all(
    ["/api/schema", "/api/boards"].map((url) => fetch(url).then((r) => {
      if (!r.ok) throw new Error(`${url}: HTTP ${r.status}`);
      return r.json();
    })));
  window.jimiConsole = new ConsoleApp(schema, boards.boards);
}

main().catch((err) => {
  document.getElementById("boards").append(h("div", { class: "notice error" }, `cannot start: ${err.message}`));
});
