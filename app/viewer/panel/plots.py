"""Live plots: lean, wheel speed, PWM duty and motor current over the last seconds.

The rows come from ``Session.history`` (only the rows drawn are copied), columns found by
name in ``app.core.row.INDEX``.
"""

from __future__ import annotations

import numpy as np
import viser

from app.core.row import INDEX as COL

PLOT_SECONDS = 10.0
PLOT_POINTS = 300


def signed_duty(rows: np.ndarray) -> np.ndarray:
    """PWM duty with the bridge's direction: + forward (IN1), − reverse (IN2)."""
    return rows[:, COL["pwm_duty"]] * np.sign(rows[:, COL["in1"]] - rows[:, COL["in2"]] + 0.0)


class LivePlots:
    """The four live plots of one client's panel."""

    def __init__(self, client: viser.ClientHandle, session) -> None:
        self.session = session
        gui = client.gui
        empty = np.zeros(2)
        x = {"label": "t (s)"}
        scales = {"x": {"time": False}}

        def plot(title: str, series: tuple, n: int):
            return gui.add_uplot((empty,) * (n + 1), (x, *series), title=title,
                                 scales=scales, aspect=2.0)

        with gui.add_folder("Live plots"):
            self.lean = plot("Lean (°)", (
                {"label": "true", "stroke": "#2b8a3e", "width": 2},
                {"label": "estimated", "stroke": "#f08c00", "width": 2}), 2)
            self.wheel = plot("Wheel speed (rad/s)", (
                {"label": "wheel", "stroke": "#1c7ed6", "width": 2},
                {"label": "+no-load", "stroke": "#adb5bd", "dash": [4, 4]},
                {"label": "−no-load", "stroke": "#adb5bd", "dash": [4, 4]}), 3)
            self.pwm = plot("PWM duty (± direction)", (
                {"label": "duty", "stroke": "#7048e8", "width": 2},), 1)
            self.current = plot("Motor current (A)", (
                {"label": "current", "stroke": "#e03131", "width": 2},
                {"label": "+limit", "stroke": "#adb5bd", "dash": [4, 4]},
                {"label": "−limit", "stroke": "#adb5bd", "dash": [4, 4]}), 3)

    def refresh(self) -> None:
        rows = self.session.history(PLOT_SECONDS, max_rows=PLOT_POINTS)
        if len(rows) < 2:
            return
        t = rows[:, COL["t_s"]]
        ones = np.ones_like(t)
        p = self.session.params
        no_load = p.motor.no_load_speed_rad_s
        limit = p.motor.current_limit_a
        self.lean.data = (t, rows[:, COL["lean_deg"]], rows[:, COL["lean_est_deg"]])
        self.wheel.data = (t, rows[:, COL["wheel_speed_rad_s"]], no_load * ones,
                           -no_load * ones)
        self.pwm.data = (t, signed_duty(rows))
        self.current.data = (t, rows[:, COL["motor_current_a"]], limit * ones,
                             -limit * ones)
