// Per-pixel-column min/max decimation, as a digital oscilloscope draws: each column of the
// plot shows the first, lowest, highest and last sample of its time slice, so the cost of a
// frame follows the plot's width, not the number of samples in view.

/** Column summaries of ring over [t0, t1) on `width` columns.
 * Returns {raw: [i0, i1]} when there are fewer samples than columns (draw them as a line),
 * else {cols: Float32Array(width * 4)} of first, min, max, last per column (NaN: empty). */
export function decimate(ring, t0, t1, width, scratch) {
  const i0 = ring.lowerBound(t0);
  const i1 = ring.lowerBound(t1);
  // Include one sample either side so the line reaches the plot's edges.
  const r0 = Math.max(ring.first, i0 - 1);
  const r1 = Math.min(ring.n, i1 + 1);
  if (r1 - r0 <= 2 * width) return { raw: [r0, r1] };
  const cols = scratch && scratch.length >= width * 4 ? scratch : new Float32Array(width * 4);
  const mm = [0, 0];
  const dt = (t1 - t0) / width;
  let a = i0;
  let stride = Math.round((i1 - i0) / width);
  for (let c = 0; c < width; c++) {
    const b = c === width - 1 ? i1 : seek(ring, a, stride, t0 + (c + 1) * dt, i1);
    stride = b - a;
    const o = c * 4;
    if (b > a && ring.minMax(a, b, mm)[0] <= mm[1]) {
      cols[o] = ring.value(a);
      cols[o + 1] = mm[0];
      cols[o + 2] = mm[1];
      cols[o + 3] = ring.value(b - 1);
    } else {
      cols[o] = cols[o + 1] = cols[o + 2] = cols[o + 3] = NaN;
    }
    a = b;
  }
  return { cols };
}

/** First index in [from, end] with time >= time; starts at from + stride (samples are
 * near-uniform, so the previous column's count is almost always right) and walks a few
 * steps, falling back to a binary search after a gap or a burst. */
function seek(ring, from, stride, time, end) {
  let g = Math.min(end, from + stride);
  for (let k = 0; k < 16; k++) {
    if (g < end && ring.time(g) < time) g++;
    else if (g > from && ring.time(g - 1) >= time) g--;
    else return g;
  }
  return Math.min(end, Math.max(from, ring.lowerBound(time)));
}

/** [min, max] of the samples in [t0, t1) (NaN when none). */
export function rangeOf(ring, t0, t1) {
  const i0 = ring.lowerBound(t0);
  const i1 = ring.lowerBound(t1);
  if (i1 <= i0) return [NaN, NaN];
  const mm = ring.minMax(i0, i1, [0, 0]);
  return mm[0] <= mm[1] ? mm : [NaN, NaN];
}

/** Stroke ring's trace over [t0, t1) into the box (x0, w) of ctx; yOf maps a value to px. */
export function drawTrace(ctx, ring, t0, t1, x0, w, yOf, scratch) {
  const width = Math.max(1, Math.floor(w));
  const d = decimate(ring, t0, t1, width, scratch);
  const xOf = (t) => x0 + ((t - t0) / (t1 - t0)) * w;
  ctx.beginPath();
  let pen = false;
  if (d.raw) {
    for (let i = d.raw[0]; i < d.raw[1]; i++) {
      const y = ring.value(i);
      if (y !== y) {
        pen = false;
        continue;
      }
      if (pen) ctx.lineTo(xOf(ring.time(i)), yOf(y));
      else ctx.moveTo(xOf(ring.time(i)), yOf(y));
      pen = true;
    }
    ctx.stroke();
    return;
  }
  // One bar per column from its lowest to its highest sample, stretched to the previous
  // column's last sample so the trace stays connected: fillRect is cheaper than a path.
  const c = d.cols;
  ctx.fillStyle = ctx.strokeStyle;
  let prev = NaN;
  for (let k = 0; k < width; k++) {
    const o = k * 4;
    if (c[o + 1] !== c[o + 1]) continue; // empty column: the next one joins up
    let top = yOf(c[o + 2]);
    let bottom = yOf(c[o + 1]);
    if (prev === prev) {
      top = Math.min(top, prev);
      bottom = Math.max(bottom, prev);
    }
    ctx.fillRect(x0 + k, top, 1, Math.max(1, bottom - top));
    prev = yOf(c[o + 3]);
  }
}
