"""The panel's Lessons tab: the list with progress, the current step's text beside the bike,
its inputs, Run, Check (pass, or what is off in numbers), hints after a failed try, and
"Reset this step".

Every button calls the same ``LessonBook`` methods as ``/api/lessons``, so the checks are
the server's, measured on this browser's bike, whichever UI asked. When the teacher
assigns a lesson to the class, the tab opens it.

Callbacks are plain ``def`` (viser's thread pool); each takes the tab's lock.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np
import viser

from app.core.lessons import StepRefused, fmt, render
from app.core.params import ParamError
from app.runtime.lessons import LessonBike, LessonBook

NO_LESSON = "(choose a lesson)"


class LessonsTab:
    """One browser's Lessons tab, bound to its bike and the lab's LessonBook."""

    def __init__(self, client: viser.ClientHandle, session: Any, book: LessonBook) -> None:
        self.client = client
        self.gui = client.gui
        self.session = session
        self.bike = LessonBike(session)
        self.book = book
        self.name: str | None = None
        self.index = 0
        self._lock = threading.RLock()
        self._inputs: dict[str, Any] = {}
        self._input_handles: list[Any] = []
        self._seen_version = -1
        self._seen_assigned = book.assigned
        self._build()

    # ---- building ---------------------------------------------------------------------
    def _labels(self) -> list[str]:
        out = [NO_LESSON]
        for n in self.book.lessons:
            s = self.book.summary(self.bike.id, n)
            mark = " ✓" if s["complete"] else f" ({s['passed']}/{s['steps']})" if s["passed"] else ""
            out.append(f"{s['number']}. {s['title']}{mark}")
        return out

    def _build(self) -> None:
        gui = self.gui
        self.chooser = gui.add_dropdown("Lesson", self._labels(), initial_value=NO_LESSON,
                                        hint="Every lesson: one idea of the design document, "
                                        "a prediction, a measurement and a pass criterion.")
        self.chooser.on_update(self._guard(self._on_choose))
        self.progress = gui.add_markdown("")
        self.nav = gui.add_button_group("Step", ("◀ Previous", "Next ▶"))
        self.nav.on_click(self._guard(self._on_nav))
        self.step_html = gui.add_html("")
        self.inputs_folder = gui.add_folder("Your answers")
        self.actions = gui.add_button_group("Do", ("Run", "Check", "Reset this step"),
                                            hint="Run: the experiment, on your bike. Check: "
                                            "the server measures and compares. Reset: start "
                                            "the step again.")
        self.actions.on_click(self._guard(self._on_action))
        self.message = gui.add_markdown("")
        self.shown = gui.add_markdown("")
        z = np.zeros(2)
        self.plot = gui.add_uplot((z, z), ({"label": "t (s)"}, {"label": "", "stroke": "#1c7ed6",
                                                                "width": 2}),
                                  title="The run", scales={"x": {"time": False}}, aspect=1.8,
                                  visible=False)
        self.results = gui.add_markdown("")
        self.hints = gui.add_markdown("")
        with gui.add_folder("The physics", expand_by_default=False):
            self.physics = gui.add_html("")
        self.worksheet = gui.add_markdown("")
        self._show()

    def _guard(self, fn):
        def wrapped(event) -> None:
            if getattr(event, "client", None) is None:
                return
            with self._lock:
                try:
                    fn(event)
                except (StepRefused, ParamError, ValueError, KeyError) as exc:
                    self.message.content = f"⚠ **{str(exc).strip(chr(39))}**"
                self._show()
        return wrapped

    # ---- actions -------------------------------------------------------------------------
    def open(self, name: str) -> None:
        """Open lesson ``name`` on this bike (its set-up applied) at the step it was on."""
        with self._lock:
            st = self.book.start(self.bike, name)
            self.name, self.index = name, st.step
            self.message.content = ""
            labels = self._labels()
            lesson = self.book.get(name)
            self.chooser.options = labels
            self.chooser.value = labels[list(self.book.lessons).index(name) + 1]
            self.physics.content = render(lesson.physics)
            self.worksheet.content = f"[Printable worksheet](/lessons/{name}/print)"
            self._build_inputs()
            self._show()

    def _on_choose(self, event) -> None:
        value = self.chooser.value
        if value == NO_LESSON:
            return
        index = self._labels().index(value) - 1 if value in self._labels() else -1
        names = list(self.book.lessons)
        if 0 <= index < len(names) and names[index] != self.name:
            self.open(names[index])

    def _on_nav(self, event) -> None:
        if self.name is None:
            return
        steps = len(self.book.get(self.name).steps)
        new = self.index + (1 if self.nav.value.startswith("Next") else -1)
        if 0 <= new < steps:
            self.book.goto(self.bike, self.name, new)
            self.index = new
            self.message.content = ""
            self._build_inputs()

    def _entered(self) -> dict[str, Any]:
        values = {}
        for name, handle in self._inputs.items():
            v = handle.value
            if isinstance(v, str) and not v.strip():
                continue
            values[name] = v
        return values

    def _on_action(self, event) -> None:
        if self.name is None:
            raise StepRefused("choose a lesson first")
        choice = self.actions.value
        if choice == "Reset this step":
            self.book.reset_step(self.bike, self.name, self.index)
            self.message.content = "The step is set up again."
            self._build_inputs()
            return
        values = self._entered()
        if values:
            self.book.enter(self.bike, self.name, self.index, values)
        if choice == "Run":
            self.message.content = "Running on your bike…"
            self.book.run(self.bike, self.name, self.index)
            self.message.content = "Run done: now **Check**."
        else:
            view = self.book.check(self.bike, self.name, self.index)
            self.message.content = ("**Pass.** " + ("On to the next step." if self._has_next()
                                                    else "Lesson complete.")
                                    if view["passed"] else "**Not yet.** See what is off below.")

    def _has_next(self) -> bool:
        return self.name is not None and self.index + 1 < len(self.book.get(self.name).steps)

    def _build_inputs(self) -> None:
        for h in self._input_handles:
            h.remove()
        self._input_handles, self._inputs = [], {}
        if self.name is None:
            return
        step = self.book.get(self.name).steps[self.index]
        state = self.book.step_view(self.bike.id, self.name, self.index)
        with self.inputs_folder:
            for spec in step.inputs:
                label = spec.label + (f" ({spec.unit})" if spec.unit else "")
                hint = ("Your prediction: enter it before you run." if spec.when == "before"
                        else "Enter it after the run.")
                old = state["inputs"].get(spec.name)
                if spec.choices:
                    handle = self.gui.add_dropdown(label[:60], ("—", *spec.choices),
                                                   initial_value=old if old else "—", hint=label)
                    handle = _Choice(handle)
                else:
                    handle = self.gui.add_text(label, "" if old is None else fmt(old, 6), hint=hint)
                self._inputs[spec.name] = handle
                self._input_handles.append(handle)
            if not step.inputs:
                note = self.gui.add_markdown("<small>Nothing to enter in this step.</small>")
                self._input_handles.append(note)

    # ---- showing ---------------------------------------------------------------------------
    def _show(self) -> None:
        if self.name is None:
            self.progress.content = ("Choose a lesson above. Each one sets up your bike, asks "
                                     "for a prediction where it fits, and checks your result.")
            self.nav.visible = self.actions.visible = False
            return
        lesson = self.book.get(self.name)
        step = lesson.steps[self.index]
        view = self.book.step_view(self.bike.id, self.name, self.index)
        summary = self.book.summary(self.bike.id, self.name)
        self.nav.visible = len(lesson.steps) > 1
        self.actions.visible = True
        done = "passed ✓" if view["passed"] else "not passed yet"
        self.progress.content = (f"**Lesson {lesson.number}: {lesson.title}**  \n"
                                 f"Step {self.index + 1} of {len(lesson.steps)} ({done}) · "
                                 f"{summary['passed']}/{summary['steps']} steps passed")
        self.step_html.content = (
            f"<div style='font-size:0.9em;line-height:1.4'><b>{step.title}</b>"
            f"{render(step.text)}</div>")
        shown = view["shown"]
        self.shown.content = ("**Measured:** " + " · ".join(
            f"{k.replace('_', ' ')} = {fmt(v)}" for k, v in shown.items())) if shown else ""
        self._show_series(view["series"])
        lines = []
        for r in view["results"]:
            mark = "✓" if r["passed"] else "✗"
            lines.append(f"{mark} {r['message']}")
        self.results.content = "  \n".join(lines)
        self.hints.content = ("**Hints**  \n" + "  \n".join(f"{i + 1}. {h}" for i, h in
                                                           enumerate(view["hints"]))
                              if view["hints"] else "")

    def _show_series(self, series: dict[str, list[float]]) -> None:
        keys = [k for k in series if k != "t_s"]
        if "t_s" not in series or not keys:
            self.plot.visible = False
            return
        t = np.asarray(series["t_s"], dtype=float)
        y = np.asarray(series[keys[0]], dtype=float)
        y = np.where(np.isfinite(y), y, 0.0)
        self.plot.data = (t, y)
        self.plot.title = keys[0].replace("_", " ")
        self.plot.visible = True

    def refresh(self) -> None:
        """Follow the teacher's assignment and progress made elsewhere (cheap when idle)."""
        book = self.book
        if book.assigned != self._seen_assigned:
            self._seen_assigned = book.assigned
            if book.assigned is not None and book.assigned != self.name:
                try:
                    self.open(book.assigned)
                    self.message.content = "**Your teacher opened this lesson for the class.**"
                except (StepRefused, ParamError, ValueError, KeyError) as exc:
                    self.message.content = f"⚠ {exc}"
        if book.version != self._seen_version:
            self._seen_version = book.version
            with self._lock:
                self._show()


class _Choice:
    """A dropdown whose first entry means "not chosen yet"."""

    def __init__(self, handle) -> None:
        self.handle = handle

    @property
    def value(self) -> str:
        v = self.handle.value
        return "" if v == "—" else v

    def remove(self) -> None:
        self.handle.remove()


def add_lessons_tab(client: viser.ClientHandle, session: Any, book: LessonBook) -> LessonsTab:
    """Build the tab's contents in the current container (the panel's Lessons tab)."""
    return LessonsTab(client, session, book)


__all__ = ["LessonsTab", "add_lessons_tab"]
