"""Many bikes at once: batch runs, gain maps, the largest push; pictures of the poles.

Wiring only: the body is sim/batch.py, the brain control/batch.py; this module builds
them from parameter sets (one ``LabParams`` per bike), steps them together as the
scalar ``run`` does (brain at the control rate, pins held over the physics steps), and
reduces the runs to metrics.

Metrics (per bike; NaN where undefined)
    | name                     | meaning                                                  | unit  |
    |--------------------------|----------------------------------------------------------|-------|
    | survived                 | 1 if standing at the end, else 0                         |       |
    | fall_time_s              | end of the control period it was first down in           | s     |
    | settle_time_s            | last push (or start) to the time it stayed within 1°     | s     |
    | peak_lean_deg            | largest |lean| at the control periods                     | deg   |
    | peak_wheel_speed_rad_s   | largest |wheel speed relative to the frame|               | rad/s |
    | peak_wheel_fraction      | that over the motor's no-load speed                      |       |
    | final_lean_deg           | lean at the end                                          | deg   |
    | rms_lean_deg             | RMS lean over the run                                    | deg   |
    | max_push_ns              | largest push at the push time it survives (bisection)    | N·s   |

The sensors the brain reads
    ``sensors="ideal"``: the accelerometer and gyro read the true motion (with the IMU's
    mounting offset), no noise, at each period's start; ``"noisy"``: what ``SimBike(p,
    seed)`` reads, count for count (sim/batch.py's ``BatchImu`` on the plant's schedule,
    the boot's calibration and noise draws: ``boot``), every bike on the same seed;
    ``"true"``: no estimator at all, the brain gets the true lean.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from app.core import analysis
from app.core.params import LabParams, ParamError, apply_patch, fields, unflatten
from app.core.simbike import SETTLE_BAND_DEG, brain_config, lqr_gains
from control.batch import ESTIMATORS, BatchBrain, BatchBrainConfig
from control.calibration import Calibration
from control.hw import ASSUMED_GYRO_DPS_PER_LSB
from sim.batch import (
    BatchBody,
    BatchImu,
    BatchWorld,
    NormalStream,
    latch_times,
)
from sim.params import motor_steps_rule

METRICS = {
    "survived": "",
    "fall_time_s": "s",
    "settle_time_s": "s",
    "peak_lean_deg": "deg",
    "peak_wheel_speed_rad_s": "rad/s",
    "peak_wheel_fraction": "",
    "final_lean_deg": "deg",
    "rms_lean_deg": "deg",
    "max_push_ns": "N·s",
}
SENSORS = ("ideal", "noisy", "true")
MAX_CELLS = 10_000
PUSH_CEILING_NS = 0.5  # bisection's upper bound; a bike that takes it reports it


class SweepError(ValueError):
    """A sweep that cannot run (bad axis, metric or setting): one line, nothing ran."""


# -- one batch of bikes ---------------------------------------------------------------------


@dataclass
class BatchMetrics:
    """Per-bike results of one batch run (arrays of shape (N,))."""

    values: dict[str, np.ndarray] = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.values[name]


def _group_key(p: LabParams) -> tuple:
    # Bikes that must step in the same loop: same rates, kind and estimator, and (for
    # the noisy sensors) the same sensor schedule and boot, so the same noise stream.
    s, e = p.sensors, p.estimator
    return (p.physics.rate_hz, p.physics.push_spread_steps, p.controller.rate_hz,
            p.controller.kind, e.kind, s.accel.odr_hz, s.gyro.odr_hz, s.mag.odr_hz,
            e.accel_calibration, _still_samples(p))


def _still_samples(p: LabParams) -> int:
    # Gyro readings the boot averages for the gyro's bias, as simbike.boot_calibration.
    return round(p.estimator.gyro_calibration_s * p.controller.rate_hz)


@dataclass
class Boot:
    """What the noisy sensors start from: the noise stream after the boot's draws, the
    triples of the readings latched at t = 0, and each bike's calibration (arrays of
    shape (N,): the accelerometer's sensitivity and bias per axis in counts, the gyro x
    bias in counts)."""

    stream: NormalStream
    first: np.ndarray  # (3, 3): the accelerometer's, the gyro's and the magnetometer's triple
    accel_sensitivity: tuple[np.ndarray, np.ndarray, np.ndarray]
    accel_bias: tuple[np.ndarray, np.ndarray, np.ndarray]
    gyro_bias_x: np.ndarray
    # The gyro's register after the boot: the last reading held still (None: no reading).
    gyro_after_boot: np.ndarray | None = None


def boot(ps: Sequence[LabParams], imu: BatchImu, seed: int) -> Boot:
    """The boot of ``SimBike(p, seed)`` for every bike of a group, on the same draws:
    the plant latches every sensor at t = 0 (three triples), the factory calibration
    takes its seed from the generator, the gyro is read while held still and averaged
    (app/core/simbike.py, ``boot_calibration``). All bikes share the seed, so each draws
    the noise ``bikelab simulate --seed`` draws."""
    from app.core.experiments import run_calibration

    p0 = ps[0]
    rng = np.random.default_rng(seed)
    stream = NormalStream(rng)
    first = stream.take(3)
    n = len(ps)
    if p0.estimator.accel_calibration == "factory":
        cal_seed = int(rng.integers(2**31))
        measured: dict = {}
        for p in ps:
            if p.sensors not in measured:
                c = run_calibration(p, samples_per_position=200, seed=cal_seed).calibration()
                measured[p.sensors] = (c.accel_sensitivity, c.accel_bias)
        rows = [measured[p.sensors] for p in ps]
        sens = tuple(np.array([r[0][k] for r in rows]) for k in range(3))
        bias = tuple(np.array([r[1][k] for r in rows]) for k in range(3))
    else:
        nominal = Calibration()
        sens = tuple(np.full(n, nominal.accel_sensitivity[k]) for k in range(3))
        bias = tuple(np.full(n, nominal.accel_bias[k]) for k in range(3))
    still = _still_samples(p0)
    last_still = None
    if still > 0:
        readings = imu.still_gyro_x(stream.take(still))
        gyro = readings.sum(axis=0) / still
        last_still = readings[-1]
    else:
        gyro = np.zeros(n)
    return Boot(stream, first, sens, bias, gyro, last_still)  # type: ignore[arg-type]


def _brain_config(ps: Sequence[LabParams], estimator: str) -> BatchBrainConfig:
    # The firmware's settings as simbike builds them, the calibration aside (the batch
    # brain reads calibrated values).
    return BatchBrainConfig.from_configs([brain_config(p, Calibration()) for p in ps], estimator)


def _estimator_for(p: LabParams, sensors: str) -> str:
    if sensors == "true":
        return "true"
    kind = p.estimator.kind
    if kind not in ESTIMATORS:
        raise SweepError(f"the batch simulator has no {kind!r} estimator; use "
                         f"estimator.kind=complementary, gravity or gyro, or the true lean (--sensors true)")
    return kind


def run_batch(
    params: Sequence[LabParams],
    duration_s: float,
    lean0_deg: float | np.ndarray = 3.0,
    pushes: Sequence[tuple[float, float | np.ndarray]] = (),
    sensors: str = "ideal",
    seed: int = 0,
    progress: Callable[[float], None] | None = None,
) -> BatchMetrics:
    """Run every bike for ``duration_s``; pushes are (time_s, impulse_ns), an impulse
    may be an array (one per bike). Bikes with different rates or kinds step in groups."""
    if sensors not in SENSORS:
        raise SweepError(f"sensors must be one of {', '.join(SENSORS)}, got {sensors!r}")
    n = len(params)
    if n == 0:
        raise SweepError("no bikes to run")
    lean0 = np.broadcast_to(np.asarray(lean0_deg, dtype=float), (n,))
    groups: dict[tuple, list[int]] = {}
    for i, p in enumerate(params):
        groups.setdefault(_group_key(p), []).append(i)
    out = {name: np.full(n, np.nan) for name in METRICS if name != "max_push_ns"}
    done = 0
    for idx in groups.values():
        sub = [params[i] for i in idx]
        sub_pushes = [(t, np.broadcast_to(np.asarray(j, dtype=float), (n,))[idx]) for t, j in pushes]

        res = _run_group(sub, duration_s, lean0[idx], sub_pushes, sensors, seed,
                         _share(progress, done / n, len(idx) / n))
        for name, v in res.items():
            out[name][idx] = v
        done += len(idx)
    return BatchMetrics(out)


def _share(progress: Callable[[float], None] | None, lo: float, width: float
           ) -> Callable[[float], None]:
    """A progress callback for one part of a job: [0, 1] of the part maps to lo..lo+width."""
    if progress is None:
        return lambda frac: None
    return lambda frac: progress(lo + width * frac)


def _run_group(ps: Sequence[LabParams], duration_s: float, lean0: np.ndarray,
               pushes: Sequence[tuple[float, np.ndarray]], sensors: str, seed: int,
               progress: Callable[[float], None]) -> dict[str, np.ndarray]:
    p0 = ps[0]
    n = len(ps)
    body = BatchBody.from_sections([p.bike for p in ps], [p.motor for p in ps])
    world = BatchWorld(body, p0.physics, lean0)
    brain = BatchBrain(_brain_config(ps, _estimator_for(p0, sensors)), n)
    noisy = sensors == "noisy"
    cpr = np.array([p.sensors.encoder.counts_per_rev for p in ps], dtype=float)
    dt = 1.0 / p0.controller.rate_hz
    steps = p0.steps_per_control
    periods = round(duration_s / dt)
    pending = sorted(pushes, key=lambda tj: tj[0])
    if noisy:
        # The scalar plant's sensors: latched at t = 0, then on their schedule within
        # the physics steps; the brain reads the registers at each period's start.
        imu = BatchImu([p.sensors for p in ps])
        start = boot(ps, imu, seed)
        imu.sample_accel(world, start.first[0])
        imu.sample_gyro(world.lean_rate_rad_s, start.first[1])
        if start.gyro_after_boot is not None:
            imu.gyro_x = start.gyro_after_boot
        s = p0.sensors
        schedule = latch_times(p0.physics.rate_hz, (s.accel.odr_hz, s.gyro.odr_hz, s.mag.odr_hz),
                               steps, periods)
        gyro_rad_per_count = math.radians(ASSUMED_GYRO_DPS_PER_LSB)

    peak_lean = np.zeros(n)
    peak_wheel = np.zeros(n)
    sum_sq = np.zeros(n)
    fall_time = np.full(n, np.nan)
    last_disturbance = 0.0
    outside_since = np.zeros(n)  # last period end outside the band (or a push time)
    settled = np.zeros(n, dtype=bool)
    t = 0.0
    every = max(periods // 50, 1)
    for k in range(periods):
        while pending and pending[0][0] <= t + 1e-9:
            t_push, impulse = pending.pop(0)
            world.push(impulse)
            last_disturbance = t_push
            outside_since[:] = t_push
            settled[:] = False
        if noisy:
            ax, ay, az = imu.accel
            sens, bias = start.accel_sensitivity, start.accel_bias
            fx, fy, fz = ((ax - bias[0]) / sens[0], (ay - bias[1]) / sens[1],
                          (az - bias[2]) / sens[2])
            gyro = (imu.gyro_x - start.gyro_bias_x) * gyro_rad_per_count
        else:
            fx, fy, fz = world.specific_force_g()
            gyro = world.lean_rate_rad_s
        count = np.floor(world.wheel_angle_rad / (2.0 * math.pi) * cpr)
        in1, in2, pwm = brain.update(world.lean_rad, fy, fz, gyro, count, dt, acc_x=fx)
        if noisy:
            done_steps = 0
            for j, which in schedule[k]:
                world.advance(j - done_steps, in1, in2, pwm)
                done_steps = j
                for i in which:  # accelerometer, gyro, magnetometer: one triple each
                    z = start.stream.next3()
                    if i == 0:
                        imu.sample_accel(world, z)
                    elif i == 1:
                        imu.sample_gyro(world.lean_rate_rad_s, z)
            if done_steps < steps:
                world.advance(steps - done_steps, in1, in2, pwm)
        else:
            world.advance(steps, in1, in2, pwm)
        t = (k + 1) * dt
        lean_deg = np.degrees(world.lean_rad)
        a = np.abs(lean_deg)
        np.maximum(peak_lean, a, out=peak_lean)
        np.maximum(peak_wheel, np.abs(world.wheel_speed_rad_s), out=peak_wheel)
        sum_sq += lean_deg * lean_deg
        newly = world.fallen & np.isnan(fall_time)
        if newly.any():
            fall_time[newly] = t
        outside = (a > SETTLE_BAND_DEG) | world.pushing
        outside_since[outside] = t
        settled = ~outside
        if k % every == 0:
            progress(k / periods)
    progress(1.0)
    fell = world.fallen
    no_load = body.no_load_speed_rad_s
    settle = np.where(fell | ~settled, np.nan, np.maximum(outside_since - last_disturbance, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where(no_load > 0, peak_wheel / no_load, np.nan)
    return {
        "survived": np.where(fell, 0.0, 1.0),
        "fall_time_s": fall_time,
        "settle_time_s": settle,
        "peak_lean_deg": peak_lean,
        "peak_wheel_speed_rad_s": peak_wheel,
        "peak_wheel_fraction": frac,
        "final_lean_deg": np.degrees(world.lean_rad),
        "rms_lean_deg": np.sqrt(sum_sq / max(periods, 1)),
    }


def max_push(params: Sequence[LabParams], push_time_s: float, duration_s: float,
             lean0_deg: float | np.ndarray = 0.0, sensors: str = "ideal", seed: int = 0,
             iterations: int = 10, ceiling_ns: float = PUSH_CEILING_NS,
             progress: Callable[[float], None] | None = None) -> np.ndarray:
    """Largest push (N·s, to the left, at the axle) each bike survives, by bisection run
    for all bikes at once: ``iterations`` batch runs narrow [0, ceiling] to ceiling/2^k.
    NaN for a bike that falls with no push; the ceiling for one that takes it."""
    n = len(params)
    steps = iterations + 2

    def stage(i: int) -> Callable[[float], None] | None:
        return (lambda f: progress((i + f) / steps)) if progress else None

    base = run_batch(params, duration_s, lean0_deg, [], sensors, seed, stage(0))["survived"] > 0
    top = run_batch(params, duration_s, lean0_deg, [(push_time_s, ceiling_ns)], sensors, seed,
                    stage(1))["survived"] > 0
    lo = np.zeros(n)
    hi = np.full(n, ceiling_ns)
    for i in range(iterations):
        mid = 0.5 * (lo + hi)
        ok = run_batch(params, duration_s, lean0_deg, [(push_time_s, mid)], sensors, seed,
                       stage(i + 2))["survived"] > 0
        lo = np.where(ok, mid, lo)
        hi = np.where(ok, hi, mid)
    return np.where(~base, np.nan, np.where(top, ceiling_ns, lo))


# -- gain maps ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Axis:
    """One swept field: ``name=lo:hi:n`` (n values from lo to hi, both included)."""

    name: str
    lo: float
    hi: float
    n: int
    unit: str = ""

    @property
    def values(self) -> np.ndarray:
        return np.linspace(self.lo, self.hi, self.n)

    @classmethod
    def parse(cls, text: str) -> Axis:
        """'controller.kp_nm_rad=0:6:60' -> Axis, checked against the schema's bounds."""
        if "=" not in text:
            raise SweepError(f"{text!r}: expected NAME=LO:HI:N, e.g. controller.kp_nm_rad=0:6:60")
        name, spec = (s.strip() for s in text.split("=", 1))
        info = {f.name: f for f in fields()}.get(name)
        if info is None:
            raise SweepError(f"unknown parameter {name!r} (see `bikelab params` for the names)")
        if info.kind not in ("float", "int"):
            raise SweepError(f"{name} is not a number and cannot be swept")
        parts = spec.split(":")
        if len(parts) != 3:
            raise SweepError(f"{name}: range {spec!r} is not LO:HI:N, e.g. 0:6:60")
        try:
            lo, hi = float(parts[0]), float(parts[1])
            count = int(parts[2])
        except ValueError:
            raise SweepError(f"{name}: range {spec!r} is not LO:HI:N with numbers") from None
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise SweepError(f"{name}: range bounds must be finite")
        if count < 2 or count > 1000:
            raise SweepError(f"{name}: N must be from 2 to 1000, got {count}")
        if hi <= lo:
            raise SweepError(f"{name}: HI must be above LO, got {lo:g}:{hi:g}")
        if (info.lo is not None and lo < info.lo) or (info.hi is not None and hi > info.hi):
            raise SweepError(f"{name}: range {lo:g}..{hi:g} is outside the allowed "
                             f"{info.lo:g} to {info.hi:g} {info.unit}".rstrip())
        return cls(name, lo, hi, count, info.unit)


@dataclass
class SweepResult:
    """A 1-D or 2-D map of metrics over one or two swept fields."""

    base: LabParams
    x: Axis
    y: Axis | None
    metrics: dict[str, np.ndarray]  # each (ny, nx), or (nx,) for 1-D
    lean0_deg: float
    duration_s: float
    pushes: tuple[tuple[float, float], ...]
    sensors: str
    push_time_s: float = 1.0  # where max_push_ns pushes

    def cell_params(self, ix: int, iy: int | None = None) -> LabParams:
        return cell_params(self.base, self.x, self.y, ix, iy)


def cell_params(base: LabParams, x: Axis, y: Axis | None, ix: int, iy: int | None) -> LabParams:
    """The parameter set of one cell, validated as the API would."""
    flat = {x.name: _typed(x, x.values[ix])}
    if y is not None and iy is not None:
        flat[y.name] = _typed(y, y.values[iy])
    return apply_patch(base, unflatten(flat))


@functools.lru_cache(maxsize=256)
def _field_kind(name: str) -> str:
    return {f.name: f for f in fields()}[name].kind


def _typed(axis: Axis, v: float) -> float | int:
    return round(v) if _field_kind(axis.name) == "int" else float(v)


# Fields in rules that cross sections (LabParams's validator): a grid over two of them
# is validated cell by cell.
CROSS_RULE_FIELDS = frozenset({"physics.rate_hz", "controller.rate_hz", "safety.rearm_deg",
                               "safety.tilt_cutoff_deg"})


# Sections whose fields enter the wheel-and-motor rule (sim.params.motor_steps_rule).
MOTOR_RULE_SECTIONS = frozenset({"bike", "motor", "physics", "controller"})


def _with_value(model, path: list[str], value):
    """A copy of a frozen model tree with one leaf replaced (no validation)."""
    head, *rest = path
    new = value if not rest else _with_value(getattr(model, head), rest, value)
    return model.model_copy(update={head: new})


def grid_params(base: LabParams, x: Axis, y: Axis | None) -> list[LabParams]:
    """One parameter set per cell, row-major over (y, x).

    Every value of each axis is validated once on its own (``apply_patch``: bounds, types
    and the cross-section rules); the cells are then copies of the parameter set with the
    two values in place. When both axes are in a cross-section rule, every cell is
    validated."""
    if y is not None and y.name == x.name:
        raise SweepError(f"--x and --y both sweep {x.name}")
    cells = x.n * (y.n if y else 1)
    if cells > MAX_CELLS:
        raise SweepError(f"{cells} cells is more than the {MAX_CELLS} a sweep may run")
    try:
        if y is not None and x.name in CROSS_RULE_FIELDS and y.name in CROSS_RULE_FIELDS:
            return [cell_params(base, x, y, ix, iy) for iy in range(y.n) for ix in range(x.n)]
        xs = [cell_params(base, x, None, ix, None) for ix in range(x.n)]
        if y is None:
            return xs
        for iy in range(y.n):
            cell_params(base, y, None, iy, None)
    except ParamError as exc:
        raise SweepError(f"a cell's parameters were refused: {exc}") from None
    path = y.name.split(".")
    ps = [_with_value(px, path, _typed(y, y.values[iy])) for iy in range(y.n) for px in xs]
    if x.name.split(".")[0] in MOTOR_RULE_SECTIONS and y.name.split(".")[0] in MOTOR_RULE_SECTIONS:
        for i, p in enumerate(ps):  # the wheel-and-motor rule, checked cell by cell (cheap)
            why = motor_steps_rule(p.bike, p.motor, p.physics.rate_hz, p.controller.rate_hz)
            if why is not None:
                raise SweepError(f"a cell's parameters were refused ({x.name}="
                                 f"{x.values[i % x.n]:g}, {y.name}={y.values[i // x.n]:g}): {why}")
    return ps


def sweep(base: LabParams, x: Axis, y: Axis | None = None, *, duration_s: float = 5.0,
          lean0_deg: float = 3.0, pushes: Sequence[tuple[float, float]] = (),
          metrics: Sequence[str] = ("survived",), sensors: str = "ideal", seed: int = 0,
          push_time_s: float = 1.0,
          progress: Callable[[float], None] | None = None) -> SweepResult:
    """Every metric over the grid; ``max_push_ns`` runs the bisection (at ``push_time_s``,
    or the first push's time) on top of the plain run."""
    for m in metrics:
        if m not in METRICS:
            raise SweepError(f"unknown metric {m!r} (one of {', '.join(METRICS)})")
    ps = grid_params(base, x, y)
    want_push = "max_push_ns" in metrics
    share = 0.15 if want_push else 1.0

    def part(lo: float, width: float) -> Callable[[float], None] | None:
        return (lambda f: progress(lo + width * f)) if progress else None

    res = run_batch(ps, duration_s, lean0_deg, pushes, sensors, seed, part(0.0, share))
    values = dict(res.values)
    if want_push:
        t_push = pushes[0][0] if pushes else push_time_s
        values["max_push_ns"] = max_push(ps, t_push, duration_s, lean0_deg, sensors, seed,
                                         progress=part(share, 1.0 - share))
    shape = (y.n, x.n) if y else (x.n,)
    return SweepResult(base, x, y, {k: v.reshape(shape) for k, v in values.items()},
                       lean0_deg, duration_s, tuple(pushes), sensors,
                       pushes[0][0] if pushes else push_time_s)


def write_csv(result: SweepResult, path: str) -> None:
    """One row per cell: the swept values, then every metric (empty where NaN)."""
    import csv

    names = list(result.metrics)
    with open(path, "w", newline="") as handle:
        w = csv.writer(handle)
        w.writerow([result.x.name] + ([result.y.name] if result.y else []) + names)
        xs = result.x.values
        for iy in range(result.y.n if result.y else 1):
            for ix in range(result.x.n):
                key = (iy, ix) if result.y else (ix,)
                row: list = [f"{xs[ix]:.6g}"]
                if result.y:
                    row.append(f"{result.y.values[iy]:.6g}")
                for m in names:
                    v = float(result.metrics[m][key])
                    row.append("" if math.isnan(v) else f"{v:.6g}")
                w.writerow(row)


# -- pictures -------------------------------------------------------------------------------


def metric_label(name: str) -> str:
    unit = METRICS.get(name, "")
    return f"{name} ({unit})" if unit else name


def axis_label(axis: Axis) -> str:
    return f"{axis.name} ({axis.unit})" if axis.unit else axis.name


def render_png(result: SweepResult, metric: str, path_or_file, marker: tuple[float, float] | None = None,
               size_in: tuple[float, float] = (7.0, 5.2), dpi: int = 100) -> None:
    """A labelled heat map of ``metric`` (or a curve for a 1-D sweep): axes with units, a
    colour bar, the parameter set's own values marked (or ``marker``), and the m·g·l line
    (and the controller's own lowest Kp, when it differs) where an axis is the lean gain."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=size_in, dpi=dpi, layout="constrained")
    _draw_map(fig, result, metric, marker)
    fig.savefig(path_or_file, format="png")


def flat_value(p: LabParams, name: str) -> float:
    node = p
    for part in name.split("."):
        node = getattr(node, part)
    return float(node)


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


def _figure_rgb(fig) -> np.ndarray:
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


def _draw_map(fig, result: SweepResult, metric: str, marker, title_size: int = 9,
              show_current: bool = True) -> None:
    if metric not in result.metrics:
        raise SweepError(f"metric {metric!r} was not computed")
    z = result.metrics[metric]
    ax = fig.add_subplot()
    x, y = result.x, result.y
    base = (flat_value(result.base, x.name), flat_value(result.base, y.name) if y else None)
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
