"""Push-recovery benchmark: the largest shove the controller survives, against physics.

A bike standing upright at rest is pushed at the wheel-axle height (``SimPlant.push``'s
default) with an impulse J (N·s). The push gives the frame a lean rate θ̇₀ = J·h/J_p.
No controller can save the bike once |θ̇ + λ·θ| ≥ τ_max/(J_p·λ) (docs/physics.md#recovery), so the
largest impulse physics allows is J_lim = J_p·ω_lim/h with ω_lim = τ_max/(J_p·λ).

For each seed, bisection over J finds the largest impulse survived (the bike has not fallen
and is back within a few degrees at the end), in both directions. The figure reported is
that impulse as a fraction of J_lim. Target: at least 85%.

Run:  PYTHONPATH=. .venv/bin/python benchmarks/push_recovery.py [--seeds 3] [--set NAME=VALUE ...]
"""

from __future__ import annotations

import argparse
import math
import statistics

from app.core.params import LabParams, with_assignments
from app.core.simbike import SimBike, run

PUSH_AT_S = 1.0
RUN_S = 4.0
UPRIGHT_AT_END_DEG = 5.0


def physical_limit_ns(params: LabParams) -> tuple[float, float]:
    """(J_lim in N·s, ω_lim in rad/s) for a push at the wheel-axle height."""
    d = params.derived()
    omega_lim = d["recovery_limit_rad_s"]
    return d["pivot_inertia_kgm2"] * omega_lim / params.bike.wheel_axle_height_m, omega_lim


def survives(params: LabParams, impulse_ns: float, seed: int) -> bool:
    """True if the bike, pushed with ``impulse_ns`` at PUSH_AT_S, is standing at RUN_S."""
    bike = SimBike.from_params(params, seed=seed)
    summary = run(bike, RUN_S, pushes=[(PUSH_AT_S, impulse_ns)])
    return not summary.fell and abs(summary.final_lean_deg) < UPRIGHT_AT_END_DEG


def largest_push_ns(params: LabParams, seed: int, sign: float, hi_ns: float, iters: int = 12) -> float:
    """Bisection on the impulse magnitude in [0, hi_ns]; survival is assumed monotone."""
    lo, hi = 0.0, hi_ns
    if survives(params, sign * hi, seed):
        return hi
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        if survives(params, sign * mid, seed):
            lo = mid
        else:
            hi = mid
    return lo


def benchmark(params: LabParams, seeds: int = 3) -> dict[str, float]:
    """Largest survivable push per seed and direction, as impulses and fractions of J_lim."""
    j_lim, omega_lim = physical_limit_ns(params)
    jp = params.derived()["pivot_inertia_kgm2"]
    h = params.bike.wheel_axle_height_m
    found = []
    for seed in range(seeds):
        for sign in (1.0, -1.0):
            found.append(largest_push_ns(params, seed, sign, 1.2 * j_lim))
    worst = min(found)
    return {
        "physical_limit_ns": j_lim,
        "recovery_limit_rad_s": omega_lim,
        "worst_push_ns": worst,
        "mean_push_ns": statistics.fmean(found),
        "worst_fraction": worst / j_lim,
        "mean_fraction": statistics.fmean(found) / j_lim,
        "worst_lean_rate_rad_s": worst * h / jp,
        "runs": len(found),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE")
    args = parser.parse_args(argv)
    params = with_assignments(LabParams(), args.set)
    r = benchmark(params, args.seeds)
    d = params.derived()
    print(f"unstable pole λ          {d['unstable_pole_rad_s']:.3f} rad/s")
    print(f"max motor torque         {d['max_motor_torque_nm']:.4f} N·m")
    print(f"recovery limit ω_lim     {r['recovery_limit_rad_s']:.3f} rad/s  (|θ̇ + λθ| < τ_max/(J_p·λ))")
    print(f"physical limit J_lim     {r['physical_limit_ns']:.4f} N·s at h = "
          f"{params.bike.wheel_axle_height_m} m")
    print(f"largest push, worst      {r['worst_push_ns']:.4f} N·s  = {100 * r['worst_fraction']:.1f}% "
          f"(θ̇₀ = {r['worst_lean_rate_rad_s']:.3f} rad/s)")
    print(f"largest push, mean       {r['mean_push_ns']:.4f} N·s  = {100 * r['mean_fraction']:.1f}%  "
          f"over {r['runs']} runs (seeds × directions)")
    ok = r["worst_fraction"] >= 0.85
    print("target ≥ 85%:", "met" if ok else "NOT met")
    return 0 if math.isfinite(r["worst_fraction"]) else 1


if __name__ == "__main__":
    raise SystemExit(main())
