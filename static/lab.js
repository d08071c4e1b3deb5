// Bike Lab's additions to viser's client page (served at /lab/ with lab.css).
//
// 1. Number boxes apply a whole value: on Enter or when the box loses focus, never on
//    each keystroke (typing 15 must not apply 1 first). Keystrokes are kept from viser's
//    handlers until then; the arrow keys still step the value at once.
// 2. Plots keep their time axis on the data after they were hidden (a tab or folder
//    switched away and back): an axis left far from the data is put back on it.
// 3. View modes from the address: ?view=projector (large type, bike and plots) and
//    ?view=teacher; touch screens get the class "bikelab-touch" (hints shown in the panel).
// 4. The 3D view's WebSocket carries the page's ?session=<id> (and ?view), so a projector
//    opened on a student's bike shows that bike: viser's client connects to the page's
//    address without its query unless told otherwise by ?websocket=.
(() => {
  "use strict";
  const root = document.documentElement;
  const query = new URLSearchParams(window.location.search);

  // ---- 4. the socket carries the page's bike -------------------------------------------
  const forwarded = new URLSearchParams();
  for (const key of ["session", "view"]) {
    if (query.get(key)) forwarded.set(key, query.get(key));
  }
  if ([...forwarded].length > 0) {
    const base = window.location.origin.replace(/^http/, "ws") +
      window.location.pathname.replace(/\/+$/, "");
    query.set("websocket", base + "?" + forwarded.toString());
    window.history.replaceState(null, "", "?" + query.toString());
  }
  const view = query.get("view");
  if (view === "projector" || view === "teacher") root.classList.add("bikelab-" + view);
  if (window.matchMedia && window.matchMedia("(hover: none)").matches) {
    root.classList.add("bikelab-touch");
  }

  // ---- 1. whole values only ------------------------------------------------------------
  let committing = false;
  const isNumberBox = (el) =>
    el instanceof HTMLInputElement && el.getAttribute("inputmode") === "decimal" &&
    !!el.closest(".mantine-NumberInput-root");
  const pending = new WeakMap(); // box -> text typed since the last commit

  function commit(box) {
    if (!pending.has(box)) return;
    pending.delete(box);
    committing = true;
    try {
      // The typed text is in the box; an input event now lets viser read it once, whole.
      box.dispatchEvent(new Event("input", { bubbles: true }));
    } finally {
      committing = false;
    }
  }

  window.addEventListener("input", (e) => {
    if (committing || !isNumberBox(e.target)) return;
    pending.set(e.target, e.target.value);
    e.stopImmediatePropagation();
  }, true);
  window.addEventListener("keydown", (e) => {
    if (!isNumberBox(e.target)) return;
    if (e.key === "Enter") commit(e.target);
    else if (e.key === "Escape") { pending.delete(e.target); e.target.blur(); }
  }, true);
  // The box's own blur handler would clamp an out-of-range value into range and apply
  // that instead; the server refuses a value out of range as a whole, so skip it.
  window.addEventListener("focusout", (e) => {
    if (!isNumberBox(e.target)) return;
    commit(e.target);
    e.stopImmediatePropagation();
  }, true);

  // ---- 2. plot axes back on their data ---------------------------------------------------
  function healPlots() {
    const plots = (window.__viserTestpoints || {}).uplots || {};
    for (const { chart } of Object.values(plots)) {
      const xs = chart.data && chart.data[0];
      if (!xs || xs.length < 2) continue;
      const lo = xs[0], hi = xs[xs.length - 1], x = chart.scales.x;
      if (x.min == null || x.max == null) continue;
      const off = x.max < lo || x.min > hi || (x.max - x.min) < 0.05 * (hi - lo) &&
        (x.max < hi - 0.5 * (hi - lo));
      if (off) chart.setScale("x", { min: lo, max: hi });
    }
  }
  window.addEventListener("click", () => setTimeout(healPlots, 300), true);
  setInterval(healPlots, 1000);
  window.bikelabHealPlots = healPlots;
})();
