// The 3D twin panel: viser's client in a same-origin frame (/twin/, relayed by the console,
// so the token cookie and the origin check protect it too). Shown only when the console
// has a twin (JIMI's Knee and Hip boards); /twin/ also works in a tab of its own.

async function showTwin(section) {
  const reply = await fetch("/api/twin", { cache: "no-store" });
  if (!reply.ok) return; // no robot here (the bench): the panel stays hidden
  const state = await reply.json();
  const title = document.createElement("h2");
  title.textContent = `3D twin (${state.mount}) `;
  const own = document.createElement("a");
  own.href = "/twin/";
  own.target = "_blank";
  own.textContent = "open on its own ↗";
  title.append(own);
  const legend = document.createElement("p");
  legend.className = "muted";
  legend.textContent = "measured pose solid, commanded pose translucent blue, ground force red, " +
    "centre of mass yellow, foot trail green";
  const frame = document.createElement("iframe");
  frame.id = "twin-frame";
  frame.src = "/twin/";
  frame.title = "3D twin";
  frame.style.cssText = "width: 100%; height: 440px; border: 0;";
  // The frame is a document of its own: pass its keys to the page, so Space and Esc (STOP)
  // work while the twin has the focus.
  frame.addEventListener("load", () => {
    for (const type of ["keydown", "keyup"]) {
      frame.contentWindow.addEventListener(type, (e) => {
        const copy = new KeyboardEvent(type, {
          key: e.key, code: e.code, repeat: e.repeat, bubbles: true, cancelable: true,
          shiftKey: e.shiftKey, ctrlKey: e.ctrlKey, altKey: e.altKey, metaKey: e.metaKey,
        });
        if (!document.dispatchEvent(copy)) e.preventDefault();
      }, { capture: true });
    }
  });
  section.append(title, legend, frame);
  section.hidden = false;
}

const section = document.getElementById("twin");
if (section) showTwin(section).catch((err) => console.warn("twin panel:", err));
