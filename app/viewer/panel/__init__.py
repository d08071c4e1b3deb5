"""One client's control panel: the folders of ``app.viewer.panel``'s modules, laid out in tabs.

- ``parameters``: a control per schema field, with the readouts that explain them;
- ``run``: pause, step, speed, push and reset, the status line and the H-bridge table;
- ``plots``: the live plots;
- ``experiments``: the IMU calibration and the motor's step response;
- ``robot``: the serial robot's folder (added by the server when a robot is configured).

``Panel.refresh`` is called by the display thread with a fresh ``SessionState``.
"""

from __future__ import annotations

from collections.abc import Callable

import viser

from app.core.params import ParamError
from app.runtime.session import Session, SessionState
from app.viewer.panel.experiments import Experiments
from app.viewer.panel.parameters import ParameterControls
from app.viewer.panel.plots import LivePlots
from app.viewer.panel.run import Readouts, RunControls

__all__ = ["Panel"]


class Panel:
    """The controls, live plots and readouts of one browser, bound to one session."""

    def __init__(self, client: viser.ClientHandle, session: Session) -> None:
        self.client = client
        self.session = session
        gui = client.gui
        self.readouts = Readouts(client)
        self.params = ParameterControls(client, session, self.readouts.show_error)
        tabs = gui.add_tab_group()
        with tabs.add_tab("Lab", viser.Icon.BIKE):
            self.run = RunControls(client, session, self._guard)
            self.params.build_controller(self._guard)
            self.plots = LivePlots(client, session)
            self.readouts.build_bridge()
        with tabs.add_tab("Parameters", viser.Icon.ADJUSTMENTS):
            self.params.build_sections()
        with tabs.add_tab("Experiments", viser.Icon.FLASK):
            self.experiments = Experiments(client, session, self._guard)
        self.refresh(session.state(), force=True)

    @property
    def inputs(self) -> dict:
        """The parameter controls by dotted field name."""
        return self.params.inputs

    def _guard(self, fn: Callable) -> Callable:
        """Run a button's action; show a refusal instead of raising into viser."""
        def wrapped(event) -> None:
            try:
                fn(event)
            except (ValueError, ParamError) as exc:
                self.readouts.show_error(str(exc))
        return wrapped

    def refresh(self, st: SessionState, force: bool = False, loop_text: str = "") -> None:
        """Readouts and plots from a snapshot; controls follow a parameter change."""
        self.readouts.refresh(st, getattr(self.session, "challenge", ""))
        self.run.refresh(st, loop_text)
        if force or self.params.needs_sync(st.params_version):
            self.params.sync(st.params_version)
            self.experiments.refresh()
        self.plots.refresh()
