"""The student's own files: download my telemetry as CSV, save and load my parameters as a
preset file, and go back to the default parameters.

The CSV is the one every writer makes (``app.core.row.to_csv``, the columns of
``/api/telemetry.csv``); a preset is the parameter tree as JSON (``/api/preset``'s file),
loaded back whole or partial and validated like any change: a bad file changes nothing.
"""

from __future__ import annotations

import json
from collections.abc import Callable

import viser

from app.core.params import LabParams, ParamError, flatten, unflatten
from app.core.row import to_csv
from app.runtime.session import HISTORY_S


def preset_patch(text: str) -> dict:
    """A preset file's parameter tree, or ParamError in one line."""
    try:
        tree = json.loads(text)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ParamError([{"field": "", "msg": f"not a preset file (not JSON: {exc.msg})"}]) from None
    if not isinstance(tree, dict):
        raise ParamError([{"field": "", "msg": "not a preset file (not an object)"}])
    return tree


class MyFiles:
    """The "My files" folder of one client's panel."""

    def __init__(self, client: viser.ClientHandle, session, guard: Callable,
                 notify: Callable[[str], None]) -> None:
        self.client = client
        self.session = session
        self.notify = notify
        gui = client.gui
        with gui.add_folder("My files"):
            self.csv = gui.add_button(
                "Download my CSV", hint=f"The last {HISTORY_S:g} s of your bike's telemetry, "
                "every control period, as a CSV file.")
            self.csv.on_click(guard(self._on_csv))
            self.save = gui.add_button("Save my preset",
                                       hint="Your parameters as a file, to load another day.")
            self.save.on_click(guard(self._on_save))
            self.load = gui.add_upload_button(
                "Load a preset", mime_type="application/json",
                hint="Load a saved preset file (whole or partial); a bad file changes nothing.")
            self.load.on_upload(guard(self._on_load))
            self.defaults = gui.add_button(
                "Reset to defaults", hint="Every parameter back to the lab's default.")
            self.defaults.on_click(guard(self._on_defaults))

    def _on_csv(self, event) -> None:
        rows = self.session.history(HISTORY_S)
        self.client.send_file_download("bikelab-telemetry.csv", to_csv(rows).encode())

    def _on_save(self, event) -> None:
        body = self.session.params.model_dump_json(indent=2)
        self.client.send_file_download("bikelab-preset.json", body.encode())

    def _on_load(self, event) -> None:
        text = self.load.value.content.decode("utf-8", errors="replace")
        self.session.update_params(preset_patch(text))
        self.notify(f"Loaded {self.load.value.name}.")

    def _on_defaults(self, event) -> None:
        now = flatten(self.session.params.model_dump())
        default = flatten(LabParams().model_dump())
        changed = {k: v for k, v in default.items() if now.get(k) != v}
        if changed:
            self.session.update_params(unflatten(changed))
        self.notify("Every parameter is back to its default.")
