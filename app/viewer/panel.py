"""One client's control panel, generated from the parameter schema.

Every parameter in ``app.core.params.fields()`` becomes a control (slider, number box or
dropdown) with its bounds, step and unit from the schema and its one-line description as
the hint. A change goes to ``Session.update_params`` at once, so it lands within one
control period. A value the session refuses leaves a message and the control snaps back
to the value in force. When parameters change elsewhere (the HTTP API, another
browser), ``refresh`` moves the controls to follow.

Callbacks are plain ``def``: viser runs them on its thread pool, concurrently and
possibly out of order. Each one takes the panel's lock and applies the control's
*current* value, so the last one to run always leaves the newest value in force.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import viser

from app.core import experiments
from app.core.params import FieldInfo, LabParams, ParamError, fields, flatten, unflatten
from app.core.row import INDEX as COL
from app.core.simbike import lqr_design
from app.runtime.session import Session, SessionState

PLOT_SECONDS = 10.0
PLOT_POINTS = 300
TOUCH_GRACE_S = 0.5  # a control touched this recently is mid-update: don't yank it

# Labels a learner reads; anything not listed is made from the field's name.
LABELS = {
    "controller.kind": "Controller",
    "controller.kp_nm_rad": "Kp",
    "controller.ki_nm_rad_s": "Ki",
    "controller.kd_nm_s_rad": "Kd",
    "controller.kw_nm_s_rad": "Kw, wheel speed",
    "controller.seed_gain_pwm_deg2": "Seed constant",
    "controller.rate_hz": "Loop rate",
    "controller.d_filter_hz": "D filter",
    "controller.integral_limit_nm": "I limit",
    "controller.output_limit_pct": "PWM limit",
    "controller.lqr_max_lean_deg": "Max lean",
    "controller.lqr_max_rate_rad_s": "Max rate",
    "controller.lqr_max_wheel_speed_rad_s": "Max wheel",
    "controller.lqr_max_torque_nm": "Max torque",
    "estimator.kind": "Estimator",
    "estimator.accel_lowpass_alpha": "Low-pass α",
    "estimator.complementary_alpha": "Compl. α",
    "estimator.dcm_accel_weight": "DCM accel s_a",
    "estimator.dcm_gyro_weight": "DCM gyro s_g",
    "estimator.dcm_mag_weight": "DCM mag s_m",
    "estimator.accel_trust_window_g": "Accel trust",
    "estimator.wheel_speed_alpha": "Wheel α",
    "estimator.gyro_calibration_s": "Gyro cal. time",
    "motor.k_t_nm_a": "k_t",
    "motor.k_e_v_s_rad": "k_e",
    "motor.resistance_ohm": "R",
    "motor.viscous_friction_nm_s_rad": "Friction b",
    "motor.battery_v": "Battery",
    "motor.l298_drop_v": "L298 drop",
    "motor.current_limit_a": "Current limit",
    "bike.frame_mass_kg": "Frame mass",
    "bike.frame_com_height_m": "Frame COM h",
    "bike.frame_inertia_kgm2": "Frame inertia",
    "bike.ballast_mass_kg": "Ballast mass",
    "bike.ballast_height_m": "Ballast h",
    "bike.wheel_radius_m": "Wheel radius",
    "bike.wheel_thickness_m": "Wheel thick.",
    "bike.wheel_density_kg_m3": "Wheel density",
    "bike.wheel_axle_height_m": "Axle height",
    "bike.road_wheel_radius_m": "Road wheel r",
    "bike.chassis_width_m": "Chassis width",
    "bike.imu_height_m": "IMU height",
    "bike.imu_offset_deg": "IMU offset",
    "physics.rate_hz": "Physics rate",
    "physics.push_spread_steps": "Push spread",
    "safety.tilt_cutoff_deg": "Tilt cutoff",
    "safety.rearm_deg": "Re-arm within",
    "safety.rearm_hold_s": "Re-arm hold",
}
LEAF_LABELS = {"odr_hz": "Data rate", "noise_ug_rthz": "Noise", "noise_dps_rthz": "Noise",
               "noise_mga": "Noise", "field_north_ga": "Field north",
               "field_down_ga": "Field down", "motor_disturbance_mga_a": "Motor field",
               "counts_per_rev": "Counts/rev"}
# How the controller section is laid out (the rest of the tree goes by section).
CONTROLLER_MAIN = ("kind", "kp_nm_rad", "ki_nm_rad_s", "kd_nm_s_rad", "kw_nm_s_rad",
                   "seed_gain_pwm_deg2")
CONTROLLER_TIMING = ("rate_hz", "d_filter_hz", "integral_limit_nm", "output_limit_pct")
SECTION_FOLDERS = (
    ("estimator", "Estimator"),
    ("motor", "Motor and bridge"),
    ("bike", "Bike"),
    ("sensors.accel", "Accelerometer (ADXL345)"),
    ("sensors.gyro", "Gyro (L3G4200D)"),
    ("sensors.mag", "Magnetometer (HMC5883L)"),
    ("sensors.encoder", "Wheel encoder"),
    ("physics", "Physics"),
    ("safety", "Safety cut-off"),
    ("firmware", "Stopping and watchdog"),
)
# The document's S1–S4 table.
BRIDGE_ROWS = (
    ((1, 0, 0, 1), "Motor moves right"),
    ((0, 1, 1, 0), "Motor moves left"),
    ((0, 0, 0, 0), "Motor free runs"),
    ((0, 1, 0, 1), "Motor brakes"),
    ((1, 0, 1, 0), "Motor brakes"),
)


def label_for(info: FieldInfo) -> str:
    """A short label with the unit, e.g. 'Kp (N·m/rad)'."""
    name = info.name
    if name in LABELS:
        text = LABELS[name]
    else:
        parts = name.split(".")
        leaf = parts[-1]
        if leaf in ("x", "y", "z") and len(parts) >= 2:
            text = f"{parts[-2].replace('_', ' ').capitalize()} {leaf}"
        else:
            text = LEAF_LABELS.get(leaf, leaf.replace("_", " ").capitalize())
    return f"{text} ({info.unit})" if info.unit else text


def hint_for(info: FieldInfo) -> str:
    """The schema's one-liner, plus the allowed range."""
    if info.kind == "choice":
        return info.description
    rng = f"{info.lo:g} to {info.hi:g} {info.unit}".rstrip()
    return f"{info.description} Range {rng}."


def wants_number_box(info: FieldInfo) -> bool:
    """Ranges spanning decades (or thousands of steps) are typed, not slid."""
    if info.lo is None or info.hi is None or not info.step:
        return True
    if info.lo > 0 and info.hi / info.lo >= 1000:
        return True
    return (info.hi - info.lo) / info.step > 2000


def signed_duty(rows: np.ndarray) -> np.ndarray:
    """PWM duty with the bridge's direction: + forward (IN1), − reverse (IN2)."""
    return rows[:, COL["pwm_duty"]] * np.sign(rows[:, COL["in1"]] - rows[:, COL["in2"]] + 0.0)


def bridge_table(switches: tuple[int, int, int, int], bridge: str, in1: int, in2: int,
                 pwm: int) -> str:
    """The document's S1–S4 table as markdown, the active row in bold and marked."""
    lines = ["| S1 | S2 | S3 | S4 | Result |  |", "|:-:|:-:|:-:|:-:|---|---|"]
    for row, result in BRIDGE_ROWS:
        cells = [str(v) for v in row]
        if tuple(switches) == row:
            cells = [f"**{c}**" for c in cells]
            lines.append("| " + " | ".join(cells) + f" | **{result}** | ◀ now |")
        else:
            lines.append("| " + " | ".join(cells) + f" | {result} |  |")
    lines.append("")
    lines.append(f"IN1 = {in1}, IN2 = {in2}, EN duty = {pwm}/255: **{bridge}**")
    return "\n".join(lines)


def set_text(handle, text: str) -> None:
    """Send a markdown's content only when it changed (every send costs every client)."""
    if handle.content != text:
        handle.content = text


def status_markdown(st: SessionState) -> str:
    if st.fallen:
        head = "**FALLEN**: press Reset to stand it up"
    elif "motor cut" in st.status:
        head = "**MOTOR CUT**: tilted past the cut-off"
    elif st.controller == "off":
        head = "**MOTOR OFF**: falling freely"
    else:
        head = "**BALANCING**"
    extra = [w for w in ("wheel saturated", "motor at its current limit", "paused")
             if w in st.status]
    warn = f" · ⚠ {', '.join(extra)}" if extra else ""
    return (f"{head}{warn}  \nt = {st.t_s:.1f} s · lean {st.lean_deg:+.1f}° "
            f"(estimate {st.lean_est_deg:+.1f}°) · wheel {st.wheel_speed_rad_s:+.0f} rad/s")


class Panel:
    """The controls, live plots and readouts of one browser, bound to one session."""

    def __init__(self, client: viser.ClientHandle, session: Session) -> None:
        self.client = client
        self.session = session
        self.gui = client.gui
        self.inputs: dict[str, Any] = {}
        self.infos = {f.name: f for f in fields()}
        self._lock = threading.Lock()
        self._synced_version = -1
        self._dirty = True
        self._calibration_run: experiments.CalibrationRun | None = None
        self._calibration_seed = 1
        self._build()

    # ---- building ---------------------------------------------------------------------
    def _build(self) -> None:
        gui = self.gui
        self.status = gui.add_markdown("")
        self.error = gui.add_markdown("")
        self.challenge = gui.add_markdown("")
        tabs = gui.add_tab_group()
        with tabs.add_tab("Lab", viser.Icon.BIKE):
            self._build_simulation()
            with gui.add_folder("Controller"):
                for leaf in CONTROLLER_MAIN:
                    self._add_field(f"controller.{leaf}")
                    if leaf == "kp_nm_rad":
                        self.kp_note = gui.add_markdown("")
                with gui.add_folder("Timing and limits", expand_by_default=False):
                    for leaf in CONTROLLER_TIMING:
                        self._add_field(f"controller.{leaf}")
                with gui.add_folder("LQR weights (Bryson)", expand_by_default=False):
                    for name in self.infos:
                        if name.startswith("controller.lqr_"):
                            self._add_field(name)
                    self.lqr_text = gui.add_markdown("")
                    self.lqr_copy = gui.add_button(
                        "Use the LQR gains as Kp, Kd, Kw",
                        hint="Copy the optimal gains into the PID-plus-wheel controller.")
                    self.lqr_copy.on_click(self._guard(self._on_copy_lqr))
            self._build_plots()
            with gui.add_folder("H-bridge (L298)", expand_by_default=False):
                self.bridge = gui.add_markdown("")
        with tabs.add_tab("Parameters", viser.Icon.ADJUSTMENTS):
            for prefix, title in SECTION_FOLDERS:
                with gui.add_folder(title, expand_by_default=prefix == "estimator"):
                    for name in self.infos:
                        if name.startswith(prefix + "."):
                            self._add_field(name)
                    if prefix == "bike":
                        self.derived = gui.add_markdown("")
        with tabs.add_tab("Experiments", viser.Icon.FLASK):
            self._build_calibration()
            self._build_step_response()
        self.refresh(self.session.state(), force=True)

    def _add_field(self, name: str) -> None:
        info = self.infos[name]
        value = self._current_flat()[name]
        label, hint = label_for(info), hint_for(info)
        gui = self.gui
        if info.kind == "choice":
            handle = gui.add_dropdown(label, info.choices, initial_value=value, hint=hint)
        elif info.kind == "bool":
            handle = gui.add_checkbox(label, bool(value), hint=hint)
        elif wants_number_box(info):
            handle = gui.add_number(label, value, min=info.lo, max=info.hi, step=info.step,
                                    hint=hint)
        else:
            lo, hi, step = info.lo, info.hi, info.step
            if info.kind == "int":
                lo, hi, step = int(lo), int(hi), int(step)
            marks = None
            if name == "controller.kp_nm_rad":
                marks = ((round(self._mgl(), 2), "m·g·l"), (hi, f"{hi:g}"))
            handle = gui.add_slider(label, lo, hi, step, value, hint=hint, marks=marks)
        handle.on_update(self._field_callback(name, handle))
        self.inputs[name] = handle

    def _field_callback(self, name: str, handle) -> Callable:
        def on_update(event: viser.GuiEvent) -> None:
            if event.client is None:  # our own write-back, not the learner
                return
            with self._lock:
                self._apply(name, handle)
        return on_update

    def _apply(self, name: str, handle) -> None:
        value = handle.value
        try:
            self.session.update_params(unflatten({name: value}))
        except (ParamError, ValueError) as exc:
            in_force = self._current_flat()[name]
            self._show_error(f"Not applied: {exc}. Kept {in_force:g}." if isinstance(
                in_force, float | int) else f"Not applied: {exc}.")
            handle.value = in_force
            return
        self._show_error("")

    def _show_error(self, message: str) -> None:
        self.error.content = f"⚠ **{message}**" if message else ""
        if message:
            self.client.add_notification("Change refused", message, color="red",
                                         auto_close_seconds=6.0)

    def _build_simulation(self) -> None:
        gui, s = self.gui, self.session
        with gui.add_folder("Simulation"):
            self.run_buttons = gui.add_button_group(
                "Run", ("Pause", "Resume", "Step", "Step ×10"),
                hint="Pause freezes simulated time; Step runs one control period (×10: ten).")
            self.run_buttons.on_click(self._guard(self._on_run))
            self.speed = gui.add_slider("Speed (×)", 0.1, 1.0, 0.05, s.speed,
                                        hint="Slow motion: 1 is real time, 0.1 ten times slower.")
            self.speed.on_update(self._guard(lambda e: None if e.client is None
                                             else s.set_speed(float(self.speed.value))))
            self.push_size = gui.add_slider(
                "Push (N·s)", 0.005, 0.2, 0.005, 0.03,
                hint="Impulse of a shove at the axle; about 0.09 N·s is the most it can catch.")
            self.push_buttons = gui.add_button_group(
                "Push", ("◀ Left", "Right ▶"),
                hint="Shove the bike sideways at the wheel axle.")
            self.push_buttons.on_click(self._guard(self._on_push))
            self.reset_lean = gui.add_slider(
                "Start lean (°)", -20.0, 20.0, 0.5, 2.0,
                hint="The lean the bike is stood up at by Reset (positive: to the left).")
            self.reset_button = gui.add_button(
                "Reset", hint="Stand the bike up and reboot its brain (gyro re-calibrated).")
            self.reset_button.on_click(self._guard(
                lambda e: s.reset(float(self.reset_lean.value))))
            self.loop_line = gui.add_markdown("")

    def _guard(self, fn: Callable) -> Callable:
        """Run a button's action; show a refusal instead of raising into viser."""
        def wrapped(event) -> None:
            try:
                fn(event)
            except (ValueError, ParamError) as exc:
                self._show_error(str(exc))
        return wrapped

    def _on_run(self, event) -> None:
        choice = self.run_buttons.value
        s = self.session
        if choice == "Pause":
            s.pause()
        elif choice == "Resume":
            s.resume()
        elif choice == "Step":
            s.single_step(1)
        else:
            s.single_step(10)

    def _on_push(self, event) -> None:
        sign = 1.0 if self.push_buttons.value.startswith("◀") else -1.0
        self.session.push(sign * float(self.push_size.value))

    def _build_plots(self) -> None:
        gui = self.gui
        empty = np.zeros(2)
        x = {"label": "t (s)"}
        scales = {"x": {"time": False}}

        def plot(title: str, series: tuple, n: int):
            return gui.add_uplot((empty,) * (n + 1), (x, *series), title=title,
                                 scales=scales, aspect=2.0)

        with gui.add_folder("Live plots"):
            self.plot_lean = plot("Lean (°)", (
                {"label": "true", "stroke": "#2b8a3e", "width": 2},
                {"label": "estimated", "stroke": "#f08c00", "width": 2}), 2)
            self.plot_wheel = plot("Wheel speed (rad/s)", (
                {"label": "wheel", "stroke": "#1c7ed6", "width": 2},
                {"label": "+no-load", "stroke": "#adb5bd", "dash": [4, 4]},
                {"label": "−no-load", "stroke": "#adb5bd", "dash": [4, 4]}), 3)
            self.plot_pwm = plot("PWM duty (± direction)", (
                {"label": "duty", "stroke": "#7048e8", "width": 2},), 1)
            self.plot_current = plot("Motor current (A)", (
                {"label": "current", "stroke": "#e03131", "width": 2},
                {"label": "+limit", "stroke": "#adb5bd", "dash": [4, 4]},
                {"label": "−limit", "stroke": "#adb5bd", "dash": [4, 4]}), 3)

    def _build_calibration(self) -> None:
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
            self.cal_run.on_click(self._guard(self._on_calibrate))
            self.cal_result = gui.add_markdown("")
            self.cal_apply = gui.add_button("Apply to the robot", disabled=True,
                                            hint="Give these values to the brain, as "
                                            "writing them to EEPROM would.")
            self.cal_apply.on_click(self._guard(self._on_apply_calibration))
            self.cal_discard = gui.add_button("Discard", disabled=True)
            self.cal_discard.on_click(self._guard(self._on_discard_calibration))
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

    def _build_step_response(self) -> None:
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
            self.step_run.on_click(self._guard(self._on_step_response))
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

    # ---- following the session -----------------------------------------------------
    def _current_flat(self) -> dict[str, Any]:
        return flatten(self.session.params.model_dump())

    def _mgl(self, params: LabParams | None = None) -> float:
        return (params or self.session.params).derived()["min_kp_nm_rad"]

    def refresh(self, st: SessionState, force: bool = False, loop_text: str = "") -> None:
        """Readouts and plots from a snapshot; controls follow a parameter change."""
        set_text(self.status, status_markdown(st))
        set_text(self.bridge, bridge_table(st.switches, st.bridge, st.in1, st.in2, st.pwm_duty))
        challenge = getattr(self.session, "challenge", "")
        set_text(self.challenge, f"**Challenge from your teacher:** {challenge}" if challenge else "")
        set_text(self.loop_line, f"<small>{loop_text}</small>" if loop_text else "")
        if force or self._dirty or st.params_version != self._synced_version:
            self._sync_controls(st.params_version)
        self._sync(self.speed, st.speed)
        self._update_plots()

    def _sync(self, handle, value) -> bool:
        """Move a control to ``value`` unless the learner is mid-change on it."""
        if handle.value == value:
            return True
        if time.time() - handle.update_timestamp < TOUCH_GRACE_S:
            return False
        handle.value = value  # our own write: the callback sees client None and skips
        return True

    def _on_copy_lqr(self, event) -> None:
        k1, k2, k3 = lqr_design(self.session.params)["gains"]
        self.session.update_params({"controller": {
            "kind": "pid_wheel", "kp_nm_rad": round(k1, 3), "kd_nm_s_rad": round(k2, 4),
            "kw_nm_s_rad": round(k3, 5), "ki_nm_rad_s": 0.0}})

    def _show_lqr(self, params: LabParams) -> None:
        try:
            design = lqr_design(params)
        except Exception as exc:  # scipy could not solve: say so rather than go quiet
            set_text(self.lqr_text, f"No LQR solution for these weights: {exc}")
            return
        k1, k2, k3 = design["gains"]
        poles = ", ".join(f"{z.real:.1f}" + (f"{z.imag:+.1f}j" if abs(z.imag) > 1e-6 else "")
                          for z in design["poles"])
        set_text(self.lqr_text,
                 f"τ = **{k1:.3f}**·θ + **{k2:.4f}**·θ̇ + **{k3:.5f}**·φ̇  \n"
                 f"closed-loop poles: {poles} rad/s (open loop: ±"
                 f"{params.derived()['unstable_pole_rad_s']:.1f})")

    def _sync_controls(self, version: int) -> None:
        params = self.session.params
        self._show_lqr(params)
        flat = flatten(params.model_dump())
        done = True
        with self._lock:
            for name, handle in self.inputs.items():
                done &= self._sync(handle, flat[name])
        self._dirty = not done
        self._synced_version = version
        mgl = self._mgl(params)
        kp = params.controller.kp_nm_rad
        note = f"Kp must exceed **{mgl:.2f} N·m/rad** (m·g·l) before anything can balance."
        if kp <= mgl:
            note += f"  \n⚠ **Kp = {kp:.2f} is below m·g·l: this bike cannot balance.**"
        self.kp_note.content = note
        self.inputs["controller.kp_nm_rad"].hint = (
            hint_for(self.infos["controller.kp_nm_rad"]) + f" Here m·g·l = {mgl:.2f}.")
        d = params.derived()
        self.derived.content = (
            f"Total {d['total_mass_kg']:.3f} kg, COM at {d['com_height_m'] * 100:.1f} cm; "
            f"J_p = {d['pivot_inertia_kgm2']:.2e} kg·m², m·g·l = {mgl:.3f} N·m; "
            f"falls with λ = {d['unstable_pole_rad_s']:.2f} rad/s "
            f"({d['fall_time_constant_s'] * 1000:.0f} ms); "
            f"I_w = {d['wheel_spin_inertia_kgm2']:.2e} kg·m²; "
            f"motor holds at most {d['static_max_lean_deg']:.1f}° of lean.")
        self._show_calibration_in_force()

    def _update_plots(self) -> None:
        rows = self.session.history(PLOT_SECONDS, max_rows=PLOT_POINTS)
        if len(rows) < 2:
            return
        t = rows[:, COL["t_s"]]
        ones = np.ones_like(t)
        p = self.session.params
        no_load = p.motor.no_load_speed_rad_s
        limit = p.motor.current_limit_a
        self.plot_lean.data = (t, rows[:, COL["lean_deg"]], rows[:, COL["lean_est_deg"]])
        self.plot_wheel.data = (t, rows[:, COL["wheel_speed_rad_s"]], no_load * ones,
                                -no_load * ones)
        self.plot_pwm.data = (t, signed_duty(rows))
        self.plot_current.data = (t, rows[:, COL["motor_current_a"]], limit * ones,
                                  -limit * ones)
