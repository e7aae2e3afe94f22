// Edge trigger: a channel crossing a level, rising or falling. "normal" re-triggers on each
// crossing and holds the last full window; "single" fires once and the scope stops there.
// A crossing counts once the window after it (1 - pre of the span) has arrived.

export class Trigger {
  constructor() {
    this.mode = "off"; // off | normal | single
    this.channel = "";
    this.level = 0;
    this.slope = "rising";
    this.pre = 0.25; // fraction of the window before the trigger point
    this.state = "off"; // off | armed | triggered | fired
    this.time = null; // board time of the shown trigger point
    this.scanned = 0; // absolute ring index up to which crossings were looked for
    this.pending = []; // crossings waiting for their post-trigger samples
    this.count = 0;
  }

  arm(ring) {
    this.state = this.mode === "off" ? "off" : "armed";
    this.time = null;
    this.pending = [];
    this.scanned = ring ? ring.n : 0; // only what arrives from now on
  }

  /** Look at new samples of ring; returns true when a (new) trigger window is complete. */
  update(ring, span) {
    if (this.mode === "off" || this.state === "fired" || !ring) return false;
    const rising = this.slope === "rising";
    const level = this.level;
    let i = Math.max(this.scanned, ring.first + 1);
    for (; i < ring.n; i++) {
      const a = ring.value(i - 1);
      const b = ring.value(i);
      const hit = rising ? a < level && b >= level : a > level && b <= level;
      if (!hit) continue;
      const ta = ring.time(i - 1);
      const tb = ring.time(i);
      const f = b !== a ? (level - a) / (b - a) : 0;
      this.pending.push(ta + f * (tb - ta));
      if (this.pending.length > 256) this.pending.shift();
    }
    this.scanned = ring.n;
    const newest = ring.lastTime();
    let complete = null;
    while (this.pending.length && this.pending[0] + (1 - this.pre) * span <= newest) {
      complete = this.pending.shift();
      if (this.mode === "single") break;
    }
    if (complete === null) return false;
    this.time = complete;
    this.count += 1;
    this.state = this.mode === "single" ? "fired" : "triggered";
    return true;
  }

  /** The window [t0, t1) about the trigger point for a span. */
  window(span) {
    return { t0: this.time - this.pre * span, t1: this.time + (1 - this.pre) * span };
  }
}
