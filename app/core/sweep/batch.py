"""One batch of bikes: the batch plant and brain wired from parameter sets, run, reduced.

Wiring only: the body and its sensors are sim/batch.py's ``BatchPlant``, the brain
control/batch.py's ``BatchBrain``, and they meet at the hardware interface as the scalar
bike's do (raw counts and dt in, IN1/IN2/PWM out; app/core/simbike.py). This module
builds both from one ``LabParams`` per bike, boots the brains' calibration as
``simbike.boot_calibration`` does, steps them together as the scalar ``run`` does (brain
at the control rate, pins held over the physics steps) and reduces the runs to the
metrics of app/core/metrics.py.

The sensors the brain reads (``sensors=``)
    ``"ideal"``: the plant's ideal sensors (the true motion, the IMU's mounting offset
    included, as counts at the chips' nominal scales, unrounded, read at each period's
    start) through the nominal calibration; ``"noisy"``: what ``SimBike.from_params(p, seed)`` reads,
    count for count (the plant's GY-80 on its schedule, the boot's calibration and noise
    draws), every bike on the same seed; ``"true"``: the ideal sensors, but the lean the
    brain uses is the body's true lean (the batch brain's documented oracle).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from app.core.metrics import SWEEP_UNITS
from app.core.params import LabParams
from app.core.simbike import SETTLE_BAND_DEG, brain_config
from control.batch import ESTIMATORS, BatchBrain, BatchBrainConfig
from control.calibration import Calibration
from sim.batch import BatchPlant
from sim.params import SensorParams

METRICS = SWEEP_UNITS  # name -> unit of every metric a sweep reports
SENSORS = ("ideal", "noisy", "true")
PUSH_CEILING_NS = 0.5  # bisection's upper bound; a bike that takes it reports it


class SweepError(ValueError):
    """A sweep that cannot run (bad axis, metric or setting): one line, nothing ran."""


@dataclass
class BatchMetrics:
    """Per-bike results of one batch run (arrays of shape (N,))."""

    values: dict[str, np.ndarray] = field(default_factory=dict)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.values[name]


def _group_key(p: LabParams) -> tuple[object, ...]:
    # Bikes that must step in the same loop: same rates, kind and estimator, and (for
    # the noisy sensors) the same sensor schedule and boot, so the same noise stream.
    s, e = p.sensors, p.estimator
    return (p.physics.rate_hz, p.physics.push_steps, p.controller.rate_hz,
            p.controller.kind, e.kind, s.accel.odr_hz, s.gyro.odr_hz, s.mag.odr_hz,
            e.accel_calibration, _still_samples(p))


def _still_samples(p: LabParams) -> int:
    # Gyro readings the boot averages for the gyro's bias, as simbike.boot_calibration.
    return round(p.estimator.gyro_calibration_s * p.controller.rate_hz)


def batch_plant(ps: Sequence[LabParams], lean0_deg: float | np.ndarray, sensors: str = "noisy",
                seed: int = 0) -> BatchPlant:
    """The plant of one group of bikes (one physics rate and sensor schedule), as
    ``SimBike.from_params(p, seed, lean0_deg)`` builds its own: noisy sensors on the seed's
    generator, or ideal ones."""
    ideal = sensors != "noisy"
    return BatchPlant([p.bike for p in ps], [p.motor for p in ps], [p.sensors for p in ps],
                      ps[0].physics, None if ideal else np.random.default_rng(seed), lean0_deg,
                      ideal=ideal)


def boot_calibrations(plant: BatchPlant, ps: Sequence[LabParams]) -> list[Calibration]:
    """What each bike's firmware has at boot, drawn as ``simbike.boot_calibration`` draws
    it from a plant on the same seed: the factory six-position calibration
    (app/core/experiments.py, seeded from the plant's generator) or the nominal one, and
    the gyro's bias averaged over the plant's held-still readings. The bikes of a group
    share the boot's settings (``_group_key``). Ideal sensors have no errors to measure:
    the nominal calibration."""
    n = len(ps)
    if plant.ideal:
        return [Calibration()] * n
    from app.core.experiments import run_calibration

    p0 = ps[0]
    if p0.estimator.accel_calibration == "factory":
        assert plant.rng is not None  # a plant with noisy sensors has its generator
        cal_seed = int(plant.rng.integers(2**31))
        measured: dict[SensorParams, Calibration] = {}
        for p in ps:
            if p.sensors not in measured:
                measured[p.sensors] = run_calibration(p, samples_per_position=200,
                                                      seed=cal_seed).calibration()
        accel = [measured[p.sensors] for p in ps]
        source = "factory"
    else:
        accel = [Calibration()] * n
        source = "nominal"
    still = _still_samples(p0)
    gyro = plant.still_gyro_samples(still).sum(axis=0) / still if still > 0 else np.zeros(n)
    return [Calibration(a.accel_sensitivity, a.accel_bias, (float(g), 0.0, 0.0), source=source)
            for a, g in zip(accel, gyro, strict=True)]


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
    groups: dict[tuple[object, ...], list[int]] = {}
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
    estimator = _estimator_for(p0, sensors)
    plant = batch_plant(ps, lean0, sensors, seed)
    cals = boot_calibrations(plant, ps)
    brain = BatchBrain(BatchBrainConfig.from_configs(
        [brain_config(p, c) for p, c in zip(ps, cals, strict=True)], estimator), n)
    oracle = estimator == "true"
    dt = 1.0 / p0.controller.rate_hz
    steps = p0.steps_per_control
    periods = round(duration_s / dt)
    pending = sorted(pushes, key=lambda tj: tj[0])

    peak_lean = np.zeros(n)
    peak_wheel = np.zeros(n)
    sum_sq = np.zeros(n)
    fall_time = np.full(n, np.nan)
    last_disturbance = 0.0
    outside_since = np.zeros(n)  # last period end outside the band (or a push time)
    outside = np.ones(n, dtype=bool)  # this period ended outside the band (or pushed)
    t = 0.0
    every = max(periods // 50, 1)
    for k in range(periods):
        while pending and pending[0][0] <= t + 1e-9:
            t_push, impulse = pending.pop(0)
            plant.push(impulse)
            last_disturbance = t_push
            outside_since[:] = t_push
        s = plant.read()
        in1, in2, pwm = brain.update(s.accel, s.gyro_x, s.encoder_count, dt,
                                     lean_true=plant.lean_rad if oracle else None)
        plant.command(in1, in2, pwm)
        plant.advance(steps)
        t = (k + 1) * dt
        lean_deg = np.degrees(plant.lean_rad)
        a = np.abs(lean_deg)
        np.maximum(peak_lean, a, out=peak_lean)
        np.maximum(peak_wheel, np.abs(plant.wheel_speed_rad_s), out=peak_wheel)
        sum_sq += lean_deg * lean_deg
        fallen = plant.fallen
        newly = fallen & np.isnan(fall_time)
        if newly.any():
            fall_time[newly] = t
        outside = (a > SETTLE_BAND_DEG) | plant.pushing
        np.copyto(outside_since, t, where=outside)
        if k % every == 0:
            progress(k / periods)
    progress(1.0)
    fell = plant.fallen
    no_load = plant.no_load_speed_rad_s
    settle = np.where(fell | outside, np.nan, np.maximum(outside_since - last_disturbance, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = np.where(no_load > 0, peak_wheel / no_load, np.nan)
    return {
        "survived": np.where(fell, 0.0, 1.0),
        "fall_time_s": fall_time,
        "settle_time_s": settle,
        "max_abs_lean_deg": peak_lean,
        "peak_abs_wheel_speed_rad_s": peak_wheel,
        "peak_wheel_fraction": frac,
        "rms_lean_deg": np.sqrt(sum_sq / max(periods, 1)),
        "final_lean_deg": np.degrees(plant.lean_rad),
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
