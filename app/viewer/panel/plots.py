"""Live plots: lean, wheel speed, PWM duty and motor current, with hold and event marks.

The rows come from ``Session.history`` (only the rows drawn are copied), columns found by
name in ``app.core.row.INDEX``. Each plot has axis titles with units and a minimum span
(uPlot's soft range), so sensor noise on a bike standing still does not fill the plot.
"Hold" freezes what is shown, at full resolution, so a 0.3 s fall can be studied after the
fact; the window is 10 s or 30 s. Events are marked on the lean plot: a push, the safety's
cut-off and re-arm, and a reset.
"""

from __future__ import annotations

import numpy as np
import viser

from app.core.row import INDEX as COL

WINDOWS_S = {"10 s": 10.0, "30 s": 30.0}
LIVE_POINTS = 300  # per window, while live (the plots are sent to every client at 5-10 Hz)
MARK_HEIGHT = 0.93  # where event marks sit, on their own 0-1 scale (near the top)
HELD_POINTS = 6000  # once, when held: every control period of a 30 s window at 200 Hz
EVENT_STYLE = {  # name: colour of its mark
    "push": "#e03131", "cut-off": "#212529", "re-arm": "#2b8a3e", "reset": "#1c7ed6"}


def signed_duty(rows: np.ndarray) -> np.ndarray:
    """PWM duty with the bridge's direction: + forward (IN1), − reverse (IN2)."""
    return rows[:, COL["pwm_duty"]] * np.sign(rows[:, COL["in1"]] - rows[:, COL["in2"]] + 0.0)


def events(rows: np.ndarray, push_times: tuple[float, ...] = ()) -> dict[str, np.ndarray]:
    """Per event kind, a boolean per row: True where the event happened.

    Rows may be thinned out (every k-th period), so a push, which lasts one period, is
    also taken from ``push_times`` (simulated times the display heard of) onto the row
    nearest each.
    """
    push = np.nan_to_num(rows[:, COL["push_force_n"]]) != 0.0
    t_rows = rows[:, COL["t_s"]]
    for t_push in push_times:
        if t_rows[0] <= t_push <= t_rows[-1]:
            push[int(np.argmin(np.abs(t_rows - t_push)))] = True
    armed = rows[:, COL["armed"]]
    t = rows[:, COL["t_s"]]
    fallen = rows[:, COL["fallen"]]
    cut = np.zeros(len(rows), bool)
    rearm = np.zeros(len(rows), bool)
    reset = np.zeros(len(rows), bool)
    cut[1:] = (armed[:-1] == 1) & (armed[1:] == 0)
    rearm[1:] = (armed[:-1] == 0) & (armed[1:] == 1)
    reset[1:] = (t[1:] < t[:-1]) | ((fallen[:-1] == 1) & (fallen[1:] == 0))
    # A push is spread over a few periods: mark its first.
    first = push.copy()
    first[1:] &= ~push[:-1]
    return {"push": first, "cut-off": cut, "re-arm": rearm, "reset": reset}


def soft_range(span: float) -> dict:
    """A y scale at least ±span/2 around zero, wider when the data is (uPlot soft limits)."""
    half = span / 2
    return {"range": {"min": {"pad": 0.1, "soft": -half, "mode": 1},
                      "max": {"pad": 0.1, "soft": half, "mode": 1}}}


def axes(y_title: str) -> tuple[dict, dict]:
    """Axis titles with units; the y axis wide enough for "−123.45" (never clipped)."""
    return ({"label": "simulated time (s)", "size": 40},
            {"label": y_title, "size": 72, "labelSize": 20, "gap": 4})


class LivePlots:
    """The plots of one client's panel, shared by every tab."""

    def __init__(self, client: viser.ClientHandle, session, projector: bool = False) -> None:
        self.session = session
        self.held = False
        self.window_s = 10.0
        self.push_times: tuple[float, ...] = ()
        gui = client.gui
        empty = np.zeros(2)
        x = {"label": "t (s)"}

        def plot(title: str, y_title: str, series: tuple, span: float, aspect: float):
            n = len(series)
            return gui.add_uplot((empty,) * (n + 1), (x, *series), title=title,
                                 scales={"x": {"time": False}, "y": soft_range(span),
                                         "events": {"range": [0.0, 1.0]}},
                                 axes=axes(y_title), aspect=aspect)

        # Event marks on a scale of their own (0 to 1, no axis): rows without an event are
        # NaN, which must not reach the lean axis's autoscale.
        marks = tuple({"label": name, "stroke": "rgba(0,0,0,0)", "width": 1, "scale": "events",
                       "points": {"show": True, "size": 9, "stroke": color, "fill": color}}
                      for name, color in EVENT_STYLE.items())
        aspect = 2.6 if projector else 2.2
        with gui.add_folder("Plots"):
            self.hold = gui.add_button_group(
                "Plots", ("Hold", "Live"),
                hint="Hold freezes the plots (at full resolution) to study what just happened.")
            self.hold.on_click(self._on_hold)
            self.window = gui.add_dropdown("Window", tuple(WINDOWS_S), initial_value="10 s",
                                           hint="How many seconds the plots show.")
            self.window.on_update(self._on_window)
            self.state = gui.add_markdown("")
            self.lean = plot("Lean", "lean (°)", (
                {"label": "true", "stroke": "#2b8a3e", "width": 2},
                {"label": "estimated", "stroke": "#f08c00", "width": 2}, *marks), 2.0, aspect)
            self.wheel = plot("Wheel speed", "wheel speed (rad/s)", (
                {"label": "wheel", "stroke": "#1c7ed6", "width": 2},
                {"label": "+no-load", "stroke": "#adb5bd", "dash": [4, 4]},
                {"label": "−no-load", "stroke": "#adb5bd", "dash": [4, 4]}), 40.0, aspect)
            with gui.add_folder("PWM and current", expand_by_default=False):
                self.pwm = plot("PWM duty", "duty (counts of 255, + forward)", (
                    {"label": "duty", "stroke": "#7048e8", "width": 2},), 100.0, aspect)
                self.current = plot("Motor current", "current (A)", (
                    {"label": "current", "stroke": "#e03131", "width": 2},
                    {"label": "+limit", "stroke": "#adb5bd", "dash": [4, 4]},
                    {"label": "−limit", "stroke": "#adb5bd", "dash": [4, 4]}), 1.0, aspect)

    def _on_hold(self, event) -> None:
        held = self.hold.value == "Hold"
        if held and not self.held:
            self.held = True
            self._draw(HELD_POINTS)
        self.held = held
        self.state.content = ("**Held**: press Live to follow the bike again." if held else "")

    def _on_window(self, event) -> None:
        self.window_s = WINDOWS_S.get(self.window.value, 10.0)
        if self.held:
            self._draw(HELD_POINTS)

    def refresh(self, push_times: tuple[float, ...] = ()) -> None:
        self.push_times = push_times
        if not self.held:
            self._draw(LIVE_POINTS)

    def _draw(self, points: int) -> None:
        rows = self.session.history(self.window_s, max_rows=points)
        if len(rows) < 2:
            return
        t = rows[:, COL["t_s"]]
        ones = np.ones_like(t)
        p = self.session.params
        no_load = p.motor.no_load_speed_rad_s
        limit = p.motor.current_limit_a
        lean, est = rows[:, COL["lean_deg"]], rows[:, COL["lean_est_deg"]]
        marks = tuple(np.where(hit, MARK_HEIGHT, np.nan)
                      for hit in events(rows, self.push_times).values())
        self.lean.data = (t, lean, est, *marks)
        self.wheel.data = (t, rows[:, COL["wheel_speed_rad_s"]], no_load * ones,
                           -no_load * ones)
        self.pwm.data = (t, signed_duty(rows))
        self.current.data = (t, rows[:, COL["motor_current_a"]], limit * ones,
                             -limit * ones)
