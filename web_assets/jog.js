// Jog with a deadman: the keyboard (hold Shift, then the arrows), the on-screen stick (hold
// it down and drag) and a gamepad (hold a shoulder button, then the left stick).
//
// While a deadman is held the page renews a jog lease every command period (the `jog`
// message of console/messages.py) with one stick per board in [-1, 1]. Releasing, blurring
// or hiding the page, or closing it ends the lease at once; the server ends it too if the
// renewals stop (console/jog.py). A lease the server ended stays ended: the deadman must be
// released and pressed again. Range and rate are limited here (the stick is clamped and
// slewed, a board at its limit gets no stick outwards) and again on the server.

import { h, setText, fmtInt } from "./dom.js";
import { JogStick } from "./jog_stick.js";

/** The console's command period [ms] (JOG_PERIOD_S). */
const PERIOD_MS = 20;
/** Largest change of a stick per period (full stick in 100 ms: no jerk from a key). */
const SLEW = 0.2;
/** Gamepad sticks rest a little off centre. */
const DEADZONE = 0.12;
/** Renewals waiting for their reply before the page stops sending (the lease then lapses). */
const MAX_IN_FLIGHT = 8;
const KEYS = { ArrowRight: [0, 1], ArrowLeft: [0, -1], ArrowUp: [1, 1], ArrowDown: [1, -1] };

export class JogPanel {
  constructor(app, boards) {
    this.app = app;
    this.boards = boards;
    this.keys = new Set();
    this.shift = false;
    this.lease = 0;
    this.active = false;
    this.dead = false; // the server ended this lease: wait for the deadman to be released
    this.inFlight = 0;
    this.sent = boards.map(() => 0);
    this.limits = {};
    this.setpoints = {};
    this.only = null; // the board of an observer panel's Joystick mode (null: every board)
    this.stick = new JogStick(() => this.tick());
    this.el = this.build();
    this.setState("idle", "hold Shift and press ←/→ (↑/↓), or hold and drag the stick");
    window.addEventListener("keydown", (e) => this.onKey(e, true), { capture: true });
    window.addEventListener("keyup", (e) => this.onKey(e, false), { capture: true });
    // Losing the page stops the jog at once (keyups and pointerups never arrive then).
    window.addEventListener("blur", () => this.letGo("the page lost focus"));
    window.addEventListener("pagehide", () => this.letGo("the page was closed"));
    document.addEventListener("visibilitychange", () => {
      if (document.visibilityState !== "visible") this.letGo("the page was hidden");
    });
    this.timer = setInterval(() => this.tick(), PERIOD_MS);
  }

  build() {
    this.status = h("div", { class: "jog-status", role: "status" });
    this.rows = new Map();
    const rows = this.boards.map((name, i) => {
      const cells = { setpoint: h("td", { class: "num" }, "—"), range: h("td", { class: "num" }, "—"),
        stick: h("td", { class: "num" }, "0.00") };
      this.rows.set(name, cells);
      const keys = i === 0 ? "← →" : i === 1 ? "↓ ↑" : "";
      return h("tr", { dataset: { board: name } }, h("th", {}, name), h("td", {}, keys),
        cells.stick, cells.setpoint, cells.range);
    });
    return h("section", { id: "jog-panel", class: "card jog", dataset: { state: "idle" } },
      h("h2", {}, "Jog"),
      h("div", { class: "jog-body" }, this.stick.el,
        h("div", {},
          h("table", { class: "grid jog-table" },
            h("thead", {}, h("tr", {}, h("th", {}, "board"), h("th", {}, "keys"), h("th", {}, "stick"),
              h("th", {}, "setpoint [counts]"), h("th", {}, "range [counts]"))),
            h("tbody", {}, rows)),
          this.status,
          h("p", { class: "muted" }, "Deadman: hold Shift (keys), the stick, or a gamepad shoulder button. ",
            "Releasing it, leaving the page or losing the connection stops the leg where it is. ",
            "MOVE first; Space or Esc is STOP ALL."))));
  }

  setState(state, text) {
    this.el.dataset.state = state;
    setText(this.status, text);
  }

  // -- inputs ------------------------------------------------------------------------------

  onKey(event, down) {
    const editing = event.target.closest?.("input, select, textarea");
    // Shift while typing in a field is a capital letter, not a deadman.
    if (event.key === "Shift") this.shift = down && !editing;
    if (event.key in KEYS && !editing) {
      if (down) this.keys.add(event.key);
      else this.keys.delete(event.key);
      if (this.shift || this.active) event.preventDefault(); // no scrolling while jogging
    }
    if (event.key === "Shift" || event.key in KEYS) this.tick();
  }

  letGo(why) {
    if (this.active) this.release(why);
    // A gamepad button may still be down: nothing jogs again until every deadman is let go.
    this.dead = true;
    this.keys.clear();
    this.shift = false;
    this.stick.release();
  }

  /** Deadman held by any source, and the wanted stick per axis (x: board 0, y: board 1). */
  read() {
    const axes = [0, 0];
    let held = false;
    if (this.shift) {
      held = true;
      for (const key of this.keys) {
        const [axis, sign] = KEYS[key];
        axes[axis] += sign;
      }
    }
    if (this.stick.held) {
      held = true;
      axes[0] += this.stick.x;
      axes[1] += this.stick.y;
    }
    const pad = this.gamepad();
    if (pad) {
      held = true;
      axes[0] += pad[0];
      axes[1] += pad[1];
    }
    return { held, axes };
  }

  gamepad() {
    const pads = navigator.getGamepads ? navigator.getGamepads() : [];
    for (const pad of pads) {
      if (!pad || !pad.connected) continue;
      const shoulder = [4, 5].some((i) => pad.buttons[i]?.pressed);
      if (!shoulder) continue;
      const dz = (v) => (Math.abs(v) < DEADZONE || !Number.isFinite(v) ? 0 : v);
      return [dz(pad.axes[0] ?? 0), -dz(pad.axes[1] ?? 0)];
    }
    return null;
  }

  /** Joystick mode of an observer panel: both axes drive only ``name`` (null: every board). */
  focus(name) {
    if (name === this.only) return;
    if (this.active) this.release("the joystick target changed");
    this.only = name;
    for (const [board, cells] of this.rows) cells.stick.parentElement.classList.toggle("muted", name !== null && board !== name);
    this.setState("idle", name ? `joystick mode: the stick drives ${name}'s output position` : "every board: x and y axes");
  }

  /** The stick of each board to send: clamped, slewed, and zero outwards at a limit. */
  sticks(axes) {
    const out = {};
    this.boards.forEach((name, i) => {
      if (this.only !== null && name !== this.only) return; // not jogged in joystick mode
      // With one board, or in an observer panel's joystick mode, both axes move it.
      let want = this.boards.length === 1 || this.only !== null ? axes[0] + axes[1] : (axes[i] ?? 0);
      want = Math.max(-1, Math.min(1, Number.isFinite(want) ? want : 0));
      const lim = this.limits[name];
      const sp = this.setpoints[name];
      if (lim && want > 0 && (!lim.may_raise || (sp !== null && sp !== undefined && sp >= lim.high))) want = 0;
      if (lim && want < 0 && (!lim.may_lower || (sp !== null && sp !== undefined && sp <= lim.low))) want = 0;
      const last = this.sent[i];
      const next = Math.max(last - SLEW, Math.min(last + SLEW, want));
      this.sent[i] = Math.abs(next) < 1e-3 ? 0 : next;
      out[name] = Math.round(this.sent[i] * 1000) / 1000;
    });
    return out;
  }

  // -- the lease ---------------------------------------------------------------------------

  tick() {
    const { held, axes } = this.read();
    if (!held) {
      this.dead = false;
      if (this.active) this.release("released");
      this.showSticks({});
      return;
    }
    if (this.dead) return;
    if (!this.active) {
      // A lease starts with the first motion: a deadman alone takes nothing over.
      if (!axes.some((v) => Math.abs(v) > 1e-3)) {
        this.setState("idle", "deadman held: move the stick or press an arrow");
        return;
      }
      if (!this.app.isOperator) {
        this.setState("refused", "jog needs control: take control first");
        return;
      }
      this.lease += 1;
      this.active = true;
      this.sent = this.boards.map(() => 0);
      this.setState("jogging", `jogging (lease ${this.lease})`);
    }
    if (this.inFlight >= MAX_IN_FLIGHT) return; // the console is not answering: let it lapse
    const sticks = this.sticks(axes);
    this.showSticks(sticks);
    this.send(this.lease, true, sticks);
  }

  release(why) {
    this.active = false;
    this.sent = this.boards.map(() => 0);
    this.send(this.lease, false, {});
    this.setState("idle", `stopped: ${why}; holding the last setpoint`);
  }

  async send(lease, deadman, axes) {
    this.inFlight += 1;
    const reply = await this.app.conn.request("jog", { lease, deadman, axes });
    this.inFlight -= 1;
    if (lease !== this.lease) return; // an older press: nothing to show
    if (reply.ok) {
      const r = reply.result;
      Object.assign(this.limits, r.limits);
      for (const [name, sp] of Object.entries(r.setpoints)) if (sp !== null) this.setpoints[name] = sp;
      this.showBoards();
      return;
    }
    if (deadman && this.active) {
      // The server ended or refused the lease: stop sending until a fresh press.
      this.active = false;
      this.dead = true;
      this.sent = this.boards.map(() => 0);
      this.setState("ended", `jog stopped by the console: ${reply.error.code} — ${reply.error.message}`);
    }
  }

  showSticks(sticks) {
    for (const [name, cells] of this.rows) setText(cells.stick, (sticks[name] ?? 0).toFixed(2));
  }

  showBoards() {
    for (const [name, cells] of this.rows) {
      const lim = this.limits[name];
      if (this.setpoints[name] !== undefined) setText(cells.setpoint, fmtInt(this.setpoints[name]));
      if (lim) setText(cells.range, `${fmtInt(lim.low)} … ${fmtInt(lim.high)}`);
    }
  }
}

/** Build the panel once the console page is up (app.js exposes it as window.jimiConsole). */
function start() {
  const app = window.jimiConsole;
  const slot = document.getElementById("jog");
  if (!app || !app.conn || !slot) {
    setTimeout(start, 50);
    return;
  }
  const panel = new JogPanel(app, [...app.panels.keys()]);
  slot.replaceWith(panel.el);
  app.jog = panel; // the observer panels' Joystick mode points it at one board
  window.jimiJog = panel;
}

start();
