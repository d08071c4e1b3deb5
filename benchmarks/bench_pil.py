"""Processor-in-the-loop figures: the firmware's binary on the emulated ATmega32U4 beside the
Python brain, on the same body.

Prints
  - flash and RAM of the Micro's binary (build.sh) and of the PIL binary (build.sh --pil);
  - the emulator's speed: simulated seconds per wall second, in lock-step with the body
    (and booting, with the body held);
  - the cycle budget per 5 ms control period (80,000 cycles): median and worst, with no
    telemetry and with the dashboard's (TEL 50 Hz, HB about 10 Hz), the USART driver's
    share, the stack's high-water mark;
  - balance: 30 s from 2° (max and RMS lean, final lean) for both brains;
  - the largest push recovered (push at 1 s, upright at 4 s, bisection), both brains, both
    directions, against the physical bound of benchmarks/push_recovery.py.

Run:  PYTHONPATH=. .venv/bin/python benchmarks/bench_pil.py [--seed 0] [--iters 6] [--no-push]
"""

from __future__ import annotations

import argparse
import importlib.util
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app.core.params import LabParams  # noqa: E402
from app.core.simbike import SimBike, run  # noqa: E402


def _pil():
    name = "bikelab_pil"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, ROOT / "firmware" / "pil" / "pil.py")
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


def sizes(flag: list[str], out: Path) -> str:
    res = subprocess.run(["bash", str(ROOT / "firmware" / "build.sh"), *flag],
                         env={"PATH": "/usr/bin:/bin", "OUT": str(out)}, capture_output=True, text=True)
    flash = re.search(r"flash: (\d+) of (\d+)", res.stdout)
    ram = re.search(r"ram:\s+(\d+) of (\d+) bytes \(\d+%\), (\d+) left", res.stdout)
    if not flash or not ram:
        return f"build failed: {(res.stderr or res.stdout).strip().splitlines()[-1:]}"
    return (f"flash {flash.group(1)} of {flash.group(2)} B, RAM {ram.group(1)} of 2560 B "
            f"({ram.group(3)} B left for the stack)")


def survives(make, impulse: float) -> bool:
    bike = make()
    try:
        s = run(bike, 4.0, pushes=[(1.0, impulse)])
    finally:
        if hasattr(bike, "close"):
            bike.close()
    return not s.fell and abs(s.final_lean_deg) < 5.0


def largest(make, sign: float, hi: float, iters: int) -> float:
    lo = 0.0
    if survives(make, sign * hi):
        return hi
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        if survives(make, sign * mid):
            lo = mid
        else:
            hi = mid
    return lo


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--iters", type=int, default=6, help="bisection steps per push figure")
    ap.add_argument("--no-push", action="store_true", help="skip the push bisections (slow)")
    args = ap.parse_args(argv)
    pil = _pil()
    params = LabParams()
    tmp = ROOT / "firmware" / "build"
    print(f"Micro binary (build.sh)      {sizes([], tmp / 'bench-avr')}")
    print(f"PIL binary (build.sh --pil)  {sizes(['--pil'], tmp / 'bench-pil')}")

    t0 = time.perf_counter()
    bike = pil.PilBike(params, seed=args.seed, lean_deg=2.0)
    boot_wall = time.perf_counter() - t0
    summary = run(bike, 30.0)
    speed = bike.speed
    budget_quiet = bike.budget.summary()  # TEL 100 Hz, as `bikelab pil` records
    stack = bike.board.stack_used()
    bike.close()
    py = run(SimBike.from_params(params, seed=args.seed, lean_deg=2.0), 30.0)
    print(f"emulator speed, lock-step    {speed:.2f} simulated s per wall s "
          f"(boot and the maker's calibration, body held: {boot_wall:.1f} s wall)")

    for label, tel, hb in (("no telemetry", 0, False), ("TEL 50 Hz + HB 10 Hz", 50, True)):
        b = pil.PilBike(params, seed=args.seed, lean_deg=1.0, telemetry_hz=tel)
        for k in range(2000):  # 10 s
            # every 21 periods (9.5 Hz): the heartbeats fall on every phase of the TEL lines
            if hb and k % 21 == 0:
                b.send("HB")
            b.step()
        s = b.budget.summary()
        b.request("LIST")
        stack = max(stack, b.board.stack_used())
        b.close()
        print(f"cycle budget, {label:<22} median {s['median_cycles']} ({s['median_pct']:.1f}%), "
              f"worst {s['max_cycles']} ({s['max_pct']:.1f}%) of {s['period_cycles']}; "
              f"USART driver up to {s['link_driver_max_cycles']}, worst without it "
              f"{s['without_link_driver_max_cycles']} "
              f"({100 * s['without_link_driver_max_cycles'] / s['period_cycles']:.1f}%)")
    print(f"cycle budget, TEL 100 Hz (bikelab pil)  median {budget_quiet['median_cycles']}, "
          f"worst {budget_quiet['max_cycles']} ({budget_quiet['max_pct']:.1f}%)")
    print(f"stack high-water mark        {stack} B")
    for name, s in (("flashed binary", summary), ("Python brain", py)):
        print(f"balance 30 s from 2°, {name:<15} fell={s.fell} max {s.max_abs_lean_deg:.2f}°, "
              f"RMS {s.rms_lean_deg:.3f}°, final {s.final_lean_deg:+.3f}°, "
              f"settled in {s.settle_time_s}")

    if args.no_push:
        return 0
    d = params.derived()
    j_lim = d["pivot_inertia_kgm2"] * d["recovery_limit_rad_s"] / params.bike.wheel_axle_height_m
    found = {}
    for name, make in (("Python brain", lambda: SimBike.from_params(params, seed=args.seed)),
                       ("flashed binary", lambda: pil.PilBike(params, seed=args.seed, telemetry_hz=0))):
        found[name] = [largest(make, sign, 1.1 * j_lim, args.iters) for sign in (1.0, -1.0)]
        w = min(found[name])
        print(f"largest push, {name:<15} +{found[name][0]:.4f} / -{found[name][1]:.4f} N·s, "
              f"worst {w:.4f} = {100 * w / j_lim:.1f}% of the physical {j_lim:.4f} N·s")
    ratio = min(found["flashed binary"]) / min(found["Python brain"])
    print(f"flashed / Python, worst push  {ratio:.3f} (target within 10%)")
    print(f"mean of both directions       flashed {statistics.fmean(found['flashed binary']):.4f}, "
          f"Python {statistics.fmean(found['Python brain']):.4f} N·s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
