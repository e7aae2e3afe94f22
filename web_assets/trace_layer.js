// The raster a plot's decimated traces are drawn into, one device pixel column per
// column summary (columns.js), as a digital oscilloscope's display does: each column is a
// vertical run from its lowest to its highest sample, reaching to the previous column's
// last sample so the trace stays connected. Writing pixels is several times cheaper than
// stroking a path of two vertices per column (measured in headless Chromium), and the cost
// follows the plot's size, not the number of samples. Gaps are not joined across.

import { GAP_AFTER, GAP_BEFORE, SAMPLES } from "./columns.js";

/** "#rrggbb" as a little-endian RGBA pixel of a Uint32Array view of ImageData. */
export function pixelOf(hex) {
  const n = parseInt(hex.slice(1), 16);
  return (0xff000000 | ((n & 0xff) << 16) | (n & 0xff00) | ((n >> 16) & 0xff)) >>> 0;
}

export class TraceLayer {
  constructor() {
    this.width = 0;
    this.height = 0;
    this.used = false;
    this.canvas = document.createElement("canvas");
    this.ctx = this.canvas.getContext("2d");
  }

  /** Start a frame of width x height device pixels, transparent. */
  begin(width, height) {
    if (width !== this.width || height !== this.height) {
      this.width = width;
      this.height = height;
      this.canvas.width = width;
      this.canvas.height = height;
      this.image = this.ctx.createImageData(width, height);
      this.pixels = new Uint32Array(this.image.data.buffer);
    }
    if (this.used) this.pixels.fill(0);
    this.used = false;
  }

  /** Draw columns [k0, k1) of cols; column k's left edge is at device pixel k - shift, and
   * yOf maps a value to device pixels. Returns the drawn runs [[from, to] board time]. */
  columns(cols, k0, k1, shift, yOf, color) {
    const { min, max, last, flags, mask, dt } = cols;
    const { pixels, width, height } = this;
    const pixel = pixelOf(color);
    const bottom = height - 1;
    const segments = [];
    let from = NaN;
    let to = NaN;
    let prev = NaN; // previous column's last sample [px], while joined
    for (let k = k0; k < k1; k++) {
      const j = k & mask;
      const f = flags[j];
      if (f & GAP_BEFORE && from === from) {
        segments.push([from, to]);
        from = prev = NaN;
      }
      if (!(f & SAMPLES)) continue; // an empty column without a gap: the next one joins up
      let top = yOf(max[j]);
      let low = yOf(min[j]);
      if (prev === prev) {
        top = Math.min(top, prev);
        low = Math.max(low, prev);
      }
      prev = yOf(last[j]);
      if (from !== from) from = k * dt;
      to = (k + 1) * dt;
      if (f & GAP_AFTER) {
        segments.push([from, to]);
        from = prev = NaN;
      }
      const x = k - shift;
      if (x < 0 || x >= width) continue;
      let y0 = Math.round(top);
      let y1 = Math.round(low);
      if (y1 < 0 || y0 > bottom) continue;
      if (y0 < 0) y0 = 0;
      if (y1 > bottom) y1 = bottom;
      for (let y = y0, o = y0 * width + x; y <= y1; y++, o += width) pixels[o] = pixel;
      this.used = true;
    }
    if (from === from) segments.push([from, to]);
    return segments;
  }

  /** Put the frame onto ctx with its top-left corner at device pixel (x, y). */
  end(ctx, x, y) {
    if (!this.used) return;
    this.ctx.putImageData(this.image, 0, 0);
    ctx.save();
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.drawImage(this.canvas, x, y);
    ctx.restore();
  }
}
