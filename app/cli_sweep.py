"""``bikelab sweep``: a map of any metric over one or two numeric parameters.

    bikelab sweep --x controller.kp_nm_rad=0:6:60 --y controller.kd_nm_s_rad=0:0.6:60 \\
        [--set NAME=VALUE ...] [--push T:IMPULSE_NS] [--lean0-deg D] [--duration S] \\
        [--metric survived|settle_time_s|max_push_ns|...] [--sensors ideal|noisy|true] \\
        [--csv out.csv] [--png out.png]

Every cell is a bike of the batch simulator (sim/batch.py with control/batch.py), run
for ``--duration`` simulated seconds. The CSV has a row per cell with every metric; the
PNG is a heat map of ``--metric`` (a curve for a 1-D sweep). A JSON summary goes to
stdout. A bad range, field, metric or file gets a one-line error and exit status 2.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from collections.abc import Callable, Sequence

import numpy as np

from app.core.params import LabParams
from app.core.sweep import METRICS, SENSORS, Axis, SweepError, flat_value, render_png, sweep, write_csv


class _Cli:
    """What the ``bikelab`` module lends this subcommand: its one-line error and helpers
    (passed in, so ``python -m app.cli`` and the ``bikelab`` script behave alike)."""

    usage_error: type[Exception] = ValueError
    params: Callable[[Sequence[str]], LabParams] | None = None


def add_sweep_parser(sub, usage_error: type[Exception], finite, push, params) -> None:
    """Add the ``sweep`` subcommand to the ``bikelab`` parser."""
    _Cli.usage_error = usage_error
    _Cli.params = params
    _finite, _push = finite, push
    s = sub.add_parser("sweep", help="map a metric over one or two parameters (batch simulator)")
    s.add_argument("--x", required=True, metavar="NAME=LO:HI:N",
                   help="the first swept parameter, e.g. controller.kp_nm_rad=0:6:60")
    s.add_argument("--y", metavar="NAME=LO:HI:N", help="the second (omit for a 1-D sweep)")
    s.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="any other parameter by its dotted name (repeatable)")
    s.add_argument("--push", type=_push, action="append", default=[], metavar="T:IMPULSE_NS",
                   help="a shove at time T of IMPULSE N·s at the axle (repeatable)")
    s.add_argument("--lean0-deg", type=_finite(float, -30.0, 30.0), default=3.0, metavar="D",
                   help="starting lean in degrees (default 3)")
    s.add_argument("--duration", type=_finite(float, 0.05, 60.0), default=5.0, metavar="S",
                   help="simulated seconds per cell (default 5)")
    s.add_argument("--metric", choices=tuple(METRICS), default="survived",
                   help="what the PNG shows (default survived); the CSV has every metric")
    s.add_argument("--sensors", choices=SENSORS, default="ideal",
                   help="what the brain reads: ideal sensors; noisy: the simulated IMU's counts "
                        "(noise, biases, scale errors, the boot's calibration) as bikelab "
                        "simulate reads them; or the true lean")
    s.add_argument("--seed", type=_finite(int, 0, 2**32 - 1), default=0,
                   help="noise seed for --sensors noisy: every cell draws the noise of "
                        "bikelab simulate --seed SEED (default 0)")
    s.add_argument("--csv", metavar="FILE", help="write one row per cell")
    s.add_argument("--png", metavar="FILE", help="write the heat map")
    s.set_defaults(func=cmd_sweep)


def _writable(path: str | None) -> None:
    if path is None:
        return
    try:
        with open(path, "ab"):
            pass
    except OSError as exc:
        raise _Cli.usage_error(f"bikelab sweep: cannot write {path}: {exc.strerror}") from None


def cmd_sweep(args: argparse.Namespace) -> int:
    UsageError, _params = _Cli.usage_error, _Cli.params
    try:
        x = Axis.parse(args.x)
        y = Axis.parse(args.y) if args.y else None
    except SweepError as exc:
        raise UsageError(f"bikelab sweep: {exc}") from None
    base = _params(args.set)
    if args.push and max(t for t, _ in args.push) >= args.duration:
        raise UsageError("bikelab sweep: a push comes after the end of the run (--duration)")
    _writable(args.csv)
    _writable(args.png)
    metrics = [m for m in METRICS if m != "max_push_ns"]
    if args.metric == "max_push_ns":
        metrics.append("max_push_ns")
    t0 = time.perf_counter()
    try:
        result = sweep(base, x, y, duration_s=args.duration, lean0_deg=args.lean0_deg,
                       pushes=args.push, metrics=metrics, sensors=args.sensors, seed=args.seed)
    except SweepError as exc:
        raise UsageError(f"bikelab sweep: {exc}") from None
    wall = time.perf_counter() - t0
    if args.csv:
        try:
            with open(args.csv, "w", newline="") as handle:
                write_csv(result, handle)
        except OSError as exc:
            raise UsageError(f"bikelab sweep: cannot write {args.csv}: {exc.strerror}") from None
    if args.png:
        try:
            with open(args.png, "wb") as handle:
                render_png(result, args.metric, handle)
        except OSError as exc:
            raise UsageError(f"bikelab sweep: cannot write {args.png}: {exc.strerror}") from None
    z = result.metrics[args.metric]
    finite = z[np.isfinite(z)]
    cells = z.size
    summary = {
        "cells": cells,
        "bike_seconds": cells * args.duration,
        "wall_s": round(wall, 3),
        "metric": args.metric,
        "min": float(finite.min()) if finite.size else None,
        "max": float(finite.max()) if finite.size else None,
        "mean": float(finite.mean()) if finite.size else None,
        "stands_fraction": float(result.metrics["survived"].mean()),
        "current": {x.name: flat_value(base, x.name),
                    **({y.name: flat_value(base, y.name)} if y else {})},
        "current_cell": _nearest(result, base),
        "gravity_moment_nm": base.bike.gravity_moment_nm,
    }
    print(json.dumps(summary, indent=2, ensure_ascii=False, allow_nan=False,
                     default=lambda v: None))
    return 0


def _nearest(result, base) -> dict:
    """The metric values at the cell nearest the parameter set's own values."""
    x, y = result.x, result.y
    ix = int(np.argmin(np.abs(x.values - flat_value(base, x.name))))
    key: tuple = (ix,)
    out = {x.name: float(x.values[ix])}
    if y:
        iy = int(np.argmin(np.abs(y.values - flat_value(base, y.name))))
        key = (iy, ix)
        out[y.name] = float(y.values[iy])
    for m, v in result.metrics.items():
        val = float(v[key])
        out[m] = None if math.isnan(val) else val
    return out
