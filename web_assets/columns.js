// Per-pixel-column summaries of one channel, as a digital oscilloscope keeps them: the
// lowest and highest sample of each column, its first and last, and whether a gap (a NaN
// sample) comes before its first or after its last. Columns are aligned to board time (column k covers [k dt, (k + 1) dt)), so when the
// view scrolls the columns already summarised stay valid: a frame summarises only the
// columns that are new (or not yet complete), a handful per frame instead of the view.

/** The column holds samples. */
export const SAMPLES = 1;
/** A gap precedes the column's first sample: the trace must not join it to the left. */
export const GAP_BEFORE = 2;
/** A gap follows the column's last sample: the trace must not join it to the right. */
export const GAP_AFTER = 4;

/** Column summaries of one ring at one column width. */
export class Columns {
  constructor() {
    this.ring = null;
    this.dt = NaN;
    this.cleared = -1;
    this.size = 0;
    this.lo = 0; // columns [lo, hi) are complete and cached (absolute column indices)
    this.hi = 0;
    this.computed = 0; // columns summarised since the last reset (for the page's profile)
    this.total = 0; // columns summarised ever (a reset does not clear it)
    this.mm = [0, 0];
  }

  reset(ring, dt, count) {
    let size = 64;
    while (size < count + 2) size *= 2;
    if (size !== this.size) {
      this.size = size;
      this.mask = size - 1;
      this.min = new Float32Array(size);
      this.max = new Float32Array(size);
      this.first = new Float32Array(size);
      this.last = new Float32Array(size);
      this.flags = new Uint8Array(size);
    }
    this.ring = ring;
    this.dt = dt;
    this.cleared = ring.cleared;
    this.lo = this.hi = 0;
    this.computed = 0;
  }

  /** dt [s], or the width cached when dt differs from it by rounding only: a live view's
   * span, t1 - t0, changes in its last bits as t1 moves, and must not reset the cache. */
  snap(dt) {
    return Math.abs(dt - this.dt) <= 1e-9 * dt ? this.dt : dt;
  }

  /** Make columns [k0, k1) of ring, dt [s] wide, current (arrays indexed by k & mask). */
  update(ring, dt, k0, k1) {
    if (ring !== this.ring || dt !== this.dt || ring.cleared !== this.cleared || k1 - k0 + 2 > this.size) {
      this.reset(ring, dt, k1 - k0);
    }
    // Once the ring has wrapped, columns older than its oldest sample lost samples: they
    // are summarised afresh each frame and never cached.
    const kHeld = ring.first > 0 ? Math.ceil(ring.time(ring.first) / dt) : -Infinity;
    const start = Math.min(k1, Math.max(k0, kHeld));
    this.lo = Math.max(this.lo, this.hi - this.size);
    if (this.lo >= this.hi || start < this.lo || start > this.hi || this.hi > k0 + this.size) {
      this.lo = this.hi = start;
    }
    this.span(k0, start, false);
    this.span(Math.max(start, this.hi), k1, true);
    return this;
  }

  /** Summarise columns [from, to); cache = extend the cached run when they are complete. */
  span(from, to, cache) {
    if (from >= to) return;
    const { ring, dt } = this;
    const newest = ring.n ? ring.lastTime() : -Infinity;
    let a = ring.lowerBound(from * dt);
    let stride = 1;
    for (let k = from; k < to; k++) {
      const end = (k + 1) * dt;
      const b = seek(ring, a, stride, end);
      if (b > a) stride = b - a;
      this.summarise(k, a, b);
      // Board time only grows: a sample at or after the column's end completes it.
      if (cache && k === this.hi && newest >= end) this.hi = k + 1;
      a = b;
    }
    this.computed += to - from;
    this.total += to - from;
  }

  summarise(k, a, b) {
    const j = k & this.mask;
    const ring = this.ring;
    let flags = 0;
    if (b > a) {
      const mm = ring.minMax(a, b, this.mm);
      if (mm[0] <= mm[1]) {
        this.min[j] = mm[0];
        this.max[j] = mm[1];
        let i = a;
        while (ring.value(i) !== ring.value(i)) i++;
        this.first[j] = ring.value(i);
        flags = SAMPLES | (i > a ? GAP_BEFORE : 0);
        i = b - 1;
        while (ring.value(i) !== ring.value(i)) i--;
        this.last[j] = ring.value(i);
        flags |= i < b - 1 ? GAP_AFTER : 0;
      } else {
        flags = GAP_BEFORE | GAP_AFTER; // gap markers only
      }
    }
    this.flags[j] = flags;
  }
}

/** First index in [from, n] with time >= time; starts at from + stride (samples are
 * near-uniform, so the previous column's count is almost always right) and walks a few
 * steps, falling back to a binary search after a gap or a burst. */
function seek(ring, from, stride, time) {
  const end = ring.n;
  let g = Math.min(end, from + stride);
  for (let k = 0; k < 16; k++) {
    if (g < end && ring.time(g) < time) g++;
    else if (g > from && ring.time(g - 1) >= time) g--;
    else return g;
  }
  return Math.max(from, ring.lowerBound(time));
}
