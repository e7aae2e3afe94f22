// The binary frames of /ws (console/telemetry_wire.py; bytes in docs/console-api.md):
// a 32-byte header, a float64 row and a JSON list of texts, placed into the message by the
// kind's latest `layout` message. Rebuilds exactly the JSON message the frame replaces.

const MAGIC = 0x4d4c544a; // "JTLM" read as a little-endian u32
const ACK_MAGIC = [0x4a, 0x41, 0x43, 0x4b]; // "JACK"
const HEADER_BYTES = 32;
const KINDS = { 1: "telemetry", 2: "flows" };
const decoder = new TextDecoder();

/** {kind, layout, seq, skipped, message} of one frame, or an Error saying why it does not fit. */
export function decodeFrame(buffer, layouts) {
  if (buffer.byteLength < HEADER_BYTES) throw new Error(`frame of ${buffer.byteLength} bytes`);
  const view = new DataView(buffer);
  const kind = KINDS[view.getUint16(6, true)];
  if (view.getUint32(0, true) !== MAGIC || view.getUint16(4, true) !== 1 || !kind) {
    throw new Error("not a telemetry frame (magic, version or kind)");
  }
  const layoutId = view.getUint32(8, true);
  const seq = view.getUint32(12, true);
  const skipped = view.getUint32(16, true);
  const count = view.getUint32(20, true);
  const textBytes = view.getUint32(24, true);
  const layout = layouts[kind];
  if (!layout || layout.layout !== layoutId || layout.numbers.length !== count
      || buffer.byteLength !== HEADER_BYTES + 8 * count + textBytes) {
    throw new Error(`${kind} frame does not fit layout ${layoutId}`);
  }
  const row = new Float64Array(buffer, HEADER_BYTES, count);
  const texts = textBytes
    ? JSON.parse(decoder.decode(new Uint8Array(buffer, HEADER_BYTES + 8 * count, textBytes)))
    : [];
  const message = { type: kind };
  for (let i = 0; i < count; i++) {
    const x = row[i];
    const value = Number.isNaN(x) ? null : layout.codes[i] === "b" ? x !== 0 : x;
    place(message, layout.numbers[i], value);
  }
  layout.texts.forEach((path, i) => place(message, path, texts[i]));
  return { kind, layout: layoutId, seq, skipped, message };
}

/** The 8-byte ack of frame `seq`: "JACK" and the u32 frame number. */
export function ackBytes(seq) {
  const bytes = new Uint8Array(8);
  bytes.set(ACK_MAGIC);
  new DataView(bytes.buffer).setUint32(4, seq, true);
  return bytes;
}

function place(root, path, value) {
  let node = root;
  for (let i = 0; i < path.length - 1; i++) {
    const key = path[i];
    if (node[key] === undefined || node[key] === null) node[key] = typeof path[i + 1] === "number" ? [] : {};
    node = node[key];
  }
  node[path[path.length - 1]] = value;
}
