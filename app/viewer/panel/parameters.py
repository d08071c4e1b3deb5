"""Parameter controls: one slider, number box, dropdown or checkbox per schema field.

Every parameter in ``app.core.params.field_index()`` becomes a control with its label, bounds,
step and unit from the schema and its one-line description as the hint. A change goes to
``Session.update_params`` at once, so it lands within one control period. A value the
session refuses leaves a message and the control snaps back to the value in force. When
parameters change elsewhere (the HTTP API, another browser), ``sync`` moves the controls
to follow, unless the learner is in the middle of changing one.

The beginner's fields (``beginner`` in the schema) come up front; the rest sit behind "All
parameters". A field that does not act under its section's chosen ``kind`` (the schema's
``kinds``: Kp under ``seed``, ``lqr`` or ``off``) is hidden. A field the teacher locked is
disabled and says so. Each beginner control has its hint written under it, not only in a
hover tooltip, so a touch screen shows it too; "Show hints" does the same for the rest.

Callbacks are plain ``def``: viser runs them on its thread pool, concurrently and possibly
out of order. Each takes the lock and applies the control's *current* value, so the last
one to run always leaves the newest value in force.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import viser

from app.core.analysis import min_kp
from app.core.params import (
    FieldInfo,
    LabParams,
    ParamError,
    field_index,
    field_info,
    flatten,
    unflatten,
)
from app.core.simbike import lqr_design
from app.viewer.viser_compat import set_slider_marks

TOUCH_GRACE_S = 0.5  # a control touched this recently is mid-update: don't yank it
# The controller's folders sit on the Lab tab; every other group is a folder of the
# Parameters tab, in schema order. Labels, groups and the beginner flag are the schema's.
CONTROLLER_GROUPS = ("Controller", "Timing and limits", "LQR weights (Bryson)")


def label_for(info: FieldInfo) -> str:
    """The schema's label with the unit, e.g. 'Lean gain Kp (N·m/rad)'."""
    return f"{info.label} ({info.unit})" if info.unit else info.label


def hint_for(info: FieldInfo) -> str:
    """The schema's one-liner, plus the allowed range."""
    if info.kind == "choice":
        return info.description
    rng = f"{info.lo:g} to {info.hi:g} {info.unit}".rstrip()
    return f"{info.description} Range {rng}."


def kp_bound(params: LabParams) -> tuple[float, str, str]:
    """The least Kp that balances under the chosen controller with its other gains as they
    are: (value, the slider mark's label, a sentence saying which bound it is).

    ``pid`` has nothing but the lean loop: the bound is m·g·l. ``pid_wheel``'s wheel-speed
    term takes some of the lean gain's restoring torque, so it needs more than m·g·l (about
    0.69 N·m/rad by default, against m·g·l = 0.63); the linearised loop at the control rate,
    with the brain's estimator in it, gives the exact figure (``app.core.analysis.min_kp``).
    Under ``off``, ``seed`` or ``lqr``
    Kp does not act: NaN and no mark.
    """
    c = params.controller
    mgl = params.derived()["min_kp_nm_rad"]
    if c.kind == "pid":
        return mgl, "m·g·l", f"Kp must exceed **{mgl:.2f} N·m/rad** (m·g·l) before anything can balance."
    if c.kind != "pid_wheel":
        return math.nan, "", ""
    try:
        bound = min_kp(params)
    except (ValueError, ArithmeticError, np.linalg.LinAlgError):
        bound = math.nan
    gains = f"Kd {c.kd_nm_s_rad:g}, Kw {c.kw_nm_s_rad:g}"
    if not math.isfinite(bound):
        return math.nan, "", (f"No Kp up to {params_hi('controller.kp_nm_rad'):g} N·m/rad "
                              f"balances pid_wheel with {gains} (m·g·l = {mgl:.2f}).")
    return bound, "min (Kd, Kw)", (
        f"Kp must exceed **{bound:.2f} N·m/rad** (pid_wheel's least Kp with {gains}; "
        f"more than m·g·l = {mgl:.2f}) before the bike can balance.")


def params_hi(name: str) -> float:
    return field_info(name).hi


def kp_marks(params: LabParams, hi: float) -> tuple:
    """The Kp slider's marks: the bound in force (if any) and the top of the range."""
    bound, label, _ = kp_bound(params)
    top = (hi, f"{hi:g}")
    return ((round(bound, 2), label), top) if math.isfinite(bound) else (top,)


def wants_number_box(info: FieldInfo) -> bool:
    """Ranges spanning decades (or thousands of steps) are typed, not slid."""
    if info.lo is None or info.hi is None or not info.step:
        return True
    if info.lo > 0 and info.hi / info.lo >= 1000:
        return True
    return (info.hi - info.lo) / info.step > 2000


def set_text(handle, text: str) -> None:
    """Send a markdown's content only when it changed (every send costs every client)."""
    if handle.content != text:
        handle.content = text


def sync_control(handle, value) -> bool:
    """Move a control to ``value`` unless the learner is mid-change on it."""
    if handle.value == value:
        return True
    if time.time() - handle.update_timestamp < TOUCH_GRACE_S:
        return False
    handle.value = value  # our own write: the callback sees client None and skips
    return True


class ParameterControls:
    """The schema's controls in one client's panel, and the readouts that explain them."""

    def __init__(self, client: viser.ClientHandle, session,
                 show_error: Callable[[str], None]) -> None:
        self.client = client
        self.gui = client.gui
        self.session = session
        self.show_error = show_error
        self.infos = field_index()
        self.inputs: dict[str, Any] = {}
        self.hints: dict[str, Any] = {}  # hint lines written under controls
        self.lock = threading.Lock()
        self._shown: dict[str, bool] = {}
        self._locked: frozenset[str] = frozenset()
        self._synced_version = -1
        self._dirty = True
        self.kp_note = self.lqr_text = self.derived = None
        # Called as a learner's change arrives, before it is applied (the display times
        # from it to the pose that follows the change).
        self.on_event: Callable[[], None] | None = None
        # Called once it has been applied (outside this panel's lock): the display poses
        # it at once, in the callback's thread.
        self.on_applied: Callable[[], None] | None = None

    # ---- building ---------------------------------------------------------------------
    def group(self, group: str) -> list[str]:
        return [n for n, f in self.infos.items() if f.group == group]

    def build_beginner(self) -> None:
        """The few controls a first lesson needs, each with its hint written under it."""
        gui = self.gui
        with gui.add_folder("Controller"):
            # The controller's own first (its kind, then its gains), then the rest.
            first = sorted((n for n, f in self.infos.items() if f.beginner),
                           key=lambda n: self.infos[n].group != "Controller")
            for name in first:
                self.add_field(name, hint_line=True)
                if name == "controller.kp_nm_rad":
                    self.kp_note = gui.add_markdown("")

    def build_all(self, guard: Callable) -> None:
        """Every other field, by group: the controller's folders first."""
        gui = self.gui
        self.show_hints = gui.add_checkbox(
            "Show hints", False, hint="Write each control's explanation under it.")
        self.show_hints.on_update(lambda e: self._show_all_hints(bool(self.show_hints.value)))
        rest = [n for n, f in self.infos.items() if not f.beginner]
        with gui.add_folder("Controller, more"):
            for name in (n for n in rest if self.infos[n].group == "Controller"):
                self.add_field(name)
            with gui.add_folder("Timing and limits", expand_by_default=False):
                for name in self.group("Timing and limits"):
                    self.add_field(name)
            with gui.add_folder("LQR weights (Bryson)", expand_by_default=False):
                for name in self.group("LQR weights (Bryson)"):
                    self.add_field(name)
                self.lqr_text = gui.add_markdown("")
                self.lqr_copy = gui.add_button(
                    "Use the LQR gains as Kp, Kd, Kw",
                    hint="Copy the optimal gains into the PID-plus-wheel controller.")
                self.lqr_copy.on_click(guard(self._on_copy_lqr))
        groups = dict.fromkeys(self.infos[n].group for n in rest)
        for title in (g for g in groups if g not in CONTROLLER_GROUPS):
            with gui.add_folder(title, expand_by_default=False):
                for name in (n for n in rest if self.infos[n].group == title):
                    self.add_field(name)
                if title == "Bike":
                    self.derived = gui.add_markdown("")

    def _show_all_hints(self, on: bool) -> None:
        for name, line in self.hints.items():
            if not self.infos[name].beginner:
                line.visible = on and self._shown.get(name, True)

    def add_field(self, name: str, hint_line: bool = False) -> None:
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
                marks = kp_marks(self.session.params, hi)
            handle = gui.add_slider(label, lo, hi, step, value, hint=hint, marks=marks)
        handle.on_update(self._field_callback(name, handle))
        self.inputs[name] = handle
        self.hints[name] = gui.add_markdown(f"<small>{hint}</small>", visible=hint_line)

    def _field_callback(self, name: str, handle) -> Callable:
        def on_update(event: viser.GuiEvent) -> None:
            if event.client is None:  # our own write-back, not the learner
                return
            if self.on_event is not None:
                self.on_event()
            with self.lock:
                self._apply(name, handle)
            if self.on_applied is not None:
                self.on_applied()
        return on_update

    def _apply(self, name: str, handle) -> None:
        value = handle.value
        try:
            self.session.update_params(unflatten({name: value}))
        except (ParamError, ValueError) as exc:
            in_force = self._current_flat()[name]
            self.show_error(f"Not applied: {exc}. Kept {in_force:g}." if isinstance(
                in_force, float | int) else f"Not applied: {exc}.")
            handle.value = in_force
            return
        self.show_error("")

    def _on_copy_lqr(self, event) -> None:
        k1, k2, k3 = lqr_design(self.session.params)["gains"]
        self.session.update_params({"controller": {
            "kind": "pid_wheel", "kp_nm_rad": round(k1, 3), "kd_nm_s_rad": round(k2, 4),
            "kw_nm_s_rad": round(k3, 5), "ki_nm_rad_s": 0.0}})

    # ---- following the session --------------------------------------------------------
    def _current_flat(self) -> dict[str, Any]:
        return flatten(self.session.params.model_dump())

    def _mgl(self, params: LabParams | None = None) -> float:
        return (params or self.session.params).derived()["min_kp_nm_rad"]

    def needs_sync(self, version: int) -> bool:
        return self._dirty or version != self._synced_version

    def sync(self, version: int) -> None:
        """Controls and readouts follow the parameters in force."""
        params = self.session.params
        self._show_lqr(params)
        flat = flatten(params.model_dump())
        done = True
        with self.lock:
            for name, handle in self.inputs.items():
                done &= sync_control(handle, flat[name])
        self._dirty = not done
        self._synced_version = version
        self._show_acting(flat)
        mgl = self._mgl(params)
        self._show_kp_bound(params)
        if self.derived is not None:
            d = params.derived()
            self.derived.content = (
                f"Total {d['total_mass_kg']:.3f} kg, COM at {d['com_height_m'] * 100:.1f} cm; "
                f"J_p = {d['pivot_inertia_kgm2']:.2e} kg·m², m·g·l = {mgl:.3f} N·m; "
                f"falls with λ = {d['unstable_pole_rad_s']:.2f} rad/s "
                f"({d['fall_time_constant_s'] * 1000:.0f} ms); "
                f"I_w = {d['wheel_spin_inertia_kgm2']:.2e} kg·m², motor time constant "
                f"τ_m = {d['motor_time_constant_s'] * 1000:.3g} ms; "
                f"motor holds at most {d['static_max_lean_deg']:.1f}° of lean.")

    def _show_kp_bound(self, params: LabParams) -> None:
        """The Kp slider's mark, hint and note give the bound of the controller in force."""
        bound, label, note = kp_bound(params)
        kp = params.controller.kp_nm_rad
        if math.isfinite(bound) and kp <= bound:
            which = "m·g·l" if label == "m·g·l" else "that"
            note += f"  \n⚠ **Kp = {kp:.2f} is below {which}: this bike cannot balance.**"
        if self.kp_note is not None:
            set_text(self.kp_note, note)
        handle = self.inputs["controller.kp_nm_rad"]
        info = self.infos["controller.kp_nm_rad"]
        marks = kp_marks(params, info.hi)
        if getattr(self, "_kp_marks_shown", None) != marks:
            self._kp_marks_shown = marks
            set_slider_marks(handle, marks)
        hint = hint_for(info) + (" " + note.replace("**", "") if note else "")
        if handle.hint != hint:
            handle.hint = hint

    def _show_acting(self, flat: dict[str, Any]) -> None:
        """Hide what does not act under the chosen kind; disable what the teacher locked."""
        hints_on = bool(getattr(getattr(self, "show_hints", None), "value", False))
        for name, handle in self.inputs.items():
            info = self.infos[name]
            section = name.rsplit(".", 1)[0]
            shown = not info.kinds or flat.get(f"{section}.kind") in info.kinds
            if self._shown.get(name) != shown:
                self._shown[name] = shown
                handle.visible = shown
                self.hints[name].visible = shown and (info.beginner or hints_on)
                if name == "controller.kp_nm_rad" and self.kp_note is not None:
                    self.kp_note.visible = shown
        self.set_locked(self._locked, force=False)

    def set_locked(self, locked: frozenset[str], force: bool = True) -> None:
        """Disable the controls the teacher locked (and label them), enable the rest."""
        if not force and locked == getattr(self, "_locked_shown", None):
            return
        self._locked_shown = locked
        self._locked = locked
        for name, handle in self.inputs.items():
            is_locked = name in locked
            if bool(handle.disabled) != is_locked:
                handle.disabled = is_locked
                base = label_for(self.infos[name])
                handle.label = f"{base}, locked" if is_locked else base

    def _show_lqr(self, params: LabParams) -> None:
        if self.lqr_text is None:
            return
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
