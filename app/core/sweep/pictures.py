"""Pictures of sweeps and of the closed loop (matplotlib, drawn off screen).

``render_png`` writes a labelled heat map (a curve for a 1-D sweep); ``map_picture``
gives the same as an RGB array with where its data lie in pixels, for the Stability tab
to mark; ``poles_picture`` draws the closed-loop poles and the root locus of
app/core/analysis.py. matplotlib is imported on first use.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import IO, TYPE_CHECKING

import numpy as np

from app.core import analysis
from app.core.params import LabParams
from app.core.simbike import lqr_gains
from app.core.sweep.batch import METRICS, SweepError
from app.core.sweep.grid import Axis, SweepResult, flat_value

if TYPE_CHECKING:
    from matplotlib.figure import Figure


def metric_label(name: str) -> str:
    """A metric's name with its unit, for an axis or a colour bar."""
    unit = METRICS.get(name, "")
    return f"{name} ({unit})" if unit else name


def axis_label(axis: Axis) -> str:
    """A swept field's name with its unit."""
    return f"{axis.name} ({axis.unit})" if axis.unit else axis.name


def render_png(result: SweepResult, metric: str, out: IO[bytes],
               marker: tuple[float, float] | None = None,
               size_in: tuple[float, float] = (7.0, 5.2), dpi: int = 100) -> None:
    """A labelled heat map of ``metric`` (or a curve for a 1-D sweep) as PNG to the binary
    stream ``out`` (the caller opens and closes it): axes with units, a
    colour bar, the parameter set's own values marked (or ``marker``), and the m·g·l line
    (and the controller's own lowest Kp, when it differs) where an axis is the lean gain."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=size_in, dpi=dpi, layout="constrained")
    _draw_map(fig, result, metric, marker)
    fig.savefig(out, format="png")


@dataclass(frozen=True)
class MapPicture:
    """A heat map as an RGB image, with where its data lie in pixels (for markers)."""

    rgb: np.ndarray  # (H, W, 3) uint8
    x_px: tuple[float, float]  # pixel columns of x.lo and x.hi
    y_px: tuple[float, float]  # pixel rows of y.lo and y.hi (rows grow downward)
    result: SweepResult

    def pixel(self, xv: float, yv: float) -> tuple[float, float]:
        """(column, row) of a point in data coordinates."""
        x, y = self.result.x, self.result.y
        fx = (xv - x.lo) / (x.hi - x.lo)
        fy = (yv - y.lo) / (y.hi - y.lo) if y is not None else 0.5
        return (self.x_px[0] + fx * (self.x_px[1] - self.x_px[0]),
                self.y_px[0] + fy * (self.y_px[1] - self.y_px[0]))

    def cell_box(self, ix: int, iy: int) -> tuple[int, int, int, int]:
        """(c0, r0, c1, r1) pixel box of a cell."""
        x, y = self.result.x, self.result.y
        assert y is not None  # a map picture has two axes (``map_picture``)
        dx = (x.hi - x.lo) / (x.n - 1)
        dy = (y.hi - y.lo) / (y.n - 1)
        cx, cy = x.values[ix], y.values[iy]
        c0, r0 = self.pixel(cx - dx / 2, cy - dy / 2)
        c1, r1 = self.pixel(cx + dx / 2, cy + dy / 2)
        return (round(min(c0, c1)), round(min(r0, r1)), round(max(c0, c1)), round(max(r0, r1)))

    def with_marks(self, current: tuple[float, float] | None, cell: tuple[int, int] | None
                   ) -> np.ndarray:
        """A copy with the current gains (a black cross) and a picked cell (a box)."""
        img = self.rgb.copy()
        h, w, _ = img.shape
        if cell is not None and self.result.y is not None:
            c0, r0, c1, r1 = self.cell_box(*cell)
            for t in range(2):
                for r in (r0 - t, r1 + t):
                    if 0 <= r < h:
                        img[r, max(c0 - t, 0):min(c1 + t + 1, w)] = (30, 110, 255)
                for c in (c0 - t, c1 + t):
                    if 0 <= c < w:
                        img[max(r0 - t, 0):min(r1 + t + 1, h), c] = (30, 110, 255)
        if current is not None:
            c, r = (round(v) for v in self.pixel(*current))
            arm = 9
            for off in (-1, 0, 1):
                rr = min(max(r + off, 0), h - 1)
                cc = min(max(c + off, 0), w - 1)
                img[rr, max(c - arm, 0):min(c + arm + 1, w)] = (0, 0, 0)
                img[max(r - arm, 0):min(r + arm + 1, h), cc] = (0, 0, 0)
        return img


def _figure_rgb(fig: Figure) -> np.ndarray:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[:, :, :3].copy()


def map_picture(result: SweepResult, metric: str, size_px: tuple[int, int] = (560, 420)
                ) -> MapPicture:
    """The heat map of ``metric`` as an image (no current-gains marker: the caller draws it
    where the sliders are, see ``MapPicture.with_marks``)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if result.y is None:
        raise SweepError("a map picture needs two axes")
    dpi = 100
    fig = Figure(figsize=(size_px[0] / dpi, size_px[1] / dpi), dpi=dpi, layout="constrained")
    _draw_map(fig, result, metric, marker=None, title_size=8, show_current=False)
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    rgb = np.asarray(canvas.buffer_rgba())[:, :, :3].copy()
    ax = fig.axes[0]
    h = rgb.shape[0]
    (c0, r0), (c1, r1) = ax.transData.transform([(result.x.lo, result.y.lo),
                                                  (result.x.hi, result.y.hi)])
    return MapPicture(rgb, (float(c0), float(c1)), (float(h - r0), float(h - r1)), result)


def _draw_map(fig: Figure, result: SweepResult, metric: str, marker: tuple[float, float] | None,
              title_size: int = 9,
              show_current: bool = True) -> None:
    if metric not in result.metrics:
        raise SweepError(f"metric {metric!r} was not computed")
    z = result.metrics[metric]
    ax = fig.add_subplot()
    x, y = result.x, result.y
    # The parameter set's own point (y's value read only where there is a y axis).
    base = (flat_value(result.base, x.name), flat_value(result.base, y.name) if y else math.nan)
    if marker is not None:
        base = marker
    mgl = result.base.bike.gravity_moment_nm
    if y is None:
        ax.plot(x.values, z, "-o", ms=3)
        ax.set_xlabel(axis_label(x))
        ax.set_ylabel(metric_label(metric))
        ax.axvline(base[0], color="k", ls=":", label=f"current {base[0]:g}")
    else:
        dx = (x.hi - x.lo) / (x.n - 1)
        dy = (y.hi - y.lo) / (y.n - 1)
        extent = (x.lo - dx / 2, x.hi + dx / 2, y.lo - dy / 2, y.hi + dy / 2)
        cmap = "RdYlGn" if metric == "survived" else "viridis"
        im = ax.imshow(np.ma.masked_invalid(z), origin="lower", aspect="auto", extent=extent,
                       cmap=cmap, interpolation="nearest", vmin=0 if metric == "survived" else None,
                       vmax=1 if metric == "survived" else None)
        ax.set_facecolor("#d0d0d0")  # NaN cells: undefined (e.g. settle time of a fall)
        bar = fig.colorbar(im, ax=ax)
        bar.set_label(metric_label(metric))
        if metric == "survived":
            bar.set_ticks([0, 1])
            bar.set_ticklabels(["falls", "stands"])
        ax.set_xlabel(axis_label(x))
        ax.set_ylabel(axis_label(y))
        if show_current:
            ax.plot([base[0]], [base[1]], marker="+", color="k", ms=14, mew=2, ls="",
                    label=f"current ({base[0]:g}, {base[1]:g})")
    bound = analysis.min_kp(result.base) if result.base.controller.kind not in ("off", "seed") else math.nan
    for axis, draw in ((x, ax.axvline), (y, ax.axhline)):
        if axis is not None and axis.name == "controller.kp_nm_rad":
            if axis.lo <= mgl <= axis.hi:
                draw(mgl, color="w" if y is not None else "r", ls="--", lw=1.5,
                     label=f"m·g·l = {mgl:.3f} N·m/rad")
            if math.isfinite(bound) and axis.lo <= bound <= axis.hi and abs(bound - mgl) > 1e-3:
                draw(bound, color="#1c7ed6", ls=":", lw=1.5,
                     label=f"lowest Kp, linear ({result.base.controller.kind}) = {bound:.3f}")
    if metric == "max_push_ns":
        push = f"largest push at {result.push_time_s:g} s (bisection)"
    else:
        push = ", ".join(f"{j:g} N·s at {t:g} s" for t, j in result.pushes) or "no push"
    ax.set_title(f"{result.base.controller.kind}: {metric} over {result.duration_s:g} s, "
                 f"start {result.lean0_deg:g}°, {push}", fontsize=title_size)
    ax.legend(loc="upper right", fontsize=7, framealpha=0.8)


def poles_picture(p: LabParams, size_px: tuple[int, int] = (560, 300)) -> np.ndarray:
    """Two panels as an RGB image: the closed-loop poles for the gains in force inside the
    unit circle, and the root locus as the lean gain goes from 0 to its upper bound, with
    the m·g·l point, the lowest stable Kp and the current point."""
    from matplotlib.figure import Figure

    dpi = 100
    fig = Figure(figsize=(size_px[0] / dpi, size_px[1] / dpi), dpi=dpi, layout="constrained")
    left, right = fig.subplots(1, 2)
    t = np.linspace(0, 2 * np.pi, 200)
    kind = p.controller.kind
    poles = analysis.closed_loop_poles(p)
    kp_now = lqr_gains(p)[0] if kind == "lqr" else p.controller.kp_nm_rad
    mgl = p.bike.gravity_moment_nm
    bound = analysis.min_kp(p)
    worst = float(np.max(np.abs(poles)))
    for ax in (left, right):
        ax.plot(np.cos(t), np.sin(t), color="#868e96", lw=1)
        ax.axhline(0, color="#dee2e6", lw=0.8)
        ax.axvline(0, color="#dee2e6", lw=0.8)
        ax.set_aspect("equal")
        ax.set_xlabel("Re z", fontsize=8)
        ax.tick_params(labelsize=7)
    left.set_ylabel("Im z", fontsize=8)
    colour = "#2b8a3e" if worst < 1.0 else "#e03131"
    left.plot(poles.real, poles.imag, "x", color=colour, ms=9, mew=2)
    left.set_xlim(-1.15, 1.15)
    left.set_ylim(-1.15, 1.15)
    rate = p.controller.rate_hz
    left.set_title(f"poles at {rate} Hz: max |z| = {worst:.4f}\n"
                   f"({'inside: stable' if worst < 1.0 else 'outside: unstable'})", fontsize=8)
    kps, locus = analysis.root_locus(p, None, 160)
    sc = None
    for j in range(locus.shape[1]):
        sc = right.scatter(locus[:, j].real, locus[:, j].imag, c=kps, s=4, cmap="plasma")
    if kind not in ("off", "seed"):
        at_mgl = analysis.closed_loop_poles(p, mgl)
        right.plot(at_mgl.real, at_mgl.imag, "s", mfc="none", mec="k", ms=7,
                   label=f"Kp = m·g·l = {mgl:.3f}")
        right.plot(poles.real, poles.imag, "x", color=colour, ms=8, mew=2,
                   label=f"current Kp = {kp_now:.3f}")
        if math.isfinite(bound):
            at_b = analysis.closed_loop_poles(p, bound)
            right.plot(at_b.real, at_b.imag, "o", mfc="none", mec="#1c7ed6", ms=7,
                       label=f"lowest stable Kp = {bound:.3f}")
        right.legend(fontsize=6, loc="lower left", framealpha=0.8)
    if sc is not None:
        bar = fig.colorbar(sc, ax=right, fraction=0.05)
        bar.set_label("Kp (N·m/rad)", fontsize=7)
        bar.ax.tick_params(labelsize=6)
    # Zoom on where the poles move (near z = 1 at this rate), the unit circle in view.
    moving = locus[np.abs(locus) > 0.2]
    lo_x = min(float(moving.real.min()) if moving.size else 0.0, 0.9) - 0.05
    hi_x = max(float(moving.real.max()) if moving.size else 1.0, 1.0) + 0.05
    half = max(float(np.abs(moving.imag).max()) if moving.size else 0.0, 0.5 * (hi_x - lo_x)) + 0.03
    right.set_xlim(lo_x, hi_x)
    right.set_ylim(-half, half)
    right.set_aspect("auto")
    right.set_title(f"root locus, Kp 0 to {kps[-1]:g} ({kind})", fontsize=8)
    return _figure_rgb(fig)
