"""Run controls and readouts: pause, step, speed, push, reset, the status line, the H-bridge.

Each action is the session's own (``pause``, ``single_step``, ``set_speed``, ``push``,
``reset``); a refusal shows as a message, never as an exception into viser.
"""

from __future__ import annotations

from collections.abc import Callable

import viser

from app.runtime.session import SessionState
from app.viewer.panel.parameters import set_text, sync_control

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


class RunControls:
    """The Simulation folder of one client's panel."""

    def __init__(self, client: viser.ClientHandle, session, guard: Callable) -> None:
        self.client = client
        self.session = session
        gui, s = client.gui, session
        with gui.add_folder("Simulation"):
            self.run_buttons = gui.add_button_group(
                "Run", ("Pause", "Resume", "Step", "Step ×10"),
                hint="Pause freezes simulated time; Step runs one control period (×10: ten).")
            self.run_buttons.on_click(guard(self._on_run))
            self.speed = gui.add_slider("Speed (×)", 0.1, 1.0, 0.05, s.speed,
                                        hint="Slow motion: 1 is real time, 0.1 ten times slower.")
            self.speed.on_update(guard(lambda e: None if e.client is None
                                       else s.set_speed(float(self.speed.value))))
            self.push_size = gui.add_slider(
                "Push (N·s)", 0.005, 0.2, 0.005, 0.03,
                hint="Impulse of a shove at the axle; about 0.09 N·s is the most it can catch.")
            self.push_buttons = gui.add_button_group(
                "Push", ("◀ Left", "Right ▶"),
                hint="Shove the bike sideways at the wheel axle.")
            self.push_buttons.on_click(guard(self._on_push))
            self.reset_lean = gui.add_slider(
                "Start lean (°)", -20.0, 20.0, 0.5, 2.0,
                hint="The lean the bike is stood up at by Reset (positive: to the left).")
            self.reset_button = gui.add_button(
                "Reset", hint="Stand the bike up and reboot its brain (gyro re-calibrated).")
            self.reset_button.on_click(guard(
                lambda e: s.reset(float(self.reset_lean.value))))
            self.loop_line = gui.add_markdown("")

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
        set_text(self.loop_line, f"<small>{loop_text}</small>" if loop_text else "")
        sync_control(self.speed, st.speed)


class Readouts:
    """The status line, the refusal line, the teacher's challenge and the H-bridge table."""

    def __init__(self, client: viser.ClientHandle) -> None:
        gui = client.gui
        self.client = client
        self.status = gui.add_markdown("")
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

    def refresh(self, st: SessionState, challenge: str) -> None:
        set_text(self.status, status_markdown(st))
        if self.bridge is not None:
            set_text(self.bridge, bridge_table(st.switches, st.bridge, st.in1, st.in2,
                                               st.pwm_duty))
        set_text(self.challenge,
                 f"**Challenge from your teacher:** {challenge}" if challenge else "")
