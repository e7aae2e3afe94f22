// Tiny DOM utilities: the page is built from the server's schema, without a framework.

/** Create an element: h("td", {class: "num"}, "text", child, ...). */
export function h(tag, attrs = {}, ...children) {
  const el = document.createElement(tag);
  for (const [key, value] of Object.entries(attrs)) {
    if (value === undefined || value === null || value === false) continue;
    if (key === "class") el.className = value;
    else if (key === "dataset") Object.assign(el.dataset, value);
    else if (key.startsWith("on")) el.addEventListener(key.slice(2), value);
    else el.setAttribute(key, value === true ? "" : value);
  }
  for (const child of children.flat()) {
    if (child === null || child === undefined) continue;
    el.append(child instanceof Node ? child : String(child));
  }
  return el;
}

/** Set text only when it changed (telemetry updates 25 times a second). */
export function setText(el, text) {
  const value = String(text);
  if (el.textContent !== value) el.textContent = value;
}

/** An integer with thousands separators, as the seed's panel shows them. */
export function fmtInt(value) {
  if (value === null || value === undefined) return "—";
  return Number(value).toLocaleString("en-US");
}

/** A float with fixed decimals (monospace columns stay aligned). */
export function fmtFloat(value, digits = 5) {
  if (value === null || value === undefined) return "—";
  return Number(value).toFixed(digits);
}

/** "label [unit]" for headings and form labels. */
export function labelWithUnit(label, unit) {
  return unit ? `${label} [${unit}]` : label;
}
