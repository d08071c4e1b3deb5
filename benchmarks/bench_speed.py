"""Simulated seconds per wall second for one bike at the default rates.

Physics (1 kHz pymunk + motor + L298), sensors (GY-80 at their output rates, encoder),
estimator and controller (200 Hz), all on one core. Prints the median of several runs.

    .venv/bin/python benchmarks/bench_speed.py [--seconds 20] [--repeats 7]
"""

from __future__ import annotations

import argparse
import statistics
import time

from app.core.params import LabParams, with_assignments
from app.core.simbike import SimBike, run


def measure(params: LabParams, seconds: float) -> float:
    bike = SimBike.from_params(params, seed=1, lean_deg=2.0)
    t0 = time.perf_counter()
    summary = run(bike, seconds)
    wall = time.perf_counter() - t0
    assert not summary.fell, "the bike fell during the speed benchmark"
    return seconds / wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    cases = {
        "default (pid_wheel, complementary)": LabParams(),
        "lqr, dcm": with_assignments(LabParams(), ["controller.kind=lqr", "estimator.kind=dcm"]),
    }
    print(f"simulated {args.seconds:g} s per run, {args.repeats} runs, median and range:")
    for name, params in cases.items():
        rates = [measure(params, args.seconds) for _ in range(args.repeats)]
        print(f"  {name:38s} {statistics.median(rates):6.0f}x real time "
              f"(min {min(rates):.0f}x, max {max(rates):.0f}x)  target >= 200x")


if __name__ == "__main__":
    main()
