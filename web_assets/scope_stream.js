// The scope's binary websocket /ws/scope (layout: docs/console.md, "Scope stream").
// subscribe(names) replaces the channel set; every binary frame is decoded into
// onSamples(name, times: Float64Array, values: Float32Array, dropped). Reconnects.

const MAGIC = 0x5043534a; // "JSCP" read as a little-endian u32

export class ScopeStream {
  constructor({ onSamples, onState, onReply }) {
    this.onSamples = onSamples;
    this.onState = onState;
    this.onReply = onReply;
    this.wanted = [];
    this.names = []; // channel index -> name of the acknowledged subscription
    this.generation = -1;
    this.frames = 0;
    this.bytes = 0;
    this.receiveMs = 0; // spent decoding and appending frames, since the owner last reset it
    this.nextId = 1;
    this.backoffMs = 250;
    this.open();
  }

  open() {
    const scheme = location.protocol === "https:" ? "wss" : "ws";
    const token = new URLSearchParams(location.search).get("token");
    const query = token ? `?token=${encodeURIComponent(token)}` : "";
    const ws = new WebSocket(`${scheme}://${location.host}/ws/scope${query}`);
    ws.binaryType = "arraybuffer";
    this.ws = ws;
    ws.onopen = () => {
      this.backoffMs = 250;
      this.generation = -1;
      this.onState("live", "");
      if (this.wanted.length) this.send();
    };
    ws.onmessage = (event) => {
      if (typeof event.data === "string") this.text(event.data);
      else this.binary(event.data);
    };
    ws.onclose = (event) => {
      if (event.code === 4401 || event.code === 4403) {
        this.onState("refused", event.reason || "access refused");
        return;
      }
      this.onState("closed", `reconnecting (${event.code})`);
      setTimeout(() => this.open(), this.backoffMs);
      this.backoffMs = Math.min(this.backoffMs * 2, 5000);
    };
  }

  subscribe(names) {
    this.wanted = [...names];
    this.send();
  }

  send() {
    if (this.ws.readyState !== WebSocket.OPEN) return;
    this.ws.send(JSON.stringify({ type: "subscribe", id: this.nextId++, channels: this.wanted }));
  }

  text(data) {
    let msg;
    try {
      msg = JSON.parse(data);
    } catch {
      return;
    }
    if (msg.type === "subscribed") {
      this.generation = msg.generation;
      this.names = msg.channels.map((c) => c.name);
    }
    this.onReply(msg);
  }

  binary(buffer) {
    const started = performance.now();
    this.decode(buffer);
    this.receiveMs += performance.now() - started;
  }

  decode(buffer) {
    const view = new DataView(buffer);
    if (buffer.byteLength < 16 || view.getUint32(0, true) !== MAGIC) return;
    if (view.getUint16(4, true) !== 1) return;
    const count = view.getUint16(6, true);
    // Frames packed before the latest subscribe was acknowledged index the old list.
    if (view.getUint32(12, true) !== this.generation) return;
    this.frames += 1;
    this.bytes += buffer.byteLength;
    let offset = 16;
    for (let k = 0; k < count; k++) {
      const index = view.getUint16(offset, true);
      const n = view.getUint32(offset + 4, true);
      const dropped = view.getUint32(offset + 8, true);
      offset += 16;
      // Blocks are 8-byte aligned: view the samples in place, no copy.
      const times = new Float64Array(buffer, offset, n);
      offset += 8 * n;
      const values = new Float32Array(buffer, offset, n);
      offset += 4 * n + (n % 2 ? 4 : 0);
      const name = this.names[index];
      if (name !== undefined) this.onSamples(name, times, values, dropped);
    }
  }
}
