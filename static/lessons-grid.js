// The teacher's class × lessons grid: steps passed per student and lesson, live (every 2 s),
// with a CSV export and "assign a lesson to the whole class" (optionally locking its set-up).
// It fills <section id="lessons-grid"> on the teacher's page, and stays hidden until the
// teacher is signed in (the grid's API answers 401 before).
(() => {
  const root = document.getElementById("lessons-grid");
  if (!root) return;
  root.hidden = true;
  root.innerHTML = `
    <h2>Lessons</h2>
    <p class="lg-note">Steps passed, per student and lesson. A full cell is a lesson complete.
      <a id="lg-csv" href="/api/teacher/lessons.csv" download>Export as CSV</a></p>
    <div style="overflow-x:auto"><table id="lg-table"></table></div>
    <div class="row">
      <label>Assign to the whole class: <select id="lg-lesson"></select></label>
      <label><input type="checkbox" id="lg-lock"> lock its set-up</label>
      <button id="lg-assign">Assign</button>
      <button id="lg-clear">Clear the assignment</button>
      <span id="lg-msg"></span>
    </div>`;
  const style = document.createElement("style");
  style.textContent = `
    #lg-table td.lg-cell { text-align: center; min-width: 2.6rem; }
    #lg-table td.lg-done { background: #d3f9d8; font-weight: 600; }
    #lg-table td.lg-part { background: #fff3bf; }
    #lg-table th.lg-head { writing-mode: vertical-rl; transform: rotate(180deg);
      font-weight: normal; font-size: .85rem; padding: .3rem .2rem; white-space: nowrap; }
    #lg-table th.lg-assigned { color: #1f6feb; font-weight: 700; }
    .lg-note { color: #555; }`;
  document.head.appendChild(style);
  const $ = (id) => document.getElementById(id);
  const esc = (s) => String(s).replace(/[&<>"']/g, (c) => ({"&": "&amp;", "<": "&lt;",
    ">": "&gt;", '"': "&quot;", "'": "&#39;"}[c]));
  let filled = false;

  async function post(url, body) {
    const r = await fetch(url, {method: "POST", credentials: "same-origin",
      headers: {"content-type": "application/json"}, body: JSON.stringify(body)});
    const data = await r.json().catch(() => null);
    if (!r.ok) throw new Error((data && (typeof data.detail === "string" ? data.detail
      : JSON.stringify(data.detail))) || r.statusText);
    return data;
  }

  async function refresh() {
    let g;
    try {
      const r = await fetch("/api/teacher/lessons", {credentials: "same-origin"});
      if (!r.ok) { root.hidden = true; return; }
      g = await r.json();
    } catch (e) { return; }
    root.hidden = false;
    if (!filled) {
      $("lg-lesson").innerHTML = g.lessons.map((l) =>
        `<option value="${esc(l.name)}">${l.number}. ${esc(l.title)}</option>`).join("");
      filled = true;
    }
    const head = `<tr><th>student</th>${g.lessons.map((l) =>
      `<th class="lg-head${l.name === g.assigned ? " lg-assigned" : ""}" title="${esc(l.title)}">` +
      `${l.number}. ${esc(l.title)}</th>`).join("")}<th>complete</th></tr>`;
    const who = (s) => s.session_id === "main" ? "(shared bike)"
      : s.name ? esc(s.name) : `(no name yet) <small>${esc(s.session_id)}</small>`;
    const rows = g.students.map((s) => `<tr data-session="${esc(s.session_id)}"><td>${who(s)}</td>${
      g.lessons.map((l) => {
        const c = s.cells[l.name];
        const cls = c.complete ? "lg-done" : c.passed ? "lg-part" : "";
        return `<td class="lg-cell ${cls}" data-lesson="${esc(l.name)}">${c.passed}/${c.steps}</td>`;
      }).join("")}<td class="lg-cell">${s.complete}</td></tr>`).join("");
    $("lg-table").innerHTML = head + rows;
  }

  $("lg-assign").onclick = async () => {
    try {
      const r = await post("/api/teacher/lessons/assign",
        {name: $("lg-lesson").value, lock: $("lg-lock").checked});
      $("lg-msg").textContent = `Assigned to ${r.sessions} bikes` +
        (r.locked.length ? `; locked: ${r.locked.join(", ")}` : "") + ".";
      refresh();
    } catch (e) { $("lg-msg").textContent = "Refused: " + e.message; }
  };
  $("lg-clear").onclick = async () => {
    try { await post("/api/teacher/lessons/assign", {name: null}); $("lg-msg").textContent = "No lesson assigned."; refresh(); }
    catch (e) { $("lg-msg").textContent = "Refused: " + e.message; }
  };
  refresh();
  setInterval(refresh, 2000);
})();
