"""Slider to simulation latency, measured inside the server process.

A headless viser client (tests/viser_client.py) moves the Kp slider through the /lab
relay, exactly as a browser does, and a session listener timestamps the moment the new
gain is installed (the next control period uses it). Both clocks are this process's own,
so no HTTP polling adds to the figure. With ``--direct`` the client talks to viser's
loopback port instead, which shows what the relay adds.

    .venv/bin/python benchmarks/bench_slider_latency.py [--changes 40] [--direct]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import httpx
import uvicorn

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

from viser_client import Probe  # noqa: E402

from app.web.lifecycle import Lab, free_port  # noqa: E402
from app.web.main import create_app  # noqa: E402

TARGET_MS = 5.0 + 10.0  # one control period plus 10 ms


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--changes", type=int, default=40)
    ap.add_argument("--direct", action="store_true", help="bypass the /lab relay")
    ap.add_argument("--browser", action="store_true",
                    help="keep headless Chromium on /lab/ meanwhile (one browser connected)")
    args = ap.parse_args()
    if not 5 <= args.changes <= 500:
        sys.exit("--changes must be 5..500")
    import threading

    lab = Lab()
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(create_app(lab), host="127.0.0.1", port=port,
                                           log_level="warning", ws_per_message_deflate=False))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    for _ in range(300):
        try:
            if httpx.get(f"http://127.0.0.1:{port}/api/health", timeout=1).status_code == 200:
                break
        except httpx.HTTPError:
            time.sleep(0.1)
    browser = None
    if args.browser:
        from playwright.sync_api import sync_playwright

        pw = sync_playwright().start()
        browser = pw.chromium.launch(executable_path="/usr/bin/chromium", args=[
            "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader",
            "--enable-unsafe-swiftshader", "--disable-background-networking",
            "--disable-component-update", "--disable-sync", "--no-first-run"])
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.goto(f"http://127.0.0.1:{port}/lab/")
        page.wait_for_selector("canvas", timeout=60000)
        time.sleep(3.0)
    session = lab.registry.main
    installed: list[tuple[float, float]] = []
    session.subscribe(
        lambda s: installed.append((time.perf_counter(), s.params.controller.kp_nm_rad)))
    probe = Probe(lab.viser_port if args.direct else f"ws://127.0.0.1:{port}/lab")

    def kp_slider(_):
        try:
            return probe.gui("Lean gain Kp (N·m/")
        except KeyError:
            return None

    kp = probe.wait_for(kp_slider, timeout=30)
    time.sleep(1.0)
    lat = []
    for i in range(args.changes):
        value = round(2.5 + 0.01 * i, 2)
        installed.clear()
        t0 = time.perf_counter()
        probe.set_value(kp["uuid"], value)
        deadline = t0 + 5.0
        hit = None
        while hit is None and time.perf_counter() < deadline:
            hit = next((t for t, v in list(installed) if abs(v - value) < 1e-9), None)
            time.sleep(0.0002)
        if hit is None:
            print(f"change {i}: Kp {value} not installed within 5 s")
            return 1
        lat.append(1000 * (hit - t0))
        time.sleep(0.1)
    probe.close()
    if browser is not None:
        browser.close()
        pw.stop()
    server.should_exit = True
    thread.join(10)
    lat.sort()
    p95 = lat[max(0, round(0.95 * len(lat)) - 1)]
    via = "viser's port directly" if args.direct else "the /lab relay"
    if args.browser:
        via += ", headless Chromium on /lab/ meanwhile"
    print(f"load average {os.getloadavg()[0]:.2f}; {len(lat)} Kp changes through {via}")
    print(f"slider -> installed in the session: median {statistics.median(lat):.2f} ms, "
          f"p95 {p95:.2f} ms, max {lat[-1]:.2f} ms  [target <= {TARGET_MS:.0f} ms: "
          f"{'meets' if p95 <= TARGET_MS else 'MISSES'} target at p95]")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
