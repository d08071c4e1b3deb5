"""Bench experiments: the IMU's six-position calibration and the motor's step response.

Both run on the parameters in force (``app.core.experiments``); a calibration is applied
to the brain only when the learner says so.
"""

from __future__ import annotations

import threading
from collections.abc import Callable

import numpy as np
import viser

from app.core import experiments


class Experiments:
    """The Experiments tab of one client's panel."""

    def __init__(self, client: viser.ClientHandle, session, guard: Callable) -> None:
        self.gui = client.gui
        self.session = session
        self._lock = threading.Lock()
        self._calibration_run: experiments.CalibrationRun | None = None
        self._calibration_seed = 1
        self._build_calibration(guard)
        self._build_step_response(guard)

    def refresh(self) -> None:
        """The calibration in force (it changes with a parameter set or an apply)."""
        self._show_calibration_in_force()

    def _build_calibration(self, guard: Callable) -> None:
        gui = self.gui
        with gui.add_folder("IMU calibration (6 positions)"):
            gui.add_markdown(
                "The document's procedure on a spare GY-80 in a jig: each axis up, then "
                "down; sensitivity = (max − min)/2, bias = (max + min)/2. Then the gyro "
                "held still: its average is the bias.")
            self.cal_samples = gui.add_slider(
                "Samples/position", 10, 2000, 10, 200,
                hint="Readings averaged in each position: more samples, less noise.")
            self.cal_run = gui.add_button("Run the procedure", icon=viser.Icon.PLAYER_PLAY)
            self.cal_run.on_click(guard(self._on_calibrate))
            self.cal_result = gui.add_markdown("")
            self.cal_apply = gui.add_button("Apply to the robot", disabled=True,
                                            hint="Give these values to the brain, as "
                                            "writing them to EEPROM would.")
            self.cal_apply.on_click(guard(self._on_apply_calibration))
            self.cal_discard = gui.add_button("Discard", disabled=True)
            self.cal_discard.on_click(guard(self._on_discard_calibration))
            self.cal_in_force = gui.add_markdown("")
        self._show_calibration_in_force()

    def _on_calibrate(self, event) -> None:
        with self._lock:
            seed = self._calibration_seed
            self._calibration_seed += 1
        run = experiments.run_calibration(self.session.params, int(self.cal_samples.value),
                                          seed=seed)
        self._calibration_run = run
        rows = ["| axis | sensitivity (counts/g) | true | bias (counts) | true |",
                "|:-:|--:|--:|--:|--:|"]
        for k, axis in enumerate("xyz"):
            rows.append(f"| {axis} | {run.accel_sensitivity[k]:.1f} | "
                        f"{run.true_accel_sensitivity[k]:.1f} | {run.accel_bias[k]:+.1f} | "
                        f"{run.true_accel_bias[k]:+.1f} |")
        rows += ["", "| gyro | bias (digits) | true |", "|:-:|--:|--:|"]
        for k, axis in enumerate("xyz"):
            rows.append(f"| {axis} | {run.gyro_bias[k]:+.1f} | {run.true_gyro_bias[k]:+.1f} |")
        rows.append(f"\n{run.samples_per_position} samples per position. Apply or discard.")
        self.cal_result.content = "\n".join(rows)
        self.cal_apply.disabled = False
        self.cal_discard.disabled = False

    def _on_apply_calibration(self, event) -> None:
        run = self._calibration_run
        if run is None:
            return
        self.session.apply_calibration(run.calibration())
        self._finish_calibration("Applied: the brain now uses the measured values.")

    def _on_discard_calibration(self, event) -> None:
        self._finish_calibration("Discarded: the brain keeps its previous values.")

    def _finish_calibration(self, message: str) -> None:
        self._calibration_run = None
        self.cal_result.content = message
        self.cal_apply.disabled = True
        self.cal_discard.disabled = True
        self._show_calibration_in_force()

    def _show_calibration_in_force(self) -> None:
        c = self.session.calibration
        sens = ", ".join(f"{v:.1f}" for v in c.accel_sensitivity)
        bias = ", ".join(f"{v:+.1f}" for v in c.accel_bias)
        gyro = ", ".join(f"{v:+.1f}" for v in c.gyro_bias)
        self.cal_in_force.content = (f"**In force** ({c.source}): sensitivity {sens}; "
                                     f"bias {bias}; gyro bias {gyro}")

    def _build_step_response(self, guard: Callable) -> None:
        gui = self.gui
        m = self.session.params.motor
        with gui.add_folder("Motor step response"):
            gui.add_markdown("A voltage step on the reaction-wheel motor, frame held still: "
                             "the simulated ω(t) beside the document's formula and the "
                             "consistent one.")
            self.step_volts = gui.add_slider(
                "Step voltage (V)", 0.5, 24.0, 0.1, round(max(m.supply_v, 0.5), 1),
                hint="Voltage across the motor; the bridge makes it with PWM, at most "
                "battery minus the L298's drop.")
            self.step_limit = gui.add_checkbox(
                "Keep current limit", False,
                hint="The document's formula ignores it; ticked, the run is clamped as "
                "the firmware would.")
            self.step_run = gui.add_button("Run step response", icon=viser.Icon.PLAYER_PLAY)
            self.step_run.on_click(guard(self._on_step_response))
            z = np.zeros(2)
            self.step_plot = gui.add_uplot(
                (z, z, z, z),
                ({"label": "t (s)"},
                 {"label": "simulated", "stroke": "#1c7ed6", "width": 3},
                 {"label": "consistent", "stroke": "#2b8a3e", "dash": [6, 4], "width": 2},
                 {"label": "document", "stroke": "#e03131", "width": 2}),
                title="ω(t) (rad/s)", scales={"x": {"time": False}}, aspect=1.6)
            self.step_text = gui.add_markdown("")

    def _on_step_response(self, event) -> None:
        p = self.session.params
        r = experiments.run_step_response(p.motor, p.bike.wheel_spin_inertia_kgm2,
                                          float(self.step_volts.value),
                                          keep_current_limit=bool(self.step_limit.value))
        self.step_plot.data = tuple(np.asarray(a) for a in (
            r.t_s, r.simulated_rad_s, r.consistent_rad_s, r.document_rad_s))
        which = ("the consistent formula" if r.follows == "consistent"
                 else "the document's formula")
        self.step_text.content = (
            f"PWM {r.pwm}/255 → {r.volts:.2f} V. The simulation follows **{which}**: "
            f"ω_f = k_t·V/(k_t·k_e + b·R) = **{r.final_speed_rad_s:.1f} rad/s**, "
            f"τ_m = {r.time_constant_s * 1000:.0f} ms (largest gap "
            f"{r.error_consistent:.1%}). The document prints ω_f = k_t·V/(k_e·R) = "
            f"{r.document_final_speed:.2f}, which is a current in amps, not a speed "
            f"(gap {r.error_document:.0%})."
            + (" The current limit slows the start: torque is capped." if
               r.current_limited else ""))
