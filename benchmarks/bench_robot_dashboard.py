"""The serial robot through the dashboard: a write from the API to its ACK, and passthrough
cycles answered by the server's brain.

    .venv/bin/python benchmarks/bench_robot_dashboard.py [--writes 200] [--pass-s 5]

A real server (uvicorn + viser + the real-time loop with the main simulated bike) and
fakebot on a pseudo-terminal, in one process. Write: ``POST /api/robot/set`` until the
echoed value comes back in the HTTP answer. Passthrough: the robot streams RAW at 200 Hz;
the server runs control.brain on each frame and sends the pins back. Reported: the
server's turnaround (RAW in → C out), commands per RAW frame, watchdog trips.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from conftest import start_live_server

from app.robot.fakebot import FakeBot


def pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--writes", type=int, default=200)
    ap.add_argument("--pass-s", type=float, default=5.0)
    args = ap.parse_args()
    srv = start_live_server()
    out = {}
    try:
        with FakeBot(transport="pty", boot_s=0.05) as bot, httpx.Client(base_url=srv.url) as h:
            assert h.post("/api/robot/connect", json={"url": bot.url}).status_code == 200
            times = []
            for i in range(args.writes):
                t0 = time.perf_counter()
                r = h.post("/api/robot/set", json={"name": "controller.kd_nm_s_rad",
                                                   "value": 0.2 + (i % 100) * 0.001})
                times.append((time.perf_counter() - t0) * 1000)
                assert r.status_code == 200, r.text
            out["api_set_to_ack"] = {"median_ms": statistics.median(times),
                                     "p99_ms": pct(times, 0.99)}
            assert h.post("/api/robot/mode", json={"mode": "pass"}).status_code == 200
            c0 = bot.cycles
            time.sleep(args.pass_s)
            p = h.get("/api/robot").json()["passthrough"]
            cycles = bot.cycles - c0
            out["passthrough"] = {
                "robot_loops": cycles, "raw_frames": p["raw_frames"], "commands": p["commands"],
                "server_turnaround_median_ms": p["cycle_ms_median"],
                "server_turnaround_p99_ms": p["cycle_ms_p99"],
                "watchdog_trips": bot.robot.counters.wdt, "fallen": bot.robot.plant.fallen,
                "fakebot_overruns": bot.overruns}
            h.post("/api/robot/disconnect")
    finally:
        srv.stop()
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
