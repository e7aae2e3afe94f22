// The emergency STOP of every page: one `stop` request for all boards on the console's
// websocket (console/handlers.py stops them ahead of anything queued), from the STOP button
// and from Space or Esc, whoever holds control. The main page (app.js) uses it on its own
// connection; a page without one (the scope, the twin) calls installStopPage().

import { Connection } from "./connection.js";

/** Send STOP for every board on `conn`; resolves with {level, text} for the page to show. */
export async function stopAll(conn) {
  const reply = await conn.request("stop", { board: null });
  if (reply.ok) return { level: "info", text: `STOP sent to ${reply.result.stopped.join(", ")}` };
  const e = reply.error;
  const source = e.source === "board" ? "board refused" : "refused";
  return { level: "error", text: `STOP ALL: ${source} ${e.code} — ${e.message}` };
}

/** Call `onStop` on a click of `button` and on Esc anywhere, or Space outside a text field. */
export function bindStop(button, onStop, target = document) {
  button.addEventListener("click", () => onStop());
  target.addEventListener("keydown", (event) => {
    const editing = event.target.closest?.("input, select, textarea, [contenteditable]");
    if (event.key === "Escape" || (event.key === " " && !editing)) {
      event.preventDefault();
      onStop();
    }
  }, { capture: true });
  // A focused button is clicked by Space on key-up: swallow it, Space means STOP here.
  target.addEventListener("keyup", (event) => {
    if (event.key === " " && !event.target.closest?.("input, select, textarea, [contenteditable]")) {
      event.preventDefault();
    }
  }, { capture: true });
}

// For a page without the console's stylesheet (viser's twin page).
// Top centre: viser keeps its own panel at the top right.
const OVERLAY_CSS = "position: fixed; top: 8px; left: 50%; transform: translateX(-50%); " +
  "z-index: 2147483647; display: flex; " +
  "gap: 8px; align-items: center; font: 13px system-ui, sans-serif;";
const BUTTON_CSS = "background: #d92d2d; border: 1px solid #ff6b6b; color: #fff; font: 600 15px " +
  "system-ui, sans-serif; padding: 8px 18px; border-radius: 4px; cursor: pointer;";
const STATUS_CSS = "background: rgba(20, 24, 30, .85); color: #e6edf3; padding: 3px 8px; " +
  "border-radius: 4px; max-width: 420px;";

/**
 * The STOP of a page of its own: the page's `#stop-all` button (made, fixed at the top
 * right, when the page has none) on a connection that takes no telemetry. Inside a frame
 * of the console page it does nothing: that page has the button and gets the frame's keys.
 */
export function installStopPage() {
  if (window.top !== window) return null;
  let button = document.getElementById("stop-all");
  let status = document.getElementById("stop-status");
  if (!button) {
    const bar = document.createElement("div");
    bar.id = "stop-bar";
    bar.style.cssText = OVERLAY_CSS;
    button = document.createElement("button");
    button.id = "stop-all";
    button.type = "button";
    button.title = "STOP every board (Space or Esc)";
    button.textContent = "STOP ALL";
    button.style.cssText = BUTTON_CSS;
    status = document.createElement("span");
    status.id = "stop-status";
    status.style.cssText = STATUS_CSS;
    bar.append(button, status);
    document.body.append(bar);
  }
  const show = (text) => {
    if (!status) return;
    status.textContent = text;
    status.hidden = !text;
  };
  const conn = new Connection(() => {}, (state, why) => {
    button.dataset.link = state;
    if (state !== "open") show(`STOP link ${state}${why ? ": " + why : ""}`);
    else show("");
  }, { telemetry: false });
  bindStop(button, async () => {
    const { text } = await stopAll(conn);
    show(`${new Date().toLocaleTimeString()} ${text}`);
  });
  return conn;
}
