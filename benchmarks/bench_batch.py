"""Batch simulator speed: a 40 × 40 (Kp, Kd) map of 5 s runs beside the scalar simulate.

    .venv/bin/python benchmarks/bench_batch.py [--grid 40] [--duration 5] [--repeat 3]
                                                [--sensors ideal|noisy|true]
                                                [--loop-seconds 30 [--loop-rounds 3]]
                                                [--agree 20]

Target: the 40 × 40 map (8,000 simulated bike-seconds at 1 kHz physics and 200 Hz
control) in at most 5 s on one core, i.e. at least 1,600 bike-seconds per wall second.
The scalar path (``SimBike`` + ``run``, what ``bikelab simulate`` does) is timed in the
same process on a few cells of the same map, and the ratio printed. Medians of
``--repeat`` runs.

With ``--loop-seconds S``: the lab stays real time while maps compute. ``bikelab serve``
runs in its own process (no browser); its loop figures (bench_dashboard.py's ``loop``
lines) are taken over S seconds, then again over S seconds while the lab's map service
(app/runtime/maps.py: a worker process at a lower priority) computes Stability-tab maps
back to back; ``--loop-rounds R`` repeats the pair R times, so that a change of the
machine's other load shows as such.

With ``--agree N``: an N × N (Kp, Kd) grid (0–6 N·m/rad, 0–0.6 N·m·s/rad; 3° start,
0.03 N·s at 1 s, 5 s) through ``bikelab simulate``'s path (seed 0) and through the batch
simulator with the schema's sensors on the same seed (``--sensors noisy --seed 0``: the
same noise draws, so the same runs): the stands/falls agreement (target ≥ 97%) and the
fall times within 2% where both fall (target: all). For scale, the same figures for the
batch on another seed and with ideal sensors, and for simulate against itself on
another seed.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

from app.core.params import LabParams
from app.core.simbike import SimBike, run
from app.core.sweep import Axis, grid_params, run_batch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--grid", type=int, default=40, help="cells per axis of the speed map")
    ap.add_argument("--duration", type=float, default=5.0, help="seconds simulated per cell")
    ap.add_argument("--repeat", type=int, default=3, help="runs of each timing (the median)")
    ap.add_argument("--scalar-cells", type=int, default=8,
                    help="cells of the map run on the scalar path for the ratio")
    ap.add_argument("--loop-seconds", type=float, default=0.0, metavar="S",
                    help="instead: the lab's loop figures over S s without, then with maps computing")
    ap.add_argument("--loop-rounds", type=int, default=1, metavar="R",
                    help="with --loop-seconds: R rounds of the two windows, alternating")
    ap.add_argument("--agree", type=int, default=0, metavar="N",
                    help="instead: verdict and fall-time agreement with simulate on an N × N grid")
    ap.add_argument("--sensors", choices=("ideal", "noisy", "true"), default="ideal",
                    help="what the batch brain reads in the speed run (default ideal)")
    args = ap.parse_args()
    print(f"load average {' '.join(f'{v:.2f}' for v in os.getloadavg())} (1/5/15 min) on "
          f"{os.cpu_count()} cores")
    ap_agree = args.agree
    if args.loop_seconds > 0:
        loop_while_maps(args.loop_seconds, args.loop_rounds)
        return
    if ap_agree:
        agreement(ap_agree)
        return
    try:
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})  # one core
    except (AttributeError, OSError):
        pass
    base = LabParams()
    n = args.grid
    x = Axis.parse(f"controller.kp_nm_rad=0:6:{n}")
    y = Axis.parse(f"controller.kd_nm_s_rad=0:0.6:{n}")
    ps = grid_params(base, x, y)
    push = [(1.0, 0.03)]
    bike_s = len(ps) * args.duration

    batch_times = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        run_batch(ps, args.duration, 3.0, push, sensors=args.sensors)
        batch_times.append(time.perf_counter() - t0)
    tb = statistics.median(batch_times)

    step = max(len(ps) // args.scalar_cells, 1)
    cells = ps[::step][: args.scalar_cells]
    scalar_rates, step_rates = [], []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        stepping = 0.0
        for p in cells:
            bike = SimBike.from_params(p, 0, 3.0)
            t1 = time.perf_counter()
            run(bike, args.duration, push)
            stepping += time.perf_counter() - t1
        scalar_rates.append(len(cells) * args.duration / (time.perf_counter() - t0))
        step_rates.append(len(cells) * args.duration / stepping)
    rs = statistics.median(scalar_rates)
    rstep = statistics.median(step_rates)
    rb = bike_s / tb
    print(f"batch (--sensors {args.sensors}): {n}×{n} map of {args.duration:g} s runs = "
          f"{bike_s:.0f} bike-seconds "
          f"in {tb:.2f} s (median of {args.repeat}; runs {', '.join(f'{t:.2f}' for t in batch_times)})")
    print(f"batch: {rb:.0f} bike-s per wall s (target >= 1600, map <= 5 s: "
          f"{'met' if tb <= 5.0 else 'NOT met'})")
    print(f"scalar simulate: {rs:.0f} bike-s per wall s ({len(cells)} cells of the same map, "
          f"with SimBike's construction and boot calibration as simulate does); "
          f"{rstep:.0f} bike-s per wall s stepping alone")
    print(f"ratio batch/scalar: {rb / rs:.1f}× ({rb / rstep:.1f}× against the stepping alone)")


def agreement(n: int) -> None:
    import numpy as np

    ps = grid_params(LabParams(), Axis.parse(f"controller.kp_nm_rad=0:6:{n}"),
                     Axis.parse(f"controller.kd_nm_s_rad=0:0.6:{n}"))
    push = [(1.0, 0.03)]
    fall = {}
    for seed in (0, 1):
        out = []
        for p in ps:
            r = run(SimBike.from_params(p, seed, 3.0), 5.0, push)
            out.append(r.fall_time_s if r.fell else np.nan)
        fall[seed] = np.array(out)
    t0 = fall[0]
    stands0 = np.isnan(t0)
    print(f"{n} × {n} grid, {len(ps)} cells; bikelab simulate (seed 0) stands on {stands0.sum()}, "
          f"falls on {(~stands0).sum()}")

    def compare(name: str, other: np.ndarray, target: str = "", ref: np.ndarray = t0) -> None:
        stands = np.isnan(ref)
        same = np.mean(np.isnan(other) == stands)
        both = ~np.isnan(other) & ~stands
        rel = np.abs(other[both] - ref[both]) / ref[both]
        print(f"{name}: verdict {same:.2%}{target}; fall times within 2% on "
              f"{np.mean(rel <= 0.02):.1%} of the {both.sum()} cells where both fall "
              f"(in the same control period on {np.sum(rel < 1e-9)}, largest difference "
              f"{rel.max() if both.any() else 0:.2%})")

    for sensors, seed in (("noisy", 0), ("noisy", 1), ("ideal", 0)):
        m = run_batch(ps, 5.0, 3.0, push, sensors=sensors, seed=seed)
        compare(f"batch --sensors {sensors} --seed {seed} against simulate --seed 0",
                m["fall_time_s"], " (target >= 97%)" if seed == 0 and sensors == "noisy" else "")
        if sensors == "noisy" and seed == 1:
            compare("batch --sensors noisy --seed 1 against simulate --seed 1", m["fall_time_s"],
                    ref=fall[1])
    compare("simulate --seed 1 against simulate --seed 0", fall[1])


def loop_while_maps(seconds: float, rounds: int = 1) -> None:
    import sys
    import threading
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from bench_dashboard import Server, bench_loop

    from app.runtime.maps import MapRequest, MapService

    srv = Server()
    maps = MapService()
    request = MapRequest(LabParams(), Axis.parse("controller.kp_nm_rad=0:6:32"),
                         Axis.parse("controller.kd_nm_s_rad=0:0.6:32"), "survived")
    try:
        maps.warm()
        time.sleep(5.0)  # the worker's imports done before the first window
        for r in range(rounds):
            label = f" (round {r + 1} of {rounds})" if rounds > 1 else ""
            print(f"-- no map computing{label}")
            bench_loop(srv, seconds, None)
            done: list[float] = []
            stop = threading.Event()
            idle = threading.Event()

            def again(result=None, done=done, stop=stop, idle=idle) -> None:
                if result is not None:
                    done.append(time.monotonic())
                if stop.is_set():
                    idle.set()
                else:
                    maps.submit("bench", request, again)

            t0 = time.monotonic()
            again()
            print(f"-- Stability-tab maps (32 × 32, 4 s runs) computing back to back{label}")
            bench_loop(srv, seconds, None)
            stop.set()
            wall = time.monotonic() - t0
            print(f"  maps finished meanwhile: {len(done)} in {wall:.0f} s "
                  f"({wall / max(len(done), 1):.1f} s per map)")
            idle.wait(60.0)  # the map in hand finishes before the next quiet window
            print(f"load average {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    finally:
        maps.close()
        srv.stop()
    print(f"load average {' '.join(f'{v:.2f}' for v in os.getloadavg())} at the end")


if __name__ == "__main__":
    main()
