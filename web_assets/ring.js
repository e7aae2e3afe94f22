// Per-channel ring buffer of (board time [s], value) samples in typed arrays, plus the
// min/max of every block of BLOCK samples, so a wide view can be decimated per pixel
// column without visiting every sample (columns.js). A NaN value marks a gap (frames the
// board sent that never arrived, or a dropped link): the trace is not joined across it.

export const BLOCK = 16;

export class Ring {
  /** capacity: samples kept (rounded up to a power of two, at least 4 blocks). */
  constructor(capacity) {
    let cap = BLOCK * 4;
    while (cap < capacity) cap *= 2;
    this.cap = cap;
    this.mask = cap - 1;
    this.t = new Float64Array(cap);
    this.v = new Float32Array(cap);
    const blocks = cap / BLOCK;
    this.bmin = new Float32Array(blocks);
    this.bmax = new Float32Array(blocks);
    this.bmask = blocks - 1;
    this.n = 0; // samples ever pushed: absolute index of the next one
    this.dropped = 0; // samples the server could not send (browser behind)
    this.cleared = 0; // times cleared: caches of this ring's samples compare it
  }

  /** Absolute index of the oldest sample still held. */
  get first() {
    return Math.max(0, this.n - this.cap);
  }

  get length() {
    return this.n - this.first;
  }

  clear() {
    this.n = 0;
    this.dropped = 0;
    this.cleared += 1;
  }

  push(times, values) {
    const { t, v, mask, bmin, bmax, bmask } = this;
    let k = this.n;
    for (let i = 0; i < times.length; i++, k++) {
      const x = values[i];
      t[k & mask] = times[i];
      v[k & mask] = x;
      const b = (k / BLOCK) & bmask;
      if (k % BLOCK === 0) {
        bmin[b] = Infinity;
        bmax[b] = -Infinity;
      }
      // NaN (a gap) fails both comparisons and stays out of the summary.
      if (x < bmin[b]) bmin[b] = x;
      if (x > bmax[b]) bmax[b] = x;
    }
    this.n = k;
  }

  /** Mark a gap after the newest sample (the link dropped): a NaN at the newest time. */
  markGap() {
    if (this.n === 0 || this.value(this.n - 1) !== this.value(this.n - 1)) return;
    this.push([this.lastTime()], [NaN]);
  }

  time(i) {
    return this.t[i & this.mask];
  }

  value(i) {
    return this.v[i & this.mask];
  }

  lastTime() {
    return this.n > 0 ? this.t[(this.n - 1) & this.mask] : NaN;
  }

  /** First absolute index in [first, n] whose time is >= time (board time only grows). */
  lowerBound(time) {
    let lo = this.first;
    let hi = this.n;
    const { t, mask } = this;
    while (lo < hi) {
      const mid = (lo + hi) >>> 1;
      if (t[mid & mask] < time) lo = mid + 1;
      else hi = mid;
    }
    return lo;
  }

  /** Index of the sample nearest to time (-1 when empty). */
  nearest(time) {
    if (this.n === 0) return -1;
    const i = this.lowerBound(time);
    if (i >= this.n) return this.n - 1;
    if (i > this.first && time - this.time(i - 1) < this.time(i) - time) return i - 1;
    return i;
  }

  /** [min, max] of samples [i0, i1): raw at the edges, block summaries in between. */
  minMax(i0, i1, out) {
    let mn = Infinity;
    let mx = -Infinity;
    const { v, mask } = this;
    const fullFrom = Math.ceil(i0 / BLOCK) * BLOCK;
    const fullTo = Math.floor(i1 / BLOCK) * BLOCK;
    if (fullTo - fullFrom < 2 * BLOCK) {
      for (let i = i0; i < i1; i++) {
        const x = v[i & mask];
        if (x < mn) mn = x;
        if (x > mx) mx = x;
      }
    } else {
      for (let i = i0; i < fullFrom; i++) {
        const x = v[i & mask];
        if (x < mn) mn = x;
        if (x > mx) mx = x;
      }
      // Blocks at or after `first` are whole and still theirs (capacity is a multiple).
      const { bmin, bmax, bmask } = this;
      for (let b = fullFrom / BLOCK; b < fullTo / BLOCK; b++) {
        if (bmin[b & bmask] < mn) mn = bmin[b & bmask];
        if (bmax[b & bmask] > mx) mx = bmax[b & bmask];
      }
      for (let i = fullTo; i < i1; i++) {
        const x = v[i & mask];
        if (x < mn) mn = x;
        if (x > mx) mx = x;
      }
    }
    out[0] = mn;
    out[1] = mx;
    return out;
  }
}
