"""Dashboard figures with one real browser on the 3D lab.

    .venv/bin/python benchmarks/bench_dashboard.py [--seconds 60] [--rate-seconds 10]
                                                    [--changes 30] [--only loop,rates,latency]

Starts ``bikelab serve`` in its own process (so its CPU is measured alone), opens /lab/ in
headless Chromium and keeps it open throughout, then measures:

- loop: the real-time loop at 1 kHz physics / 200 Hz control over ``--seconds``: p99 and
  worst period error, overruns, achieved rate (the loop's own stats from /api/health,
  sampled every 5 s over its 10 s window), simulated against wall time; and the server
  process's CPU in % of one core (psutil) over the same interval.
- rates: messages per second received by a WebSocket client of /api/telemetry at 30 and
  60 Hz, and bike pose updates per second received by a headless viser client through
  the /lab relay.
- latency: a Kp change sent by a viser client (the GuiUpdateMessage a browser sends when
  a slider moves) to the moment the session's parameters show it (GET /api/params polled
  back to back; the poll's own round trip is printed as the resolution).

Every line is a figure with its target; the machine's load average is printed at the
start and the end, since the figures depend on it.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import psutil
from websockets.sync.client import connect

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))
from viser_client import Probe  # noqa: E402

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--no-first-run",
]
SAMPLE_S = 5.0  # the loop keeps its last 2000 ticks (10 s): sample twice per window


def pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))]


def load() -> str:
    a, b, c = os.getloadavg()
    return f"load average {a:.2f} {b:.2f} {c:.2f} (1/5/15 min) on {os.cpu_count()} cores"


def verdict(ok: bool) -> str:
    return "meets target" if ok else "MISSES target"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """``bikelab serve`` in a child process."""

    def __init__(self) -> None:
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        exe = Path(sys.executable).with_name("bikelab")
        self.proc = subprocess.Popen([str(exe), "serve", "--port", str(self.port)],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=ROOT)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"bikelab serve exited: {self.proc.stderr.read().decode()}")
            try:
                if httpx.get(f"{self.url}/api/health", timeout=1).status_code == 200:
                    break
            except httpx.HTTPError:
                time.sleep(0.2)
        else:
            self.stop()
            raise RuntimeError("bikelab serve did not answer within 60 s")
        self.ps = psutil.Process(self.proc.pid)

    def cpu_s(self) -> float:
        t = self.ps.cpu_times()
        return t.user + t.system

    def stop(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)


class Browser:
    """Headless Chromium showing /lab/, driven from its own thread."""

    def __init__(self, url: str, nice: int = 0) -> None:
        self.url = url
        self.nice = nice
        self.ready = threading.Event()
        self.done = threading.Event()
        self.error: BaseException | None = None
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        from playwright.sync_api import sync_playwright
        try:
            with sync_playwright() as pw:
                browser = pw.chromium.launch(executable_path=self._executable(), args=CHROMIUM_ARGS)
                page = browser.new_page(viewport={"width": 1280, "height": 800})
                page.set_default_timeout(90_000)
                page.goto(f"{self.url}/lab/")
                page.wait_for_selector("canvas")
                page.get_by_text("Kp (N·m/").first.wait_for()
                self.ready.set()
                self.done.wait()
                browser.close()
        except BaseException as exc:
            self.error = exc
            self.ready.set()

    def _executable(self) -> str:
        """Chromium, or a wrapper starting it under ``nice`` (every thread inherits it)."""
        if not self.nice:
            return CHROMIUM
        wrapper = Path(tempfile.mkdtemp(prefix="bikelab-bench-")) / "chromium"
        wrapper.write_text(f'#!/bin/sh\nexec nice -n {self.nice} {CHROMIUM} "$@"\n')
        wrapper.chmod(0o755)
        return str(wrapper)

    @staticmethod
    def processes() -> list[psutil.Process]:
        """Chromium's processes (children of this benchmark and of playwright's driver)."""
        return [p for p in psutil.Process().children(recursive=True)
                if "chrom" in p.name().lower()]

    def cpu_s(self) -> float:
        total = 0.0
        for p in self.processes():
            try:
                t = p.cpu_times()
                total += t.user + t.system
            except psutil.NoSuchProcess:
                pass
        return total

    def stop(self) -> None:
        self.done.set()
        self.thread.join(30)


def bench_loop(srv: Server, seconds: float, browser: Browser | None) -> None:
    c = httpx.Client(base_url=srv.url, timeout=10)
    p = c.get("/api/params").json()
    print(f"loop: physics {p['physics']['rate_hz']} Hz, control {p['controller']['rate_hz']} Hz, "
          f"one bike, {'one browser on /lab/' if browser else 'no browser'}, {seconds:g} s")
    h0 = c.get("/api/health").json()["loop"]
    t_sim0 = c.get("/api/state").json()["t_s"]
    wall0, cpu0 = time.monotonic(), srv.cpu_s()
    browser_cpu0 = browser.cpu_s() if browser else 0.0
    samples, cpu_windows = [], []
    last_wall, last_cpu = wall0, cpu0
    while (now := time.monotonic()) < wall0 + seconds:
        time.sleep(min(SAMPLE_S, wall0 + seconds - now))
        samples.append(c.get("/api/health").json()["loop"])
        w, u = time.monotonic(), srv.cpu_s()
        cpu_windows.append(100 * (u - last_cpu) / (w - last_wall))
        last_wall, last_cpu = w, u
    wall1, cpu1 = time.monotonic(), srv.cpu_s()
    browser_cpu1 = browser.cpu_s() if browser else 0.0
    t_sim1 = c.get("/api/state").json()["t_s"]
    h1 = c.get("/api/health").json()["loop"]
    p99s = [s["p99_period_error_ms"] for s in samples]
    overruns = int(h1["overruns"] - h0["overruns"])
    ticks = int(h1["ticks"] - h0["ticks"])
    wall = wall1 - wall0
    print(f"  period error p99 (per 10 s window): median {statistics.median(p99s):.3f} ms, "
          f"worst {max(p99s):.3f} ms; worst single tick "
          f"{max(s['max_period_error_ms'] for s in samples):.3f} ms  "
          f"[target p99 < 2 ms: {verdict(max(p99s) < 2.0)}]")
    print(f"  overruns {overruns} in {ticks} ticks  [target 0: {verdict(overruns == 0)}]")
    print(f"  achieved {ticks / wall:.1f} ticks/s (median window "
          f"{statistics.median(s['achieved_hz'] for s in samples):.1f} Hz), busy "
          f"{100 * statistics.median(s['busy_fraction'] for s in samples):.1f}% of each period; "
          f"simulated/wall time {(t_sim1 - t_sim0) / wall:.4f}")
    cpu = 100 * (cpu1 - cpu0) / wall
    print(f"  server CPU {cpu:.1f}% of one core over {wall:.0f} s (5 s windows: median "
          f"{statistics.median(cpu_windows):.1f}%, max {max(cpu_windows):.1f}%)  "
          f"[target <= 15%: {verdict(cpu <= 15.0)}]")
    if browser:
        print(f"  Chromium's own CPU (all its processes, nice {browser.nice}): "
              f"{100 * (browser_cpu1 - browser_cpu0) / wall:.0f}% of one core")


def bench_rates(srv: Server, seconds: float) -> None:
    ws_url = srv.url.replace("http://", "ws://")
    for hz in (30, 60):
        with connect(f"{ws_url}/api/telemetry?hz={hz}") as ws:
            ws.recv()  # the first message: the stream is up
            t0, n, gaps, last = time.monotonic(), 0, [], None
            while time.monotonic() - t0 < seconds:
                json.loads(ws.recv(timeout=5))
                now = time.monotonic()
                if last is not None:
                    gaps.append(now - last)
                last, n = now, n + 1
            rate = n / (time.monotonic() - t0)
        print(f"rates: /api/telemetry?hz={hz}: {rate:.1f} msg/s over {seconds:g} s, gap median "
              f"{1000 * statistics.median(gaps):.1f} ms, p95 {1000 * pct(gaps, 0.95):.1f} ms, "
              f"max {1000 * max(gaps):.1f} ms  [target >= 30 Hz: {verdict(rate >= 29.5)}]")
    probe = Probe(f"{ws_url}/lab")
    try:
        probe.wait_for(lambda _: probe.lean_deg() is not None, timeout=30)
        time.sleep(1.0)  # past the scene and panel being sent
        overruns0 = httpx.get(f"{srv.url}/api/health").json()["loop"]["overruns"]
        t0 = time.monotonic()
        time.sleep(seconds)
        t1 = time.monotonic()
        overruns = int(httpx.get(f"{srv.url}/api/health").json()["loop"]["overruns"] - overruns0)
        times = [t for t, m in probe.timed()
                 if t0 <= t < t1 and m["type"] == "SetOrientationMessage" and m["name"] == "/bike"]
    finally:
        probe.close()
    gaps = [b - a for a, b in itertools.pairwise(times)] or [float("nan")]
    rate = len(times) / (t1 - t0)
    print(f"rates: viser client through /lab: {rate:.1f} /bike pose updates/s over {seconds:g} s, "
          f"gap median {1000 * statistics.median(gaps):.1f} ms, p95 {1000 * pct(gaps, 0.95):.1f} ms, "
          f"max {1000 * max(gaps):.1f} ms  [target >= 30 Hz: {verdict(rate >= 29.5)}]")
    print(f"  loop overruns meanwhile: {overruns} (the server lowers the scene rate, down to 5 Hz, "
          "after a second with overruns)")


def bench_latency(srv: Server, changes: int) -> None:
    c = httpx.Client(base_url=srv.url, timeout=10)
    kp0 = c.get("/api/params").json()["controller"]["kp_nm_rad"]
    probe = Probe(srv.url.replace("http://", "ws://") + "/lab")
    latencies, polls = [], []
    try:
        kp = probe.wait_for(lambda _: _gui(probe, "Kp (N·m/"), timeout=30)
        time.sleep(1.0)
        for i in range(changes):
            value = round(kp0 + 0.5 + 0.01 * i, 2) if i % 2 == 0 else round(kp0 - 0.5 - 0.01 * i, 2)
            t0 = time.perf_counter()
            probe.set_value(kp["uuid"], value)
            while True:
                tp = time.perf_counter()
                seen = c.get("/api/params").json()["controller"]["kp_nm_rad"]
                t1 = time.perf_counter()
                polls.append(t1 - tp)
                if seen == value:
                    break
                if t1 - t0 > 5:
                    raise RuntimeError(f"Kp {value} was not applied within 5 s")
            latencies.append(t1 - t0)
            time.sleep(0.2)
        probe.set_value(kp["uuid"], kp0)
        time.sleep(0.3)
    finally:
        probe.close()
    ms = [1000 * x for x in latencies]
    print(f"latency: slider (GuiUpdateMessage through /lab) to session params, {changes} changes: "
          f"median {statistics.median(ms):.1f} ms, p95 {pct(ms, 0.95):.1f} ms, max {max(ms):.1f} ms "
          f"(poll round trip median {1000 * statistics.median(polls):.1f} ms)  "
          f"[target <= 15 ms: {verdict(pct(ms, 0.95) <= 15.0)}]")


def _gui(probe: Probe, prefix: str):
    try:
        return probe.gui(prefix)
    except KeyError:
        return None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="loop and CPU interval (s)")
    ap.add_argument("--rate-seconds", type=float, default=10.0, help="each rate measurement (s)")
    ap.add_argument("--changes", type=int, default=30, help="slider changes for the latency")
    ap.add_argument("--only", default="loop,rates,latency", help="comma-separated phases")
    ap.add_argument("--no-browser", action="store_true",
                    help="no Chromium (a control run: what the browser itself costs)")
    ap.add_argument("--browser-nice", type=int, default=0, metavar="N",
                    help="run Chromium under nice N (it stands for a browser on "
                    "another machine, and renders WebGL in software on these cores)")
    args = ap.parse_args()
    phases = set(args.only.split(","))
    print(f"start: {load()}")
    srv = Server()
    browser = None
    try:
        if not args.no_browser:
            browser = Browser(srv.url, nice=args.browser_nice)
            t0 = time.monotonic()
            if not browser.ready.wait(120) or browser.error is not None:
                raise RuntimeError(f"the browser did not show /lab/: {browser.error}")
            print(f"browser: headless Chromium on /lab/, canvas and panel up in "
                  f"{time.monotonic() - t0:.1f} s")
        time.sleep(3.0)  # let the page (or the server alone) settle
        if "loop" in phases:
            bench_loop(srv, args.seconds, browser)
        if "rates" in phases:
            bench_rates(srv, args.rate_seconds)
        if "latency" in phases:
            bench_latency(srv, args.changes)
    finally:
        if browser is not None:
            browser.stop()
        srv.stop()
    print(f"end: {load()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
