"""The Stability tab: a gain map, the closed-loop poles and the root locus, for one client.

- **Stability map**: two gains (Kp × Kd, or Kp × Kw for the wheel lesson) and a metric;
  "Compute map" queues it (``app.runtime.maps``: one map at a time per worker, the panel
  shows the place in the line and the progress). The picture comes back as an image; the
  student's own gains are a black cross drawn on it here, so it follows the sliders at
  once. viser's GUI images take no clicks, so a cell is picked with two sliders that step
  from cell to cell (a blue box shows it) and "Set these gains" puts it on the bike. Once
  a map has been asked for, a change of any parameter other than the two gains (battery,
  ballast, IMU offset, another gain) queues a new one.
- **Poles and root locus**: the discrete closed loop at the control rate for the gains in
  force, inside the unit circle, and the locus as Kp goes from 0 to its upper bound, with
  the m·g·l point, the lowest stable Kp and the current point; redrawn as the gains move.
  The lowest Kp is the bound for the controller in force (with its Kd and Kw), not m·g·l.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Any

import numpy as np
import viser

from app.core.params import LabParams, ParamError, fields, flatten, unflatten
from app.core.sweep import METRICS, Axis, MapPicture, flat_value
from app.runtime.maps import MapRequest, PolesRequest, PolesResult, service

GRID = 32
PUSH_GRID = 14  # the largest-push metric runs a bisection: a coarser grid
AXES = {
    "Kp × Kd": ("controller.kp_nm_rad=0:6:{n}", "controller.kd_nm_s_rad=0:0.6:{n}"),
    "Kp × Kw": ("controller.kp_nm_rad=0:6:{n}", "controller.kw_nm_s_rad=-0.004:0.012:{n}"),
}
MAP_METRICS = ("survived", "settle_time_s", "max_push_ns", "max_abs_lean_deg", "peak_wheel_fraction",
               "rms_lean_deg")
MARK_EVERY_S = 0.1  # the cross follows the sliders at most this often
BLANK = np.full((60, 560, 3), 245, dtype=np.uint8)


def _owner(client: viser.ClientHandle) -> str:
    return f"client-{client.client_id}"


class StabilityPanel:
    """The Stability tab of one client's panel (see the module docstring)."""

    def __init__(self, client: viser.ClientHandle, session, maps=None) -> None:
        self.client = client
        self.session = session
        self.maps = maps or service()  # its workers start with the first request
        self.owner = _owner(client)
        self._lock = threading.Lock()
        self._picture: MapPicture | None = None
        self._wanted = False  # a map was asked for: follow parameter changes
        self._map_key: tuple | None = None
        self._poles_on = False
        self._poles_key: tuple | None = None
        self._last_mark = (None, None)
        self._last_mark_t = 0.0
        self._seen_version: int | None = None
        self._mark_pending = False
        self._infos = {f.name: f for f in fields()}
        gui = client.gui
        with gui.add_folder("Stability map"):
            gui.add_markdown(
                "Where, over two gains at once, this bike stands. Each cell is a bike "
                "started at 3° and pushed 0.03 N·s at 1 s, run for 4 s on the batch "
                "simulator. The **+** is your bike's gains.")
            self.axes = gui.add_dropdown("Gains", tuple(AXES), initial_value="Kp × Kd",
                                         hint="Which two gains the map sweeps.")
            self.metric = gui.add_dropdown(
                "Metric", MAP_METRICS, initial_value="survived",
                hint="survived: stands at the end; settle_time_s: back within 1° after the "
                "push; max_push_ns: largest push it survives (slower); max_abs_lean_deg; "
                "peak_wheel_fraction: top wheel speed over no-load; rms_lean_deg.")
            self.compute = gui.add_button("Compute map", icon=viser.Icon.PLAYER_PLAY)
            self.status = gui.add_markdown("No map yet: press Compute map.")
            self.image = gui.add_image(BLANK, format="png")
            self.pick_x = gui.add_slider(self._pick_label("controller.kp_nm_rad"), 0.0, 6.0,
                                         6.0 / (GRID - 1), 0.0, disabled=True,
                                         hint="Pick a cell: its column (the blue box).")
            self.pick_y = gui.add_slider(self._pick_label("controller.kd_nm_s_rad"), 0.0, 0.6,
                                         0.6 / (GRID - 1), 0.0, disabled=True,
                                         hint="Pick a cell: its row (the blue box).")
            self.pick_info = gui.add_markdown("")
            self.use = gui.add_button("Set these gains", disabled=True,
                                      icon=viser.Icon.ARROW_BIG_RIGHT_LINES,
                                      hint="Put the picked cell's gains on your bike.")
        with gui.add_folder("Poles and root locus"):
            self.poles_show = gui.add_button("Show poles (live)", icon=viser.Icon.CHART_DOTS)
            self.poles_note = gui.add_markdown("")
            self.poles_image = gui.add_image(BLANK, format="png")
        self.compute.on_click(self._on_compute)
        self.axes.on_update(self._on_axes)
        self.metric.on_update(self._on_metric)
        self.pick_x.on_update(self._on_pick)
        self.pick_y.on_update(self._on_pick)
        self.use.on_click(self._on_use)
        self.poles_show.on_click(self._on_poles_show)

    # ---- the map ----------------------------------------------------------------------

    def _request(self, params: LabParams) -> MapRequest:
        n = PUSH_GRID if self.metric.value == "max_push_ns" else GRID
        xs, ys = AXES[self.axes.value]
        return MapRequest(params, Axis.parse(xs.format(n=n)), Axis.parse(ys.format(n=n)),
                          str(self.metric.value))

    def _key(self, params: LabParams, request: MapRequest) -> tuple:
        """What the map depends on: every parameter but its two axes, and its settings."""
        flat = flatten(params.model_dump())
        flat.pop(request.x.name)
        flat.pop(request.y.name)
        return (tuple(sorted(flat.items())), request.x, request.y, request.metric)

    def _submit(self) -> None:
        params = self.session.params
        request = self._request(params)
        with self._lock:
            self._wanted = True
            self._map_key = self._key(params, request)
            self._t_submit = time.monotonic()
        ahead = self.maps.submit(self.owner, request, self._on_map_done, self._on_map_progress)
        self.status.content = (f"Queued: {ahead} map{'s' if ahead != 1 else ''} ahead of yours."
                               if ahead else "Computing…")

    def _on_compute(self, event) -> None:
        self._submit()

    def _on_axes(self, event) -> None:
        xs, ys = (Axis.parse(a.format(n=GRID)) for a in AXES[self.axes.value])
        self.pick_x.label, self.pick_y.label = self._pick_label(xs.name), self._pick_label(ys.name)
        if self._wanted:
            self._submit()

    def _on_metric(self, event) -> None:
        if self._wanted:
            self._submit()

    def _on_map_progress(self, frac: float) -> None:
        self.status.content = f"Computing… {frac:.0%}"

    def _on_map_done(self, result: Any) -> None:
        if isinstance(result, Exception):
            self.status.content = f"Map not drawn: {result}"
            return
        pic: MapPicture = result
        with self._lock:
            self._picture = pic
            wall = time.monotonic() - getattr(self, "_t_submit", time.monotonic())
        x, y = pic.result.x, pic.result.y
        stands = float(np.mean(pic.result.metrics["survived"]))
        kind = pic.result.base.controller.kind
        uses = {"pid": ("controller.kp_nm_rad", "controller.kd_nm_s_rad"),
                "pid_wheel": ("controller.kp_nm_rad", "controller.kd_nm_s_rad",
                              "controller.kw_nm_s_rad")}.get(kind, ())
        idle = [a.name.split(".")[-1] for a in (x, y) if a.name not in uses]
        note = (f" The {kind} controller does not use {' or '.join(idle)}: choose pid or "
                "pid_wheel to see them act.") if idle else ""
        self.status.content = (f"{x.n} × {y.n} bikes, {pic.result.duration_s:g} s each: "
                               f"{stands:.0%} stand. Drawn {wall:.1f} s after asking.{note}")
        for handle, axis in ((self.pick_x, x), (self.pick_y, y)):
            handle.min, handle.max = axis.lo, axis.hi
            handle.step = (axis.hi - axis.lo) / (axis.n - 1)
            handle.disabled = False
        p = self.session.params
        self.pick_x.value = self._snap(x, flat_value(p, x.name))
        self.pick_y.value = self._snap(y, flat_value(p, y.name))
        self.use.disabled = False
        self._draw_marks(force=True)

    def _pick_label(self, name: str) -> str:
        info = self._infos[name]
        return f"Cell: {info.label or name} ({info.unit})"

    @staticmethod
    def _snap(axis: Axis, value: float) -> float:
        i = int(np.argmin(np.abs(axis.values - value)))
        return float(axis.values[i])

    def _picked(self) -> tuple[int, int] | None:
        pic = self._picture
        if pic is None:
            return None
        x, y = pic.result.x, pic.result.y
        return (int(np.argmin(np.abs(x.values - self.pick_x.value))),
                int(np.argmin(np.abs(y.values - self.pick_y.value))))

    def _on_pick(self, event) -> None:
        self._draw_marks(force=True)

    def _draw_marks(self, force: bool = False) -> None:
        pic = self._picture
        if pic is None:
            return
        p = self.session.params
        x, y = pic.result.x, pic.result.y
        current = (flat_value(p, x.name), flat_value(p, y.name))
        cell = self._picked()
        now = time.monotonic()
        if not force and (current, cell) == self._last_mark:
            self._mark_pending = False
            return
        if not force and now - self._last_mark_t < MARK_EVERY_S:
            self._mark_pending = True  # drawn at a later refresh
            return
        self._mark_pending = False
        self._last_mark, self._last_mark_t = (current, cell), now
        self.image.image = pic.with_marks(current, cell)
        if cell is not None:
            ix, iy = cell
            metric = self.metric.value if self.metric.value in pic.result.metrics else "survived"
            v = float(pic.result.metrics[metric][iy, ix])
            unit = METRICS.get(metric, "")
            shown = "—" if math.isnan(v) else (("stands" if v > 0 else "falls") if metric == "survived"
                                               else f"{v:.3g} {unit}".strip())
            self.pick_info.content = (f"Picked cell: {x.name.split('.')[-1]} = {x.values[ix]:.4g}, "
                                      f"{y.name.split('.')[-1]} = {y.values[iy]:.4g}: **{shown}**")

    def _on_use(self, event) -> None:
        pic = self._picture
        cell = self._picked()
        if pic is None or cell is None:
            return
        ix, iy = cell
        x, y = pic.result.x, pic.result.y
        patch = unflatten({x.name: round(float(x.values[ix]), 6), y.name: round(float(y.values[iy]), 6)})
        try:
            self.session.update_params(patch)
        except (ParamError, ValueError) as exc:
            self.pick_info.content = f"Not applied: {exc}"
            return
        self._draw_marks(force=True)

    # ---- poles --------------------------------------------------------------------------

    def _on_poles_show(self, event) -> None:
        self._poles_on = True
        self.poles_show.visible = False
        self._submit_poles(self.session.params)

    def _submit_poles(self, params: LabParams) -> None:
        c = params.controller
        key = (c, params.bike, params.motor, params.estimator.wheel_speed_alpha)
        if key == self._poles_key:
            return
        self._poles_key = key
        self.maps.submit(self.owner, PolesRequest(params), self._on_poles_done)

    def _on_poles_done(self, result: Any) -> None:
        if isinstance(result, Exception):
            self.poles_note.content = f"Poles not drawn: {result}"
            return
        r: PolesResult = result
        p = self.session.params
        mgl = p.bike.gravity_moment_nm
        kind = p.controller.kind
        if math.isnan(r.min_kp_nm_rad):
            bound = (f"**{kind}** has no lean gain at upright: no Kp balances it."
                     if kind in ("off", "seed") else "No Kp up to its upper bound balances "
                     "these other gains.")
        else:
            bound = (f"Lowest Kp that balances **{kind}** with these gains: "
                     f"**{r.min_kp_nm_rad:.3f} N·m/rad** (m·g·l = {mgl:.3f}).")
        stable = "inside the unit circle: stable" if r.max_abs_pole < 1.0 else \
            "**outside the unit circle: unstable**"
        self.poles_note.content = f"Largest |z| = {r.max_abs_pole:.4f}, {stable}. {bound}"
        self.poles_image.image = r.rgb

    # ---- following the session ------------------------------------------------------------

    def refresh(self, st=None) -> None:
        """Called by the display thread: the cross follows the gains; a changed parameter
        set queues a new map (once one was asked for) and new poles (once shown)."""
        version = getattr(st, "params_version", None)
        changed = version is None or version != self._seen_version
        self._seen_version = version
        if self._picture is not None and (changed or self._mark_pending):
            self._draw_marks()
        if not changed:
            return
        params = self.session.params
        if self._poles_on:
            self._submit_poles(params)
        if self._wanted:
            request = self._request(params)
            if self._key(params, request) != self._map_key:
                self._submit()

    def close(self) -> None:
        self.maps.cancel(self.owner)
