"""The "Robot (serial)" folder of each browser's panel: connect a real robot, pick its mode,
save its gains, export and restore them.

The serial port is a physical machine: only a caller the access rules let drive the robot
(the teacher) gets the controls (a student's panel shows the link's status alone), and
every action asks again. The actions are the ones ``/api/robot`` calls, on the same
``SerialRunner``. The folder's status line watches the link while the panel is open;
``add_robot_folder`` returns the call that stops it, which the 3D lab makes when the
client goes.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import viser

from app.robot.client import RobotError
from app.robot.link import AlreadyConnected, LinkFailed, NotConnected, list_ports
from app.robot.runner import ROBOT_ID, SerialRunner
from app.viewer.panel import may

OTHER_PORT = "(type a URL below)"
MODE_LABELS = {"tune": "tune: the robot's own controller",
               "pass": "pass: the server's brain drives it",
               "stop": "stop: the wheel stops"}


def add_robot_folder(client: viser.ClientHandle, session: Any,
                     robot: SerialRunner) -> Callable[[], None]:
    """Add the folder to ``client``'s panel; ``session`` is its caller's view, asked whether
    it may drive the robot. Returns the call that stops the folder watching the link."""
    gui = client.gui
    with gui.add_folder("Robot (serial)", expand_by_default=False):
        status = gui.add_markdown("")
        gui.add_markdown(f"Open [/lab/?session={ROBOT_ID}](/lab/?session={ROBOT_ID}) to see the "
                         "real robot in the 3D view, plots and panel (the teacher only).")

        def show_status() -> None:
            loop = robot.loop_text()
            status.content = f"**Link:** {robot.status_text()}" + (f"  \n{loop}" if loop else "")

        show_status()
        unwatch = robot.watch_status(show_status)
        if not may(session, "robot"):
            gui.add_markdown("The serial port is the teacher's: connecting and writing need "
                             "the teacher's sign-in.")
            return unwatch

        def notify(title: str, message: str, ok: bool) -> None:
            client.add_notification(title, message, color="green" if ok else "red",
                                    auto_close_seconds=6.0)

        def guarded(title: str, fn: Callable[[], str | None]) -> Callable:
            def run(event: viser.GuiEvent) -> None:
                if not may(session, "robot"):
                    notify(title, "only the teacher can do this", False)
                    return
                try:
                    message = fn()
                except (AlreadyConnected, LinkFailed, NotConnected, RobotError, ValueError) as exc:
                    notify(title, str(exc), False)
                else:
                    if message:
                        notify(title, message, True)
                show_status()
            return run

        ports = [p["device"] for p in list_ports()]
        port = gui.add_dropdown("Port", (*ports, OTHER_PORT), initial_value=OTHER_PORT,
                                hint="Serial ports on the server machine.")
        url = gui.add_text("URL", robot.url or "",
                           hint="A device path (/dev/ttyACM0) or socket://host:port "
                           "(bikelab fakebot --tcp PORT).")
        rescan = gui.add_button("Rescan ports")
        mode = gui.add_dropdown("Mode", tuple(MODE_LABELS.values()),
                                initial_value=MODE_LABELS[robot.mode])
        buttons = gui.add_button_group("Link", ("Connect", "Disconnect"))
        save = gui.add_button("Save to EEPROM",
                              hint="Values live in the robot's RAM until saved.")
        export = gui.add_button("Export gains", hint="Download the robot's values as text.")
        upload = gui.add_upload_button("Restore gains", mime_type="text/plain",
                                       hint="Write every value of an exported file.")

        def chosen_mode() -> str:
            return next(k for k, v in MODE_LABELS.items() if v == mode.value)

        def on_port(event: viser.GuiEvent) -> None:
            if port.value != OTHER_PORT:
                # mypy reads viser's value property as read-only; it has a setter
                url.value = port.value  # type: ignore[misc]

        def do_rescan() -> str:
            port.options = (*[p["device"] for p in list_ports()], OTHER_PORT)
            return ""

        def do_link() -> str:
            if buttons.value == "Disconnect":
                robot.disconnect()
                return "disconnected"
            robot.connect(url.value, chosen_mode())
            return robot.status_text()

        def do_mode() -> str:
            if not robot.connected:
                return ""  # the mode is taken at the next Connect
            return "mode: " + robot.set_mode(chosen_mode())

        def do_save() -> str:
            robot.save()
            return "saved to the robot's EEPROM"

        def do_export() -> str:
            client.send_file_download("bikelab-robot-gains.txt", robot.export_gains().encode())
            return ""

        def do_restore() -> str:
            text = upload.value.content.decode("utf-8", errors="replace")
            written = robot.restore_gains(text)
            return f"restored: {len(written)} value(s) written and acknowledged"

        port.on_update(on_port)
        rescan.on_click(guarded("Ports", do_rescan))
        buttons.on_click(guarded("Robot link", do_link))
        mode.on_update(lambda e: None if e.client is None else guarded("Robot mode", do_mode)(e))
        save.on_click(guarded("Save", do_save))
        export.on_click(guarded("Export", do_export))
        upload.on_upload(guarded("Restore", do_restore))
    return unwatch
