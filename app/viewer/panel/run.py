"""Run controls and readouts: pause, step, speed, push, reset, the status line, the H-bridge.

Each action is the session's own (``pause``, ``single_step``, ``set_speed``, ``push``,
``reset``); a refusal shows as a message, never as an exception into viser. The Speed box
always shows the speed in force (written back after every change, refused or not).

The default push (0.06 N·s at the axle) swings the default bike about 3° and back: a
swing you can see, below the 0.075 N·s it can just catch with its current held within 2 A.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import viser

from app.core.actions import Push, Reset, Speed, bounds
from app.runtime.session import SessionState
from app.runtime.status import headline
from app.viewer.panel.camera import CameraControls
from app.viewer.panel.parameters import set_text, sync_control

DEFAULT_PUSH_NS = 0.06
STANDING_WHEEL_RAD_S = 10.0  # a steady wheel speed beyond this, balanced, is explained

# The document's S1–S4 table.
BRIDGE_ROWS = (
    ((1, 0, 0, 1), "Motor moves right"),
    ((0, 1, 1, 0), "Motor moves left"),
    ((0, 0, 0, 0), "Motor free runs"),
    ((0, 1, 0, 1), "Motor brakes"),
    ((1, 0, 1, 0), "Motor brakes"),
)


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


def gains_line(params) -> str:
    """The controller and the gains that act under it, e.g. 'pid_wheel: Kp 2.96 · Kd 0.310 · Kw 0.0010'."""
    c = params.controller
    parts = {"pid": (("Kp", c.kp_nm_rad, 2), ("Ki", c.ki_nm_rad_s, 2), ("Kd", c.kd_nm_s_rad, 3)),
             "pid_wheel": (("Kp", c.kp_nm_rad, 2), ("Ki", c.ki_nm_rad_s, 2),
                           ("Kd", c.kd_nm_s_rad, 3), ("Kw", c.kw_nm_s_rad, 4)),
             "seed": (("c", c.seed_gain_pwm_deg2, 1),)}.get(c.kind, ())
    gains = " · ".join(f"{name} {value:.{digits}f}" for name, value, digits in parts)
    return f"Controller **{c.kind}**" + (f": {gains}" if gains else "")


def status_markdown(st: SessionState, params=None) -> str:
    text = (f"{headline(st.condition, st.flags)}  \nt = {st.t_s:.1f} s · lean {st.lean_deg:+.1f}° "
            f"(estimate {st.lean_est_deg:+.1f}°) · wheel {st.wheel_speed_rad_s:+.0f} rad/s")
    return text + (f"  \n{gains_line(params)}" if params is not None else "")


def standing_wheel_note(st: SessionState, params) -> str:
    """One line on why the wheel keeps turning, when a crooked IMU makes it (else "").

    Balanced with the IMU ``offset`` off, the brain's "upright" is ``offset`` away from
    the true one. Kp·(that error) is cancelled only by the wheel-speed term Kw·ω, so the
    wheel settles at ω ≈ −Kp·offset/Kw instead of stopping (−57 rad/s at 1° by default).
    """
    offset = params.bike.imu_offset_deg
    c = params.controller
    if (st.fallen or offset == 0.0 or c.kind != "pid_wheel" or c.kw_nm_s_rad == 0.0
            or abs(st.wheel_speed_rad_s) < STANDING_WHEEL_RAD_S or abs(st.lean_rate_deg_s) > 5.0):
        return ""
    omega = -c.kp_nm_rad * math.radians(offset) / c.kw_nm_s_rad
    return (f"ℹ The wheel keeps turning at {st.wheel_speed_rad_s:+.0f} rad/s because the IMU "
            f"is mounted {offset:+.1f}° crooked: Kw·ω cancels Kp × that error only at "
            f"ω ≈ −Kp·offset/Kw = {omega:+.0f} rad/s.")


class RunControls:
    """The Run folder of one client's panel: time, push, reset, speed and camera."""

    def __init__(self, client: viser.ClientHandle, session, guard: Callable) -> None:
        self.client = client
        self.session = session
        gui, s = client.gui, session
        with gui.add_folder("Run"):
            self.run_buttons = gui.add_button_group(
                "Run", ("Pause", "Resume", "Step", "Step ×10"),
                hint="Pause freezes simulated time; Step runs one control period (×10: ten).")
            self.run_buttons.on_click(guard(self._on_run))
            self.speed = gui.add_slider("Speed (×)", *bounds(Speed, "speed"), 0.05, s.speed,
                                        hint="Slow motion: 1 is real time, 0.1 ten times slower.")
            self.speed.on_update(guard(self._on_speed))
            self.push_size = gui.add_slider(
                "Push (N·s)", 0.005, bounds(Push, "impulse_ns")[1], 0.005, DEFAULT_PUSH_NS,
                hint="Impulse of a shove at the axle: 0.06 N·s swings the bike about 3°; "
                "about 0.075 N·s is the most the default bike can catch.")
            self.push_buttons = gui.add_button_group(
                "Push", ("◀ Left", "Right ▶"),
                hint="Shove the bike sideways at the wheel axle.")
            self.push_buttons.on_click(guard(self._on_push))
            self.reset_lean = gui.add_slider(
                "Start lean (°)", *bounds(Reset, "lean_deg"), 0.5, 2.0,
                hint="The lean the bike is stood up at by Reset (positive: to the left).")
            self.reset_button = gui.add_button(
                "Reset", hint="Stand the bike up and reboot its brain (gyro re-calibrated).")
            self.reset_button.on_click(guard(
                lambda e: s.reset(float(self.reset_lean.value))))
            self.camera = CameraControls(client)
            self.loop_line = gui.add_markdown("")

    def _on_speed(self, event) -> None:
        if event.client is None:
            return
        try:
            self.session.set_speed(float(self.speed.value))
        finally:  # the box shows the speed in force, whatever happened
            self.speed.value = self.session.speed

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

    def refresh(self, st: SessionState, loop_text: str) -> None:
        """``loop_text``: the loop's statistics, given to the teacher's view only."""
        set_text(self.loop_line, f"<small>{loop_text}</small>" if loop_text else "")
        sync_control(self.speed, st.speed)
        self.camera.refresh(st.lean_deg)


class Readouts:
    """The status line, the refusal line, the teacher's challenge and the H-bridge table."""

    def __init__(self, client: viser.ClientHandle) -> None:
        gui = client.gui
        self.client = client
        self.status = gui.add_markdown("")
        self.note = gui.add_markdown("")
        self.error = gui.add_markdown("")
        self.challenge = gui.add_markdown("")
        self.bridge = None

    def build_bridge(self) -> None:
        with self.client.gui.add_folder("H-bridge (L298)", expand_by_default=False):
            self.bridge = self.client.gui.add_markdown("")

    def show_error(self, message: str) -> None:
        self.error.content = f"⚠ **{message}**" if message else ""
        if message:
            self.client.add_notification("Change refused", message, color="red",
                                         auto_close_seconds=6.0)

    def refresh(self, st: SessionState, challenge: str, params=None) -> None:
        set_text(self.status, status_markdown(st, params))
        if params is not None:
            set_text(self.note, standing_wheel_note(st, params))
        if self.bridge is not None:
            set_text(self.bridge, bridge_table(st.switches, st.bridge, st.in1, st.in2,
                                               st.pwm_duty))
        set_text(self.challenge,
                 f"**Challenge from your teacher:** {challenge}" if challenge else "")
