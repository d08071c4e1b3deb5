"""02 · Tuning a PID, and why angle alone is not enough.

Below m·g·l no angle gain can balance. Above it, PID on the lean holds the bike only
until the wheel runs away: with a 1° crooked IMU the wheel spins up to its no-load speed
and the bike falls. Adding wheel-speed feedback (Kw > 0, the counter-intuitive sign: lean
so gravity slows the wheel) lets the bike find true vertical and stay.

Run:  PYTHONPATH=. python examples/02_tune_pid.py
"""

from __future__ import annotations

from app.core.params import LabParams, with_assignments
from app.core.simbike import SimBike, run


def trial(label: str, *assignments: str) -> None:
    p = with_assignments(LabParams(), ["bike.imu_offset_deg=1", *assignments])
    s = run(SimBike.from_params(p, seed=0, lean_deg=1.0), 10.0)
    fate = f"fell at {s.fall_time_s:.2f} s" if s.fell else "stands"
    print(f"{label:<34} {fate:<16} peak wheel speed {s.peak_abs_wheel_speed_rad_s:6.1f} rad/s")


def main() -> None:
    d = LabParams().derived()
    print(f"minimum Kp = m·g·l = {d['min_kp_nm_rad']:.3f} N·m/rad; "
          f"wheel no-load speed {d['wheel_no_load_speed_rad_s']:.0f} rad/s\n")
    trial("PID, Kp below m·g·l", "controller.kind=pid", "controller.kp_nm_rad=0.5")
    trial("PID on angle only", "controller.kind=pid")
    trial("PID + wheel speed, wrong sign", "controller.kw_nm_s_rad=-0.0016")
    trial("PID + wheel speed (the default)")


if __name__ == "__main__":
    main()
