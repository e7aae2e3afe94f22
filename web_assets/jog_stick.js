// The on-screen jog stick: a knob dragged inside a ring with pointer events (mouse, pen,
// touch). Holding the knob down is its deadman: lifting the pointer, or losing it to the
// browser (pointercancel, lost capture), springs the knob back and releases.

import { h } from "./dom.js";

export class JogStick {
  /** onChange() runs whenever held or value changes. */
  constructor(onChange) {
    this.onChange = onChange;
    this.held = false;
    this.x = 0;
    this.y = 0;
    this.pointer = null;
    this.knob = h("div", { class: "jog-knob" });
    this.el = h("div", {
      class: "jog-stick", role: "slider", "aria-label": "jog stick: press and drag; release to stop",
      tabindex: "-1",
    }, this.knob);
    this.el.addEventListener("pointerdown", (e) => this.down(e));
    this.el.addEventListener("pointermove", (e) => this.move(e));
    for (const kind of ["pointerup", "pointercancel", "lostpointercapture"]) {
      this.el.addEventListener(kind, (e) => this.up(e));
    }
  }

  down(event) {
    if (this.pointer !== null) return;
    event.preventDefault();
    this.pointer = event.pointerId;
    this.el.setPointerCapture?.(event.pointerId);
    this.held = true;
    this.move(event);
  }

  move(event) {
    if (event.pointerId !== this.pointer) return;
    const box = this.el.getBoundingClientRect();
    const radius = box.width / 2;
    let x = (event.clientX - box.left - radius) / radius;
    let y = -(event.clientY - box.top - radius) / radius; // up is +
    const norm = Math.hypot(x, y);
    if (norm > 1) {
      x /= norm;
      y /= norm;
    }
    this.set(x, y);
  }

  up(event) {
    if (event.pointerId !== this.pointer) return;
    this.release();
  }

  /** Let go, whatever the pointer is doing (the page lost focus). */
  release() {
    this.pointer = null;
    this.held = false;
    this.set(0, 0);
  }

  set(x, y) {
    this.x = x;
    this.y = y;
    const r = this.el.clientWidth / 2 - this.knob.clientWidth / 2;
    this.knob.style.transform = `translate(${x * r}px, ${-y * r}px)`;
    this.onChange();
  }
}
