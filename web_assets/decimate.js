// Per-pixel-column min/max decimation, as a digital oscilloscope draws: each device pixel
// column of the plot shows the lowest and highest sample of its time slice (columns.js keeps
// them across frames; trace_layer.js writes them as pixels), so the cost of a frame follows
// the plot's width, not the number of samples in view. A view holding no more samples than
// columns is drawn sample to sample as a path instead. A gap (a NaN sample) is never joined
// across.

import { Columns } from "./columns.js";

/** Draw ring's trace over [t0, t1) into the box (x0, w) [CSS px] of ctx, or of layer when
 * decimated; yOf maps a value to CSS px; cols is the channel's Columns cache (kept by the
 * caller across frames); dpr: device pixels per CSS px.
 * Returns what was drawn (the page's hook): {segments: the sub-paths as [[from, to] board
 * time [s], ...], columnS: the width of a min/max column [s], 0 when drawn sample to sample}. */
export function drawTrace(ctx, layer, ring, t0, t1, x0, w, yOf, color, cols = new Columns(), dpr = 1) {
  const width = Math.max(1, Math.floor(w * dpr));
  const i0 = ring.lowerBound(t0);
  const i1 = ring.lowerBound(t1);
  // Include one sample either side so the line reaches the plot's edges.
  const r0 = Math.max(ring.first, i0 - 1);
  const r1 = Math.min(ring.n, i1 + 1);
  if (r1 - r0 <= width) {
    ctx.strokeStyle = color;
    const xOf = (t) => x0 + ((t - t0) / (t1 - t0)) * w;
    return { segments: strokeSamples(ctx, ring, r0, r1, xOf, yOf), columnS: 0 };
  }
  const dt = cols.snap((t1 - t0) / width);
  const k0 = Math.floor(t0 / dt);
  const k1 = Math.ceil(t1 / dt);
  cols.update(ring, dt, k0, k1);
  const segments = layer.columns(cols, k0, k1, Math.round(t0 / dt), (y) => yOf(y) * dpr, color);
  return { segments, columnS: dt };
}

/** Stroke samples [r0, r1) of ring as one path, lifting the pen at each gap. */
function strokeSamples(ctx, ring, r0, r1, xOf, yOf) {
  const segments = [];
  let from = NaN;
  let to = NaN;
  ctx.beginPath();
  for (let i = r0; i < r1; i++) {
    const y = ring.value(i);
    const t = ring.time(i);
    if (y !== y) {
      if (from === from) segments.push([from, to]);
      from = NaN;
      continue;
    }
    if (from === from) ctx.lineTo(xOf(t), yOf(y));
    else {
      ctx.moveTo(xOf(t), yOf(y));
      from = t;
    }
    to = t;
  }
  if (from === from) segments.push([from, to]);
  ctx.stroke();
  return segments;
}

/** [min, max] of the samples in [t0, t1) (NaN when none). */
export function rangeOf(ring, t0, t1) {
  const i0 = ring.lowerBound(t0);
  const i1 = ring.lowerBound(t1);
  if (i1 <= i0) return [NaN, NaN];
  const mm = ring.minMax(i0, i1, [0, 0]);
  return mm[0] <= mm[1] ? mm : [NaN, NaN];
}
