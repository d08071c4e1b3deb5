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
// 5. A student with a bike of their own types a name (or seat) on first opening the lab;
//    the teacher's table shows it.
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
  const before = new WeakMap(); // box -> its text when that typing began (what its handlers saw)
  const setText = Object.getOwnPropertyDescriptor(HTMLInputElement.prototype, "value").set;

  // The box's formatter (react-number-format) reads a change against the caret it noted at
  // the last keydown; after keystrokes it never saw, that note is stale and it misreads the
  // whole value (0.5 over 1 came out as 1, nothing sent). So a commit replays the change as
  // one paste over the old text: old text selected, a keydown to note that, then the new text.
  function commit(box) {
    if (!pending.has(box)) return;
    // What was typed: the box's own text may already be back at the old value (a re-render
    // on leaving the box writes the value its handlers hold into it).
    const text = pending.get(box);
    pending.delete(box);
    const old = before.has(box) ? before.get(box) : text;
    before.delete(box);
    committing = true;
    try {
      setText.call(box, old); // bypasses React's value tracker: it still holds the old text
      box.setSelectionRange(0, old.length);
      box.dispatchEvent(new KeyboardEvent("keydown", { key: "Unidentified", bubbles: true }));
      setText.call(box, text);
      box.setSelectionRange(text.length, text.length);
      // The typed text is in the box; an input event now lets viser read it once, whole.
      box.dispatchEvent(new Event("input", { bubbles: true }));
    } finally {
      committing = false;
    }
  }

  window.addEventListener("beforeinput", (e) => {
    if (!committing && isNumberBox(e.target) && !pending.has(e.target)) {
      before.set(e.target, e.target.value);
    }
  }, true);
  window.addEventListener("input", (e) => {
    if (committing || !isNumberBox(e.target)) return;
    pending.set(e.target, e.target.value);
    e.stopImmediatePropagation();
  }, true);
  window.addEventListener("keydown", (e) => {
    if (!isNumberBox(e.target)) return;
    if (e.key === "Enter") commit(e.target);
    else if (e.key === "Escape") { // back to the value shown before typing, nothing applied
      if (pending.has(e.target) && before.has(e.target)) setText.call(e.target, before.get(e.target));
      pending.delete(e.target);
      before.delete(e.target);
      e.target.blur();
    }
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

  // ---- 5. the student's name -----------------------------------------------------------
  async function askName() {
    if (query.get("session") || view) return; // a projector or the teacher's view
    let me;
    try {
      me = await (await fetch("/api/me", { credentials: "same-origin" })).json();
    } catch (e) {
      return;
    }
    if (me.mode !== "per_student" || me.role !== "student" || me.name) return;
    const form = document.createElement("form");
    form.id = "bikelab-name";
    form.innerHTML = `<label for="bikelab-name-input">Your name (or seat), for your teacher</label>
      <input id="bikelab-name-input" maxlength="40" autocomplete="name" required>
      <button type="submit">Start</button><p class="bikelab-name-error" role="alert"></p>`;
    form.onsubmit = async (e) => {
      e.preventDefault();
      const name = form.querySelector("input").value.trim();
      let r;
      for (let tries = 0; tries < 20; tries++) { // 409: the bike comes with the 3D view's socket
        r = await fetch("/api/me/name", {
          method: "POST", credentials: "same-origin",
          headers: { "content-type": "application/json" }, body: JSON.stringify({ name }),
        });
        if (r.status !== 409) break;
        await new Promise((ok) => setTimeout(ok, 1000));
      }
      if (r.ok) form.remove();
      else form.querySelector(".bikelab-name-error").textContent =
        "That name was not taken: " + ((await r.json().catch(() => ({}))).detail || r.status);
    };
    document.body.appendChild(form);
    form.querySelector("input").focus();
  }
  if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", askName);
  else askName();

  // ---- 3. projector: the bike, the status and the plots, large ----------------------------
  // The run controls and the tab titles are hidden (a projector is watched, not used), so
  // the status, the gains and the plots come first, in large type. Parts are found by title.
  function byText(text) {
    return document.evaluate(`//*[normalize-space(text())='${text}' and not(self::label)]`,
      document, null, XPathResult.FIRST_ORDERED_NODE_TYPE, null).singleNodeValue;
  }
  function floating(el) {
    for (let e = el; e && e !== document.body; e = e.parentElement) {
      const pos = getComputedStyle(e).position;
      if (pos === "absolute" || pos === "fixed") return e;
    }
    return null;
  }
  function tidyProjector() {
    for (const title of ["Run"]) {
      const legend = byText(title);
      const folder = legend && legend.parentElement && legend.parentElement.closest(".mantine-Paper-root");
      if (folder) folder.classList.add("bikelab-hidden");
    }
    const tabs = document.querySelector('[role="tablist"]');
    if (tabs) {
      tabs.classList.add("bikelab-hidden"); // the Lab tab stays: the gains, read-only here
    }
  }
  // A phone: the panel is a sheet across the whole width, under the bike.
  function tidyPhone() {
    const tabs = document.querySelector('[role="tablist"]');
    const sheet = tabs && floating(tabs);
    if (sheet) sheet.classList.add("bikelab-sheet");
  }
  if (window.matchMedia && window.matchMedia("(max-width: 600px)").matches) {
    setInterval(tidyPhone, 1000);
  }
  if (view === "projector") {
    let queued = false; // at most twice a second: the panel changes ten times a second
    new MutationObserver(() => {
      if (queued) return;
      queued = true;
      setTimeout(() => { queued = false; tidyProjector(); }, 500);
    }).observe(document.documentElement, { childList: true, subtree: true });
  }

  // ---- touch screens: hints written under the controls -------------------------------------
  if (root.classList.contains("bikelab-touch")) {
    const tick = setInterval(() => {
      const label = [...document.querySelectorAll("label")].find((l) => l.textContent.trim() === "Show hints");
      const box = label && document.getElementById(label.getAttribute("for"));
      if (box && box.type === "checkbox") {
        if (!box.checked) box.click();
        clearInterval(tick);
      }
    }, 1000);
  }
})();
