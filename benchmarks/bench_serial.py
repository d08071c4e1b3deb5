"""Serial protocol figures through fakebot: write round trip, and passthrough at 200 Hz.

    .venv/bin/python benchmarks/bench_serial.py [--writes 300] [--pass-s 5]

Round trip: SET -> ACK through the host client, on a pseudo-terminal and on TCP.
Passthrough: the robot streams RAW frames every loop; the host runs control.brain on each
and sends the pins back (C). Reported: the period between RAW frames as the host sees them
(cycle time and jitter), the host's turnaround, and watchdog trips (there should be none).
"""

from __future__ import annotations

import argparse
import itertools
import statistics
import threading
import time

from app.core.params import LabParams
from app.core.simbike import brain_config
from app.robot.client import RobotClient
from app.robot.fakebot import FakeBot
from control.brain import Brain
from control.calibration import Calibration


def pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))]


def round_trip(transport: str, n: int) -> dict[str, float]:
    with FakeBot(transport=transport, boot_s=0.05) as bot, RobotClient(bot.url) as c:
        times = []
        for i in range(n):
            t0 = time.perf_counter()
            r = c.set("controller.kd_nm_s_rad", 0.2 + (i % 100) * 0.001)
            times.append((time.perf_counter() - t0) * 1000)
            assert r.ok
        return {"median_ms": statistics.median(times), "p99_ms": pct(times, 0.99),
                "max_ms": max(times)}


def passthrough(seconds: float) -> dict[str, float]:
    lab = LabParams()
    with FakeBot(transport="tcp", boot_s=0.05) as bot, RobotClient(bot.url) as c:
        brain = Brain(brain_config(lab, Calibration()))
        arrivals: list[float] = []
        turnaround: list[float] = []
        lock = threading.Lock()

        def on_raw(frame) -> None:
            t = time.perf_counter()
            cmd = brain.update(frame, 1.0 / 200)
            c.command(cmd.in1, cmd.in2, cmd.pwm)
            with lock:
                arrivals.append(t)
                turnaround.append((time.perf_counter() - t) * 1000)

        c.on_raw = on_raw
        c.mode("pass")
        time.sleep(seconds)
        c.on_raw = None
        c.stop()
        wdt = c.counters()["wdt"]
        periods = [(b - a) * 1000 for a, b in itertools.pairwise(arrivals)]
        errors = [abs(p - 5.0) for p in periods]
        return {
            "frames": len(arrivals), "rate_hz": len(arrivals) / seconds,
            "period_median_ms": statistics.median(periods),
            "jitter_p99_ms": pct(errors, 0.99), "jitter_std_ms": statistics.pstdev(periods),
            "turnaround_median_ms": statistics.median(turnaround),
            "turnaround_p99_ms": pct(turnaround, 0.99),
            "watchdog_trips": wdt, "fakebot_overruns": bot.overruns,
        }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--writes", type=int, default=300)
    ap.add_argument("--pass-s", type=float, default=5.0)
    args = ap.parse_args()
    for transport in ("pty", "tcp"):
        r = round_trip(transport, args.writes)
        print(f"round trip SET->ACK ({transport}, {args.writes} writes): median {r['median_ms']:.2f} ms, "
              f"p99 {r['p99_ms']:.2f} ms, max {r['max_ms']:.2f} ms")
    p = passthrough(args.pass_s)
    print(f"passthrough 200 Hz (tcp, {args.pass_s:g} s): {p['frames']} RAW frames, "
          f"{p['rate_hz']:.1f} Hz, period median {p['period_median_ms']:.2f} ms, "
          f"jitter p99 {p['jitter_p99_ms']:.2f} ms (std {p['jitter_std_ms']:.2f} ms), "
          f"host turnaround median {p['turnaround_median_ms']:.3f} ms / p99 "
          f"{p['turnaround_p99_ms']:.3f} ms, watchdog trips {p['watchdog_trips']}, "
          f"fakebot overruns {p['fakebot_overruns']}")


if __name__ == "__main__":
    main()
