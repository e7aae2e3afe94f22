// The websocket to the console (schema: console/messages.py). Requests get an id and a
// promise of their reply; pushed messages go to the handler. Telemetry and flows arrive as
// binary frames (telemetry_frames.js), each acknowledged once the page has drawn it, so the
// server sends no faster than the page shows. Reconnects with backoff.

import { ackBytes, decodeFrame } from "./telemetry_frames.js";

export class Connection {
  /** `options.telemetry` false: a connection for requests only (no telemetry is pushed). */
  constructor(onMessage, onState, options = {}) {
    this.onMessage = onMessage;
    this.onState = onState;
    this.telemetry = options.telemetry !== false;
    this.nextId = 1;
    this.pending = new Map();
    this.layouts = {};
    /** Ticks of each kind the server skipped for this page (it sends the latest only). */
    this.skipped = { telemetry: 0, flows: 0 };
    this.ws = null;
    this.backoffMs = 250;
    this.open();
  }

  open() {
    const scheme = location.protocol === "https:" ? "wss" : "ws";
    const params = new URLSearchParams();
    const token = new URLSearchParams(location.search).get("token");
    if (token) params.set("token", token);
    if (!this.telemetry) params.set("telemetry", "off");
    const query = params.toString() ? `?${params}` : "";
    const ws = new WebSocket(`${scheme}://${location.host}/ws${query}`);
    ws.binaryType = "arraybuffer";
    this.ws = ws;
    this.layouts = {};
    ws.onopen = () => {
      this.backoffMs = 250;
      this.onState("open", "");
    };
    ws.onmessage = (event) => {
      if (typeof event.data === "string") this.receive(event.data);
      else this.receiveFrame(ws, event.data);
    };
    ws.onclose = (event) => {
      for (const { reject } of this.pending.values()) reject(new Error("connection closed"));
      this.pending.clear();
      if (event.code === 4401) {
        // Wrong token: retrying cannot help; say why.
        this.onState("refused", event.reason || "access token refused");
        return;
      }
      this.onState("closed", `reconnecting (${event.code})`);
      setTimeout(() => this.open(), this.backoffMs);
      this.backoffMs = Math.min(this.backoffMs * 2, 5000);
    };
  }

  receive(text) {
    let msg;
    try {
      msg = JSON.parse(text);
    } catch {
      return;
    }
    if (msg.type === "layout") {
      this.layouts[msg.kind] = msg;
      return;
    }
    if (msg.type === "reply" && msg.id !== null && this.pending.has(msg.id)) {
      const { resolve } = this.pending.get(msg.id);
      this.pending.delete(msg.id);
      resolve(msg);
      return;
    }
    this.onMessage(msg);
  }

  receiveFrame(ws, buffer) {
    let frame;
    try {
      frame = decodeFrame(buffer, this.layouts);
    } catch (err) {
      console.warn("telemetry frame:", err.message);
      return;
    }
    this.skipped[frame.kind] = frame.skipped;
    frame.message.skipped = frame.skipped;
    this.onMessage(frame.message);
    // Ack once drawn (a hidden page draws nothing: a slow ack, the server skips meanwhile).
    const ack = () => {
      if (ws.readyState === WebSocket.OPEN) ws.send(ackBytes(frame.seq));
    };
    if (document.hidden) setTimeout(ack, 200);
    else requestAnimationFrame(ack);
  }

  /** Send a request; resolves with the reply ({ok, result} or {ok: false, error}). */
  request(type, fields = {}) {
    if (!this.ws || this.ws.readyState !== WebSocket.OPEN) {
      return Promise.resolve({
        ok: false,
        error: { code: "DISCONNECTED", message: "not connected to the console", field: null },
      });
    }
    const id = this.nextId++;
    const promise = new Promise((resolve, reject) => this.pending.set(id, { resolve, reject }));
    this.ws.send(JSON.stringify({ type, id, ...fields }));
    return promise.catch((err) => ({
      ok: false,
      error: { code: "DISCONNECTED", message: String(err.message || err), field: null },
    }));
  }
}
