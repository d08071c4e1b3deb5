"""One client's control panel: the folders of ``app.viewer.panel``'s modules, laid out.

From the top: the status line (and why the wheel keeps turning, when it does), the Run
folder (``run``: pause, step, speed, push, reset, camera), the plots (``plots``: shared by
every tab, so they stay in view while parameters change), then the tabs:

- Lab: the beginner's controls (``parameters``: controller, Kp, Kd, Kw, filter α);
- All parameters: every other schema field, by folder;
- Experiments (``experiments``): the IMU calibration and the motor's step response;
- My files (``files``): my CSV, my preset file, reset to defaults; the H-bridge table;
- Teacher (only for a caller the access rules let teach): the loop's statistics.

``robot`` adds the serial robot's folder when the server has a robot configured.
``Panel.refresh`` is called by the display thread with a fresh ``SessionState``.
"""

from __future__ import annotations

from collections.abc import Callable

import viser

from app.core.params import ParamError
from app.runtime.session import Session, SessionState
from app.viewer.panel.experiments import Experiments
from app.viewer.panel.files import MyFiles
from app.viewer.panel.lessons import LessonsTab
from app.viewer.panel.parameters import ParameterControls, set_text
from app.viewer.panel.plots import LivePlots
from app.viewer.panel.run import Readouts, RunControls
from app.viewer.stability import StabilityPanel

__all__ = ["Panel", "may"]


def may(session, command: str) -> bool:
    """Whether the caller behind ``session`` may run ``command`` (a value of the web
    layer's ``Command``: "teach", "robot", ...), asked of its view, the same rules the web
    layer applies. Anything that is not a caller's view (a bare session) may nothing."""
    allowed = getattr(session, "allowed", None)
    return bool(allowed(command)) if callable(allowed) else False


class Panel:
    """The controls, live plots and readouts of one browser, bound to one session."""

    def __init__(self, client: viser.ClientHandle, session: Session, lessons=None) -> None:
        self.client = client
        self.session = session
        self.teacher = may(session, "teach")
        gui = client.gui
        self.readouts = Readouts(client)
        self.params = ParameterControls(client, session, self.readouts.show_error)
        self.run = RunControls(client, session, self._guard)
        self.plots = LivePlots(client, session)
        tabs = gui.add_tab_group()
        with tabs.add_tab("Lab", viser.Icon.BIKE):
            self.params.build_beginner()
        self.lessons = None
        if lessons is not None:  # the server's LessonBook
            with tabs.add_tab("Lessons", viser.Icon.BOOK):
                self.lessons = LessonsTab(client, session, lessons)
        with tabs.add_tab("All parameters", viser.Icon.ADJUSTMENTS):
            self.params.build_all(self._guard)
        with tabs.add_tab("Experiments", viser.Icon.FLASK):
            self.experiments = Experiments(client, session, self._guard)
        with tabs.add_tab("My files", viser.Icon.FILE):
            self.files = MyFiles(client, session, self._guard, self._notify)
            self.readouts.build_bridge()
        with tabs.add_tab("Stability", viser.Icon.CHART_DOTS):
            self.stability = StabilityPanel(client, session)
        self.loop_line = None
        if self.teacher:
            with tabs.add_tab("Teacher", viser.Icon.SCHOOL):
                self.loop_line = gui.add_markdown("")
        self.refresh(session.state(), force=True)

    @property
    def inputs(self) -> dict:
        """The parameter controls by dotted field name."""
        return self.params.inputs

    def _notify(self, message: str) -> None:
        self.client.add_notification("Done", message, color="green", auto_close_seconds=4.0)

    def _guard(self, fn: Callable) -> Callable:
        """Run a button's action; show a refusal instead of raising into viser."""
        def wrapped(event) -> None:
            try:
                fn(event)
            except (ValueError, ParamError) as exc:
                self.readouts.show_error(str(exc))
        return wrapped

    def refresh(self, st: SessionState, force: bool = False, loop_text: str = "",
                push_times: tuple[float, ...] = ()) -> None:
        """Readouts and plots from a snapshot; controls follow a parameter change.

        ``loop_text`` (the real-time loop's statistics) shows in the teacher's view only.
        """
        params = self.session.params
        self.readouts.refresh(st, getattr(self.session, "challenge", ""), params)
        self.run.refresh(st, "")
        if self.loop_line is not None:
            set_text(self.loop_line, f"Loop statistics: {loop_text}" if loop_text else "")
        locked = frozenset(getattr(self.session, "locked", frozenset()))
        if force or self.params.needs_sync(st.params_version):
            self.params.sync(st.params_version)
            self.experiments.refresh()
        self.params.set_locked(locked, force=False)
        self.plots.refresh(push_times)
        self.stability.refresh(st)
        if self.lessons is not None:
            self.lessons.refresh()
